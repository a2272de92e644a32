"""zwidth's smaller defects: SIGTERM ends its worker processes too, and a malformed
axis is a one-line refusal with nothing written."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import HAPTICD, run_cli


def children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_to_zwidth_ends_its_workers(tmp_path):
    proc = subprocess.Popen(
        [str(HAPTICD), "zwidth", "--engine", "python", "--workers", "2", "--chunk", "1",
         "--axis", "wall.stiffness=1000:20000:8", "--axis", "wall.damping=0:5:4",
         "--duration", "0.5", "--out", str(tmp_path / "z")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    give_up = time.monotonic() + 60
    workers: list[int] = []
    while len(workers) < 2 and time.monotonic() < give_up:
        workers = children(proc.pid)
        time.sleep(0.05)
    assert len(workers) >= 2, "the sweep started no workers"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    give_up = time.monotonic() + 10
    while any(alive(w) for w in workers) and time.monotonic() < give_up:
        time.sleep(0.1)
    assert not [w for w in workers if alive(w)], "workers outlived the sweep"
    assert "Traceback" not in err


@pytest.mark.parametrize("axis, says", [
    ("wall.stiffness=,,,", "an empty value in the list"),
    ("wall.stiffness=1,,2", "an empty value in the list"),
    ("wall.stiffness=0:1:2.5", "a whole number of points N"),
    ("wall.stiffness=0:1", "START:STOP:N (three parts)"),
])
def test_a_malformed_axis_is_one_line_and_writes_nothing(tmp_path, axis, says):
    res = run_cli("zwidth", "--axis", axis, "--out", str(tmp_path / "z"))
    assert res.returncode == 2 and says in res.stderr
    assert "YAML" not in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "z").exists()
