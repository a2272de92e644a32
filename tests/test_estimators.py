"""Levant's differentiator (eq. 3-5) and finite differences, against what they must do."""

import math

import numpy as np
import pytest

from hapticd.control.controller import make_estimator
from hapticd.control.estimators import FiniteDifference, Levant
from hapticd.control.params import EstimatorSection

RATE = 10_000.0
T = 1.0 / RATE


def differentiate(est, f, t):
    return np.array([est.update(float(f(ti))) for ti in t])


@pytest.mark.parametrize("output", ["u1", "u"])
def test_levant_converges_to_the_derivative_when_f_second_derivative_is_below_alpha(output):
    # f = A sin(w t): |f''| <= A w^2 = 1 m/s^2 < alpha = 12; lambda = 5 satisfies eq. 6.
    A, w = 0.01, 10.0
    t = np.arange(0.0, 4.0, T)
    v = differentiate(Levant(12.0, 5.0, T, output), lambda s: A * math.sin(w * s), t)
    true = A * w * np.cos(w * t)
    late = t > 2.0  # after the transient from the zero initial u1
    err = np.abs(v[late] - true[late]).max()
    assert err < 0.05 * A * w  # within 5 % of the derivative's amplitude
    # ... while at the start (u1 = 0, derivative 0.1 m/s) it was far off: it converged.
    assert abs(v[0] - true[0]) > 0.5 * A * w


def test_levant_diverges_from_a_signal_that_breaks_the_alpha_bound():
    # Same shape with |f''| = 100 m/s^2 >> alpha: u1 can only slew at alpha, so it lags.
    A, w = 0.01, 100.0
    t = np.arange(0.0, 1.0, T)
    v = differentiate(Levant(12.0, 5.0, T, "u1"), lambda s: A * math.sin(w * s), t)
    assert np.abs(v - A * w * np.cos(w * t))[t > 0.5].max() > 0.5 * A * w


def test_levant_state_starts_on_the_first_measurement():
    est = Levant(12.0, 5.0, T)
    assert est.update(0.123) == 0.0  # u1 = 0 and e = 0 on the first sample
    z, u1, u = est.state
    assert z == 0.123 and u1 == 0.0 and u == 0.0
    est.reset()
    assert math.isnan(est.state[0])


def test_levant_one_sample_by_hand():
    alpha, lam = 12.0, 5.0
    est = Levant(alpha, lam, T, "u")
    est.update(0.0)  # z = 0
    u = est.update(0.0004)  # e = -0.0004 -> u = 0 + lam * sqrt(0.0004), u1 += T alpha
    assert u == pytest.approx(lam * 0.02)
    z, u1, _ = est.state
    assert u1 == pytest.approx(T * alpha)
    assert z == pytest.approx(T * lam * 0.02)


def test_fdm_is_exact_on_a_ramp():
    est = FiniteDifference(T)
    t = np.arange(0, 1000) * T
    v = differentiate(est, lambda s: 0.3 * s + 0.1, t)
    assert v[0] == 0.0  # no previous sample
    np.testing.assert_allclose(v[1:], 0.3, rtol=1e-9)


def test_make_estimator_refuses_unknown_kinds_and_bad_gains():
    assert isinstance(make_estimator(EstimatorSection(kind="fdm"), T), FiniteDifference)
    with pytest.raises(ValueError, match="unknown estimator 'kalman'"):
        make_estimator(EstimatorSection(kind="kalman"), T)
    with pytest.raises(ValueError, match="alpha must be > 0"):
        Levant(0.0, 5.0, T)
    with pytest.raises(ValueError, match="output must be"):
        Levant(1.0, 5.0, T, "z")
