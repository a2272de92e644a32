"""Checks shared by the sweep's tests: a sweep row against the same point run alone, as
``hapticd run`` runs it (tests/test_zwidth.py, tests/test_zwidth_model.py)."""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

from hapticd.runs.offline import run_wall_hit
from hapticd.runs.report import RunReport
from hapticd.sweep.classify import FIGURES, classify
from hapticd.sweep.grid import Grid, point_config

__all__ = ["same", "check_row_is_its_run"]


def same(a, b) -> bool:
    """Equal, NaN equal to NaN (a figure a run does not have)."""
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a)
                      and math.isnan(b))


def check_row_is_its_run(base, grid: Grid, values: tuple, row: dict,
                         out: Path) -> tuple[RunReport, bool]:
    """Run point ``values`` of ``grid`` alone (logged into ``out``) and assert that the
    sweep's ``row`` has its figures bit for bit, its classification and its fault; the
    run's report and whether it was stable."""
    cfg, pc = point_config(base, grid.keys, values)
    report = run_wall_hit(cfg, pc, out)
    m = asdict(report.metrics)
    for name in FIGURES:
        want = report.ticks if name == "ticks" else m[name]
        assert same(row[name], want), (grid.set_line(values), name, row[name], want)
    ok, why = classify(cfg.protocol.kind, report.metrics, report.fault)
    assert (row["stable"], row["why"]) == (ok, why)
    assert bool(row["fault"]) == bool(report.fault)
    return report, ok
