"""Replay and resim take every estimator.kind and passivity.variant: a run's log replays
bit for bit through the batch forms, and the fast replay equals stepping the controller
when the kind or the variant is changed."""

import numpy as np
import pytest

from hapticd.config import load_config
from hapticd.logs.reader import read_log
from hapticd.logs.replay import replay, replay_config, replay_reference, replay_signals
from hapticd.runs.offline import run_wall_hit
from hapticd.runs.resim import resim

EXACT = ("x", "v_e", "v_c", "v_m", "f_e", "f_c", "f_h", "current", "E", "dE")
CASES = {
    "implicit-ve": ["estimator.kind=implicit", "passivity.variant=ve"],
    "implicit-u": ["estimator.kind=implicit", "estimator.output=u"],
    "lowpass-ve": ["estimator.kind=fdm_lowpass", "passivity.variant=ve"],
    "hgo": ["estimator.kind=hgo"],
    "levant-ve-tight": ["passivity.variant=ve", "passivity.dv=0.01"],
}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    return {(name, pc): run_wall_hit(load_config(None, sets + ["protocol.duration=0.3"]), pc,
                                     out / name, stamp=name).log_path
            for name, sets in CASES.items() for pc in (False, True)}


def bits(a):
    return np.ascontiguousarray(a).tobytes()


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("pc", [False, True], ids=["pc-off", "pc-on"])
def test_a_run_of_each_kind_and_variant_replays_bit_for_bit(logs, name, pc):
    log = read_log(logs[name, pc])
    rep = replay(log)
    for signal in EXACT:
        assert bits(rep.signals[signal]) == bits(log[signal]), signal
    assert all(d.identical for d in rep.differences())


@pytest.mark.parametrize("changes", [
    ["estimator.kind=implicit"], ["estimator.kind=implicit", "estimator.output=u"],
    ["estimator.kind=fdm_lowpass", "estimator.cutoff_hz=80"],
    ["estimator.kind=hgo", "estimator.epsilon=0.002"],
    ["passivity.variant=ve"], ["passivity.variant=ve", "passivity.dv=0.003"],
    ["passivity.variant=paper"]])
def test_the_fast_replay_equals_the_controller_for_other_kinds_and_variants(logs, changes):
    log = read_log(logs["implicit-ve", True])
    cfg, on = replay_config(log, changes)
    fast = replay_signals(log["counts"], log["t_ns"], cfg, on, log["f_h"])
    ref = replay_reference(log["counts"], log["t_ns"], cfg, on)
    for signal in EXACT + ("flags",):
        assert bits(fast[signal]) == bits(ref[signal]), (changes, signal)


def test_replay_cli_takes_the_new_kinds(cli, logs, tmp_path):
    res = cli("replay", str(logs["hgo", True]), "--estimator", "implicit",
              "--set", "passivity.variant=ve", "--out", str(tmp_path / "r.mcap"))
    assert res.returncode == 0, res.stderr
    assert "implicit" in res.stdout


def test_resim_runs_a_log_again_with_another_kind_and_variant(logs, tmp_path):
    res = resim(logs["hgo", True], ["estimator.kind=fdm_lowpass", "passivity.variant=ve"],
                out=tmp_path / "re.mcap")
    assert res.config.estimator.kind == "fdm_lowpass"
    assert res.config.passivity.variant == "ve"
    again = read_log(tmp_path / "re.mcap")
    assert again.config().estimator.kind == "fdm_lowpass"
    assert res.report.metrics.vm_alt_rms > 0.0
