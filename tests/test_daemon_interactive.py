"""An interactive session end to end: a real ``hapticd serve`` on the sim driver, whose
hand model (``driver.hand_*``) stands in for the person, driven only through the CLI."""

from __future__ import annotations

import os
import pty
import signal
import subprocess
import time

import numpy as np

from conftest import HAPTICD
from hapticd.cli.keys import KEY_HELP
from hapticd.control.record import CONTACT, FAULT, STOPPING
from hapticd.logs.reader import read_log
from hapticd.logs.replay import replay
from test_daemon import Served, last_session, served  # noqa: F401  (the fixture)

RATE = 10_000.0
# a hand that reaches the wall (2 mm ahead) 0.3 s in and presses 4 mm past it, ~1.2 N
HAND = ["driver.hand_stiffness=300", "driver.hand_damping=3", "driver.hand_mass=0.3",
        "driver.hand_target=0.006", "driver.hand_at=0.2", "driver.hand_hold=60"]


def wait_for_contact(d: Served, timeout: float = 20.0) -> None:
    give_up = time.monotonic() + timeout
    while time.monotonic() < give_up:
        p = (d.status().get("session") or {}).get("progress") or {}
        if p.get("f_e", 0.0) > 0.5:
            return
        time.sleep(0.1)
    raise AssertionError(f"the hand never pressed into the wall: {d.status()}")


def test_a_session_until_stopped_ramps_the_wall_in_and_out_and_logs_what_was_felt(served):
    d = served(*HAND)
    p = d.cli("session", "start", "--duration", "0")  # until stopped: interactive only
    assert p.returncode == 2 and "interactive sessions only" in p.stderr
    p = d.cli("session", "start", "--protocol", "interactive", "--pc", "on",
              "--set", "protocol.ramp_in=0.2", "--set", "protocol.ramp_out=0.4")
    assert p.returncode == 0, p.stderr
    assert "until `hapticd session stop`" in p.stdout
    (log_path,) = [x[5:] for x in p.stdout.splitlines() if x.startswith("log: ")]
    s = d.wait_state("running")
    assert s["session"]["duration_s"] == 0.0
    wait_for_contact(d)
    assert "until stopped" in d.cli("status").stdout
    asked = time.monotonic()
    p = d.cli("session", "stop")
    assert p.returncode == 0 and "stopping: the wall ramps out" in p.stdout
    s = last_session(d)
    last = s["last_session"]
    assert last["end"] == "stopped" and s["fault"] is None
    m = last["metrics"]
    assert int(m["contacts"]) >= 1 and float(m["contact_time"]) > 0.1
    assert 0.5 < float(m["peak_force"]) <= 5.0  # safety.interactive_force_limit
    assert "interactive" in d.cli("status").stdout
    log = read_log(log_path)
    f_c, flags = np.asarray(log["f_c"]), np.asarray(log["flags"])
    t = np.asarray(log["t_ns"]) * 1e-9
    assert not np.asarray(log["f_h"]).any() and not (flags & FAULT).any()
    # the ramp-out: from the stop (its first STOPPING tick; the ramp-in long over) the
    # 0.4 s of protocol.ramp_out take the force the hand felt down to nothing
    t_stop = t[np.argmax(flags & STOPPING)]
    end = t_stop + 0.4
    tail = t >= t_stop
    assert (flags[tail] & STOPPING).all() and not (flags[~tail] & STOPPING).any()
    assert t[-1] > end - 0.01  # the loop ran on to the ramp's end (missed periods aside)
    # the hand still presses (a loaded machine's missed periods may bounce it a little)
    assert np.mean((flags[tail] & CONTACT) != 0) > 0.5
    assert np.all(np.abs(f_c[tail]) <= 5.0 * (end - t[tail]) / 0.4 + 1e-9)
    before = np.abs(f_c[(t > t_stop - 0.2) & (t < t_stop)]).mean()
    assert before > 0.5 and abs(f_c[-1]) < 0.05 * before
    assert time.monotonic() - asked >= 0.4  # the stop waited for the ramp-out
    assert log.metadata["hapticd"]["protocol"] == "interactive"
    assert float(log.metadata["hapticd.summary"]["contact_time"]) > 0.1
    # the replay finds the stop from the STOPPING flag: the session again, bit for bit
    assert all(diff.identical for diff in replay(log).differences())
    assert d.stop() == 0


def test_an_estop_during_the_ramp_out_cuts_the_force_at_once(served):
    d = served(*HAND)
    log_path = d.start_session("--protocol", "interactive", "--set",
                               "protocol.ramp_in=0.2", "--set", "protocol.ramp_out=5")
    d.wait_state("running")
    wait_for_contact(d)
    assert d.cli("session", "stop").returncode == 0  # a 5 s ramp-out begins
    time.sleep(0.3)
    t0 = time.monotonic()
    assert d.cli("estop").returncode == 0
    s = last_session(d)
    assert time.monotonic() - t0 < 3.0  # not the 5 s of the ramp
    assert s["state"] == "faulted" and s["fault"]["reason"] == "estop"
    log = read_log(log_path)
    assert np.asarray(log["flags"])[-1] & FAULT and np.asarray(log["current"])[-1] == 0.0
    assert np.abs(np.asarray(log["f_c"])[-50:-1]).mean() > 0.3  # still rendering when cut
    assert d.cli("fault", "clear").returncode == 0
    assert d.stop() == 0


def test_the_estop_key_of_the_person_at_the_device(served):
    d = served(*HAND)
    d.start_session("--protocol", "interactive", "--duration", "60")
    d.wait_state("running")
    watch = d.watch()
    try:
        time.sleep(1.0)
        assert watch.poll() is None  # watching, with nothing pressed
        watch.stdin.write("x")  # not a key of ours: nothing happens
        watch.stdin.flush()
        time.sleep(0.5)
        assert d.status()["state"] == "running"
        watch.stdin.write(" ")  # SPACE: e-stop
        watch.stdin.flush()
        out, err = watch.communicate(timeout=30)
    finally:
        if watch.poll() is None:
            watch.kill()
    assert watch.returncode == 1 and "e-stop sent" in err and "ended: " in out
    assert "e-stop" in out
    s = last_session(d)
    assert s["fault"]["reason"] == "estop"
    assert d.cli("fault", "clear").returncode == 0
    assert d.stop() == 0


def test_a_session_renders_a_scene_set_at_the_start(served):
    """A scene given at `session start` (a wall, detents and a texture): the session's
    log carries each object's force on /hapticd/scene, and replays bit for bit."""
    from hapticd.logs.scene_topic import read_scene

    d = served(*HAND)
    p = d.cli("session", "start", "--protocol", "interactive", "--pc", "on", "--duration",
              "1.5", "--set", "passivity.variant=ve", "--set", "scene.1.kind=wall",
              "--set", "scene.2.kind=detents", "--set", "scene.2.stiffness=500",
              "--set", "scene.3.kind=texture", "--set", "scene.3.amplitude=0.2")
    assert p.returncode == 0, p.stderr
    (log_path,) = [x[5:] for x in p.stdout.splitlines() if x.startswith("log: ")]
    s = last_session(d)
    assert s["last_session"]["end"] == "completed" and s["fault"] is None
    log = read_log(log_path)
    assert log.metadata["hapticd.config"]["scene.2.kind"] == "detents"
    forces = read_scene(log_path)
    assert len(forces["t"]) > 1000 and forces["f_1"].max() > 0.5 and forces["f_2"].any()
    assert all(diff.identical for diff in replay(log).differences())
    assert d.stop() == 0


def test_status_after_a_scene_without_a_wall_ahead_gives_no_contact_figures(served):
    """A texture alone is never in contact: `status` says so instead of "0 contacts,
    0.000 s in contact" as if measured."""
    d = served(*HAND)
    d.start_session("--protocol", "interactive", "--duration", "0.5",
                    "--set", "scene.1.kind=texture", "--set", "scene.1.amplitude=0.2")
    s = last_session(d)
    assert s["last_session"]["end"] == "completed" and s["last_session"]["wall_ahead"] is False
    (line,) = [x for x in d.cli("status").stdout.splitlines() if x.startswith("  interactive")]
    assert "no wall ahead in this scene" in line and "contacts" not in line
    assert "in contact" not in line and "peak " in line
    assert d.stop() == 0


def _start_and_wait(d: Served, stdin, *args: str) -> subprocess.Popen:
    """``hapticd session start ... --wait`` on this daemon, its stdin ``stdin``."""
    exe = [str(HAPTICD)] if HAPTICD.exists() else ["python", "-m", "hapticd"]
    return subprocess.Popen([*exe, "session", "start", *args, "--wait", "--socket",
                             str(d.sock)], stdin=stdin, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_waiting_without_a_terminal_says_how_to_stop_instead_of_keys(served):
    """No key can be pressed on </dev/null: no key help, but how to stop from outside;
    and what it says holds: Ctrl-C (SIGINT) there e-stops the session."""
    d = served(*HAND)
    p = _start_and_wait(d, subprocess.DEVNULL, "--protocol", "interactive",
                        "--duration", "0.3")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0 and "ended: completed" in out, err
    assert "keys:" not in err and "SPACE" not in err
    assert "`hapticd session stop` stops it" in err and "Ctrl-C" in err
    p = _start_and_wait(d, subprocess.DEVNULL, "--protocol", "interactive",
                        "--duration", "60")
    try:
        d.wait_state("running")
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1 and "e-stop sent" in err
    assert last_session(d)["fault"]["reason"] == "estop"
    assert d.cli("fault", "clear").returncode == 0
    # on a terminal: the keys, as ever
    master, slave = pty.openpty()
    try:
        p = _start_and_wait(d, slave, "--protocol", "interactive", "--duration", "0.3")
        out, err = p.communicate(timeout=60)
    finally:
        os.close(master)
        os.close(slave)
    assert p.returncode == 0 and KEY_HELP in err and "no terminal" not in err
    assert d.stop() == 0
