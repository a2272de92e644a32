"""A device is never driven without a log that can be written (issue 22, class 1).

On real filesystems: a small tmpfs (full disk) and a read-only one, mounted here as root
(skipped otherwise), and a log directory removed mid-session. The pre-flight check
refuses a run, ``serve`` and a session before anything is enabled; a storage error
mid-run is a ``storage`` fault naming the errno and the path, in the summary, ``status``
and the exit status, and the log that reached the disk reads back to within the bound
``docs/reference/storage.md`` gives.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import warnings
from pathlib import Path

import pytest

from conftest import EXE, run_cli
from hapticd.config import load_config
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit
from hapticd.runs.realtime import run_realtime_wall_hit
from test_daemon import Served, last_session  # noqa: F401

root_only = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")


def mount_tmpfs(where: Path, size: str, *opts: str) -> Path:
    where.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join([f"size={size}", *opts]),
                    "tmpfs", str(where)], check=True)
    return where


@pytest.fixture
def tmpfs(tmp_path):
    """mount(size, *options) -> a fresh tmpfs under tmp_path; unmounted at the end."""
    mounted = []

    def mount(size: str, *opts: str) -> Path:
        where = mount_tmpfs(tmp_path / f"fs{len(mounted)}", size, *opts)
        mounted.append(where)
        return where

    yield mount
    for where in reversed(mounted):
        subprocess.run(["umount", "-l", str(where)], check=False)


def fill(directory: Path) -> None:
    """Write a file into ``directory`` until the disk is full."""
    with open(directory / "filler", "wb", buffering=0) as f:
        block = b"\0" * (1 << 16)
        try:
            while True:
                f.write(block)
        except OSError:
            pass
    try:  # what a 64 KiB block did not fill
        with open(directory / "filler2", "wb", buffering=0) as f:
            while True:
                f.write(b"\0" * 512)
    except OSError:
        pass


def no_traceback(p: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout, p.stderr


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_the_estimate_holds_the_logs_hapticd_writes(tmp_path, compression):
    from hapticd.logs.storage import estimate_log_bytes  # (here: the others run on main)

    # the worst case measured: a noisy encoder, PC on, /hapticd/state at every tick
    cfg = load_config(None, ["protocol.duration=0.5", f"log.compression={compression}",
                             "driver.noise=2e-6", "log.state_rate=10000"])
    r = run_wall_hit(cfg, True, tmp_path)
    size = r.log_path.stat().st_size
    est = estimate_log_bytes(r.ticks, cfg.loop.rate_hz, compression, 10000.0)
    assert size < est < 3 * size


@root_only
def test_offline_and_realtime_runs_are_refused_on_a_read_only_or_full_disk(tmpfs):
    ro = tmpfs("2m", "ro")
    for realtime in ([], ["--realtime"]):
        p = run_cli("run", "--pc", "on", "--out", str(ro), *realtime)
        assert p.returncode == 2, p.stderr
        no_traceback(p)
        (line,) = p.stderr.splitlines()
        assert line.startswith(f"hapticd: error: {ro}: EROFS") and "nothing enabled" in line
    small = tmpfs("2m")
    p = run_cli("run", "--pc", "on", "--out", str(small), "--duration", "5")
    assert p.returncode == 2
    (line,) = p.stderr.splitlines()
    assert f"{small}: ENOSPC" in line and "the 50000-tick log needs" in line
    assert not list(small.iterdir())  # nothing started, nothing written


@root_only
def test_pc_both_checks_each_run_before_it_starts(tmpfs):
    small = tmpfs("2m")  # room for one 2 s log (~0.7 MB; 1.7 MB asked for), not two
    p = run_cli("run", "--pc", "both", "--out", str(small), "--duration", "2")
    assert p.returncode == 2
    no_traceback(p)
    assert "PC off" in p.stdout and "fault                        none" in p.stdout
    assert p.stderr.strip().endswith("PC on not run, nothing enabled")
    assert "ENOSPC" in p.stderr
    (log,) = small.glob("*.mcap")
    assert len(read_log(log)) == 20_000  # the first run's log, finished


@root_only
def test_a_disk_filling_up_during_an_offline_run_is_a_fault_and_the_log_reads(tmpfs, tmp_path):
    disk = tmpfs("8m")
    # the sim's read stalls 3 s at t = 1 s (tick 10000): the disk fills meanwhile
    proc = subprocess.Popen([*EXE, "run", "--pc", "on", "--out", str(disk), "--duration", "2",
                             "--set", "driver.inject=stall", "--set", "driver.inject_at=1",
                             "--set", "driver.stall_time=3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    give_up = time.monotonic() + 60
    while not any(f.stat().st_size > 100_000 for f in disk.glob("*.mcap")):
        assert time.monotonic() < give_up and proc.poll() is None
        time.sleep(0.05)
    fill(disk)
    out, err = proc.communicate(timeout=60)
    p = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    assert p.returncode == 1, p.stderr
    no_traceback(p)
    (log_path,) = disk.glob("*.mcap")
    (fault,) = [x for x in out.splitlines() if x.startswith("fault ")]
    assert f"StorageError: {log_path}: ENOSPC (No space left on device)" in fault
    assert "first contact                14.4 ms" in out  # the summary of what ran
    (ticks,) = [x for x in out.splitlines() if x.startswith("ticks simulated")]
    fault_ticks = int(ticks.split()[2])  # the loop stopped at the fault
    assert 4000 <= fault_ticks < 20_000  # past the first chunks, before the end
    for f in disk.glob("filler*"):
        f.unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_log(log_path)  # cut: its complete chunks
    # the bound: log.flush_interval (0.1 s) of log time + one message (100 ticks), and
    # offline the 4000 ticks the loop hands the writer at a time (0.41 s at 10 kHz)
    assert log["tick"][-1] >= fault_ticks - 1 - 5100
    rec = run_cli("recover", str(log_path), "-o", str(tmp_path / "r.mcap"))
    assert rec.returncode == 0, rec.stderr
    assert len(read_log(tmp_path / "r.mcap")) == len(log)


@root_only
def test_a_disk_filling_up_during_a_realtime_run_is_a_fault_with_the_figures_of_what_ran(
        tmpfs):
    disk = tmpfs("12m")  # room for the 10 s log asked for (7.6 MB), then filled
    # a ring of 0.2 s: what a logger behind by the load of the host adds to the bound
    config = load_config(None, ["protocol.duration=10", "live.enabled=false",
                                "realtime.ring_seconds=0.2", "realtime.overrun_lateness_ms=0",
                                "realtime.overrun_late_ticks=0"])

    def fill_soon(run):
        give_up = time.monotonic() + 60
        while run.ring.write_seq * run.ring.batch < 5000:  # 0.5 s: past first contact
            assert time.monotonic() < give_up
            time.sleep(0.01)
        fill(disk)

    r = run_realtime_wall_hit(config, True, disk, on_start=fill_soon)
    assert f"the log cannot be written: {r.log_path}: ENOSPC" in r.fault
    assert r.failure is None  # no process died: the loop stopped itself, safe
    assert 5000 <= r.ticks < 100_000  # stopped at the fault, not at the end
    assert r.metrics.first_contact is not None  # the logger's figures of what ran
    assert abs(r.metrics.duration - r.ticks * 1e-4) < 0.05
    for x in disk.glob("filler*"):
        x.unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_log(r.log_path)
    # the bound at 10 kHz: 2 × 0.1 s + one message (0.01 s) + the ring's look (0.01 s),
    # and the ring's 0.2 s the logger may have been behind
    lag = r.ticks - 1 - log["tick"][-1]
    assert lag <= 2200 + 2000, f"the log ends {lag} ticks before the fault"


def daemon(tmp: Path, logs: Path, *overrides: str, start: bool = True) -> Served:
    d = Served(tmp, "loop.rate_hz=1000", *overrides, start=False)
    d.logs = logs
    d.args[d.args.index("--set") + 1] = f"log.dir={logs}"
    if start:
        d.start()
    return d


@pytest.fixture
def daemons(tmp_path):
    made = []

    def make(logs: Path, *overrides: str, start: bool = True) -> Served:
        d = daemon(tmp_path, logs, *overrides, start=start)
        made.append(d)
        return d

    yield make
    for d in made:
        if d.proc is not None and d.proc.poll() is None:
            d.kill_all()


@root_only
def test_serve_refuses_to_start_on_a_read_only_or_small_log_directory(tmpfs, tmp_path):
    for where, cause in ((tmpfs("2m", "ro"), "EROFS"), (tmpfs("2m"), "ENOSPC")):
        p = subprocess.run([*EXE, "serve", "--socket", str(tmp_path / "x.sock"),
                            "--set", f"log.dir={where}"], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 1
        (line,) = p.stderr.splitlines()
        assert line.startswith(f"hapticd: error: log.dir {where}: {cause}")
        assert not (tmp_path / "x.sock").exists()


@root_only
def test_a_disk_full_mid_session_faults_it_and_the_next_session_is_refused(tmpfs, daemons):
    disk = tmpfs("32m")  # at 1 kHz: room for a session until stopped (2 min, ~20 MB)
    d = daemons(disk, "realtime.ring_seconds=0.2")
    client = d.wait_session("--duration", "60", "--set", "protocol.force=0.01")
    d.wait_state("running")
    path = Path(d.status()["session"]["log"])
    time.sleep(1.0)
    fill(disk)
    out, _ = client.communicate(timeout=60)
    assert client.returncode == 1  # the client's reply: how it ended, in a fault
    assert f"ended: TickFault: the log cannot be written: {path}: ENOSPC" in out, out
    s = last_session(d)
    assert s["state"] == "faulted"
    f = s["fault"]
    assert f["reason"] == "storage" and "the log cannot be written" in f["message"]
    assert f"{path}: ENOSPC" in f["message"], f
    assert f"{path}: ENOSPC" in s["last_session"]["end"]
    assert s["last_session"]["elapsed_s"] < 10  # stopped at the fault, not at 60 s
    assert d.cli("fault", "clear").returncode == 0
    p = d.cli("session", "start", "--duration", "1")  # the disk is still full
    assert p.returncode == 1 and "ENOSPC" in p.stderr and "nothing was started" in p.stderr
    assert d.status()["state"] == "idle" and d.status()["session"] is None
    for x in disk.glob("filler*"):
        x.unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = read_log(path)  # what reached the disk
    # the bound in real time: 2 × log.flush_interval + one message (0.1 s of log time
    # each), and the logger's look at the ring (0.01 s): at 1 kHz, 310 ticks; and the
    # ring's 0.2 s the logger may have been behind
    lag = f["tick"] - log["tick"][-1]
    assert lag <= 310 + 200, f"the log ends {lag} ticks before the fault"
    assert d.start_session("--duration", "0.2")  # room again: sessions run
    assert last_session(d)["last_session"]["end"] == "completed"


@root_only
def test_a_session_on_a_log_directory_remounted_read_only_is_refused(tmpfs, daemons):
    # (a remount while the log is open for writing is refused by the kernel, EBUSY: a
    # write failing mid-run with EROFS or EIO takes the ENOSPC path above, any OSError)
    disk = tmpfs("32m")
    d = daemons(disk)
    d.start_session("--duration", "0.2")
    assert last_session(d)["last_session"]["end"] == "completed"
    subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
    p = d.cli("session", "start")
    assert p.returncode == 1 and p.stderr.startswith(f"hapticd: error: log.dir {disk}: EROFS")
    assert "nothing was started" in p.stderr
    s = d.status()
    assert s["state"] == "idle" and s["session"] is None and s["fault"] is None


def test_a_log_directory_removed_mid_session_is_a_fault_never_completed(daemons, tmp_path):
    logs = tmp_path / "logs"
    d = daemons(logs)
    path = Path(d.start_session("--duration", "60", "--set", "protocol.force=0.01"))
    d.wait_state("running")
    time.sleep(0.5)
    shutil.rmtree(logs)
    s = last_session(d)
    assert not path.exists()
    end = s["last_session"]["end"]
    assert end != "completed" and f"{path}: ENOENT" in end
    assert s["fault"]["reason"] == "storage" and s["last_session"]["elapsed_s"] < 10
    p = d.cli("session", "start", "--wait", "--duration", "1")
    assert p.returncode == 1 and "ENOENT" in p.stderr  # refused: fault latched
