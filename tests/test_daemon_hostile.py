"""A hostile client against a real ``hapticd serve``: malformed, deep, huge, wrong-typed
and out-of-range requests get error answers (never ``internal``) while a session runs
on undisturbed; a client that never reads is cut off; a full listen queue is retried and
then a clear exit 3. Plus fuzzing of the protocol's parsing and argument checks."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st

from conftest import run_cli
from hapticd.daemon.client import call
from hapticd.daemon.protocol import MAX_PENDING, ControlError, ControlServer, parse_request
from hapticd.daemon.arguments import REQUESTS, check_request
from test_daemon import served  # noqa: F401 (the fixture)

ANSWERS = {"bad_request", "too_large", "unknown_command", "unsupported_version", "busy",
           "invalid_config"}


def _req(cmd, args=None, **extra):
    return json.dumps({"v": 1, "id": 5, "cmd": cmd, "args": args or {}, **extra}).encode()


HOSTILE_LINES = [
    b"[" * 1000 + b"]" * 1000,
    b'{"v": 1, "id": 1, "cmd": "status", "args": ' + b'{"a": ' * 1000 + b"1" + b"}" * 1001,
    b"[" * 60000,
    b'{"v": 1, "cmd": "status", "args": {"x": "' + b"[" * 5000 + b'"}}',
    b"not json at all",
    b"\xff\xfe\x00garbage",
    b"42", b"null", b'"status"', b"[]",
    b'{"v": 2, "cmd": "status"}',
    b'{"v": 1, "cmd": 7}',
    b'{"v": 1, "cmd": "status", "args": []}',
    b'{"v": 1, "id": ' + b"9" * 5000 + b', "cmd": "status"}',
    _req("no.such.command"),
    _req("x" * 50000),
    _req("status", {"verbose": True}),
    _req("session.start", {"set": 5}),
    _req("session.start", {"set": [5]}),
    _req("session.start", {"set": ["wall.stiffness=1e308"]}),
    _req("session.start", {"set": ["wall.stiffness=" + "9" * 4000]}),
    _req("session.start", {"set": ["loop.rate_hz=10"]}),
    _req("session.start", {"set": ["x"] * 1000}),
    _req("session.start", {"duration": 1e308}),
    _req("session.start", {"duration": 1e9}),
    _req("session.start", {"duration": -1}),
    _req("session.start", {"duration": "10"}),
    _req("session.start", {"duration": True}),
    _req("session.start", {"duration": 10 ** 400}),
    b'{"v": 1, "cmd": "session.start", "args": {"duration": NaN}}',
    b'{"v": 1, "cmd": "session.start", "args": {"duration": Infinity}}',
    _req("session.start", {"pc": 3}),
    _req("session.start", {"pc": "maybe"}),
    _req("session.start", {"protocol": {"kind": "wall_hit"}}),
    _req("estop", {"reason": ["a"]}),
    _req("estop", {"reason": "x" * 10000}),
    b"x" * 70000,  # over MAX_REQUEST, no newline for a while
]


def _exchange(path, lines, timeout=20.0):
    """Send each line, read one answer per line (one per request, in order)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(str(path))
    answers = []
    buf = b""
    for line in lines:
        s.sendall(line + b"\n")
        while b"\n" not in buf:
            chunk = s.recv(65536)
            if not chunk:
                raise AssertionError(f"disconnected after {line[:60]!r}")
            buf += chunk
        one, buf = buf.split(b"\n", 1)
        answers.append(json.loads(one))
    s.close()
    return answers


def test_hostile_requests_get_error_answers_and_the_session_runs_on(served, tmp_path):
    d = served()
    d.start_session("--duration", "60")
    before = d.status()["session"]
    answers = _exchange(d.sock, HOSTILE_LINES)
    for line, a in zip(HOSTILE_LINES, answers):
        assert a["ok"] is False, (line[:80], a)
        assert a["error"]["code"] in ANSWERS, (line[:80], a)
        assert a["error"]["message"] and len(a["error"]["message"]) < 5000
    by_line = dict(zip(HOSTILE_LINES, answers))
    assert "deeper than" in by_line[HOSTILE_LINES[0]]["error"]["message"]
    assert "args.set must be a list" in by_line[_req("session.start", {"set": 5})][
        "error"]["message"]
    assert "args.duration must be a number >= 0 and <= 604800" in by_line[
        _req("session.start", {"duration": 1e308})]["error"]["message"]
    assert "wall.stiffness" in by_line[_req("session.start", {
        "set": ["wall.stiffness=1e308"]})]["error"]["message"]
    give_up = time.monotonic() + 10
    while True:  # the loop goes on: its progress (reported every 0.25 s) moves
        s = d.status()
        assert d.proc.poll() is None and s["state"] == "running" and s["fault"] is None
        assert s["session"]["id"] == before["id"]
        if s["session"]["progress"]["tick"] > before["progress"].get("tick", 0) + 1000:
            break
        assert time.monotonic() < give_up, s
        time.sleep(0.1)
    assert d.cli("session", "stop").returncode == 0
    s = d.wait_state("idle")
    assert s["last_session"]["end"] == "stopped"


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


def test_a_client_that_never_reads_is_cut_off_and_memory_stays_bounded(served):
    d = served()
    rss0 = _rss_kb(d.proc.pid)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(str(d.sock))
    s.settimeout(10)
    line = _req("status") + b"\n"
    sent = 0
    cut = False
    try:
        while sent < 50 * MAX_PENDING:  # 50 MB of requests, none of the answers read
            s.sendall(line * 200)
            sent += len(line) * 200
    except (BrokenPipeError, ConnectionResetError):
        cut = True
    except socket.timeout:
        cut = False
    s.close()
    assert cut, "the daemon kept a client that never reads"
    assert _rss_kb(d.proc.pid) - rss0 < 20_000  # kB: a few MB of buffers at most
    assert d.status()["state"] == "idle"  # and it serves others as before


def test_many_concurrent_clients_all_get_an_answer(served):
    d = served()
    results = []

    def one():
        results.append(d.cli("status", "--json", timeout=60).returncode)

    threads = [threading.Thread(target=one) for _ in range(40)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [0] * 40


def test_a_full_listen_queue_is_retried_then_a_clear_exit_3(tmp_path):
    path = tmp_path / "full.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen(0)  # never accepts: the queue fills at once
    held = []
    for _ in range(8):
        c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        c.setblocking(False)
        try:
            c.connect(str(path))
        except BlockingIOError:
            c.close()
            break
        held.append(c)
    t0 = time.monotonic()
    with pytest.raises(ControlError) as info:
        call(path, "status", connect_retry=0.3)
    assert info.value.code == "unreachable" and 0.25 < time.monotonic() - t0 < 5
    p = run_cli("status", "--socket", str(path), timeout=30)
    assert p.returncode == 3 and "Traceback" not in p.stderr
    assert p.stderr.startswith("hapticd: error: the daemon at") and "try again" in p.stderr
    for c in held:
        c.close()
    listener.close()


# -- fuzzing: parsing and argument checks never raise anything but ControlError ---------
_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats()
                     | st.text(max_size=10),
                     lambda inner: st.lists(inner, max_size=3)
                     | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=12)
_args = st.dictionaries(st.sampled_from(["set", "pc", "duration", "protocol", "reason", "x"]),
                        _json, max_size=4)


@settings(max_examples=500, deadline=None)
@given(cmd=st.sampled_from(sorted(REQUESTS)) | st.text(max_size=10), args=_args,
       rid=_json, v=st.sampled_from([1, 1, 1, 2, None, "1"]))
def test_fuzz_requests_parse_and_check_or_are_refused(cmd, args, rid, v):
    line = json.dumps({"v": v, "id": rid, "cmd": cmd, "args": args}).encode()
    try:
        _, c, a = parse_request(line)
        check_request(c, a)
    except ControlError as exc:
        assert exc.code in ANSWERS


@settings(max_examples=500, deadline=None)
@given(line=st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_fuzz_bytes_parse_or_are_refused(line):
    try:
        parse_request(line)
    except ControlError as exc:
        assert exc.code in ANSWERS


def test_fuzz_a_live_server_answers_every_line(tmp_path):
    """Random lines through a real ControlServer (in this process, with the daemon's
    argument checks as its handler): one answer per line, never ``internal``."""
    server = ControlServer(tmp_path / "f.sock", lambda cmd, args, peer: check_request(cmd, args))
    server.open()
    stop = []
    thread = threading.Thread(target=lambda: [server.poll(0.01) for _ in iter(
        lambda: bool(stop), True)])
    thread.start()
    try:
        @settings(max_examples=200, deadline=None)
        @given(lines=st.lists(st.binary(max_size=100).filter(lambda b: b"\n" not in b)
                              .filter(lambda b: b.strip()), min_size=1, max_size=5))
        def check(lines):
            for a in _exchange(tmp_path / "f.sock", lines):
                assert a.get("ok") is True or a["error"]["code"] in ANSWERS, a
        check()
    finally:
        stop.append(1)
        thread.join()
        server.close()


def test_idle_clients_cannot_hold_every_place(tmp_path, monkeypatch):
    import hapticd.daemon.protocol as protocol

    monkeypatch.setattr(protocol, "IDLE_TIMEOUT", 1.0)
    server = ControlServer(tmp_path / "i.sock", lambda cmd, args, peer: {"pong": 1})
    server.open()
    stop = []
    thread = threading.Thread(target=lambda: [server.poll(0.01) for _ in iter(
        lambda: bool(stop), True)])
    thread.start()
    idle = []
    try:
        for _ in range(protocol.MAX_CLIENTS):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(tmp_path / "i.sock"))
            idle.append(c)
        time.sleep(0.3)
        extra = _exchange(tmp_path / "i.sock", [_req("status")])
        assert extra[0]["error"]["code"] == "busy"
        time.sleep(2.5)  # the idle ones are dropped
        assert all(c.recv(10) == b"" for c in idle)
        assert _exchange(tmp_path / "i.sock", [_req("status")])[0]["ok"] is True
    finally:
        for c in idle:
            c.close()
        stop.append(1)
        thread.join()
        server.close()


def test_a_socket_path_too_long_is_bad_input_for_serve_and_the_clients(tmp_path):
    long = tmp_path / ("s" * 120 + ".sock")
    p = run_cli("serve", "--socket", str(long), cwd=tmp_path, timeout=30)
    assert p.returncode == 2 and "daemon.socket" in p.stderr and "at most 107" in p.stderr
    p = run_cli("status", "--socket", str(long), cwd=tmp_path, timeout=30)
    assert p.returncode == 2 and p.stderr.startswith("hapticd: error:")
    assert "Traceback" not in p.stderr
