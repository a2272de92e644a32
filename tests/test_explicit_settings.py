"""An explicit setting is honoured, or refused naming the option that wins, never
dropped: every command-line option that sets a config key, against ``--set`` of it."""

from __future__ import annotations

import pytest

from conftest import run_cli
from hapticd.logs.reader import read_log
from test_daemon import served  # noqa: F401  (the fixture)


def test_set_passivity_enabled_runs_that_one_run(tmp_path):
    res = run_cli("run", "--duration", "0.1", "--set", "passivity.enabled=off",
                  "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    (log,) = tmp_path.glob("*.mcap")
    assert log.name.endswith("-pc-off.mcap") and read_log(log).pc is False


@pytest.mark.parametrize("args, option", [
    (["run", "--pc", "on", "--set", "passivity.enabled=off"], "--pc on"),
    (["run", "--pc", "both", "--set", "passivity.enabled=on"], "--pc both"),
    (["run", "--duration", "0.1", "--set", "protocol.duration=0.2"], "--duration 0.1"),
    (["run", "--out", "elsewhere", "--set", "log.dir=here"], "--out elsewhere"),
    (["zwidth", "--protocol", "in_contact", "--set", "protocol.kind=wall_hit"],
     "--protocol in_contact"),
    (["serve", "--socket", "a.sock", "--set", "daemon.socket=b.sock"], "--socket a.sock"),
])
def test_an_option_and_a_set_of_its_key_that_disagree_are_refused(tmp_path, args, option):
    res = run_cli(*args, cwd=tmp_path)
    assert res.returncode == 2
    assert option in res.stderr and "disagree" in res.stderr
    assert res.stderr.count("\n") == 1 and list(tmp_path.iterdir()) == []


def test_an_option_and_a_set_that_agree_run():
    res = run_cli("config", "--set", "passivity.enabled=false")
    assert res.returncode == 0


def test_replay_and_resim_refuse_pc_against_set(tmp_path):
    assert run_cli("run", "--duration", "0.1", "--pc", "off", "--out", str(tmp_path)
                   ).returncode == 0
    (log,) = tmp_path.glob("*.mcap")
    for cmd in ("replay", "resim"):
        res = run_cli(cmd, str(log), "--pc", "on", "--set", "passivity.enabled=off",
                      "--out", str(tmp_path / "new.mcap"))
        assert res.returncode == 2 and "--pc on sets passivity.enabled" in res.stderr
    res = run_cli("replay", str(log), "--estimator", "fdm", "--set", "estimator.kind=levant",
                  "--out", str(tmp_path / "new.mcap"))
    assert res.returncode == 2 and "--estimator fdm" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [log.name]


def test_session_start_honours_set_protocol_kind(served):  # noqa: F811
    d = served()
    path = d.start_session("--set", "protocol.kind=interactive", "--duration", "0.2")
    d.wait_state("idle", "faulted")
    assert read_log(path).config().protocol.kind == "interactive"
    p = d.cli("session", "start", "--protocol", "wall-hit", "--set",
              "protocol.kind=interactive")
    assert p.returncode == 2
    assert "--protocol wall-hit sets protocol.kind" in p.stderr
    assert "nothing was started" in p.stderr
    assert d.status()["state"] == "idle" and len(list(d.logs.glob("*.mcap"))) == 1


def test_session_watch_shows_a_live_line_while_the_session_runs(served):  # noqa: F811
    import re
    import time

    d = served()
    d.start_session("--protocol", "interactive", "--duration", "30")
    d.wait_state("running")
    watch = d.watch()
    try:
        time.sleep(6)  # a line a second into a pipe (start-up takes a while here)
        watch.stdin.write("q")
        watch.stdin.flush()
        _, err = watch.communicate(timeout=30)
    finally:
        if watch.poll() is None:
            watch.kill()
    lines = re.findall(r"^running: tick (\d+), x [-+][0-9.]+ mm, f [-0-9.]+ N, "
                       r"E [-+][0-9.]+ mJ, PC (?:active|idle|off)$", err, re.M)
    assert len(lines) >= 2, err
    assert int(lines[-1]) > int(lines[0])  # it moves with the session
    assert d.cli("session", "stop").returncode == 0


def test_session_stop_status_and_log_agree_on_how_a_session_ended(served):  # noqa: F811
    """``session stop`` racing the session's own end: the client's word, ``status`` and
    the log's ``hapticd.session`` end are one and the same, whichever wins."""
    import time

    d = served()
    for delay in (0.0, 0.2, 0.35, 0.5):
        path = d.start_session("--duration", "0.4")
        time.sleep(delay)
        p = d.cli("session", "stop")
        if p.returncode != 0:  # it had ended before the stop arrived: nothing to stop
            assert "no session is running" in p.stderr
            continue
        said = p.stdout.split(";")[0].split()[-1]
        s = d.wait_state("idle", "faulted")
        assert said == s["last_session"]["end"] == \
            read_log(path).metadata["hapticd.session"]["end"], (p.stdout, s)
