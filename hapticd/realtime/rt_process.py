"""The real-time process: driver + controller + safety + :func:`hapticd.realtime.loop.run_loop`,
paced by a :class:`hapticd.realtime.loop.RealtimeClock`, writing into the shared-memory ring.

It runs no other Python thread and talks to nobody during the loop: the per-tick path
only touches the driver, the controller and the ring; requests arrive through the ring's
control word (polled once per tick), and the logger's death is noticed by the ring sink.

Conversation with the supervisor (:mod:`hapticd.realtime.supervisor`) over a pipe, outside the loop::

    rt   -> ("ready", set-up, warnings)   set up, driver open, garbage collector frozen
         or ("error", kind, message)      could not get that far (then exits 1)
    sup. -> ("go", start_ns)              tick 0's deadline on CLOCK_MONOTONIC; or ("abort",)
    rt   -> ("done", report)              the loop ended; ``report`` is :func:`loop_report`

SIGINT is ignored (the supervisor decides); SIGTERM asks the loop to stop after the
current tick, as a STOP control word does.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from typing import Any

from hapticd.drivers.base import load_driver
from hapticd.drivers.sim import SimDriver
from hapticd.config import Config, RealtimeSection
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import (CONSUMER_GONE, RUN, STOP, BatchSink, LoopResult, RealtimeClock,
                          VirtualClock, run_loop)
from hapticd.realtime.ring import Ring, RingSink
from hapticd.realtime.setup import make_sleep_until, setup_realtime
from hapticd.control.safety import Safety

__all__ = ["RealtimeJob", "rt_main", "make_clock", "loop_report", "warm_up", "probe_main"]

CONSUMER_CHECK_S = 0.01  # how often the ring sink looks whether the logger still lives


@dataclass
class RealtimeJob:
    config: Config
    pc: bool
    ring_path: str
    n_ticks: int
    cpu: int | None = None  # CPU to pin to (None: no pinning)


def make_clock(rt: RealtimeSection, rate_hz: float, control=None,
               start_ns: int | None = None) -> RealtimeClock:
    """The real-time clock the ``realtime:`` config section describes."""
    period_ns = round(1e9 / rate_hz)
    return RealtimeClock(
        rate_hz, wait=rt.wait, guard_ns=round(rt.guard_us * 1e3),
        sleep_until=None if rt.wait == "spin" else make_sleep_until(rt.sleep),
        late_ns=round(rt.late_periods * period_ns),
        overrun_ns=round(rt.overrun_lateness_ms * 1e6), overrun_ticks=rt.overrun_late_ticks,
        control=control, start_ns=start_ns)


def warm_up(config: Config, pc: bool, n_ticks: int = 2000) -> None:
    """Run the loop's code on throwaway objects (a sim plant, a controller, a batch sink),
    offline and then on a spinning real-time clock, so that the first real ticks do not
    pay for first-time execution: Python specialises code after its first runs, and the
    first real tick would otherwise take tens of µs and miss the next period."""
    plant = SimDriver(config.device, SimDriver.Params(), config.loop.rate_hz)
    plant.open()
    plant.enable()
    for clock in (VirtualClock(config.loop.rate_hz),
                  RealtimeClock(config.loop.rate_hz * 100, wait="spin")):
        run_loop(plant, WallHitController(config, pc), Safety.for_config(config), clock,
                 BatchSink(100, []), n_ticks)
    plant.close()


def loop_report(result: LoopResult, clock: RealtimeClock, cpu_time: float,
                driver_state: str) -> dict[str, Any]:
    """What the real-time process tells the supervisor about its loop (plain data).

    ``wall_time`` runs from tick 0's deadline to now; ``cpu_time`` is the process's."""
    return {
        "ticks": result.ticks, "ticks_run": clock.ticks_run, "late": clock.late,
        "missed": clock.missed, "max_lateness_ns": clock.max_lateness_ns,
        "max_late_run": clock.max_late_run, "fault": result.fault,
        "fault_tick": result.fault_tick,
        "wall_time": max(time.monotonic_ns() - clock.start_ns, 1) * 1e-9,
        "cpu_time": cpu_time, "driver_state": driver_state,
    }


def open_device(config: Config, cpu: int | None, conn) -> tuple[Any, Any]:
    """A real-time process's start: set itself up for real time, then open the driver.
    Returns (set-up, driver); if the driver will not open, tells the supervisor
    ("error", kind, message) and exits 1."""
    rt = config.realtime
    setup = setup_realtime(rt.priority, rt.mlock, cpu, rt.timer_slack, rt.dma_latency)
    try:
        driver = load_driver(config.driver.kind)(config.device, config.driver.params,
                                                 config.loop.rate_hz)
        driver.open()
    except Exception as exc:
        conn.send(("error", type(exc).__name__, str(exc)))
        setup.close()
        raise SystemExit(1)
    return setup, driver


def ring_sink(ring: Ring, rate_hz: float) -> RingSink:
    """The loop's sink into ``ring``; the logger's death posts CONSUMER_GONE to the
    ring's control word, so the loop goes safe at its next tick."""
    control = ring.control

    def consumer_gone() -> None:
        if control[0] == RUN:
            control[0] = CONSUMER_GONE

    return RingSink(ring, on_consumer_gone=consumer_gone,
                    check_every=max(round(rate_hz * CONSUMER_CHECK_S / ring.batch), 1))


def rt_main(job: RealtimeJob, conn) -> None:
    """Entry point of the real-time process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    config = job.config
    rt = config.realtime
    ring = Ring.attach(job.ring_path)
    control = ring.control

    def stop(*_: Any) -> None:
        if control[0] == RUN:
            control[0] = STOP

    signal.signal(signal.SIGTERM, stop)
    setup, driver = open_device(config, job.cpu, conn)
    with driver:
        controller = WallHitController(config, job.pc)
        safety = Safety.for_config(config)
        sink = ring_sink(ring, config.loop.rate_hz)
        clock = make_clock(rt, config.loop.rate_hz, control)
        warm_up(config, job.pc)
        setup.freeze_gc(rt.gc_freeze)
        conn.send(("ready", setup.as_metadata(), setup.warnings))
        try:
            msg = conn.recv()
        except EOFError:  # the supervisor is gone before the start
            msg = ("abort",)
        if msg[0] != "go":
            setup.close()
            return
        clock.start_ns = msg[1]
        try:
            driver.enable()
        except Exception as exc:
            conn.send(("error", type(exc).__name__, str(exc)))
            raise SystemExit(1)
        cpu0 = time.process_time()
        result = run_loop(driver, controller, safety, clock, sink, job.n_ticks)
        cpu_time = time.process_time() - cpu0
        sink.close()
        setup.thaw_gc()
        report = loop_report(result, clock, cpu_time, driver.state)
    setup.close()
    try:
        conn.send(("done", report))
    except OSError:  # the supervisor is gone; the logger has the samples and the ring
        pass
    ring.close()


def probe_main(job: RealtimeJob, conn) -> None:
    """The real-time clock alone, with the same set-up and no driver, controller or
    logger: how well this machine keeps the period. Sends ("probe", lateness of every
    tick run as an array('q'), report) where report is :func:`loop_report`'s figures."""
    from array import array
    rt = job.config.realtime
    setup = setup_realtime(rt.priority, rt.mlock, job.cpu, rt.timer_slack, rt.dma_latency)
    clock = make_clock(rt, job.config.loop.rate_hz)
    lateness = array("q", bytes(8 * job.n_ticks))
    setup.freeze_gc(rt.gc_freeze)
    i = 0
    cpu0 = time.process_time()
    for _ in clock.ticks(job.n_ticks):
        lateness[i] = clock.lateness_ns
        i += 1
    cpu_time = time.process_time() - cpu0
    setup.thaw_gc()
    result = LoopResult(ticks=clock.end_tick, wall_time=0.0)
    conn.send(("probe", lateness[:i], loop_report(result, clock, cpu_time, "none"),
               setup.as_metadata()))
    setup.close()
