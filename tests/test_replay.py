"""Replay: bit for bit with the run's settings, on real logs; other settings differ and
the new file holds both; the input is never written over."""

import hashlib

import numpy as np
import pytest

from hapticd.config import ConfigError, load_config
from hapticd.logs.reader import read_log
from hapticd.control.record import CONTACT, FAULT, VC_SATURATED
from hapticd.logs.replay import (REPLAY_TOPIC, replay, replay_config, replay_reference, replay_signals, signal_differences)
from hapticd.runs.offline import run_wall_hit

EXACT = ("x", "v_e", "v_c", "v_m", "f_e", "f_c", "f_h", "current", "E", "dE")

# (name, overrides): every estimator and output, and settings that exercise the v_c
# clip (δv small), the current limit, a ramped f_h and a wall that is never touched.
CASES = [
    ("levant-u1", []),
    ("levant-u", ["estimator.output=u"]),
    ("fdm", ["estimator.kind=fdm"]),
    ("tight", ["passivity.dv=0.01", "device.current_limit=1.5", "protocol.ramp=0.05"]),
    ("dv0", ["passivity.dv=0.0", "estimator.alpha=40"]),
    ("far", ["protocol.start_distance=1.0"]),
]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Real logs written by the offline run, PC off and on, for each case."""
    out = tmp_path_factory.mktemp("logs")
    made = {}
    for name, overrides in CASES:
        cfg = load_config(None, overrides + ["protocol.duration=0.4"])
        for pc in (False, True):
            made[name, pc] = run_wall_hit(cfg, pc, out / name, stamp=name).log_path
    return made


def bits(a):
    return np.ascontiguousarray(a).tobytes()


@pytest.mark.parametrize("name", [c[0] for c in CASES])
@pytest.mark.parametrize("pc", [False, True], ids=["pc-off", "pc-on"])
def test_replay_with_the_run_s_settings_is_bit_for_bit(logs, name, pc):
    log = read_log(logs[name, pc])
    rep = replay(log)
    assert rep.pc == pc
    for signal in EXACT:
        assert bits(rep.signals[signal]) == bits(log[signal]), signal
    np.testing.assert_array_equal(rep.signals["flags"] & 7, log["flags"] & 7)
    assert all(d.identical for d in rep.differences())
    if name in ("levant-u1", "tight") and pc:
        assert np.any(log["flags"] & VC_SATURATED)  # the clip path really ran
    if name == "far":
        assert not np.any(log["flags"] & CONTACT)


@pytest.mark.parametrize("name", ["levant-u1", "levant-u", "fdm", "tight"])
@pytest.mark.parametrize("pc", [False, True], ids=["pc-off", "pc-on"])
def test_the_fast_path_equals_stepping_the_controller_under_other_gains(logs, name, pc):
    """The vectorised replay against the real controller, on settings the log was not
    made with (so the comparison is not just against the recording)."""
    log = read_log(logs[name, pc])
    for changes in (["estimator.alpha=31", "estimator.lambda=2.5"],
                    ["passivity.dv=0.003", "wall.damping=25", "wall.stiffness=3000"],
                    ["estimator.kind=fdm"], ["estimator.output=u"]):
        cfg, on = replay_config(log, changes, pc=not pc)
        fast = replay_signals(log["counts"], log["t_ns"], cfg, on, log["f_h"])
        ref = replay_reference(log["counts"], log["t_ns"], cfg, on)
        for signal in EXACT + ("flags",):
            assert bits(fast[signal]) == bits(ref[signal]), (changes, signal)


@pytest.mark.parametrize("name", ["levant-u1", "fdm", "tight"])
@pytest.mark.parametrize("pc", [False, True], ids=["pc-off", "pc-on"])
def test_replay_in_blocks_is_the_same_as_in_one_go(logs, monkeypatch, name, pc):
    """The state carried from block to block (the loops' and the numpy part's)."""
    import hapticd.logs.replay as rp
    log = read_log(logs[name, pc])
    monkeypatch.setattr(rp, "_BLOCK", 1 << 20)
    whole = replay(log).signals
    monkeypatch.setattr(rp, "_BLOCK", 333)
    seen = []
    parts = replay(log, progress=seen.append).signals
    assert sum(seen) == len(log) and len(seen) > 10
    for signal in EXACT + ("flags",):
        assert bits(parts[signal]) == bits(whole[signal]) == bits(
            log[signal] if signal != "flags" else whole[signal]), signal


def test_changed_gains_differ_and_the_new_file_holds_both(cli, logs, tmp_path):
    src = logs["levant-u1", False]
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    out = tmp_path / "new.mcap"
    p = cli("replay", str(src), "--set", "estimator.alpha=30", "--pc", "on", "--out",
            str(out))
    assert p.returncode == 0, p.stderr
    assert "changed: estimator.alpha 12.0 → 30.0, PC → on" in p.stdout
    assert "v_e      m/s   " in p.stdout and "x        m     none (bit for bit)" in p.stdout
    new = read_log(out)
    log = read_log(src)
    for signal in log.names:  # the recording, unchanged
        assert bits(new[signal]) == bits(log[signal])
    replayed = new.stream(REPLAY_TOPIC)
    assert bits(replayed["counts"]) == bits(log["counts"])
    assert not np.array_equal(replayed["v_e"], log["v_e"])
    assert np.all(replayed["flags"] & 1)
    expect = replay(log, ["estimator.alpha=30"], pc=True).signals
    for signal in EXACT:
        assert bits(replayed[signal]) == bits(expect[signal])
    assert new.metadata["hapticd.logs.replay"]["changed"] == "estimator.alpha=30.0 pc=on"
    assert new.metadata["hapticd.logs.replay.config"]["estimator.alpha"] == "30.0"
    assert [e["kind"] for e in new.events] == [e["kind"] for e in log.events]
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before
    # the replay file replays again, from its recording
    again = replay(out)
    assert all(d.identical for d in again.differences())


def test_replay_cli_with_no_changes_says_bit_for_bit(cli, logs, tmp_path):
    src = logs["fdm", True]
    p = cli("replay", str(src), "--out", str(tmp_path / "r.mcap"))
    assert p.returncode == 0, p.stderr
    assert "changed: nothing" in p.stdout
    for signal in ("v_e", "v_m", "E"):
        assert f"{signal} " in p.stdout
    assert p.stdout.count("none (bit for bit)") == 11


def test_replay_refuses_to_write_over_its_input_and_settings_it_cannot_replay(cli, logs,
                                                                              tmp_path):
    src = logs["levant-u1", True]
    before = src.read_bytes()
    p = cli("replay", str(src), "--out", str(src))
    assert p.returncode == 2 and "is the input log; hapticd never writes over" in p.stderr
    link = tmp_path / "link.mcap"
    link.symlink_to(src)
    p = cli("replay", str(src), "--out", str(link))
    assert p.returncode == 2 and "never writes over its input" in p.stderr
    p = cli("replay", str(src), "--set", "protocol.force=3", "--out", str(tmp_path / "o.mcap"))
    assert p.returncode == 2
    assert "--set protocol.force=3: a replay runs open loop" in p.stderr
    assert "hapticd resim" in p.stderr
    p = cli("replay", str(src), "--set", "estimator.alpha=-1", "--out", str(tmp_path / "o.mcap"))
    assert p.returncode == 2 and "--set estimator.alpha=-1: estimator.alpha: must be a number > 0" \
        in p.stderr
    assert not (tmp_path / "o.mcap").exists()
    assert src.read_bytes() == before
    with pytest.raises(ConfigError):
        replay(src, ["loop.rate_hz=5000"])


def test_fault_ticks_are_left_out_of_the_comparison():
    rec = {"tick": np.arange(4), "flags": np.array([0, 0, 0, FAULT], np.uint32),
           "E": np.array([0.0, 1.0, 2.0, 3.0])}
    new = {"E": np.array([0.0, 1.0, 2.0, 9.0])}
    (d,) = signal_differences(rec, new, ["E"])
    assert d.identical and d.ticks == 3
    new["E"][1] = -0.0 + 1.5
    (d,) = signal_differences(rec, new, ["E"])
    assert d.differing == 1 and d.first_tick == 1 and d.max_abs == 0.5


def test_signed_zero_counts_as_a_difference():
    rec = {"tick": np.arange(2), "E": np.array([0.0, 0.0])}
    (d,) = signal_differences(rec, {"E": np.array([0.0, -0.0])}, ["E"])
    assert d.differing == 1
