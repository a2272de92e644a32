"""``hapticd run --realtime``: one wall hit as one session of the device process, through
a :class:`hapticd.realtime.supervisor.RealtimeRun` (the supervisor the daemon uses too)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from hapticd.config import Config
from hapticd.control.record import RECORD_DTYPE
from hapticd.logs.reader import LogError, read_log
from hapticd.logs.storage import check_log_dir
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


def figures_of_what_ran(log_path: Path, held: np.ndarray | None, meter):
    """The figures of a run whose logger died (its meter with it): the ticks of the log's
    complete chunks, then those the ring still held (``held``) after them."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # it is cut: the reader says so, we know
            logged = read_log(log_path).records()
    except (LogError, OSError):
        logged = np.empty(0, RECORD_DTYPE)
    if held is not None and len(held):
        last = logged["tick"][-1] if len(logged) else -1
        logged = np.concatenate([logged, held[held["tick"] > last]])
    if len(logged):
        meter.update(logged)
    return meter.result()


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
    check_log_dir(out_dir, plan.log_bytes, f"the {plan.n_ticks}-tick log")  # before any child
    realtime_meta = {"ring": ring_description(config),
                     **{f"config.{k}": v for k, v in config.flat().items()
                        if k.startswith("realtime.")}}
    run = RealtimeRun.from_plan(plan, on_warning=on_warning, realtime_meta=realtime_meta)
    run.start()
    if on_start is not None:
        on_start(run)
    out = run.wait()
    rt = out.rt_report
    metrics = out.logger.metrics if out.logger and out.logger.metrics else \
        figures_of_what_ran(plan.log_path, out.held, plan.meter())
    return RealtimeRunReport(
        pc=pc, log_path=plan.log_path, metrics=metrics,
        ticks=rt["ticks"] if rt else (out.logger.timing.ticks_covered if out.logger else 0),
        wall_time=rt["wall_time"] if rt else 0.0,
        fault=out.fault or out.failure, timing=out.timing, failure=out.failure,
        warnings=out.warnings, samples=out.logger.samples if out.logger else 0,
        wall_ahead=plan.wall_ahead, count=1.0 / config.device.counts_per_m)
