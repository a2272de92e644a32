"""Signals and hostile log paths: SIGTERM/SIGINT to `hapticd run` (offline or --realtime)
stop it after the current tick with the log finished and the summary printed (exit 0);
a directory as LOG and a log with no readable sample are `hapticd: error:` lines, exit 2."""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import time
import warnings

import numpy as np
import pytest

from conftest import HAPTICD, run_cli
from hapticd.logs.reader import read_log
from hapticd.logs.writer import LogWriter
from test_log import some_records


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_an_offline_run_after_its_tick_with_log_and_summary(tmp_path, sig):
    out = tmp_path / "logs"
    exe = [str(HAPTICD)] if HAPTICD.exists() else ["python", "-m", "hapticd"]
    p = subprocess.Popen([*exe, "run", "--duration", "120", "--pc", "both", "--out",
                          str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    give_up = time.monotonic() + 30
    while not (out.is_dir() and any(out.iterdir())):  # the first run has begun
        assert p.poll() is None and time.monotonic() < give_up, p.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 0, stderr
    assert "Traceback" not in stderr and f"stopped by {sig.name}" in stderr
    assert "ticks simulated" in stdout and f"by {sig.name} after" in stdout
    # stopped long before the last quarter: its E drift was never measured, not 0 W
    assert re.search(r"^E drift, last quarter +—$", stdout, re.M), stdout
    logs = sorted(out.iterdir())
    assert len(logs) == 1  # PC on was skipped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a damaged or unfinished log would warn
        log = read_log(logs[0])
    assert log.finished and not log.problems
    assert 0 < len(log) < 1_200_000
    np.testing.assert_array_equal(log["tick"], np.arange(len(log)))
    assert any(e.get("kind") == "stopped" for e in log.events)
    assert log.metadata["hapticd.summary"]["stopped"].startswith(f"by {sig.name} after ")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_a_realtime_run_after_its_tick_with_log_and_summary(tmp_path, sig):
    """As offline: the supervisor asks the loop to stop, the logger finishes the file, the
    summary (with the timing) is printed, the run not begun is skipped, exit 0."""
    out = tmp_path / "logs"
    exe = [str(HAPTICD)] if HAPTICD.exists() else ["python", "-m", "hapticd"]
    p = subprocess.Popen([*exe, "run", "--realtime", "--duration", "60", "--pc", "both",
                          "--set", "loop.rate_hz=1000", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    give_up = time.monotonic() + 60
    while not (out.is_dir() and any(out.iterdir())):  # the logger has begun the file
        assert p.poll() is None and time.monotonic() < give_up, p.communicate()
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 0, stderr
    assert "Traceback" not in stderr and f"stopped by {sig.name}; skipped: PC on" in stderr
    assert "ticks simulated" in stdout and "timing, PC off" in stdout
    logs = sorted(out.iterdir())
    assert len(logs) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        log = read_log(logs[0])
    assert log.finished and not log.problems
    assert 0 < len(log) < 60_000  # stopped early, every tick it ran logged


@pytest.mark.parametrize("command", [["info"], ["export", "--format", "csv"], ["replay"],
                                     ["resim"], ["plot"], ["recover"]])
def test_a_directory_as_log_is_an_error_line(tmp_path, command):
    p = run_cli(*command, str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.startswith(f"hapticd: error: {tmp_path}: is a directory")
    assert "Usage:" not in p.stderr and "Traceback" not in p.stderr


def _one_chunk_log(path):
    with LogWriter(path, compression="none", batch=100, flush_interval=1e9) as w:
        w.start({"hapticd": {"version": "test"}}, start_ns=10**18)
        w.add_batch(some_records(500))
    return path


def _chunk_body(path) -> int:
    """Byte offset of the first chunk record's body (walking MCAP's records)."""
    data = path.read_bytes()
    pos = 8
    while pos < len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            return pos + 9
        pos += 9 + length
    raise AssertionError("no chunk")


def test_a_log_whose_only_chunk_fails_its_crc_is_not_exported_empty(tmp_path):
    path = _one_chunk_log(tmp_path / "one.mcap")
    data = bytearray(path.read_bytes())
    data[_chunk_body(path) + 400] ^= 0xFF  # inside the chunk's records
    path.write_bytes(bytes(data))
    for fmt in ("csv", "npz"):
        p = run_cli("export", str(path), "--format", fmt, cwd=tmp_path)
        assert p.returncode == 2, p.stdout
        assert "hapticd: error:" in p.stderr and "no sample could be read" in p.stderr
        assert "Traceback" not in p.stderr
    assert sorted(os.listdir(tmp_path)) == ["one.mcap"]  # nothing written
