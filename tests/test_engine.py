"""The real-time engine with real processes: ``hapticd run --realtime``, the overrun
policy, and what happens when either child process is killed. No timing is asserted."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hapticd.config import ConfigError, load_config
from hapticd.runs.realtime import run_realtime_wall_hit
from hapticd.logs.reader import read_log
from hapticd.control.record import FAULT, LATE

# The overrun policy off: a noisy CI machine must not end these runs early.
NO_OVERRUN = ("realtime.overrun_lateness_ms=0", "realtime.overrun_late_ticks=0")


def test_run_realtime_logs_every_tick_it_ran_and_the_timing_summary(cli, tmp_path):
    p = cli("run", "--realtime", "--pc", "on", "--duration", "0.3", "--out", str(tmp_path),
            *[a for o in NO_OVERRUN for a in ("--set", o)])
    assert p.returncode == 0, p.stderr
    for label in ("first contact", "timing, PC on (10000 Hz", "lateness p50 / p99 / p99.9",
                  "late ticks", "missed periods", "compute p50", "samples logged / dropped",
                  "ring high-water", "real-time set-up", "sched_fifo"):
        assert label in p.stdout
    (path,) = tmp_path.glob("*-pc-on.mcap")
    log = read_log(path)
    timing = log.metadata["hapticd.realtime.timing"]
    assert log.run["mode"] == "realtime"
    assert int(timing["ticks_covered"]) == 3000
    # every tick of the run was either logged or skipped as a missed period (or dropped)
    assert len(log) == int(timing["ticks_run"]) == int(timing["ticks_logged"])
    assert len(log) + int(timing["missed_periods"]) + int(timing["dropped"]) == 3000
    assert np.all(np.diff(log["tick"]) >= 1) and log["tick"][-1] < 3000
    np.testing.assert_array_equal(log["t_ns"], log["tick"] * 100_000)
    late = (log["flags"] & LATE) != 0
    np.testing.assert_array_equal(late, log["lateness_ns"] >= int(timing["late_threshold"]))
    assert int(timing["late_ticks"]) == late.sum()
    assert np.all(log["compute_ns"] > 0) and np.all(log["lateness_ns"] >= 0)
    assert "sched_fifo" in log.metadata["hapticd.realtime"]
    assert {e["kind"] for e in log.events} >= {"start", "stop"}
    assert log.summary["first_contact"]  # the wall-hit figures, as offline


def test_a_hapticd_folder_in_the_working_directory_does_not_shadow_the_package(cli, tmp_path):
    """From a clone's root after `pip install .`, ./hapticd is the source tree (without
    drivers/): the real-time and logger processes must import what the command did."""
    decoy = tmp_path / "hapticd"
    decoy.mkdir()
    (decoy / "__init__.py").write_text("raise ImportError('the decoy hapticd/ of the cwd')\n")
    p = cli("run", "--realtime", "--pc", "on", "--duration", "0.05", "--out", "logs",
            *[a for o in NO_OVERRUN for a in ("--set", o)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "decoy" not in p.stderr and len(list((tmp_path / "logs").glob("*.mcap"))) == 1


def test_a_forced_overrun_ends_the_run_in_the_safe_state_naming_the_tick(cli, tmp_path):
    # every tick counts as late (threshold 0 ns), and three in a row trip the policy
    p = cli("run", "--realtime", "--pc", "on", "--duration", "1", "--out", str(tmp_path),
            "--set", "realtime.late_periods=0.000001", "--set", "realtime.overrun_late_ticks=3")
    assert p.returncode == 1
    (path,) = tmp_path.glob("*.mcap")
    log = read_log(path)
    assert len(log) == 3  # two ticks ran; the third was refused and recorded as the fault
    k = log["tick"][-1]  # 2, unless a missed period came in between
    assert f"Overrun: tick {k} makes 3 ticks in a row late" in p.stdout
    assert log["flags"][-1] & FAULT and log["current"][-1] == 0.0
    assert not (log["flags"][:-1] & FAULT).any()
    (fault,) = [e for e in log.events if e["kind"] == "fault"]
    assert fault["tick"] == k and f"safe state at tick {k}" in fault["message"]


def started(n_samples):
    """An on_start hook that waits until the ring has carried ``n_samples``."""
    def wait(run):
        t_end = time.monotonic() + 60
        while run.ring.write_seq * run.ring.batch < n_samples:
            assert time.monotonic() < t_end, "the loop did not get going"
            time.sleep(0.01)
    return wait


def test_sigkill_of_the_real_time_process_leaves_a_finished_log_of_every_sample(tmp_path):
    config = load_config(None, ["protocol.duration=60", *NO_OVERRUN])
    seen = {}

    def kill_rt(run):
        started(3000)(run)
        os.kill(run.rt.pid, signal.SIGKILL)
        run.rt.join(30)
        seen["published"] = run.ring.write_seq * run.ring.batch  # all slots are full ones

    t0 = time.monotonic()
    report = run_realtime_wall_hit(config, True, tmp_path, on_start=kill_rt)
    assert time.monotonic() - t0 < 50
    assert report.failure == "the real-time process was killed by SIGKILL"
    assert report.fault == report.failure
    log = read_log(report.log_path)  # finished: mcap reads its summary section
    assert len(log) == seen["published"] == report.samples >= 3000
    assert np.all(np.diff(log["tick"]) >= 1)
    (fault,) = [e for e in log.events if e["kind"] == "fault"]
    assert "killed by SIGKILL" in fault["message"]
    assert log.metadata["hapticd.realtime.timing"]["ticks_logged"] == str(len(log))


def test_death_of_the_logger_puts_the_loop_in_the_safe_state_and_stops_it(tmp_path):
    from hapticd.realtime.supervisor import RealtimeRun
    config = load_config(None, ["protocol.duration=60", *NO_OVERRUN])
    run = RealtimeRun(config, True, tmp_path / "x.mcap", {"hapticd": {}}, 600_000)
    run.start()
    started(2000)(run)
    t0 = time.monotonic()
    os.kill(run.logger.pid, signal.SIGKILL)
    out = run.wait()
    assert time.monotonic() - t0 < 30  # stopped long before the 60 s run was due
    assert "TickFault: the logger process died" in out.fault
    assert out.failure == "the logger process was killed by SIGKILL"
    rt = out.rt_report  # the real-time process ended on its own and said so
    assert rt["fault_tick"] < 600_000 and rt["driver_state"] == "open"  # safe
    assert run.rt.exitcode == 0 and out.logger is None


def test_the_rt_report_says_the_driver_was_left_safe(tmp_path):
    from hapticd.realtime.supervisor import RealtimeRun
    config = load_config(None, ["protocol.duration=0.2", *NO_OVERRUN])
    run = RealtimeRun(config, True, tmp_path / "x.mcap", {"hapticd": {}}, 2000)
    run.start()
    out = run.wait()
    assert out.failure is None and out.fault is None
    assert out.rt_report["driver_state"] == "open"  # safe: zero current, amplifier off
    assert out.rt_report["ticks"] == 2000 and out.logger.samples == out.rt_report["ticks_run"]


def test_a_stop_request_ends_the_run_cleanly(tmp_path):
    from hapticd.realtime.supervisor import RealtimeRun
    config = load_config(None, ["protocol.duration=60", *NO_OVERRUN])
    run = RealtimeRun(config, True, tmp_path / "x.mcap", {"hapticd": {}}, 600_000)
    run.start()
    started(1000)(run)
    # the loop's process runs one thread: no Python thread, no BLAS worker either
    assert os.listdir(f"/proc/{run.rt.pid}/task") == [str(run.rt.pid)]
    run.stop()
    out = run.wait()
    assert out.failure is None and out.fault is None
    assert 1000 <= out.rt_report["ticks"] < 600_000
    assert len(read_log(tmp_path / "x.mcap")) == out.rt_report["ticks_run"]


@pytest.mark.parametrize("child", ["rt", "logger"])
def test_sigterm_to_either_child_stops_the_loop_cleanly_and_finishes_the_log(tmp_path, child):
    from hapticd.realtime.supervisor import RealtimeRun
    config = load_config(None, ["protocol.duration=60", *NO_OVERRUN])
    run = RealtimeRun(config, True, tmp_path / "x.mcap", {"hapticd": {}}, 600_000)
    run.start()
    started(1000)(run)
    os.kill(getattr(run, child).pid, signal.SIGTERM)
    out = run.wait()
    assert out.failure is None and out.fault is None
    assert out.rt_report["ticks"] < 600_000
    assert len(read_log(tmp_path / "x.mcap")) == out.rt_report["ticks_run"]


SUPERVISOR = """
import sys, time
from hapticd.config import load_config
from hapticd.realtime.supervisor import RealtimeRun
cfg = load_config(None, ["realtime.overrun_lateness_ms=0", "realtime.overrun_late_ticks=0"])
run = RealtimeRun(cfg, True, sys.argv[1], {"hapticd": {}}, 600_000)
run.start()
print(run.rt.pid, run.logger.pid, flush=True)
time.sleep(600)
"""


def gone(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def test_when_the_supervisor_is_killed_the_children_stop_cleanly_and_finish_the_log(tmp_path):
    path = tmp_path / "x.mcap"
    sup = subprocess.Popen([sys.executable, "-c", SUPERVISOR, str(path)],  # cwd: not a clone's
                           stdout=subprocess.PIPE, text=True, cwd=tmp_path)   # hapticd/ first
    rt_pid, logger_pid = map(int, sup.stdout.readline().split())
    time.sleep(0.5)
    sup.kill()
    sup.wait(30)
    t_end = time.monotonic() + 30
    while not (gone(rt_pid) and gone(logger_pid)):
        assert time.monotonic() < t_end, "the children outlived their supervisor"
        time.sleep(0.05)
    log = read_log(path)  # finished by the logger on its own
    assert len(log) > 0 and log.metadata["hapticd.realtime.timing"]["ticks_logged"] == str(len(log))
    # the loop stopped on SIGTERM, not a fault; only the supervisor's report is missing
    assert [e["kind"] for e in log.events][-2:] == ["report", "stop"]
    assert "the supervisor is gone" in log.events[-2]["message"]
    assert log.metadata["hapticd.realtime.timing"]["source"].startswith("the logged ticks")


UNPRIVILEGED = """
import os, resource
from hapticd.realtime import setup as rt  # imported (and libc loaded) while the files are still readable
rt._lib()
if os.geteuid() == 0:
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    os.setgid(65534); os.setuid(65534)
s = rt.setup_realtime(priority=50, mlock=True, cpu=None, timer_slack=True, dma_latency=True)
for step in s.steps:
    print(step)
"""


def test_set_up_steps_that_are_not_allowed_are_warnings_that_say_what_they_need():
    p = subprocess.run([sys.executable, "-c", UNPRIVILEGED], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "sched_fifo: failed (SCHED_FIFO priority 50: EPERM" in out
    assert "rtprio limit >= 50 (now 0" in out and "running SCHED_OTHER" in out
    assert "mlockall: failed (mlockall(MCL_CURRENT|MCL_FUTURE):" in out and "memlock" in out
    assert "dma_latency: failed (open /dev/cpu_dma_latency" in out or \
        not os.path.exists("/dev/cpu_dma_latency")
    assert "timer_slack: on" in out


def test_an_unknown_cpu_is_a_warning_not_a_failure(cli, tmp_path):
    p = cli("run", "--realtime", "--pc", "on", "--duration", "0.05", "--out", str(tmp_path),
            "--set", "realtime.cpu=4095", *[a for o in NO_OVERRUN for a in ("--set", o)])
    assert p.returncode == 0, p.stderr
    assert "warning: real-time set-up: realtime.cpu 4095 is not one of the CPUs" in p.stderr
    (path,) = tmp_path.glob("*.mcap")
    log = read_log(path)  # and it is in the log, as an event and in the set-up record
    (warning,) = [e for e in log.events if e["kind"] == "realtime"]
    assert "realtime.cpu 4095" in warning["message"] and warning["level"] == 3
    assert log.metadata["hapticd.realtime"]["affinity"] == "off"


def test_the_bundled_config_shows_the_real_time_defaults():
    from hapticd.config import RealtimeSection
    assert load_config().realtime == RealtimeSection()


def test_spinning_under_sched_fifo_is_refused():
    with pytest.raises(ConfigError, match=r"realtime.wait: 'spin' under SCHED_FIFO .* is "
                                          r"refused: the kernel's RT throttling"):
        load_config(None, ["realtime.wait=spin"])
    assert load_config(None, ["realtime.wait=spin", "realtime.priority=0"]).realtime.wait == "spin"
