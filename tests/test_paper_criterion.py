"""The paper's hardware result as a sweep criterion (sweep/classify.py: paper_figure):
each wall-hit point is held against Figs. 6-7 for its PC setting, and `hapticd zwidth`
names the parameter sets where both halves hold."""

from __future__ import annotations

import csv
import dataclasses
import json

import pytest

from hapticd.config import bundled_config, load_config
from hapticd.control.metrics import WallHitMetrics
from hapticd.control.wall_hit_figures import WallHitFigures
from hapticd.sweep.classify import PAPER_MAX_AMPLITUDE, PAPER_MIN_HZ, paper_figure, paper_points
from hapticd.sweep.engine import run_point
from hapticd.sweep.zmap import paper_sets

from conftest import run_cli

BASE = WallHitMetrics(10000, 1.0, 0.07, 0, None, -0.01, -0.01, 0.0, 4.0,
                      sustained_hz=800.0, sustained_amplitude=1e-6, sustained_counts=1.0,
                      sustained_share=0.9)


CASES = [
    (False, {}, True, "small sustained oscillation"),
    (False, {"contact_exits": 2}, False, "bounces"),
    (False, {"sustained_hz": None}, False, "no sustained oscillation"),
    (False, {"sustained_hz": PAPER_MIN_HZ / 2}, False, "oscillation too slow"),
    (False, {"sustained_amplitude": 2 * PAPER_MAX_AMPLITUDE}, False, "oscillation too large"),
    (False, {"sustained_share": 0.2}, False, "oscillation too short"),
    (False, {"first_contact": None}, False, "no contact"),
    (True, {}, False, "sustained oscillation"),
    (True, {"sustained_hz": None}, True, "no oscillation, E levels"),
    (True, {"sustained_hz": None, "E_drift": -0.01}, False, "E drifts"),  # a quarter: -2.5 mJ
    (True, {"sustained_hz": None, "E_drift": None}, False, "too short to tell E"),
]


@pytest.mark.parametrize("pc,change,ok,why", CASES)
def test_each_half_of_the_criterion(pc, change, ok, why):
    m = dataclasses.replace(BASE, **change)
    assert paper_figure(m, None, pc) == (ok, why)
    assert paper_figure(m, "velocity", pc) == (False, "fault")


def test_the_points_of_a_chunk_are_judged_each_on_its_own():
    """paper_points over all the cases at once (a sweep chunk's points, with and without
    a fault) gives each case's own verdict."""
    metrics = [dataclasses.replace(BASE, **change) for _, change, _, _ in CASES] * 2
    faults = [None] * len(CASES) + ["velocity"] * len(CASES)
    pcs = [pc for pc, _, _, _ in CASES] * 2
    ok, why = paper_points(WallHitFigures.of(metrics), faults, pcs)
    assert list(zip(ok, why)) == [(o, w) for _, _, o, w in CASES] + \
        [(False, "fault")] * len(CASES)


def test_the_shipped_model_gives_the_pc_off_half():
    cfg = load_config(bundled_config("paper-hardware-sim"))
    r = run_point(cfg, False, compiled=False)
    assert paper_figure(r.metrics, r.fault, False) == (True, "small sustained oscillation")


def test_paper_sets_pairs_pc_off_and_on_rows():
    rows = [{"point": 0, "k": 1, "passivity.enabled": False, "paper": "true"},
            {"point": 1, "k": 1, "passivity.enabled": True, "paper": "true"},
            {"point": 2, "k": 2, "passivity.enabled": False, "paper": "true"},
            {"point": 3, "k": 2, "passivity.enabled": True, "paper": "false"}]
    assert [r["point"] for r in paper_sets(rows, ["k", "passivity.enabled"])] == [0]


def test_zwidth_writes_the_columns_and_names_the_sets(tmp_path):
    out = tmp_path / "z"
    p = run_cli("zwidth", "paper-hardware-sim", "--axis", "wall.damping=0,10",
                "--axis", "passivity.enabled=false,true", "--duration", "0.5",
                "--workers", "1", "--no-figure", "--out", str(out))
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader(open(out / "points.csv")))
    assert {r["paper"] for r in rows} <= {"true", "false"} and all(r["paper_why"] for r in rows)
    assert all("sustained_hz" in r for r in rows)
    doc = json.loads((out / "sweep.json").read_text())
    assert "paper" in doc["criteria"] and isinstance(doc["paper_both_halves"], list)
    assert "Figs. 6-7, both halves" in p.stdout


def _point(sets, pc):
    r = run_point(load_config(bundled_config("paper-hardware-sim"), sets), pc, compiled=False)
    return r.metrics, paper_figure(r.metrics, r.fault, pc)


def test_the_finding_each_half_alone_but_not_both():
    """docs/method/paper-hardware.md: with δv 5 m/s the PC removes the oscillation but E
    keeps falling; E levels only without the wall's damper, where nothing oscillates."""
    m, verdict = _point(["passivity.dv=5"], True)
    assert m.sustained_hz is None and verdict == (False, "E drifts")
    m, verdict = _point(["passivity.dv=10", "wall.damping=0"], True)
    assert verdict == (True, "no oscillation, E levels")
    m, verdict = _point(["wall.damping=0"], False)
    assert verdict == (False, "no sustained oscillation")


def test_the_figure_script_draws_and_checks_the_mechanism(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "docs" / "figures" / "paper_hw_search.py"
    p = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "paper-hw-fig6.png").stat().st_size > 10_000
    assert (tmp_path / "paper-hw-fig7.png").stat().st_size > 10_000
    out = p.stdout
    assert "K_e 5000 N/m (half): sustained oscillation 833 Hz" in out
    assert "K_e 20000 N/m (double): sustained oscillation 833 Hz" in out
    assert "B_e 0 (no wall damper): sustained oscillation none" in out
    assert "FDM estimator: sustained oscillation none" in out
    assert "PC on : sustained oscillation none" in out and "(E drifts)" in out
