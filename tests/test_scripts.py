"""The repository's own scripts: every benchmark answers --help, and the documentation's
figure script writes into a build directory, never over the tracked figures."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "benchmarks").glob("*.py")))
def test_every_benchmark_answers_help(script):
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--help"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("usage:")


def test_the_figure_script_leaves_the_tracked_figures_alone(tmp_path):
    figures = ROOT / "docs" / "figures"
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in figures.glob("*.png")}
    res = subprocess.run([sys.executable, str(figures / "paper_hardware.py")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in figures.glob("*.png")}
    assert after == before
    made = sorted(p.name for p in (tmp_path / "build" / "figures").iterdir())
    assert made == ["paper-hw-closeup.png", "paper-hw-lag30-wall-hit.png",
                    "paper-hw-wall-hit.png"]
    assert set(made) <= set(before)  # the copies the docs show
