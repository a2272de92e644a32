"""One run, offline: driver + controller + safety + loop + MCAP log + metrics (the wall
hit, a chirp, or an interactive session with the sim driver's hand model)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from hapticd.config import Config
from hapticd.control.controller import make_controller
from hapticd.control.safety import Safety
from hapticd.drivers.base import load_driver
from hapticd.logs.writer import LogWriter
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.plan import RunPlan
from hapticd.runs.report import RunReport

__all__ = ["run_wall_hit"]

# Records the offline loop collects between hand-offs to the writer and the meter: large
# enough that the numpy work per hand-off is spread thin over the ticks.
SINK_BATCH = 4000


def run_wall_hit(config: Config, pc: bool, out_dir: str | Path,
                 progress: Callable[[int], None] | None = None,
                 stamp: str | None = None) -> RunReport:
    """Run one offline wall hit with the PC ``pc`` and log it into ``out_dir``.

    ``progress(n)`` is called after each logged batch of ``n`` ticks. An interactive
    session must have a duration here: offline, nobody can stop it.
    """
    if config.protocol.duration == 0.0:
        raise ValueError(f"{config.source}: protocol.duration: 0 (until stopped) is for "
                         f"daemon sessions; an offline run needs a duration > 0 s")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = RunPlan.build(config, pc, out_dir, "offline", stamp)
    n_ticks, period_ns = plan.n_ticks, plan.period_ns
    driver_cls = load_driver(config.driver.kind)
    driver = driver_cls(config.device, config.driver.params, config.loop.rate_hz)
    controller = make_controller(config, pc)
    safety = Safety.for_config(config)
    meter = plan.meter()
    path = plan.log_path
    writer = LogWriter(path, config.log.compression, config.log.batch,
                       config.log.flush_interval)
    try:
        writer.start(plan.metadata, plan.metadata["hapticd"]["start_ns"])
        consumers = [writer.add_batch, meter.update]
        if progress is not None:
            consumers.append(lambda records: progress(len(records)))
        sink = BatchSink(SINK_BATCH, consumers)
        with driver:
            driver.open()
            for level, kind, message in plan.events:
                writer.add_event(0, level, kind, message)
            driver.enable()
            result = run_loop(driver, controller, safety, VirtualClock(config.loop.rate_hz),
                              sink, n_ticks)
        end_ns = result.ticks * period_ns
        if result.fault:
            writer.add_event(result.fault_tick * period_ns, "error", "fault",
                             f"safe state at tick {result.fault_tick}: {result.fault}",
                             result.fault_tick)
        metrics = meter.result()
        writer.add_event(end_ns, "info", "stop",
                         f"{result.ticks} ticks in {result.wall_time:.3f} s wall time")
        summary = metrics.as_strings()
        summary.update(wall_time_s=repr(result.wall_time), fault=result.fault or "")
        writer.add_metadata("hapticd.summary", summary)
    except Exception as exc:
        writer.add_event(0, "error", "error", f"run failed: {type(exc).__name__}: {exc}")
        raise
    finally:
        writer.finish()
    return RunReport(pc=pc, log_path=path, metrics=metrics, ticks=result.ticks,
                     wall_time=result.wall_time, fault=result.fault)
