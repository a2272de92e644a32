"""The daemon's real-time process: it owns the device for the daemon's whole life.

``hapticd serve`` starts one (with :class:`hapticd.realtime.child.Child`). It sets itself up for
real time once, opens the driver and holds the device safe (amplifier disabled), then
runs one session at a time when the supervisor (:mod:`hapticd.daemon.server`) asks: the same
:func:`hapticd.realtime.loop.run_loop` as ``hapticd run --realtime``, paced by a
:class:`hapticd.realtime.loop.RealtimeClock`, writing into that session's shared-memory ring for
that session's logger process. Between sessions no loop runs and the device stays safe.

The safety layer lives here and outlives sessions: a fault of any kind (a limit, the
driver, an overrun, an e-stop) is latched in it, and every session is refused until the
supervisor asks to clear it.

Conversation with the supervisor over the pipe (never during a tick)::

    dev  -> ("ready", set-up, warnings, driver state)   device open and safe
         or ("error", kind, message)                    it could not get that far (exit 1)
    sup. -> ("session", SessionJob)    attach the ring, build the controller, warm up
    dev  -> ("armed",) or ("refused", fault)
    sup. -> ("go", start_ns)           tick 0's deadline; or ("abort",)
    dev  -> ("done", report)           the loop ended (report: rt_process.loop_report,
                                       plus the latched fault, if any)
    sup. -> ("estop", why)             latch an e-stop now (idle; in a session the
                                       supervisor writes the ring's control word instead)
    sup. -> ("clear",)    dev -> ("cleared", fault)     unlatch the fault
    sup. -> ("shutdown",)              go safe, close the driver and exit 0

SIGTERM and SIGINT are left to the supervisor (SIGINT ignored); SIGTERM, as the
daemon's own shutdown would be, stops a session after the current tick and exits.
"""

from __future__ import annotations

import gc
import signal
import time
from dataclasses import dataclass
from typing import Any

from hapticd.drivers.base import DriverFault
from hapticd.config import Config
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import CONSUMER_GONE, ESTOP, RUN, STOP, LoopResult, Overrun, TickFault, run_loop
from hapticd.realtime.ring import Ring
from hapticd.realtime.rt_process import loop_report, make_clock, open_device, ring_sink, warm_up
from hapticd.control.safety import Safety, SafetyFault

__all__ = ["DeviceJob", "SessionJob", "device_main", "fault_of"]


@dataclass
class DeviceJob:
    config: Config  # the daemon's config: device, driver, safety, realtime
    cpu: int | None = None  # CPU to pin to (None: no pinning)


@dataclass
class SessionJob:
    config: Config  # the session's config: the daemon's with the session's overrides
    pc: bool
    ring_path: str
    n_ticks: int


def fault_of(result: LoopResult, safety: Safety) -> tuple[str, str] | None:
    """(reason, message) of what ended a loop early, or None if nothing did."""
    err = result.error
    if err is None:
        return None
    if isinstance(err, SafetyFault):
        return err.fault.reason, err.fault.message
    if isinstance(err, Overrun):
        return "overrun", str(err)
    if isinstance(err, TickFault):
        return {ESTOP: "estop", CONSUMER_GONE: "logger"}.get(err.code, "stopped"), str(err)
    if isinstance(err, DriverFault):
        return "driver", str(err)
    return "error", f"{type(err).__name__}: {err}"


def device_main(job: DeviceJob, conn) -> None:
    """Entry point of the daemon's real-time process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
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
        conn.send(("ready", setup.as_metadata(), setup.warnings, driver.state))
        while not state["quit"]:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the supervisor is gone: leave the device safe
                break
            kind = msg[0]
            if kind == "session":
                _session(msg[1], driver, safety, conn, state)
            elif kind == "estop":
                safety.latch("estop", f"e-stop: {msg[1]}")
                driver.safe()
            elif kind == "clear":
                fault = safety.clear()
                clear = getattr(driver, "clear_fault", None)  # drivers that latch their own
                if clear is not None:
                    clear()
                conn.send(("cleared", fault.as_dict() if fault else None))
            elif kind == "shutdown":
                break
        driver.safe()
    setup.close()


def _session(job: SessionJob, driver, safety: Safety, conn, state: dict) -> None:
    """One session, start to end; the driver is left safe."""
    if safety.fault is not None:
        conn.send(("refused", safety.fault.as_dict()))
        return
    config = job.config
    ring = Ring.attach(job.ring_path)
    state["control"] = ring.control
    try:
        controller = WallHitController(config, job.pc)
        sink = ring_sink(ring, config.loop.rate_hz)
        clock = make_clock(config.realtime, config.loop.rate_hz, ring.control)
        safety.reset(0)
        conn.send(("armed",))
        msg = conn.recv()
        if msg[0] != "go":
            return
        clock.start_ns = msg[1]
        try:
            driver.enable()
        except Exception as exc:
            safety.latch("driver", f"enable failed: {type(exc).__name__}: {exc}")
            sink.close()
            conn.send(("done", {"fault": f"{type(exc).__name__}: {exc}", "fault_tick": 0,
                                "ticks": 0, "latched": safety.fault.as_dict()}))
            return
        cpu0 = time.process_time()
        result = run_loop(driver, controller, safety, clock, sink, job.n_ticks)
        cpu_time = time.process_time() - cpu0
        sink.close()
        report = loop_report(result, clock, cpu_time, driver.state)
        found = fault_of(result, safety)
        if found is not None and found[0] != "stopped":
            safety.latch(*found, tick=result.fault_tick)
        report["latched"] = safety.fault.as_dict() if safety.fault else None
        conn.send(("done", report))
    finally:
        state["control"] = None
        ring.close()
        gc.collect()  # between sessions: what the session left behind, off the tick path
