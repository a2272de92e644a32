"""``hapticd serve`` as a real process on the sim driver, driven only through the CLI.

Each test starts its own daemon with its socket and logs in a temp dir. The overrun
policy is off unless a test is about it: this VM stalls for tens of ms now and then, and
a session ending in an overrun would make other tests fail for the wrong reason.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import EXE, HAPTICD, run_cli
from hapticd.logs.reader import read_log
from hapticd.control.record import FAULT

NO_OVERRUN = ["realtime.overrun_lateness_ms=0", "realtime.overrun_late_ticks=0"]
# The live view on a free port: tests (and other daemons) must not compete for 8765.
ANY_PORT = ["live.port=0"]


class Served:
    """A ``hapticd serve`` process and the CLI pointed at its socket."""

    def __init__(self, tmp: Path, *overrides: str, start: bool = True, sock: Path = None,
                 env: dict | None = None):
        self.tmp = tmp
        self.env = dict(os.environ, **(env or {}))
        self.sock = sock or tmp / "sim.sock"
        self.logs = tmp / "logs"
        self.args = ["--socket", str(self.sock), "--set", f"log.dir={self.logs}",
                     *[a for o in (*NO_OVERRUN, *ANY_PORT, *overrides) for a in ("--set", o)]]
        self.proc = None
        if start:
            self.start()

    def start(self) -> None:
        self.err = open(self.tmp / "serve.err", "w")
        self.proc = subprocess.Popen([*EXE, "serve", *self.args], stdout=subprocess.PIPE,
                                     stderr=self.err, text=True, start_new_session=True,
                                     env=self.env)
        give_up = time.monotonic() + 60
        while time.monotonic() < give_up:
            if self.proc.poll() is not None:
                raise AssertionError(f"serve exited {self.proc.returncode}: {self.stderr()}")
            if self.sock.exists() and self.cli("status").returncode == 0:
                return
            time.sleep(0.1)
        raise AssertionError(f"serve did not come up: {self.stderr()}")

    def stderr(self) -> str:
        return (self.tmp / "serve.err").read_text()

    def cli(self, *args: str, **kw) -> subprocess.CompletedProcess:
        return run_cli(*args, "--socket", str(self.sock), **kw)

    def watch(self, stdin=subprocess.PIPE) -> subprocess.Popen:
        """``hapticd session watch`` on this daemon, its keys read from ``stdin``."""
        return subprocess.Popen([*EXE, "session", "watch", "--socket", str(self.sock)],
                                stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)

    def wait_session(self, *args: str) -> subprocess.Popen:
        """``hapticd session start --wait ARGS`` on this daemon, as a client left waiting
        for the session to end (stdin closed: no keys)."""
        return subprocess.Popen([*EXE, "session", "start", "--wait", *args, "--socket",
                                 str(self.sock)], stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def status(self) -> dict:
        p = self.cli("status", "--json")
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout)

    def wait_state(self, *states: str, timeout: float = 30) -> dict:
        give_up = time.monotonic() + timeout
        while time.monotonic() < give_up:
            s = self.status()
            if s["state"] in states:
                return s
            time.sleep(0.1)
        raise AssertionError(f"state {s['state']}, expected {states}: {s}")

    def start_session(self, *args: str) -> str:
        p = self.cli("session", "start", *args)
        assert p.returncode == 0, p.stderr
        (line,) = [x for x in p.stdout.splitlines() if x.startswith("log: ")]
        return line[5:]

    def stop(self) -> int:
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else 0
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(30)
        finally:
            self.err.close()

    def kill_all(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)


@pytest.fixture
def served(tmp_path):
    made = []

    def make(*overrides, **kw):
        d = Served(tmp_path, *overrides, **kw)
        made.append(d)
        return d

    yield make
    for d in made:
        if d.proc is not None and d.proc.poll() is None:
            d.kill_all()


def last_session(d: Served) -> dict:
    s = d.wait_state("idle", "faulted")
    assert s["session"] is None
    return s


def test_start_stop_status_round_trip_and_the_logs_it_leaves(served):
    d = served()
    s = d.status()
    assert s["state"] == "idle" and s["driver"] == "sim" and s["fault"] is None
    log_path = d.start_session("--pc", "on", "--duration", "30")
    s = d.wait_state("running")
    assert s["session"]["pc"] == "on" and s["session"]["log"] == log_path
    time.sleep(1.0)
    p = d.cli("status")
    assert "state        running" in p.stdout and "E " in p.stdout and "lateness" in p.stdout
    assert d.cli("session", "start").returncode == 1  # one at a time
    p = d.cli("session", "stop")
    assert p.returncode == 0 and " stopped; log: " in p.stdout
    s = last_session(d)
    assert s["state"] == "idle" and s["last_session"]["end"] == "stopped"
    log = read_log(log_path)
    sid = s["last_session"]["id"]
    meta = log.metadata["hapticd.session"]
    assert meta["session_id"] == sid and meta["host"] == socket.gethostname()
    assert meta["start_utc"] and meta["stop_utc"] and meta["version"] and meta["end"] == "stopped"
    assert log.run["session_id"] == sid and log.run["pc"] == "on"
    assert log.config().protocol.duration == 30.0
    assert 5_000 < len(log) < 300_000 and not (log["flags"] & FAULT).any()
    # the daemon holds the device safe between sessions: another one starts fine
    second = d.start_session("--duration", "0.3")
    assert last_session(d)["last_session"]["end"] == "completed"
    assert second != log_path and read_log(second).metadata["hapticd.session"]["end"] == \
        "completed"
    assert d.stop() == 0


def test_a_session_with_its_own_gains_validated_like_the_yaml(served):
    d = served()
    path = d.start_session("--duration", "0.3", "--set", "estimator.alpha=20",
                           "--set", "passivity.dv=0.05", "--pc", "off")
    last_session(d)
    log = read_log(path)
    cfg = log.config()
    assert (cfg.estimator.alpha, cfg.passivity.dv, cfg.passivity.enabled) == (20.0, 0.05, False)
    p = d.cli("session", "start", "--set", "estimator.alpha=-1")
    assert p.returncode == 2
    assert "--set estimator.alpha=-1: estimator.alpha: must be a number > 0" in p.stderr
    assert "nothing was started" in p.stderr
    p = d.cli("session", "start", "--set", "safety.velocity_limit=100")
    assert p.returncode == 2 and "a session may change estimator, wall" in p.stderr
    assert d.status()["state"] == "idle" and len(list(d.logs.glob("*.mcap"))) == 1


@pytest.mark.parametrize("inject, reason", [
    ("encoder_jump", "encoder_jump"),
    ("read_error", "driver"),
    ("stall", "overrun"),
])
def test_a_fault_zeroes_the_current_in_one_tick_latches_and_clears(served, inject, reason):
    over = [] if inject != "stall" else ["realtime.overrun_lateness_ms=50"]
    d = served(f"driver.inject={inject}", "driver.inject_at=0.2", "driver.jump_size=0.1",
               *over)
    path = d.start_session("--duration", "2")
    s = last_session(d)
    assert s["state"] == "faulted" and s["fault"]["reason"] == reason
    log = read_log(path)
    faulted = np.flatnonzero(log["flags"] & FAULT)
    assert len(faulted) == 1 and faulted[0] == len(log) - 1  # the last tick, and only it
    assert log["current"][-1] == 0.0
    fault_tick = int(log["tick"][-1])
    if inject == "stall":  # tick 2000 (0.2 s) stalls in read(); the tick after it trips
        assert int(log["tick"][-2]) >= 2000 and fault_tick > 2000
    else:  # the first tick at or after 0.2 s (a VM stall may have skipped a few)
        assert int(log["tick"][-2]) < 2000 <= fault_tick
    (event,) = [e for e in log.events if e["kind"] == "fault"]
    assert event["tick"] == fault_tick
    # one Fault value: the log's fault event, the daemon's latched state and the
    # session's end all say the same reason, message and tick
    f = s["fault"]
    assert f["tick"] == fault_tick and f["kind"] in ("SafetyFault", "DriverFault", "Overrun")
    assert event["message"] == f"safe state at tick {fault_tick}: {f['kind']}: {f['message']}"
    assert s["last_session"]["end"] == f"{f['kind']}: {f['message']}"
    # latched: no session until cleared
    p = d.cli("session", "start")
    assert p.returncode == 1 and "a fault is latched" in p.stderr
    p = d.cli("status")
    assert f"fault        {reason}:" in p.stdout and f"tick {fault_tick}" in p.stdout
    p = d.cli("fault", "clear")
    assert p.returncode == 0 and "cleared:" in p.stdout
    assert d.status()["state"] == "idle"
    d.start_session("--duration", "0.1")  # injected again at 0.2 s: not reached
    assert last_session(d)["fault"] is None


def test_estop_during_a_session_and_while_idle(served):
    d = served()
    path = d.start_session("--duration", "30")
    d.wait_state("running")
    watch = d.watch(stdin=subprocess.DEVNULL)
    try:
        time.sleep(0.5)
        p = d.cli("estop", "--reason", "hand slipped off the handle")
        assert p.returncode == 0 and "fault latched" in p.stdout
        out, _ = watch.communicate(timeout=30)
    finally:
        if watch.poll() is None:
            watch.kill()
    s = last_session(d)
    log = read_log(path)
    assert log["flags"][-1] & FAULT and log["current"][-1] == 0.0
    # the reason reaches the session's end, the log and the latched fault, though only
    # the control word reached the loop: one Fault, the loop's (with its tick)
    f = s["fault"]
    (event,) = [e for e in log.events if e["kind"] == "fault"]
    assert f["reason"] == "estop" and f["message"] == "e-stop: hand slipped off the handle"
    assert f["tick"] == int(log["tick"][-1]) == event["tick"] and f["session"]
    line = f"{f['kind']}: {f['message']}"
    assert s["last_session"]["end"] == line
    assert log.metadata["hapticd.session"]["end"] == line
    assert event["message"] == f"safe state at tick {f['tick']}: {line}"
    assert watch.returncode == 1 and out.endswith(f"ended: {line}\n")
    assert f"fault        estop: e-stop: hand slipped off the handle (tick {f['tick']}" in \
        d.cli("status").stdout
    d.cli("fault", "clear")
    assert d.cli("estop").returncode == 0  # idle: latched all the same
    assert d.status()["fault"]["reason"] == "estop"


def test_sigterm_stops_the_session_zeroes_the_current_finishes_the_log_and_exits_0(served):
    d = served()
    path = d.start_session("--duration", "30")
    d.wait_state("running")
    time.sleep(0.5)
    assert d.stop() == 0
    log = read_log(path)  # finished: the reader finds no damage
    assert not log.problems and log.metadata["hapticd.session"]["end"] == "stopped"
    assert not d.sock.exists()


def test_a_killed_real_time_process_faults_the_daemon_and_the_log_is_finished(served):
    d = served()
    # a gentle push (terminal speed 2 cm/s): a VM stall, which the sim plant follows on
    # the wall clock with the last current held, cannot carry the handle to a limit
    # before the kill
    path = d.start_session("--duration", "30", "--set", "protocol.force=0.01")
    s = d.wait_state("running")
    time.sleep(0.5)
    os.kill(s["device_process"], signal.SIGKILL)
    s = last_session(d)
    assert s["state"] == "faulted" and s["fault"]["reason"] == "device_process"
    assert "killed by SIGKILL" in s["fault"]["message"]
    log = read_log(path)
    assert not log.problems and len(log) > 1000  # every sample it received, finished
    assert s["last_session"]["end"].startswith("killed (SIGKILL): ")  # not "completed"
    assert any("SIGKILL" in e["message"] for e in log.events)
    assert d.cli("fault", "clear").returncode == 0  # opens the device again
    assert d.status()["device_process"] not in (None, s["device_process"])
    d.start_session("--duration", "0.2")
    assert last_session(d)["last_session"]["end"] == "completed"


def test_a_stuck_loop_is_caught_by_the_daemon_watchdog(served):
    d = served("driver.inject=stall", "driver.inject_at=0.2", "driver.stall_time=5",
               "daemon.watchdog=0.5")
    d.start_session("--duration", "3")
    t0 = time.monotonic()
    s = last_session(d)
    assert time.monotonic() - t0 < 4.5  # not the 5 s of the stall
    assert s["fault"]["reason"] == "stall" and "loop stalled" in s["fault"]["message"]


def test_a_killed_daemon_leaves_a_readable_log_and_recover_finishes_it(served, tmp_path):
    d = served()
    path = d.start_session("--duration", "30")
    d.wait_state("running")
    time.sleep(1.5)
    d.kill_all()  # supervisor, real-time process and logger, all at once
    with pytest.warns(Warning):
        log = read_log(path)
    assert log.problems  # no footer: it was cut off
    ticks = log["tick"]
    assert len(ticks) > 5000 and np.all(np.diff(ticks) >= 1)
    out = tmp_path / "recovered.mcap"
    p = run_cli("recover", path, "-o", str(out))
    assert p.returncode == 0, p.stderr
    again = read_log(out)
    assert not again.problems and len(again) == len(log)


def test_a_killed_supervisor_has_its_children_finish_the_log(served):
    d = served()
    path = d.start_session("--duration", "30")
    d.wait_state("running")
    time.sleep(1.0)
    d.proc.kill()  # the supervisor alone: its children get SIGTERM
    d.proc.wait(10)
    give_up = time.monotonic() + 20
    while time.monotonic() < give_up:  # until the logger has finished the file
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                log = read_log(path)
                if not log.problems:
                    break
            except Exception:
                pass
        time.sleep(0.2)
    assert not log.problems and len(log) > 5000


def test_a_second_daemon_on_the_same_device_is_refused(served, tmp_path):
    d = served()
    p = subprocess.run([*EXE, "serve", *d.args], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert f"device 'sim' is already served by hapticd (pid {d.proc.pid}" in p.stderr
    assert d.status()["state"] == "idle"  # the first is untouched


def as_nobody(sock: Path, cmd: str) -> tuple[str, str]:
    """The CLI's client call, made from a process running as nobody:nogroup (forked,
    not exec'd, so the venv's files need not be readable to nobody)."""
    from hapticd.daemon.client import call
    from hapticd.daemon.wire import ControlError
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: drop to nobody, ask, report through the pipe
        os.close(r)
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            try:
                out = ("ok", json.dumps(call(sock, cmd, timeout=10)))
            except ControlError as exc:
                out = (exc.code, exc.message)
            os.write(w, json.dumps(out).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        data = f.read()
    os.waitpid(pid, 0)
    return tuple(json.loads(data))


def test_a_client_without_permission_is_refused(served, tmp_path):
    if os.geteuid() != 0:
        pytest.skip("needs root to act as another user")
    import tempfile
    where = Path(tempfile.mkdtemp(prefix="hapticd-test-"))  # a directory nobody can enter
    os.chmod(where, 0o755)
    # no group access to the socket file: the kernel refuses the connection
    d = served(sock=where / "a.sock")
    assert oct(os.stat(d.sock).st_mode & 0o777) == "0o660"
    code, message = as_nobody(d.sock, "status")
    assert code == "forbidden" and "permission denied" in message
    d.stop()
    # the socket's group lets nobody connect; the peer credentials check still refuses
    d = served("daemon.socket_group=nogroup", sock=where / "b.sock")
    code, message = as_nobody(d.sock, "status")
    assert code == "forbidden"
    assert "user nobody (uid 65534) may not control this daemon" in message
    d.stop()
    d = served("daemon.socket_group=nogroup", "daemon.allowed_users=[nobody]",
               sock=where / "c.sock")
    code, result = as_nobody(d.sock, "status")
    assert code == "ok" and json.loads(result)["state"] == "idle"
    d.stop()
    shutil.rmtree(where)


def test_random_and_malformed_requests_leave_the_daemon_serving(served):
    d = served()
    rng = random.Random(3)
    junk = [b"\n", b"{not json}\n", b"[1,2,3]\n", b'{"v": 2, "cmd": "status"}\n',
            b'{"v": 1}\n', b'{"v": 1, "cmd": 7}\n', b'{"v": 1, "cmd": "nope"}\n',
            b'{"v": 1, "cmd": "session.start", "args": {"set": [5]}}\n',
            b'{"v": 1, "cmd": "session.start", "args": {"pc": "maybe"}}\n',
            b'{"v": 1, "cmd": "status", "args": []}\n', b"\xff\xfe\n",
            b"x" * 70_000 + b"\n", b'{"v": 1, "cmd": "status"', ]
    junk += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) + b"\n"
             for _ in range(50)]
    answers = []
    for data in junk:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(5)
            s.connect(str(d.sock))
            try:
                s.sendall(data)
                s.shutdown(socket.SHUT_WR)
                answers.append(s.recv(65536))
            except (BrokenPipeError, ConnectionResetError):
                answers.append(b"")
    replies = [json.loads(line) for a in answers for line in a.splitlines() if line]
    assert replies and all(r["ok"] is False for r in replies)
    codes = {r["error"]["code"] for r in replies}
    assert {"bad_request", "unsupported_version", "unknown_command", "too_large"} <= codes
    assert d.status()["state"] == "idle"  # still serving, nothing started
    assert not list(d.logs.glob("*.mcap"))
    d.start_session("--duration", "0.1")
    assert last_session(d)["last_session"]["end"] == "completed"


def test_it_speaks_systemd_s_notify_protocol(served, tmp_path):
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as listener:
        listener.bind(str(path))
        listener.settimeout(30)
        d = served(env={"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"})
        got = []
        while not any("WATCHDOG=1" in g for g in got):
            got.append(listener.recv(4096).decode())
        assert "READY=1" in got[0] and "STATUS=idle" in got[0]
        assert d.stop() == 0
        while not any("STOPPING=1" in g for g in got):
            got.append(listener.recv(4096).decode())


def test_systemd_units_verify(tmp_path):
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    unit = (Path(__file__).parents[1] / "systemd" / "hapticd@.service").read_text()
    exe = str(HAPTICD) if HAPTICD.exists() else shutil.which("hapticd") or "/bin/true"
    test_unit = tmp_path / "hapticd@sim.service"
    test_unit.write_text(unit.replace("/opt/hapticd/bin/hapticd", exe))
    p = subprocess.run(["systemd-analyze", "verify", str(test_unit)], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)
    complaints = [line for line in (p.stdout + p.stderr).splitlines() if "hapticd" in line]
    assert p.returncode == 0 and not complaints, complaints
