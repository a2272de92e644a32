"""What the device process (:mod:`hapticd.realtime.device`) builds its loop from: the
clock the ``realtime:`` section and the driver ask for, the ring sink, the warm-up, the
report it sends its supervisor; and :func:`probe_main`, the bare clock on this machine.
"""

from __future__ import annotations

import time
from array import array
from dataclasses import dataclass
from typing import Any, Callable

from hapticd.config import Config, RealtimeSection
from hapticd.control.controller import make_controller
from hapticd.control.safety import Safety
from hapticd.drivers.base import load_driver
from hapticd.drivers.sim import SimDriver
from hapticd.plan import period_ns
from hapticd.realtime.clock import (CONSUMER_GONE, LOGGER_STALLED, RUN, BoardClock,
                                   RealtimeClock, VirtualClock)
from hapticd.realtime.loop import BatchSink, LoopResult, run_loop
from hapticd.realtime.ring import Ring, RingSink
from hapticd.realtime.setup import make_sleep_until, setup_realtime

__all__ = ["ProbeJob", "make_clock", "driver_clock", "loop_report", "warm_up", "open_device",
           "ring_sink", "probe_main"]

CONSUMER_CHECK_S = 0.01  # how often the ring sink looks whether the logger still lives


def make_clock(rt: RealtimeSection, rate_hz: float, control=None, start_ns: int | None = None,
               board: bool = False, drops_late: bool = False,
               backlog_of: object = None) -> RealtimeClock | BoardClock:
    """The real-time clock the ``realtime:`` config section describes; with ``board``
    (the driver paces the loop, ``Driver.paces_loop``) a :class:`BoardClock`, which
    never waits to a host deadline itself (``drops_late``: the driver's
    ``drops_late_samples``; ``backlog_of``: the driver, if it ``knows_backlog``)."""
    late_ns = round(rt.late_periods * period_ns(rate_hz))
    overrun_ns = round(rt.overrun_lateness_ms * 1e6)
    if board:
        return BoardClock(rate_hz, late_ns=late_ns, overrun_ns=overrun_ns,
                          overrun_ticks=rt.overrun_late_ticks, control=control,
                          start_ns=start_ns, drops_late=drops_late, backlog_of=backlog_of)
    return RealtimeClock(
        rate_hz, wait=rt.wait, guard_ns=round(rt.guard_us * 1e3),
        sleep_until=None if rt.wait == "spin" else make_sleep_until(rt.sleep),
        late_ns=late_ns, overrun_ns=overrun_ns, overrun_ticks=rt.overrun_late_ticks,
        control=control, start_ns=start_ns)


def driver_clock(config: Config, driver, control=None):
    """The real-time clock for ``driver`` as the ``realtime:`` section describes: a
    :class:`BoardClock` for a driver that paces the loop, in the board's time where the
    driver counts its backlog (``Driver.knows_backlog``); else the host's."""
    board = bool(driver.paces_loop)
    return make_clock(config.realtime, config.loop.rate_hz, control, board=board,
                      drops_late=bool(driver.drops_late_samples),
                      backlog_of=driver if board and driver.knows_backlog else None)


def warm_up(config: Config, pc: bool, n_ticks: int = 2000) -> None:
    """Run the loop's code on throwaway objects (a sim plant, a controller, a batch sink),
    offline and then on a spinning real-time clock, so that the first real ticks do not
    pay for first-time execution: Python specialises code after its first runs, and the
    first real tick would otherwise take tens of µs and miss the next period."""
    plant = SimDriver(config.device, SimDriver.Params(), config.loop.rate_hz)
    plant.open()
    plant.enable()
    for clock in (VirtualClock(config.loop.rate_hz),
                  RealtimeClock(config.loop.rate_hz * 100, wait="spin"),
                  BoardClock(config.loop.rate_hz)):
        run_loop(plant, make_controller(config, pc), Safety.for_config(config), clock,
                 BatchSink(100, []), n_ticks)
    plant.close()


def loop_report(result: LoopResult, clock: RealtimeClock | BoardClock, cpu_time: float,
                driver_state: str) -> dict[str, Any]:
    """What the device process tells the supervisor about its loop (plain data; ``fault``
    is the :class:`hapticd.control.fault.Fault`, its tick included, or None).

    ``wall_time`` runs from tick 0's deadline to now; ``cpu_time`` is the process's."""
    return {
        "ticks": result.ticks, "ticks_run": clock.ticks_run, "late": clock.late,
        "missed": clock.missed, "max_lateness_ns": clock.max_lateness_ns,
        "max_late_run": clock.max_late_run, "fault": result.cause,
        "fault_tick": result.fault_tick,
        "wall_time": max(time.monotonic_ns() - clock.start_ns, 1) * 1e-9,
        "cpu_time": cpu_time, "driver_state": driver_state,
    }


def open_device(config: Config, cpu: int | None, conn) -> tuple[Any, Any]:
    """The device process's start: set itself up for real time, then open the driver.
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


def ring_sink(ring: Ring, rate_hz: float, logger_stall: float = 10.0) -> RingSink:
    """The loop's sink into ``ring``; the logger's death posts CONSUMER_GONE to the
    ring's control word, and ``logger_stall`` s of records all dropped (the logger took
    nothing from the full ring) LOGGER_STALLED, so the loop goes safe at its next tick."""
    control = ring.control

    def post(code: int) -> Callable[[], None]:
        def posted() -> None:
            if control[0] == RUN:  # a stop under way (a ramp-out) ends by itself
                control[0] = code
        return posted

    return RingSink(ring, on_consumer_gone=post(CONSUMER_GONE),
                    check_every=max(round(rate_hz * CONSUMER_CHECK_S / ring.batch), 1),
                    on_stalled=post(LOGGER_STALLED),
                    stall_records=round(rate_hz * logger_stall))


@dataclass
class ProbeJob:
    config: Config
    n_ticks: int
    cpu: int | None = None  # CPU to pin to (None: no pinning)


def probe_main(job: ProbeJob, conn) -> None:
    """The real-time clock alone, with the same set-up and no driver, controller or
    logger: how well this machine keeps the period. Sends ("probe", lateness of every
    tick run as an array('q'), report, set-up) where report is :func:`loop_report`'s."""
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
