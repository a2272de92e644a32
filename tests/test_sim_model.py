"""The sim driver's device model: each effect off by default, the ideal plant bit for bit
with everything off (against signals main's code produced), and each effect doing what
its key says."""

import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from hapticd.config import ConfigError, config_from_dict, load_config
from hapticd.drivers.base import Device
from hapticd.drivers.plant import amp_coefficients, zoh_coefficients
from hapticd.drivers.sim import SimDriver
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit

RATE = 10_000.0
P_NS = 100_000
DATA = Path(__file__).parent / "data"
EFFECTS = ("coulomb", "stiction", "amp_bandwidth", "delay", "noise")


def make(counts_per_m=1e6, force_per_amp=1.0, **params):
    device = Device(counts_per_m=counts_per_m, force_per_amp=force_per_amp)
    drv = SimDriver(device, SimDriver.Params(**params), RATE)
    drv.open()
    drv.enable()
    return drv


def drive(drv, currents):
    """Read then write each current, one period apart; the true x after each read."""
    xs = []
    for k, c in enumerate(currents):
        drv.read(k * P_NS)
        xs.append(drv.x)
        drv.write(c)
    return np.array(xs)


def test_every_effect_is_off_by_default_and_documented_with_a_unit():
    p = SimDriver.Params()
    fields = {f.name: f for f in dataclasses.fields(p)}
    for name in EFFECTS:
        assert not getattr(p, name), name
        assert fields[name].metadata["doc"], name
    for name in ("coulomb", "stiction", "stiction_band", "amp_bandwidth", "delay", "noise",
                 "max_current"):
        assert fields[name].metadata["unit"], name
    drv = make()
    assert not drv.model_on and "read" not in vars(drv)  # the ideal path, untouched


def wall_hit(cfg, pc):
    with tempfile.TemporaryDirectory() as d:
        log = read_log(run_wall_hit(cfg, pc, d, stamp="t").log_path)
        return np.asarray(log["counts"]), np.asarray(log["current"])


def test_all_effects_off_is_the_ideal_zoh_bit_for_bit_with_mains_signals():
    ref = np.load(DATA / "zoh_reference.npz")  # made by tests/data/make_zoh_reference.py
    sim = load_config(None, ["protocol.duration=0.2"])
    hw = load_config(None, ["protocol.duration=0.2", "device.force_per_amp=4.0",
                            "device.current_limit=1.0", "estimator.alpha=13000",
                            "estimator.lambda=50", "driver.mass=0.3", "driver.damping=1.5"])
    for name, cfg, pc in (("wall_off", sim, False), ("wall_on", sim, True),
                          ("hw_off", hw, False)):
        counts, current = wall_hit(cfg, pc)
        assert np.array_equal(counts, ref[name + "_counts"]), name
        assert np.array_equal(current.view(np.int64),
                              ref[name + "_current"].view(np.int64)), name
    cfg = load_config(None)
    d = SimDriver(cfg.device, cfg.driver.params, RATE)
    d.open()
    d.enable()
    out, t = [], 0
    for k in range(3000):  # late, skipped and repeated reads: the non-nominal steps
        t += (100_000, 100_000, 250_000, 0, 100_000, 37_000)[k % 6]
        out.append(d.read(t))
        d.write(3.0 * math.sin(k * 0.01) + (5.0 if k % 500 < 20 else 0.0))
    d.close()
    assert np.array_equal(np.array(out), ref["driven_counts"])


def test_the_model_path_with_a_zero_delay_line_is_the_ideal_plant():
    # noise_seed alone turns nothing on; a 1e-300 m noise does, and rounds to nothing.
    rng = np.random.default_rng(1)
    currents = rng.normal(0.0, 2.0, 4000)
    ideal = drive(make(), currents)
    model = make(noise=1e-300)
    assert model.model_on
    assert np.allclose(drive(model, currents), ideal, rtol=1e-12, atol=1e-15)


def rk4(mass, damping, kf, bw, u, f, dt, n=20000):
    b = 2 * math.pi * bw
    def rhs(s):
        x, v, i = s
        return np.array([v, (kf * i - damping * v + f) / mass, b * (u - i)])
    s = np.array([0.0, 0.3, -0.2])
    h = dt / n
    for _ in range(n):
        k1 = rhs(s); k2 = rhs(s + h / 2 * k1); k3 = rhs(s + h / 2 * k2); k4 = rhs(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


@pytest.mark.parametrize("bw,damping,dt", [(300.0, 1.5, 1e-4), (30.0, 0.0, 1e-3),
                                           (2000.0, 0.5, 1e-4), (5.0, 4.0, 1e-2)])
def test_amplifier_step_is_the_exact_solution(bw, damping, dt):
    m, kf, u, f = 0.3, 4.0, 0.7, -0.2
    a_vv, c_xv, c_xu, c_vu, c_xi, c_vi, a_ii, c_iu, c_xf, c_vf = amp_coefficients(
        m, damping, kf, bw, dt)
    x0, v0, i0 = 0.0, 0.3, -0.2
    x = x0 + c_xv * v0 + c_xu * u + c_xi * i0 + c_xf * f
    v = a_vv * v0 + c_vu * u + c_vi * i0 + c_vf * f
    i = a_ii * i0 + c_iu * u
    ref = rk4(m, damping, kf, bw, u, f, dt)
    assert (x, v, i) == pytest.approx(tuple(ref), rel=1e-9, abs=1e-15)


def test_ideal_amplifier_coefficients_are_the_zoh_ones():
    a_vv, c_xv, c_xF, c_vF = zoh_coefficients(0.3, 1.5, 1e-4)
    c = amp_coefficients(0.3, 1.5, 4.0, 0.0, 1e-4)
    assert c == (a_vv, c_xv, c_xF * 4.0, c_vF * 4.0, 0.0, 0.0, 0.0, 1.0, c_xF, c_vF)


def test_amplifier_bandwidth_is_a_first_order_lag_of_that_bandwidth():
    drv = make(amp_bandwidth=100.0)
    drv.read(0)
    drv.write(1.0)
    tau = 1 / (2 * math.pi * 100.0)
    n = round(tau / 1e-4)
    for k in range(1, n + 1):
        drv.read(k * P_NS)
    assert drv._i == pytest.approx(1 - math.exp(-n * 1e-4 / tau), rel=1e-12)


def test_delay_shifts_the_response_by_whole_samples():
    currents = np.zeros(600)
    currents[100:150] = 2.0
    ideal = drive(make(), currents)
    late = drive(make(delay=7), currents)
    assert np.allclose(late[7:], ideal[:-7], rtol=1e-12, atol=1e-18)
    assert not late[:108].any() and late[108] > 0


def test_saturation_clips_the_current_the_amplifier_delivers():
    big = drive(make(max_current=0.5, delay=1), [3.0] * 200)
    small = drive(make(delay=1), [0.5] * 200)
    assert np.array_equal(big, small)


def test_stiction_holds_a_push_below_it_and_coulomb_brakes_a_slide():
    held = make(coulomb=0.2, stiction=0.3)
    assert not drive(held, [0.29] * 2000).any()  # 0.29 N < F_s: never moves
    slide = make(coulomb=0.2, stiction=0.3)
    x = drive(slide, [0.31] * 2000)
    free = drive(make(), [0.11] * 2000)  # net push 0.31 - 0.2 once moving
    assert x[-1] > 0 and x[-1] == pytest.approx(free[-1], rel=2e-3)
    coast = make(coulomb=0.2, damping=0.0)  # pushed to speed, let go: friction stops it
    x = drive(coast, [0.5] * 1000 + [0.0] * 4000)
    assert coast.v == 0.0 and x[-1] == x[-2000]
    stop_time = 0.1 * (0.5 - 0.2) / 0.2  # (F - F_c) t_push = F_c t_stop
    moving = np.flatnonzero(np.diff(x) != 0)
    assert moving[-1] * 1e-4 == pytest.approx(0.1 + stop_time, rel=0.1)


def test_noise_is_gaussian_of_that_std_and_the_same_every_run_with_the_seed():
    drv = make(noise=5e-6, noise_seed=3, counts_per_m=1e9)
    first = [drv.read(k * P_NS) for k in range(20000)]
    assert np.std(first) * 1e-9 == pytest.approx(5e-6, rel=0.03) and drv.x == 0.0
    drv.safe()
    drv.enable()
    assert [drv.read(k * P_NS) for k in range(20000)] == first
    other = make(noise=5e-6, noise_seed=4, counts_per_m=1e9)
    assert [other.read(k * P_NS) for k in range(100)] != first[:100]


def test_the_model_is_chosen_at_open_and_dropped_at_close():
    drv = make(delay=2)
    assert drv.read == drv._read_model and drv.write == drv._write_model
    drv.close()
    assert "read" not in vars(drv) and "write" not in vars(drv)


def test_safe_state_drops_what_is_on_its_way_to_the_amplifier():
    drv = make(delay=5, amp_bandwidth=500.0)
    drive(drv, [1.0] * 20)
    drv.safe()
    assert drv._u == drv._i == 0.0 and not any(drv._line)


@pytest.mark.parametrize("key,value", [("delay", -1), ("delay", 1.5), ("noise", -1e-6),
                                       ("amp_bandwidth", -3.0), ("stiction_band", 0.0),
                                       ("coulomb", "lots")])
def test_bad_model_keys_are_refused_by_name(key, value):
    with pytest.raises(ConfigError, match=f"driver.{key}"):
        config_from_dict({"driver": {"kind": "sim", key: value}})
