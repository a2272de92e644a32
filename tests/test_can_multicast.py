"""The wall hit over CAN across two processes: `hapticd sim-drive` and a real-time master,
on python-can's udp_multicast interface, on the loopback of a private network namespace
(no SocketCAN here). Needs root and iproute2; skipped otherwise."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import HAPTICD

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None,
    reason="needs root and iproute2 for a private network namespace")

CLIENT = Path(__file__).with_name("can_rt_client.py")


def ip(*args):
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def netns():
    pytest.importorskip("msgpack")
    name = f"hapticd-test-{os.getpid()}"
    ip("netns", "add", name)
    try:
        ip("netns", "exec", name, "ip", "link", "set", "lo", "up")
        ip("netns", "exec", name, "ip", "link", "set", "lo", "multicast", "on")
        ip("netns", "exec", name, "ip", "route", "add", "224.0.0.0/4", "dev", "lo")
        yield name
    finally:
        ip("netns", "del", name)


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "can-udp.yaml"
    path.write_text(
        "device: {name: can-udp}\n"
        "driver: {kind: can, interface: udp_multicast, channel: 239.74.163.2,\n"
        "         silent_cycles: 100, heartbeat_timeout: 2.0, sdo_timeout: 1.0}\n"
        "loop: {rate_hz: 1000}\n"
        # The safety layer is not under test here: across processes on a loaded VM the
        # drive's TPDOs carry positions sampled when its SYNC arrived, not when this
        # master's tick ran, so counts per tick say little about speed.
        "safety: {workspace_min: -10.0, workspace_max: 10.0, velocity_limit: 1000.0,\n"
        "         max_jump: 1.0}\n")
    return path


def in_ns(ns, *cmd, **kw):
    env = dict(os.environ)  # the installed hapticd: the repo's hapticd/ lacks drivers/
    # SCHED_FIFO 20 for both processes (the test runs as root): under nice alone, the
    # machine's other work starved either one for tens of ms now and then, and a lost
    # EMCY or a burst of late TPDOs failed the run. The master sleeps before it spins and
    # the drive blocks in recv, so neither holds a core.
    return subprocess.Popen(["ip", "netns", "exec", ns, "chrt", "-f", "20", *cmd], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def session(ns, config, pc, tmp_path, fault="none"):
    """One sim-drive process and one real-time master run; the master's report."""
    exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
    drive = in_ns(ns, *exe, "sim-drive", str(config), "--duration", "20", "--fault", fault,
                  "--fault-at", "0.4")
    try:
        assert "ready" in drive.stdout.readline()
        out = tmp_path / f"master-{pc}-{fault}.json"
        master = in_ns(ns, sys.executable, str(CLIENT), str(config), pc, "1000", str(out))
        _, err = master.communicate(timeout=60)
        assert master.returncode == 0, err
        return json.loads(out.read_text())
    finally:
        drive.terminate()
        drive.communicate(timeout=10)


def test_wall_hit_across_processes_pc_off_and_on(netns, config, tmp_path):
    runs = {pc: session(netns, config, pc, tmp_path) for pc in ("off", "on")}
    for pc, r in runs.items():
        assert r["fault"] is None, r
        assert r["ticks"] == 1000
        assert r["threads"] == [1]  # no thread but the loop's, all session long
        # missed periods are skipped (no SYNC then); of the ticks run, a late TPDO here
        # and there is held over, not lost. How many periods a loaded VM makes the master
        # miss is timing (benchmarks/, not here): most run, is all this asserts.
        assert r["ticks_run"] >= 500 and r["stats"]["tpdo"] >= 0.9 * r["ticks_run"]
        # (15-16 ms in one process; across two, the drive's plant runs on wall time, so a
        # stall of either process moves it)
        assert r["first_contact"] is not None and 0.010 < r["first_contact"] < 0.2
        # the in-process run, qualitatively: it bounces, does not settle, and the
        # estimator's energy leak shows in E. (Which of PC off and on ends lower is not
        # robust here: the drive's plant integrates real time, and on a shared 2-core
        # machine either process stalls for up to tens of ms; in one process it is.)
        assert r["contact_exits"] >= 3 and r["settling_time"] is None
        assert r["E_final"] < -0.5
    print({pc: {k: r[k] for k in ("E_final", "contact_exits", "lateness_us", "stats")}
           for pc, r in runs.items()})  # pytest -s shows what the run measured


def test_an_emcy_from_the_other_process_stops_the_master(netns, config, tmp_path):
    r = session(netns, config, "on", tmp_path, fault="emcy")
    assert r["fault"] == ("DriverFault: can driver, node 1: EMCY 0x2310 (continuous "
                          "over-current), error register 0x03 (not listed in "
                          "driver.emcy_warnings)")
    # injected 0.4 s after the drive's first enabled cycle: the master reads it near
    # tick 400 -- earlier by as many ticks as it ran late before, later by as long as
    # either process was stalled then (CI saw 523: a stall of 0.1 s on a loaded VM). What
    # is asserted is that the fault, not the end of the run, stopped the master.
    assert 350 <= r["ticks"] < 1000
