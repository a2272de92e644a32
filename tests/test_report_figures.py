"""Figures that were not measured print "—" (and are empty in points.csv), never "inf"
or "0 m": A1/A2 without a finite x_eq (K_e = 0), A2 of a run stopped before its second
half, as E drift is for one stopped before its last quarter."""

from __future__ import annotations

import csv

from conftest import run_cli
from hapticd.control.metrics import WallHitMeter
from hapticd.control.record import CONTACT


def test_a_run_stopped_in_its_first_half_has_no_a2_and_no_drift():
    meter = WallHitMeter(1000, 1e-4, 0.001, 1e-4)
    for k in range(300):  # in contact, 300 of the 1000 planned ticks
        meter.sample(k, k * 100_000, 0.0012, 0.0, 1.0, CONTACT, 0.0, 0.0)
    m = meter.result()
    assert m.E_drift is None and m.amplitude_last is None and m.envelope_growth is None
    assert abs(m.amplitude_first - 0.0002) < 1e-12


def test_k_e_zero_prints_a_dash_not_inf(tmp_path):
    res = run_cli("run", "--pc", "off", "--duration", "0.3", "--set", "wall.stiffness=0",
                  "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    rows = dict((line[:29].strip(), line[29:].strip())
                for line in res.stdout.splitlines() if line.startswith("amplitude"))
    assert rows == {"amplitude A1, first half": "—", "amplitude A2, second half": "—"}
    assert "inf" not in res.stdout


def test_k_e_zero_leaves_the_amplitudes_empty_in_points_csv(tmp_path):
    res = run_cli("zwidth", "--engine", "python", "--axis", "wall.stiffness=0,1000",
                  "--axis", "wall.damping=0", "--duration", "0.3", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    with open(tmp_path / "points.csv", newline="") as f:
        rows = {r["wall.stiffness"]: r for r in csv.DictReader(f)}
    assert rows["0.0"]["amplitude_first"] == rows["0.0"]["amplitude_last"] == ""
    assert float(rows["1000.0"]["amplitude_first"]) > 0
    assert "inf" not in (tmp_path / "points.csv").read_text()
