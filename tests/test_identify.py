"""Identification: the chirp protocol stays within the limits, and `hapticd identify`
recovers the sim plant from its own log with noise, quantisation, friction and delay on."""

import math

import numpy as np
import pytest
import yaml

from hapticd.config import ConfigError, config_from_dict, load_config
from hapticd.control.controller import WallHitController
from hapticd.control.protocol import Chirp
from hapticd.logs.identify import gaussian_kernels, identify
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit

# The sim plant behind a 1 µm encoder with 1 µm rms noise, Coulomb friction, stiction
# and a 3-sample delay: what identify must recover.
TRUE = {"mass": 0.1, "damping": 0.5, "coulomb": 0.05, "delay": 3}
CHIRP = ["protocol.kind=chirp", "protocol.force=0.5", "protocol.duration=8",
         "driver.noise=1e-6", "driver.noise_seed=7", "driver.stiction=0.07",
         *(f"driver.{k}={v}" for k, v in TRUE.items())]


@pytest.fixture(scope="module")
def chirp_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("chirp")
    report = run_wall_hit(load_config(None, CHIRP), False, out, stamp="id")
    assert report.fault is None
    return report.log_path


def test_identify_recovers_the_sim_plant_within_2_percent(chirp_log):
    r = identify(read_log(chirp_log))
    assert r.mass == pytest.approx(TRUE["mass"], rel=0.02)
    assert r.damping == pytest.approx(TRUE["damping"], rel=0.02)
    assert r.coulomb == pytest.approx(TRUE["coulomb"], rel=0.1)
    assert r.delay == TRUE["delay"]
    assert 0 < r.mass_se < 0.01 * r.mass and 0 < r.damping_se < 0.02 * r.damping
    assert r.r2 > 0.999


def test_the_uncertainties_cover_the_errors_once_sticking_is_left_out(chirp_log):
    r = identify(read_log(chirp_log))
    for name in ("mass", "damping", "coulomb"):
        assert abs(getattr(r, name) - TRUE[name]) < 4 * getattr(r, name + "_se"), name
    kept = identify(read_log(chirp_log), min_speed=0.0)  # turning and sticking kept
    assert abs(kept.coulomb - TRUE["coulomb"]) > 10 * abs(r.coulomb - TRUE["coulomb"])
    assert abs(kept.damping - TRUE["damping"]) > 10 * abs(r.damping - TRUE["damping"])


def test_without_the_delay_scan_the_fit_is_worse(chirp_log):
    full = identify(read_log(chirp_log))
    none = identify(read_log(chirp_log), max_delay=0)
    assert none.rss_by_delay[0] > 1.5 * min(full.rss_by_delay)


def test_the_fragment_is_a_config_of_the_sim_plant_with_those_figures(chirp_log, tmp_path):
    r = identify(read_log(chirp_log))
    path = tmp_path / "model.yaml"
    path.write_text(r.fragment())
    cfg = load_config(path)
    p = cfg.driver.params
    assert cfg.driver.kind == "sim" and p.delay == TRUE["delay"]
    assert (p.mass, p.damping, p.coulomb) == pytest.approx((r.mass, r.damping, r.coulomb),
                                                            rel=1e-5)
    assert cfg.device.counts_per_m == 1e6 and cfg.loop.rate_hz == 10000.0


def test_gaussian_kernels_differentiate_and_integrate_a_held_signal():
    T, s = 1e-4, 2e-3
    g0, g1, g2, h = gaussian_kernels(s, T)
    t = np.arange(4000) * T
    x = np.sin(2 * math.pi * 10 * t)
    mid = slice(500, 3500)
    att = math.exp(-0.5 * (2 * math.pi * 10 * s) ** 2)  # the Gaussian's gain at 10 Hz
    w = 2 * math.pi * 10
    assert np.allclose(np.convolve(x, g1, "same")[mid], att * w * np.cos(w * t)[mid],
                       atol=1e-6 * w)
    assert np.allclose(np.convolve(x, g2, "same")[mid], -att * w * w * x[mid],
                       atol=1e-6 * w * w)
    assert h.sum() == pytest.approx(1.0) and g0.sum() == pytest.approx(1.0)


def test_the_cli_prints_the_figures_and_writes_the_fragment(cli, chirp_log, tmp_path):
    out = tmp_path / "m.yaml"
    p = cli("identify", str(chirp_log), "-o", str(out))
    assert p.returncode == 0, p.stderr
    assert "M " in p.stdout and "± " in p.stdout and "delay 3 samples" in p.stdout
    assert yaml.safe_load(out.read_text())["driver"]["kind"] == "sim"


def test_the_cli_refuses_what_it_cannot_identify_from(cli, tmp_path, chirp_log):
    bad = tmp_path / "x.mcap"
    bad.write_text("not a log")
    p = cli("identify", str(bad))
    assert p.returncode == 2 and "not an MCAP file" in p.stderr
    p = cli("identify", str(chirp_log), "-o", str(chirp_log))
    assert p.returncode == 2 and "input" in p.stderr
    short = run_wall_hit(load_config(None, ["protocol.duration=0.01"]), False, tmp_path,
                         stamp="s").log_path
    p = cli("identify", str(short))
    assert p.returncode == 2 and "too few" in p.stderr and not list(tmp_path.glob("*.yaml"))


def test_replay_refuses_a_chirp_log_it_would_get_wrong(cli, chirp_log, tmp_path):
    p = cli("replay", str(chirp_log), "--out", str(tmp_path / "r.mcap"))
    assert p.returncode == 2 and "'chirp'" in p.stderr and not (tmp_path / "r.mcap").exists()


def test_chirp_pushes_the_sweep_on_the_centring_spring_and_has_no_wall():
    cfg = load_config(None, ["protocol.kind=chirp", "protocol.force=0.5",
                             "protocol.centring_damping=2"])
    c = WallHitController(cfg, False)
    chirp = c.protocol
    assert isinstance(chirp, Chirp) and c.wall.position == math.inf
    c.step(1000, 0.25)  # x = 1 mm
    want = 0.5 * math.sin(2 * math.pi * 1.0 / chirp._rate * math.expm1(chirp._rate * 0.25))
    assert c.f_h == pytest.approx(want - 200.0 * 1e-3 - 2.0 * c.v_e, rel=1e-12)
    assert c.f_e == 0.0 and c.flags == 0
    assert chirp.frequency_at(0) == 1.0 and chirp.frequency_at(1.0) == pytest.approx(40.0)


@pytest.mark.parametrize("sets,key", [
    (["protocol.force=5"], "protocol.force"),  # 5 N > 4 N, the device's limit
    (["protocol.centring_stiffness=50"], "protocol.centring_stiffness"),  # 40 mm off
    (["protocol.chirp_f0=50"], "protocol.chirp_f1"),
])
def test_a_chirp_beyond_the_devices_limits_is_refused(sets, key):
    with pytest.raises(ConfigError, match=key):
        load_config("configs/paper-hardware-sim.yaml", ["protocol.kind=chirp", *sets])


def test_the_paper_hardware_model_is_identified_with_its_amplifier_lag():
    cfg = load_config("configs/paper-hardware-sim.yaml",
                      ["protocol.kind=chirp", "protocol.duration=6"])
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        r = identify(read_log(run_wall_hit(cfg, False, d, stamp="hw").log_path))
    p = cfg.driver.params
    assert r.mass == pytest.approx(p.mass, rel=0.02)
    assert r.damping == pytest.approx(p.damping, rel=0.02)
    assert r.coulomb == pytest.approx(p.coulomb, rel=0.1)
    assert r.delay in (p.delay + 1, p.delay + 2)  # the 2 kHz amplifier's lag: ~0.8 sample


def test_a_log_of_a_driver_not_installed_here_identifies_from_its_metadata(chirp_log):
    log = read_log(chirp_log)
    log.metadata["hapticd.config"]["driver.kind"] = "vendor_daq_not_installed"
    r = identify(log)
    assert r.mass == pytest.approx(TRUE["mass"], rel=0.02) and r.delay == TRUE["delay"]
    del log.metadata["hapticd.config"]["device.force_per_amp"]
    with pytest.raises(Exception, match="force_per_amp"):
        identify(log)
