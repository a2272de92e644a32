"""``hapticd run --realtime``: one wall hit as one session of the device process, through
a :class:`hapticd.realtime.supervisor.RealtimeRun` (the supervisor the daemon uses too)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hapticd.config import Config
from hapticd.plan import RunPlan
from hapticd.realtime.supervisor import RealtimeRun, ring_description
from hapticd.realtime.timing import TimingSummary
from hapticd.runs.report import RunReport

__all__ = ["RealtimeRunReport", "run_realtime_wall_hit"]


@dataclass
class RealtimeRunReport(RunReport):
    """A wall hit run in real time: the offline report plus timing and process health."""

    timing: TimingSummary | None = None
    failure: str | None = None  # a process died
    warnings: list[str] = field(default_factory=list)
    samples: int = 0


def run_realtime_wall_hit(config: Config, pc: bool, out_dir: str | Path,
                          stamp: str | None = None,
                          on_warning: Callable[[str], None] | None = None,
                          on_start: Callable[[RealtimeRun], None] | None = None
                          ) -> RealtimeRunReport:
    """One wall hit paced in real time (by the host's clock, or the board's when the
    driver paces the loop), logged into ``out_dir``.

    ``on_start(run)`` is called once the loop is under way (tests use it to kill a child).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = RunPlan.build(config, pc, out_dir, "realtime", stamp)
    realtime_meta = {"ring": ring_description(config),
                     **{f"config.{k}": v for k, v in config.flat().items()
                        if k.startswith("realtime.")}}
    run = RealtimeRun.from_plan(plan, on_warning=on_warning, realtime_meta=realtime_meta)
    run.start()
    if on_start is not None:
        on_start(run)
    out = run.wait()
    rt = out.rt_report
    metrics = out.logger.metrics if out.logger and out.logger.metrics else run.meter.result()
    return RealtimeRunReport(
        pc=pc, log_path=plan.log_path, metrics=metrics,
        ticks=rt["ticks"] if rt else (out.logger.timing.ticks_covered if out.logger else 0),
        wall_time=rt["wall_time"] if rt else 0.0,
        fault=out.fault or out.failure, timing=out.timing, failure=out.failure,
        warnings=out.warnings, samples=out.logger.samples if out.logger else 0)
