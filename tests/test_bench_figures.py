"""Benchmarks print a figure they could not measure as "n/a (why)", never "nan": the
memory bench's growth with too few sessions to fit, the serial bench's board pace
before the board has reported one."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def bench(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_memory_bench_says_why_it_has_no_growth_from_two_sessions(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_memory.py"),
                        "--sessions", "2", "--logs", str(tmp_path)],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    assert "nan" not in p.stdout, p.stdout
    lines = [x for x in p.stdout.splitlines()
             if x.startswith(("supervisor", "device", "worst"))]
    assert len(lines) == 3 and all("n/a (" in x and "--sessions 5" in x for x in lines)


def test_the_memory_bench_s_growth_is_the_same_fit_from_five_sessions():
    m = bench("bench_memory")
    kb = [1000, 1004, 1010, 1011, 1019]
    assert m.growth_per_session(kb[:4], 2) is None  # 2 to fit a line through
    assert m.growth_per_session(kb, 2) == float(
        np.polyfit(np.arange(2, 5), np.array(kb[2:], float), 1)[0])


def test_the_serial_bench_s_pace_before_and_after_the_board_reports_it(tmp_path):
    s = bench("bench_serial")
    board = s.Board.__new__(s.Board)  # its event lines, from a log the harness wrote
    board.log = tmp_path / "tty.log"
    board.log.write_text("0.000 ready pty=/tmp/x/tty\n0.013 pwm on duty=20\n")
    text = s.pace_text(board, " s of board time a second")
    assert text.startswith("n/a (") and "nan" not in text
    board.log.write_text(board.log.read_text() + "0.970 speed avr=0.970 wall=1.000 rx=4 "
                                                  "tx=4 pending=0 xon=1\n")
    assert s.pace_text(board, " s a second") == "0.97 s a second (1.00: real time)"
