"""One run, offline: driver + controller + safety + loop + MCAP log + metrics (the wall
hit, a chirp, or an interactive session with the sim driver's hand model).

Before the driver is opened the log directory must take the planned log
(:func:`hapticd.logs.storage.check_log_dir`, a :class:`StorageError` otherwise: nothing
is enabled). A write that fails during the run (a full disk, a read-only remount, the
directory removed) ends the loop in the safe state at that batch with a ``storage``
fault; the report covers what ran and the log holds what reached the disk.

A run can be stopped from outside (a signal handler appending to ``stop``): the loop
ends after the tick in progress, and the log, the metrics and the report cover the ticks
run, as for a run that ended there.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterator

from hapticd.config import Config, ConfigError
from hapticd.control.controller import make_controller
from hapticd.control.safety import Safety
from hapticd.drivers.base import load_driver
from hapticd.logs.state import state_every
from hapticd.logs.storage import check_log_dir
from hapticd.logs.writer import LogWriter
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.plan import RunPlan
from hapticd.runs.report import RunReport

__all__ = ["run_wall_hit", "StoppableClock"]

# Records the offline loop collects between hand-offs to the writer and the meter: large
# enough that the numpy work per hand-off is spread thin over the ticks.
SINK_BATCH = 4000


class StoppableClock(VirtualClock):
    """The virtual clock, ending the run before the next tick once ``stop`` is non-empty
    (a list a signal handler appends the signal's name to)."""

    def __init__(self, rate_hz: float, stop: list):
        super().__init__(rate_hz)
        self.stop = stop
        self.end_tick = 0

    def ticks(self, n_ticks: int) -> Iterator[int]:
        stop = self.stop
        for tick in range(n_ticks):
            if stop:
                self.end_tick = tick
                return
            yield tick
        self.end_tick = n_ticks


def run_wall_hit(config: Config, pc: bool, out_dir: str | Path,
                 progress: Callable[[int], None] | None = None,
                 stamp: str | None = None, stop: list | None = None) -> RunReport:
    """Run one offline wall hit with the PC ``pc`` and log it into ``out_dir``.

    ``progress(n)`` is called after each logged batch of ``n`` ticks. ``stop``: a list;
    once it holds something (e.g. "SIGTERM"), the run ends after the current tick and the
    report's ``stopped`` says so. An interactive session must have a duration here
    (offline, nobody stops it with a ramp-out).
    """
    if config.protocol.duration == 0.0:
        raise ConfigError([f"{config.source}: protocol.duration: 0 (until stopped) is for "
                           f"daemon sessions; an offline run needs a duration > 0 s"])
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = RunPlan.build(config, pc, out_dir, "offline", stamp)
    check_log_dir(out_dir, plan.log_bytes, f"the {plan.n_ticks}-tick log")
    n_ticks, period_ns = plan.n_ticks, plan.period_ns
    driver_cls = load_driver(config.driver.kind)
    driver = driver_cls(config.device, config.driver.params, config.loop.rate_hz)
    controller = make_controller(config, pc)
    safety = Safety.for_config(config)
    meter = plan.meter()
    path = plan.log_path
    writer = LogWriter(path, config.log.compression, config.log.batch,
                       config.log.flush_interval,
                       state_every=state_every(config.loop.rate_hz, config.log.state_rate))
    try:
        scene = make_controller(config, pc).wall if config.scene.objects else None
        writer.start(plan.metadata, plan.metadata["hapticd"]["start_ns"], scene)
        consumers = [meter.update, writer.add_batch]  # the meter sees what ran, logged or not
        if progress is not None:
            consumers.append(lambda records: progress(len(records)))
        sink = BatchSink(SINK_BATCH, consumers)
        with driver:
            driver.open()
            for level, kind, message in plan.events:
                writer.add_event(0, level, kind, message)
            driver.enable()
            clock = VirtualClock(config.loop.rate_hz) if stop is None else \
                StoppableClock(config.loop.rate_hz, stop)
            result = run_loop(driver, controller, safety, clock, sink, n_ticks)
        end_ns = result.ticks * period_ns
        if result.fault:
            writer.add_event(result.fault_tick * period_ns, "error", "fault",
                             f"safe state at tick {result.fault_tick}: {result.fault}",
                             result.fault_tick)
        stopped = None
        if stop and result.ticks < n_ticks and not result.fault:
            stopped = f"by {stop[0]} after {result.ticks} of {n_ticks} ticks"
            writer.add_event(end_ns, "warning", "stopped", f"stopped {stopped}", result.ticks)
        metrics = meter.result()
        writer.add_event(end_ns, "info", "stop",
                         f"{result.ticks} ticks in {result.wall_time:.3f} s wall time")
        summary = metrics.as_strings()
        summary.update(wall_time_s=repr(result.wall_time), fault=result.fault or "",
                       stopped=stopped or "")
        writer.add_metadata("hapticd.summary", summary)
    except Exception as exc:
        writer.add_event(0, "error", "error", f"run failed: {type(exc).__name__}: {exc}")
        raise
    finally:
        writer.finish()
    return RunReport(pc=pc, log_path=path, metrics=metrics, ticks=result.ticks,
                     wall_time=result.wall_time, fault=result.fault, stopped=stopped,
                     wall_ahead=plan.wall_ahead, count=1.0 / config.device.counts_per_m)
