"""The device process: the one real-time process, for ``hapticd serve`` and for
``hapticd run --realtime`` alike.

A supervisor (:mod:`hapticd.realtime.supervisor`) starts it with :class:`hapticd.realtime.child.Child`.
It sets itself up for real time once, opens the driver and holds the device safe
(amplifier disabled), then runs one session at a time when asked: driver + controller +
safety + :func:`hapticd.realtime.loop.run_loop`, paced by a
:class:`~hapticd.realtime.clock.RealtimeClock`, or by the driver itself when it
``paces_loop`` (a :class:`~hapticd.realtime.clock.BoardClock`: no host deadline sleep),
writing into that session's shared-memory ring for that session's logger process.
Between sessions no loop runs and the device stays safe. The daemon keeps it for its
whole life; ``run --realtime`` runs one session and shuts it down.

The safety layer lives here and outlives sessions: a fault of any kind (a limit, the
driver, an overrun, an e-stop, the logger's death) is latched in it as the loop's
:class:`~hapticd.control.fault.Fault`, and every session is refused until the supervisor
asks to clear it.

Conversation with the supervisor over the pipe (never during a tick)::

    dev  -> ("ready", set-up, warnings, driver state, paces_loop)   device open and safe
         or ("error", kind, message)                    it could not get that far (exit 1)
    sup. -> ("session", SessionJob)    attach the ring, build the controller, warm up
    dev  -> ("armed",) or ("refused", Fault)
    sup. -> ("go", start_ns)           tick 0's deadline; or ("abort",)
    dev  -> ("done", report)           the loop ended (report: runtime.loop_report, its
                                       "fault" the Fault, plus "latched": the latched one)
    sup. -> ("estop", why)             latch an e-stop now (idle; in a session the
                                       supervisor writes the ring's control word instead)
    sup. -> ("clear",)    dev -> ("cleared", Fault or None)     unlatch the fault
    sup. -> ("shutdown",)              go safe, close the driver and exit 0

SIGINT is left to the supervisor (ignored); SIGTERM (the supervisor's own death, through
PR_SET_PDEATHSIG, or a kill) stops a session after the current tick, and the process exits.
"""

from __future__ import annotations

import gc
import signal
import time
from dataclasses import dataclass
from typing import Any

from hapticd.config import Config
from hapticd.control.controller import make_controller
from hapticd.control.fault import Fault
from hapticd.control.safety import Safety
from hapticd.realtime import memtrace
from hapticd.realtime.clock import RUN, STOP
from hapticd.realtime.loop import LoopResult, run_loop
from hapticd.realtime.ring import Ring
from hapticd.realtime.runtime import driver_clock, loop_report, open_device, ring_sink, warm_up

__all__ = ["DeviceJob", "SessionJob", "device_main"]


@dataclass
class DeviceJob:
    config: Config  # the device's config: device, driver, safety, realtime
    cpu: int | None = None  # CPU to pin to (None: no pinning)


@dataclass
class SessionJob:
    config: Config  # the session's config: the device's with the session's overrides
    pc: bool
    ring_path: str
    n_ticks: int


def device_main(job: DeviceJob, conn) -> None:
    """Entry point of the device process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    memtrace.start("device")  # a debugging hook, off unless HAPTICD_TRACEMALLOC is set
    config = job.config
    rt = config.realtime
    state: dict[str, Any] = {"control": None, "quit": False}  # shared with on_term

    def on_term(*_: Any) -> None:  # stop the session in progress, then leave
        state["quit"] = True
        control = state["control"]
        if control is not None and control[0] == RUN:
            control[0] = STOP

    signal.signal(signal.SIGTERM, on_term)
    setup, driver = open_device(config, job.cpu, conn)
    safety = Safety.for_config(config)
    with driver:
        warm_up(config, True)
        setup.freeze_gc(rt.gc_freeze)
        conn.send(("ready", setup.as_metadata(), setup.warnings, driver.state,
                   bool(driver.paces_loop)))
        while not state["quit"]:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the supervisor is gone: leave the device safe
                break
            kind = msg[0]
            if kind == "session":
                _session(msg[1], driver, safety, conn, state)
                memtrace.session_ended()
            elif kind == "estop":
                safety.latch(Fault("estop", f"e-stop: {msg[1]}"))
                driver.safe()
            elif kind == "clear":
                fault = safety.clear()
                clear = getattr(driver, "clear_fault", None)  # drivers that latch their own
                if clear is not None:
                    clear()
                conn.send(("cleared", fault))
            elif kind == "shutdown":
                break
        driver.safe()
    setup.close()


def _send(conn, msg: tuple) -> None:
    try:
        conn.send(msg)
    except OSError:  # the supervisor is gone; the logger has the samples and the ring
        pass


def _session(job: SessionJob, driver, safety: Safety, conn, state: dict) -> None:
    """One session, start to end; the driver is left safe."""
    if safety.fault is not None:
        conn.send(("refused", safety.fault))
        return
    config = job.config
    ring = Ring.attach(job.ring_path)
    state["control"] = ring.control
    try:
        controller = make_controller(config, job.pc)
        sink = ring_sink(ring, config.loop.rate_hz, config.realtime.logger_stall)
        board = bool(driver.paces_loop)
        clock = driver_clock(config, driver, ring.control)
        safety.reset(0)
        conn.send(("armed",))
        msg = conn.recv()
        if msg[0] != "go":
            return
        clock.start_ns = msg[1]
        if board:  # the board's clock starts with the driver: start it at tick 0, once
            wait_ns = msg[1] - time.monotonic_ns()
            if wait_ns > 0:
                time.sleep(wait_ns * 1e-9)
        try:
            driver.enable()
        except Exception as exc:
            fault = safety.latch(Fault("driver", f"enable failed: {type(exc).__name__}: "
                                       f"{exc}", 0, {}, "DriverError"))
            sink.close()
            report = loop_report(LoopResult(0, 0.0, fault), clock, 0.0, driver.state)
            _send(conn, ("done", {**report, "latched": fault}))
            return
        cpu0 = time.process_time()
        result = run_loop(driver, controller, safety, clock, sink, job.n_ticks)
        cpu_time = time.process_time() - cpu0
        sink.close()
        report = loop_report(result, clock, cpu_time, driver.state)
        if result.cause is not None and result.cause.reason != "stopped":
            safety.latch(result.cause)
        report["latched"] = safety.fault
        _send(conn, ("done", report))
    finally:
        state["control"] = None
        ring.close()
        gc.collect()  # between sessions: what the session left behind, off the tick path
