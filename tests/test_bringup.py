"""``hapticd bringup``: the four steps on the sim driver (its hand model moving the handle
in step 1) and over CAN (can_sim), and the refusals: a sign mismatch, a stuck encoder, a
device that moves on its own, a blocked handle, a handle near a workspace limit. Each
refusal names its fix, ends the run with zero current, and leaves one readable log."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from hapticd.config import config_from_dict, load_config
from hapticd.logs.reader import read_log
from hapticd.runs.bringup import BringupOptions, run_bringup
from hapticd.runs.offline import run_wall_hit

# A device no other test uses, held by a hand (the sim's hand model) that pushes the
# handle 30 mm towards the wall and back from 0.6 s on.
DEVICE = {
    "device": {"name": "bringup-dev", "counts_per_m": 2.0e5, "force_per_amp": 2.0,
               "current_limit": 5.0},
    "driver": {"kind": "sim", "mass": 0.25, "damping": 2.0, "coulomb": 0.05, "delay": 2,
               "hand_mass": 0.2, "hand_damping": 4.0, "hand_stiffness": 400.0,
               "hand_target": 0.03, "hand_speed": 0.06, "hand_at": 0.6, "hand_hold": 0.3},
    "safety": {"workspace_min": -0.1, "workspace_max": 0.1, "velocity_limit": 5.0,
               "max_jump": 0.01},
    "loop": {"rate_hz": 2000.0},
}
FAST = dict(encoder_time=2.5, chirp_time=5.0)


def device(**driver):
    raw = yaml.safe_load(yaml.safe_dump(DEVICE))
    raw["driver"].update(driver)
    return raw


def write(tmp_path: Path, raw: dict) -> Path:
    path = tmp_path / "device.yaml"
    path.write_text(yaml.safe_dump(raw), encoding="utf-8")
    return path


def last_current(log_path: Path) -> float:
    log = read_log(log_path)
    return float(np.asarray(log["current"])[-1])


def test_the_whole_bringup_finds_the_device_and_fits_it_in_one_log(cli, tmp_path):
    cfg = write(tmp_path, device())
    p = cli("bringup", str(cfg), "--out", str(tmp_path / "logs"), "--encoder-time", "2.5",
            "--chirp-time", "5", "-o", str(tmp_path / "model.yaml"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for text in ("encoder: ok", "range 3", "noise at rest", "signs: ok",
                 "current and encoder agree", "identify: ok", "result: ok"):
        assert text in p.stdout
    logs = list((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 1  # the whole bring-up: one log
    log = read_log(logs[0])
    assert log.metadata["hapticd"]["protocol"] == "bringup"
    model = load_config(tmp_path / "model.yaml")
    assert model.driver.kind == "sim"
    assert model.driver.params.mass == pytest.approx(0.25, rel=0.02)
    assert model.driver.params.damping == pytest.approx(2.0, rel=0.05)
    assert model.driver.params.delay == 2


def test_each_step_runs_alone_and_result_refits_the_log(cli, tmp_path):
    cfg = write(tmp_path, device())
    enc = cli("bringup", str(cfg), "--step", "encoder", "--encoder-time", "2.5",
              "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert enc.returncode == 0 and "encoder: ok" in enc.stdout and "\nsigns: " not in enc.stdout
    ident = cli("bringup", str(cfg), "--set", "driver.hand_stiffness=0", "--set",
                "driver.hand_mass=0", "--set", "driver.hand_damping=0", "--step", "identify",
                "--chirp-time", "5", "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert ident.returncode == 0, ident.stderr
    log = next((tmp_path / "b").glob("*.mcap"))
    again = cli("bringup", "--step", "result", "--log", str(log), "-o",
                str(tmp_path / "again.yaml"), cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert load_config(tmp_path / "again.yaml").driver.params.mass == pytest.approx(0.25,
                                                                                    rel=0.02)


def test_a_motor_wired_backwards_is_a_sign_mismatch_with_output_sign_named(cli, tmp_path):
    cfg = write(tmp_path, device(output_sign=-1))
    p = cli("bringup", str(cfg), "--out", str(tmp_path / "logs"), *("--encoder-time", "2.5"),
            cwd=tmp_path)
    assert p.returncode == 1
    assert "current and encoder disagree" in p.stdout
    line = p.stderr.strip().splitlines()[-1]
    assert "stopped at step signs" in line and "driver.output_sign: 1" in line
    assert "identify" not in p.stdout  # no chirp on a wall that would push the wrong way
    assert last_current(next((tmp_path / "logs").glob("*.mcap"))) == 0.0


def test_an_encoder_counting_backwards_names_encoder_sign(tmp_path):
    cfg = config_from_dict(device(encoder_sign=-1))
    r = run_bringup(cfg, BringupOptions(**FAST), tmp_path)
    enc, signs = r.findings
    assert enc.ok and enc.figures["direction"] == -1
    assert not signs.ok and "driver.encoder_sign: 1" in signs.fix
    assert r.model_path is None and last_current(r.log_path) == 0.0


def test_a_stuck_encoder_stops_at_step_one(cli, tmp_path):
    # 10 counts/m: the hand moves the handle 30 mm and the reading never changes
    raw = device()
    raw["device"]["counts_per_m"] = 10.0
    p = cli("bringup", str(write(tmp_path, raw)), "--out", str(tmp_path / "logs"),
            "--encoder-time", "2.5", cwd=tmp_path)
    assert p.returncode == 1
    assert "no motion: the encoder read one value throughout" in p.stdout
    assert "encoder is stuck or unplugged" in p.stderr.strip().splitlines()[-1]
    assert "\nsigns: " not in p.stdout  # not judged: the run stopped after step 1


def test_a_device_that_moves_on_its_own_is_refused_before_any_pulse(tmp_path):
    cfg = config_from_dict(device(hand_at=0.0))  # the hand pushes from the first tick
    r = run_bringup(cfg, BringupOptions(steps=("signs",), **FAST), tmp_path)
    (signs,) = r.findings
    assert not signs.ok and "moves on its own" in signs.fix
    log = read_log(r.log_path)
    assert np.all(np.asarray(log["current"]) == 0.0)  # not one pulse was sent


def test_a_blocked_handle_does_not_follow_the_pulses(tmp_path):
    cfg = config_from_dict(device(stiction=3.0, coulomb=3.0))  # far above a 1 N pulse
    r = run_bringup(cfg, BringupOptions(steps=("signs",), **FAST), tmp_path)
    (signs,) = r.findings
    assert not signs.ok and "did not follow" in signs.lines[-1]
    assert "stuck or unplugged" in signs.fix
    assert np.abs(np.asarray(read_log(r.log_path)["current"])).max() <= 0.1 * 5.0


def test_a_handle_resting_near_a_workspace_limit_gets_no_pulse(tmp_path):
    raw = device()
    raw["safety"]["workspace_min"] = -0.003  # the pulses keep 5 mm from either limit
    r = run_bringup(config_from_dict(raw), BringupOptions(steps=("signs",), **FAST),
                    tmp_path)
    (signs,) = r.findings
    assert not signs.ok and "too near a workspace limit" in signs.lines[0]
    assert np.all(np.asarray(read_log(r.log_path)["current"]) == 0.0)


def test_pulses_stay_within_a_tenth_of_the_current_limit_and_50_ms(cli, tmp_path):
    cfg = write(tmp_path, device())
    p = cli("bringup", str(cfg), "--step", "signs", "--pulse-share", "0.2", cwd=tmp_path)
    assert p.returncode == 2 and "0.2" in p.stderr
    p = cli("bringup", str(cfg), "--step", "signs", "--pulse-ms", "80", cwd=tmp_path)
    assert p.returncode == 2
    assert not list(tmp_path.glob("**/*.mcap"))  # nothing was run


def test_over_can_the_signs_and_the_fit_pass_and_step_one_wants_a_person(tmp_path):
    cfg = load_config(Path(__file__).parents[1] / "configs" / "can-sim.yaml")
    r = run_bringup(cfg, BringupOptions(steps=("signs", "identify", "result"),
                                        chirp_time=6.0), tmp_path,
                    model_path=tmp_path / "m.yaml")
    assert r.ok, [f.text() for f in r.findings]
    assert r.identification.mass == pytest.approx(0.1, rel=0.03)
    alone = run_bringup(cfg, BringupOptions(steps=("encoder",), encoder_time=1.0), tmp_path)
    assert not alone.ok and "no motion" in alone.findings[0].lines[-1]


def test_the_chirp_keeps_a_light_paddle_within_the_velocity_limit_that_it_would_trip(
        tmp_path):
    # a Hapkit-like paddle (0.1 kg, 0.5 N·s/m, 3 ticks of delay) on the centring spring:
    # the chirp at bring-up's fixed amplitude runs it past 1 m/s; governed, it stays within
    raw = {"device": {"name": "light-paddle", "counts_per_m": 59510.0, "force_per_amp": 3.549,
                      "current_limit": 1.0},
           "driver": {"kind": "sim", "mass": 0.1, "damping": 0.5, "delay": 3},
           "safety": {"workspace_min": -0.03, "workspace_max": 0.03, "velocity_limit": 1.0,
                      "max_jump": 0.005},
           "loop": {"rate_hz": 1000.0}}
    cfg = config_from_dict(raw)
    force = 0.1 * 1.0 * 3.549  # bring-up's chirp: a tenth of the force limit
    fixed = cfg.replace(protocol=dataclasses.replace(cfg.protocol, kind="chirp", force=force,
                                                     duration=8.0))
    assert "velocity" in run_wall_hit(fixed, False, tmp_path / "fixed").fault
    r = run_bringup(cfg, BringupOptions(steps=("signs", "identify"), chirp_time=8.0),
                    tmp_path / "governed", model_path=tmp_path / "m.yaml")
    assert r.ok, [f.text() for f in r.findings]
    identify = r.findings[-1]
    assert identify.figures["chirp_least_share"] < 1.0
    assert "the chirp's force went down to" in identify.text()
    counts = np.asarray(read_log(r.log_path)["counts"])
    assert np.abs(np.diff(counts)).max() / 59510.0 * 1000.0 < 0.75  # m/s, of 1
    assert r.identification.mass == pytest.approx(0.1, rel=0.05)
