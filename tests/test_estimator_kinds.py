"""The estimators beside Levant's explicit form, each against a signal whose derivative is
known: the implicit (backward-Euler) 2-sliding differentiator, FDM + low-pass, and the
linear high-gain observer; their batch forms bit for bit; the generic factory."""

import dataclasses
import math

import numpy as np
import pytest

from hapticd.config import ConfigError, load_config
from hapticd.control.controller import ESTIMATORS, make_estimator
from hapticd.control.estimators import Levant
from hapticd.control.implicit import ImplicitLevant
from hapticd.control.linear import HighGainObserver, LowPassFDM
from hapticd.control.params import ESTIMATOR_KINDS, EstimatorSection

T = 1e-4


def run(est, xs):
    return np.array([est.update(float(x)) for x in xs])


# -- implicit Levant (Acary & Brogliato 2010 implicit Euler; Seeber 2024 output) ---------

@pytest.mark.parametrize("output", ["u1", "u"])
def test_implicit_is_exact_on_a_parabola_once_in_its_sliding_set(output):
    # f = a t²/2, |f''| = a < alpha: in the sliding set z(k) = f(k) and the output is the
    # backward difference, i.e. the derivative half a sample ago: error exactly -a T / 2.
    a = 8.0
    t = np.arange(3000) * T
    est = ImplicitLevant(12.0, 5.0, T, output)
    v = run(est, 0.5 * a * t * t)
    err = v - a * t
    late = t > 0.1
    np.testing.assert_allclose(err[late], -a * T / 2, rtol=0, atol=1e-9)
    assert est.state[0] == 0.5 * a * t[-1] ** 2  # z sits on the sample


def test_implicit_does_not_chatter_at_high_gain_and_low_rate_where_explicit_does():
    # The paper's hardware gains (α = 13000, λ = 50) at 1 kHz on a 2 Hz sine of 5 mm:
    # |f''| = 0.8 m/s² << α. Explicit Euler steps u1 by ±Tα = ±13 m/s every sample;
    # the implicit form stays in its sliding set and is off by at most |f''| T / 2 + O(T²).
    Ts, A, w = 1e-3, 0.005, 2 * math.pi * 2
    t = np.arange(4000) * Ts
    f = A * np.sin(w * t)
    true = A * w * np.cos(w * t)
    late = t > 0.5
    err_imp = np.abs(run(ImplicitLevant(13000.0, 50.0, Ts), f) - true)[late].max()
    err_exp = np.abs(run(Levant(13000.0, 50.0, Ts), f) - true)[late].max()
    bound = A * w * w * Ts / 2 + A * w ** 3 * Ts * Ts  # backward difference of a sine
    assert err_imp <= bound
    assert err_exp > 1.0  # m/s: chattering at ±Tα around a 0.06 m/s derivative
    assert err_exp > 100 * err_imp


def test_implicit_converges_from_rest_like_the_continuous_differentiator():
    # Start at u1 = 0 on a ramp of 0.1 m/s: it reaches the sliding set in finite time.
    t = np.arange(20000) * T
    v = run(ImplicitLevant(12.0, 5.0, T), 0.1 * t)
    assert abs(v[0]) < 1e-3
    assert np.abs(v[t > 1.0] - 0.1).max() < 1e-9


def test_plain_implicit_euler_output_carries_the_noise_seeber_output_does_not():
    # A 3 mm/s ramp through a 1 µm encoder (a count every 3.3 samples): both outputs are
    # the same in the sliding set, but u adds λ|σ|^½ each time a count leaves it.
    t = np.arange(20000) * T
    x = np.floor(0.003 * t * 1e6 + 0.5) * 1e-6
    late = t > 0.5
    rms = {o: np.sqrt(np.mean((run(ImplicitLevant(12.0, 5.0, T, o), x) - 0.003)[late] ** 2))
           for o in ("u1", "u")}
    assert rms["u1"] < 0.5 * rms["u"]


# -- FDM + first-order low-pass --------------------------------------------------------------

def test_lowpass_fdm_follows_a_ramp_with_the_first_order_step_response():
    # d(k) = c from the second sample: v(k) = c (1 - (1 - a)^k), a = 1 - exp(-2π f_c T).
    c, fc = 0.2, 100.0
    v = run(LowPassFDM(fc, T), c * np.arange(200) * T)
    a = 1 - math.exp(-2 * math.pi * fc * T)
    k = np.arange(200)
    np.testing.assert_allclose(v, c * (1 - (1 - a) ** k), rtol=1e-9, atol=1e-12)


def test_lowpass_fdm_attenuates_a_sine_as_its_transfer_function_says():
    fc, fs = 50.0, 200.0  # the sine above the cut-off
    w = 2 * math.pi * fs
    t = np.arange(40000) * T
    v = run(LowPassFDM(fc, T), 1e-3 * np.sin(w * t))
    a = 1 - math.exp(-2 * math.pi * fc * T)
    z = np.exp(1j * w * T)
    gain = abs(a / (1 - (1 - a) / z) * (1 - 1 / z) / T) * 1e-3  # low-pass times FDM
    amp = np.abs(v[t > 2.0]).max()
    assert amp == pytest.approx(gain, rel=2e-3)
    assert amp < 0.3 * 1e-3 * w  # well below the true derivative's amplitude


# -- linear high-gain observer -----------------------------------------------------------

def test_hgo_tracks_a_ramp_exactly():
    t = np.arange(10000) * T
    v = run(HighGainObserver(5e-4, T), 0.3 * t + 0.01)
    assert np.abs(v[t > 0.05] - 0.3).max() < 1e-9


def test_hgo_lags_a_parabola_by_its_steady_state_error():
    # Constant acceleration a: velocity error a (T/2 - g1 T / g2), about -2 ε a.
    a, eps = 5.0, 5e-4
    t = np.arange(10000) * T
    est = HighGainObserver(eps, T)
    v = run(est, 0.5 * a * t * t)
    p = math.exp(-T / eps)
    g1, g2 = 1 - p * p, (1 - p) ** 2
    bias = a * (T / 2 - g1 * T / g2)
    np.testing.assert_allclose(v[t > 0.05] - a * t[t > 0.05], bias, rtol=1e-6, atol=1e-12)
    assert bias == pytest.approx(-2 * eps * a, rel=0.05)


# -- batch forms: the same IEEE operations, blocks chaining ------------------------------

def _signal(n=3000):
    t = np.arange(n) * T
    x = 0.002 * np.sin(40 * t) + 0.5 * 9.0 * t * t
    return np.floor(x * 1e6 + 0.5) * 1e-6  # 1 µm counts, so every branch is taken


@pytest.mark.parametrize("make", [
    lambda: ImplicitLevant(12.0, 5.0, T, "u1"), lambda: ImplicitLevant(12.0, 5.0, T, "u"),
    lambda: ImplicitLevant(13000.0, 50.0, T), lambda: LowPassFDM(150.0, T),
    lambda: HighGainObserver(3e-4, T)])
def test_batch_is_update_bit_for_bit_and_chains(make):
    x = _signal()
    ref = make()
    expected = run(ref, x)
    est = make()
    got = np.concatenate([est.batch(x[:1]), est.batch(x[1:1000]), est.batch(x[1000:1000]),
                          est.batch(list(x[1000:]))])
    assert got.tobytes() == expected.tobytes()
    assert est.update(0.01) == ref.update(0.01)  # the state after batch is update()'s


# -- the factory -----------------------------------------------------------------------------

def test_every_configurable_kind_builds_from_its_section():
    kinds = dataclasses.fields(EstimatorSection)[0].metadata["choices"]
    assert kinds == ESTIMATOR_KINDS and set(kinds) == set(ESTIMATORS)
    for kind in kinds:
        est = make_estimator(EstimatorSection(kind=kind), T)
        assert isinstance(est, ESTIMATORS[kind]) and est.period == T
        assert est.update(0.0) == 0.0


def test_factory_takes_the_gains_of_its_kind():
    sec = EstimatorSection(kind="fdm_lowpass", cutoff_hz=77.0, epsilon=1e-3)
    assert make_estimator(sec, T).cutoff_hz == 77.0
    assert make_estimator(dataclasses.replace(sec, kind="hgo"), T).epsilon == 1e-3
    imp = make_estimator(dataclasses.replace(sec, kind="implicit", alpha=30.0, output="u"), T)
    assert (imp.alpha, imp.output) == (30.0, "u")
    with pytest.raises(ValueError, match="unknown estimator 'kalman'"):
        make_estimator(dataclasses.replace(sec, kind="kalman"), T)


def test_config_refuses_bad_estimator_keys():
    cfg = load_config(None, ["estimator.kind=hgo", "estimator.epsilon=0.002"])
    assert (cfg.estimator.kind, cfg.estimator.epsilon) == ("hgo", 0.002)
    with pytest.raises(ConfigError, match="estimator.cutoff_hz"):
        load_config(None, ["estimator.cutoff_hz=0"])
    with pytest.raises(ConfigError, match="estimator.kind"):
        load_config(None, ["estimator.kind=kalman"])
