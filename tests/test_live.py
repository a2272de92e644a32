"""The live view: `hapticd run --realtime --live` serves Foxglove's WebSocket protocol
from the logger process; a real client (tests/foxglove_client.py, on `websockets`)
connects, subscribes, and decodes what it gets with Google's protobuf runtime."""

import base64
import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

from conftest import HAPTICD  # noqa: E402
from foxglove_client import FoxgloveClient  # noqa: E402
from hapticd.control.record import FLAGS  # noqa: E402
from hapticd.logs.reader import read_log  # noqa: E402
from hapticd.logs.state import STATE_SCHEMA, STATE_TOPIC  # noqa: E402

NO_OVERRUN = ["--set", "realtime.overrun_lateness_ms=0", "--set", "realtime.overrun_late_ticks=0"]


def _message_class(schema_b64: str, name: str):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _start_run(tmp_path, *extra):
    exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
    proc = subprocess.Popen(exe + ["run", "--realtime", "--pc", "on", "--duration", "2",
                                   "--live", "0", "--out", str(tmp_path), *NO_OVERRUN, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:  # the logger says where it serves
        m = re.search(r"live view on (ws://\S+)", line)
        if m:
            return proc, m.group(1)
    proc.wait(10)
    raise AssertionError(f"no live view announced; exit {proc.returncode}")


def test_a_foxglove_client_subscribes_and_decodes_the_live_state_and_events(tmp_path):
    proc, url = _start_run(tmp_path, "--set", "live.rate=500")
    try:
        client = FoxgloveClient(url)
        assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        chans = client.wait_for_channels({STATE_TOPIC, "/hapticd/events"})
        state_ch = chans[STATE_TOPIC]
        assert (state_ch["encoding"], state_ch["schemaName"]) == ("protobuf", STATE_SCHEMA)
        assert chans["/hapticd/events"]["schemaName"] == "foxglove.Log"
        client.subscribe({STATE_TOPIC, "/hapticd/events"})
        client.collect(15)  # until the run ends and the server closes
        client.close()
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    State = _message_class(state_ch["schema"], STATE_SCHEMA)
    states = [(t, State.FromString(p)) for topic, t, p in client.messages if topic == STATE_TOPIC]
    events = [p for topic, _, p in client.messages if topic == "/hapticd/events"]
    assert len(states) > 100  # 2 s at 500 Hz, from the moment the client subscribed
    ticks = np.array([m.tick for _, m in states])
    assert np.all(ticks % 20 == 0) and np.all(np.diff(ticks) > 0)  # 10 kHz / 500 Hz
    # the live values are the logged ones, bit for bit, and the flags agree with the bools
    (path,) = tmp_path.glob("*.mcap")
    log = read_log(path)
    where = np.searchsorted(log["tick"], ticks)
    found = where < len(log)
    found[found] = log["tick"][where[found]] == ticks[found]
    assert found.mean() > 0.9  # a missed period leaves no record for its tick
    start_ns = int(log.run["start_ns"])
    for (t, m), i in zip([s for s, ok in zip(states, found) if ok], where[found]):
        for name in ("x", "v_e", "v_m", "f_e", "f_c", "E", "current", "flags"):
            assert getattr(m, name) == log[name][i], name
        assert t == start_ns + int(log["t_ns"][i])
        for flag, bit in FLAGS.items():
            assert getattr(m, flag) == bool(m.flags & bit)
    # the Log panel's messages: the start (sent to the late subscriber) and the stop
    import json
    kinds = [json.loads(e)["kind"] for e in events]
    assert kinds[0] == "start" and "stop" in kinds
    assert log.metadata["hapticd.realtime"]["live"] == url


def test_a_scene_is_live_on_hapticd_scene_as_it_is_logged(tmp_path):
    from hapticd.logs.scene_topic import SCENE_SCHEMA, SCENE_TOPIC, read_scene

    proc, url = _start_run(tmp_path, "--set", "live.rate=500", "--set", "scene.1.kind=wall",
                           "--set", "scene.2.kind=texture", "--set", "scene.3.kind=mass")
    try:
        client = FoxgloveClient(url)
        chans = client.wait_for_channels({SCENE_TOPIC})
        assert chans[SCENE_TOPIC]["schemaName"] == SCENE_SCHEMA
        client.subscribe({SCENE_TOPIC})
        client.collect(15)
        client.close()
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    Scene = _message_class(chans[SCENE_TOPIC]["schema"], SCENE_SCHEMA)
    got = [Scene.FromString(p) for topic, _, p in client.messages if topic == SCENE_TOPIC]
    assert len(got) > 100 and all(m.tick % 20 == 0 for m in got)
    (path,) = tmp_path.glob("*.mcap")
    logged = read_scene(str(path))
    row = {int(k): i for i, k in enumerate(logged["tick"])}
    for m in got:  # the live forces are the logged ones, bit for bit
        i = row[m.tick]
        assert (m.f_1, m.f_2, m.f_3) == (logged["f_1"][i], logged["f_2"][i], logged["f_3"][i])
    assert any(m.f_1 for m in got) and any(m.f_3 for m in got)


def test_a_port_in_use_is_a_warning_and_the_run_goes_on(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
        p = subprocess.run(exe + ["run", "--realtime", "--pc", "on", "--duration", "0.2",
                                  "--live", str(port), "--out", str(tmp_path), *NO_OVERRUN],
                           capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"no live view on 127.0.0.1:{port}" in p.stderr
    (path,) = tmp_path.glob("*.mcap")
    log = read_log(path)
    assert any(e["kind"] == "live" and e["level"] == 3 for e in log.events)
    assert log.metadata["hapticd.realtime"]["live"].startswith("failed: ")


def test_live_needs_realtime(cli, tmp_path):
    p = cli("run", "--live", "--out", str(tmp_path))
    assert p.returncode == 2 and "--live needs --realtime" in p.stderr
    assert not list(tmp_path.iterdir())


def test_a_daemon_session_is_live_and_session_start_wait_json_reports_its_end(tmp_path):
    import json
    import time

    from test_daemon import Served

    d = Served(tmp_path)
    try:
        p = d.cli("session", "start", "--duration", "20", "--json")
        assert p.returncode == 0, p.stderr
        started = json.loads(p.stdout)
        # status names the live view's URL while the session runs (as the logger's
        # line on the daemon's stderr does)
        s = d.wait_state("running")
        url = s["session"]["live"]
        assert re.fullmatch(r"ws://127\.0\.0\.1:\d+", url) and not url.endswith(":0")
        assert started["live"] == url  # the start's reply names it already
        assert f"live view on {url}" in d.stderr()
        assert f"  live       {url} (Foxglove: Open connection" in d.cli("status").stdout
        client = FoxgloveClient(url)
        client.wait_for_channels({STATE_TOPIC, "/hapticd/events"})
        client.subscribe({STATE_TOPIC, "/hapticd/events"})
        client.collect(1.0)
        stop = d.cli("session", "stop", "--json")
        assert stop.returncode == 0 and json.loads(stop.stdout)["session"] == started["session"]
        client.collect(5.0)  # the stop event, then the server closes
        client.close()
        topics = [t for t, _, _ in client.messages]
        assert topics.count(STATE_TOPIC) > 50 and "/hapticd/events" in topics
        # --wait: blocks until the session ends; --json: how it ended, as data
        p = d.cli("session", "start", "--duration", "0.3", "--wait", "--json")
        assert p.returncode == 0, p.stderr
        done = json.loads(p.stdout)
        assert done["ended"]["id"] == done["session"] and done["ended"]["end"] == "completed"
        assert done["ended"]["log"] == done["log"]
        s = d.status()  # a session over has no live view
        assert s["session"] is None and "live" not in s["last_session"]
        assert "  live " not in d.cli("status").stdout
    finally:
        assert d.stop() == 0


def test_a_late_subscriber_gets_the_events_so_far_and_no_one_gets_them_twice():
    import json
    import time

    from hapticd.control.record import RECORD_DTYPE
    from hapticd.logs.format import event_message
    from hapticd.realtime.live import LiveServer

    live = LiveServer("127.0.0.1", 0, rate=1000.0, loop_rate_hz=10000.0)
    try:
        records = np.zeros(100, RECORD_DTYPE)
        records["tick"] = np.arange(100)
        live.publish(records, 0)  # nobody listens: nothing is encoded or sent
        first = FoxgloveClient(live.url)
        first.wait_for_channels({STATE_TOPIC, "/hapticd/events"})
        first.subscribe({"/hapticd/events", STATE_TOPIC})
        time.sleep(0.3)
        for k in range(3):
            live.event(k, event_message(k, "info", f"e{k}", f"event {k}"))
        live.publish(records, 0)
        first.collect(0.5)
        second = FoxgloveClient(live.url)
        second.wait_for_channels({"/hapticd/events"})
        second.subscribe({"/hapticd/events"})
        second.collect(0.5)
        first.collect(0.3)
        kinds = lambda c: [json.loads(p)["kind"] for t, _, p in c.messages  # noqa: E731
                           if t == "/hapticd/events"]
        assert kinds(first) == ["e0", "e1", "e2"]
        assert kinds(second) == ["e0", "e1", "e2"]  # replayed to it alone
        ticks = [int.from_bytes(p[1:9], "little") for t, _, p in first.messages
                 if t == STATE_TOPIC]
        assert ticks == list(range(0, 100, 10))
        first.close()
        second.close()
    finally:
        live.stop()


def test_status_says_why_a_daemon_session_has_no_live_view(tmp_path):
    import socket

    from test_daemon import Served

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        d = Served(tmp_path, f"live.port={port}")
        try:
            p = d.cli("session", "start", "--duration", "20")
            assert f"live view: no live view on 127.0.0.1:{port}" in p.stdout, p.stdout
            s = d.wait_state("running")["session"]
            assert s["live"] is None
            assert s["live_error"].startswith(f"no live view on 127.0.0.1:{port}")
            assert f"  live       no live view on 127.0.0.1:{port}" in d.cli("status").stdout
            d.cli("session", "stop")
        finally:
            assert d.stop() == 0
