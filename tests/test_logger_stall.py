"""A logger that stalls or dies never gets a running loop killed, and what ran is still
reported: the daemon's watchdog watches the loop's heartbeat (``Ring.beat``), not the
ring's write sequence; a stall costs drops and a gap, past ``realtime.logger_stall`` a
clean stop in the safe state; a ``run --realtime`` whose logger died reports the figures
of what ran from the log it left and the ring (issue 22, class 3)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np

from hapticd.config import load_config
from hapticd.logs.reader import read_log
from hapticd.runs.realtime import run_realtime_wall_hit
from test_daemon import last_session, served  # noqa: F401 (the fixture)

NO_OVERRUN = ("realtime.overrun_lateness_ms=0", "realtime.overrun_late_ticks=0")


def children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def test_a_stopped_logger_costs_drops_and_a_gap_not_a_killed_loop(served):  # noqa: F811
    d = served("daemon.watchdog=0.5", "realtime.ring_seconds=0.5")
    # 10 s: the stall must come well before the end even when the CLI is slow to start
    path = d.start_session("--duration", "10", "--set", "protocol.force=0.01")
    s = d.wait_state("running")
    (logger,) = [c for c in children(d.proc.pid) if c != s["device_process"]]
    time.sleep(0.5)
    os.kill(logger, signal.SIGSTOP)  # 2.7 s: the ring (0.5 s) fills, the loop goes on
    time.sleep(2.7)
    assert d.status()["fault"] is None  # the watchdog saw the loop alive all along
    os.kill(logger, signal.SIGCONT)
    s = last_session(d)
    assert s["state"] == "idle" and s["fault"] is None, s
    ended = s["last_session"]
    assert ended["end"] == "completed"
    assert ended["timing"]["dropped"] > 10_000  # ~2.2 s at 10 kHz, counted
    log = read_log(path)
    gaps = [e for e in log.events if e["kind"] == "gap"]
    assert gaps and sum(int(e["message"].split(": ")[1].split()[0]) for e in gaps) == \
        ended["timing"]["dropped"]
    assert len(log) + ended["timing"]["dropped"] + ended["timing"]["missed"] == 100_000
    assert s["device_process"] is not None  # the same device process, never killed


def test_the_daemon_s_kill_of_a_stuck_loop_says_it_killed_it_and_why(served):  # noqa: F811
    d = served("driver.inject=stall", "driver.inject_at=0.2", "driver.stall_time=5",
               "daemon.watchdog=0.5")
    d.start_session("--duration", "3")
    s = last_session(d)
    msg = s["fault"]["message"]
    assert s["fault"]["reason"] == "stall" and "loop stalled: no tick for" in msg
    assert "the daemon killed the real-time process (SIGKILL" in msg
    end = s["last_session"]["end"]  # the session's end says who killed it and why
    assert end.startswith("killed (SIGKILL): ") and "(by the supervisor: loop stalled" in end


def test_after_a_logger_death_the_summary_shows_what_ran(tmp_path):
    config = load_config(None, ["protocol.duration=60", "live.enabled=false", *NO_OVERRUN])

    def kill_logger(run):
        give_up = time.monotonic() + 60
        while run.ring.write_seq * run.ring.batch < 5000:  # 0.5 s: past first contact
            assert time.monotonic() < give_up
            time.sleep(0.01)
        os.kill(run.logger.pid, signal.SIGKILL)

    report = run_realtime_wall_hit(config, True, tmp_path, on_start=kill_logger)
    assert "the logger process died" in report.fault
    m = report.metrics
    assert m.first_contact is not None and 0.01 < m.first_contact < 0.02  # 14.4 ms
    assert m.E_final != 0.0 and m.peak_wall_force > 5.0
    assert abs(m.duration - report.ticks * 1e-4) < 0.2  # the figures cover what ran
    assert report.ticks >= 5000


def test_a_logger_stopped_past_realtime_logger_stall_stops_the_loop_safely(served):  # noqa: F811
    d = served("realtime.ring_seconds=0.5", "realtime.logger_stall=1")
    path = d.start_session("--duration", "30", "--set", "protocol.force=0.01")
    s = d.wait_state("running")
    (logger,) = [c for c in children(d.proc.pid) if c != s["device_process"]]
    time.sleep(0.5)
    os.kill(logger, signal.SIGSTOP)
    time.sleep(3.0)  # 0.5 s to fill the ring, 1 s of drops: the loop stops itself
    os.kill(logger, signal.SIGCONT)
    s = last_session(d)
    f = s["fault"]
    assert f["reason"] == "logger" and "took nothing from the full ring" in f["message"]
    print(s["last_session"], f)
    log = read_log(path)
    print(log.events)  # the logger, woken, finished the file
    assert not log.problems and any(e["kind"] == "gap" for e in log.events)
    (fault,) = [e for e in log.events if e["kind"] == "fault"]
    # the fault's tick: the ring full (0.5 s) then 1 s of drops, counted from the stop
    assert 10_000 <= fault["tick"] - int(log["tick"][0]) and "logger_stall" in fault["message"]
    assert np.all(log["current"][log["tick"] >= fault["tick"]] == 0.0)
