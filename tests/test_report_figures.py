"""Figures that were not measured print "—" (and are empty in points.csv), never "inf"
or "0 m": A1/A2 without a finite x_eq (K_e = 0), A2 of a run stopped before its second
half, as E drift is for one stopped before its last quarter. An amplitude below one
encoder count prints "< 1 count", not the floating-point residue it is."""

from __future__ import annotations

import csv
import math
import re

from conftest import run_cli
from hapticd.control.metrics import WallHitMeter
from hapticd.control.record import CONTACT
from hapticd.logs.reader import read_log
from hapticd.units import growth_text, si, si_amplitude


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


def test_an_amplitude_below_one_count_prints_as_such_and_is_stored_as_measured(tmp_path):
    # K_e 5000: x_eq = 2 mm + 2 N / 5000 N/m is 2400 counts but 4.3e-19 m off it in
    # floats; settled there, A2 was printed "4.337e-13 µm"
    res = run_cli("run", "--pc", "on", "--set", "wall.stiffness=5000", "--out",
                  str(tmp_path))
    assert res.returncode == 0, res.stderr
    rows = dict((line[:29].strip(), line[29:].strip())
                for line in res.stdout.splitlines() if line.startswith("amplitude"))
    assert rows["amplitude A2, second half"] == "< 1 count", res.stdout
    assert rows["amplitude A1, first half"].endswith(" µm")  # a real one, as ever
    # no figure in float residue's scientific notation (a path may hold "site-packages")
    assert not re.search(r"\de-\d", res.stdout), res.stdout
    (log,) = tmp_path.glob("*.mcap")
    stored = float(read_log(log).metadata["hapticd.summary"]["amplitude_last"])
    assert 0 < stored < 1e-15  # the log keeps the number as measured
    info = run_cli("info", str(log))
    assert info.returncode == 0 and "A2 < 1 count" in info.stdout, info.stdout
    # the envelope growth from that A2 is residue's too: only its bound is printed
    growth = next(line for line in res.stdout.splitlines() if line.startswith("envelope"))
    assert growth.endswith("/s (A2 below one count)") and "< -" in growth, growth
    assert "/s (A2 below one count)" in info.stdout, info.stdout


def test_si_amplitude_is_si_from_one_count_on():
    assert si_amplitude(4.336808689942018e-19, 1e-6) == "< 1 count"
    assert si_amplitude(0.0, 1e-6) == "< 1 count"
    assert si_amplitude(0.5e-6, 1e-6) == "< 1 count"  # x_eq between two counts
    assert si_amplitude(1e-6 - 1e-20, 1e-6) == "1 µm"  # one count, give or take residue
    assert si_amplitude(823e-6, 1e-6) == "823 µm"
    assert si_amplitude(4e-19, None) == si(4e-19, "m") and si_amplitude(None, 1e-6) == "—"


def test_growth_text_gives_a_bound_where_a2_is_below_one_count():
    # A1 823 counts, A2 residue, 1 s: ln(1 count / A1) / 0.5 s is the most it can be
    assert growth_text(-70.36, 823e-6, 4e-19, 1.0, 1e-6) == \
        f"< {math.log(1e-6 / 823e-6) / 0.5:+.4g} /s (A2 below one count)"
    assert growth_text(0.0, 0.4e-6, 0.3e-6, 1.0, 1e-6) == "— (within one count)"
    assert growth_text(0.2534, 1.451e-3, 1.647e-3, 1.0, 1e-6) == "+0.2534 /s"
    assert growth_text(-70.36, 823e-6, 4e-19, 1.0, None) == "-70.36 /s"  # no encoder known
    assert growth_text(None, None, None, 1.0, 1e-6) == "—"
