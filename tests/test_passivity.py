"""The ΔP passivity observer/controller, eq. 8-13."""

import random

import numpy as np
import pytest

from hapticd.drivers.sim import SimDriver
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.control.passivity import DeltaPPC
from hapticd.control.safety import Safety

T = 1e-4


def test_one_tick_by_hand_follows_eq_8_to_12():
    pc = DeltaPPC(T, dv=1.0)
    assert pc.velocity(0.0, 0.2) == 0.2  # first sample: no ΔE yet, v_m = v_e
    assert pc.dE == 0.0 and pc.E == 0.0
    pc.force(5.0)  # f_e(k) = f_c(k) = 5 N, v_m(k) = 0.2
    v_m = pc.velocity(1e-5, 0.3)  # x moved 10 µm
    dE = 1e-5 * 5.0 - T * 5.0 * 0.2  # eq. 8
    assert pc.dE == pytest.approx(dE)
    assert pc.E == pytest.approx(dE)  # eq. 9
    assert pc.v_c == pytest.approx(dE / T / 5.0)  # eq. 10
    assert v_m == pytest.approx(0.3 + pc.v_c)  # eq. 12
    assert pc.force(7.0) == 7.0  # eq. 11


def test_no_correction_where_f_e_is_zero():
    pc = DeltaPPC(T, dv=1.0)
    pc.velocity(0.0, 0.0)
    pc.force(0.0)
    assert pc.velocity(1e-3, 0.5) == 0.5
    assert pc.v_c == 0.0


def test_correction_is_bounded_by_dv_for_any_input():
    rng = random.Random(7)
    dv = 0.05
    pc = DeltaPPC(T, dv)
    for _ in range(20000):
        pc.velocity(rng.uniform(-1e-3, 1e-3), rng.uniform(-1, 1))
        assert abs(pc.v_c) <= dv  # eq. 13
        pc.force(rng.choice([0.0, rng.uniform(-1e-6, 1e-6), rng.uniform(-20, 20)]))


def test_observer_runs_with_the_controller_off():
    pc = DeltaPPC(T, dv=1.0, enabled=False)
    pc.velocity(0.0, 0.0)
    pc.force(5.0)
    v_m = pc.velocity(0.0, 0.3)
    assert pc.E == pytest.approx(-T * 5.0 * 0.0) and v_m == 0.3
    pc.force(5.0)
    pc.velocity(0.0, 0.3)
    assert pc.E == pytest.approx(-T * 5.0 * 0.3)  # energy leak seen, not corrected
    assert pc.v_c == 0.0


def open_loop(v_e_of, pc_on, dv=1.0, n=5000):
    """Drive the PC along a prescribed in-contact trajectory x(t) = x_w + A(1 - cos wt)
    with v_e from ``v_e_of(k)``; the wall: K_e = 10000 N/m, B_e = 10 N·s/m at x_w = 0.
    Returns E and the energy that crossed the device port, Σ|f_c Δx|."""
    A, w = 1e-3, 60.0
    pc = DeltaPPC(T, dv, pc_on)
    E, flow, x_prev, f_c = [], 0.0, None, 0.0
    for k in range(n):
        x = A * (1.0 - np.cos(w * k * T)) + 1e-4  # always inside: f_e > 0
        v_m = pc.velocity(x, v_e_of(k, A, w))
        if x_prev is not None:
            flow += abs(f_c * (x - x_prev))
        x_prev = x
        f_c = pc.force(10000.0 * x + 10.0 * v_m)
        E.append(pc.E)
    return np.array(E), flow


def true_velocity(k, A, w):
    return A * w * np.sin(w * k * T)


def lagged_velocity(k, A, w):  # an estimate 20 samples late: active with a damper
    return A * w * np.sin(w * (k - 20) * T)


def test_with_the_true_velocity_and_the_pc_on_E_stays_near_zero():
    E, flow = open_loop(true_velocity, pc_on=True)
    lagged, _ = open_loop(lagged_velocity, pc_on=False)
    assert np.abs(E).max() < 2e-3 * flow  # 0.2 % of the energy that flowed through
    assert np.abs(E).max() < 0.05 * abs(lagged[-1])


def test_the_pc_takes_out_part_of_a_lagging_estimate_s_leak():
    # Eq. 8 measures v_m, which already holds the last correction, so eq. 10-12 give
    # err(k+1) = d(k+1) - err(k) for an estimator error d: a steady leak is halved,
    # not removed. Measured, not assumed: see docs/method/results.md.
    off, _ = open_loop(lagged_velocity, pc_on=False)
    on, _ = open_loop(lagged_velocity, pc_on=True)
    tight, _ = open_loop(lagged_velocity, pc_on=True, dv=1e-4)
    assert off[-1] < -1e-3  # the late estimate leaks energy
    assert 0.7 * off[-1] < on[-1] < 0.3 * off[-1]
    assert off[-1] < tight[-1] < on[-1]  # a tight δv lets more of it through


class TrueVelocity:
    """An ideal estimator: the simulated plant's true velocity at the sample."""

    def __init__(self, plant):
        self.plant = plant

    def reset(self):
        pass

    def update(self, x):
        return self.plant.v


def closed_loop(config, estimator=None, pc=True):
    driver = SimDriver(config.device, config.driver.params, config.loop.rate_hz)
    ctrl = WallHitController(config, pc)
    if estimator is not None:
        ctrl.estimator = estimator(driver)
    records = []
    driver.open()
    driver.enable()
    run_loop(driver, ctrl, Safety.for_config(config), VirtualClock(config.loop.rate_hz),
             BatchSink(1000, [lambda r: records.append(r.copy())]), 10000)
    driver.close()
    return np.concatenate(records)


def test_closed_loop_the_correction_has_a_period_two_mode_bounded_by_dv(sim_config):
    # In contact and at rest, eq. 10 gives v_c(k) = Δx/T - v_m(k), so eq. 12 makes
    # v_m(k+1) + v_m(k) ≈ 2 v: an alternating v_m is not corrected, and through B_e and
    # the plant it grows (≈ 1 + 1.5 B_e T/M per tick) until eq. 13 clips it at δv.
    # This is the "chatter" the paper reports on hardware. See docs/method/results.md.
    r = closed_loop(sim_config, TrueVelocity, pc=True)
    off = closed_loop(sim_config, TrueVelocity, pc=False)
    assert np.abs(off["E"]).max() < 1e-3  # the true velocity alone is nearly lossless
    tail = r[-1000:]
    dv = sim_config.passivity.dv
    np.testing.assert_allclose(np.abs(tail["v_c"]), dv)  # saturated...
    assert (np.sign(tail["v_c"][1:]) == -np.sign(tail["v_c"][:-1])).all()  # ...alternating
    drain = (tail["E"][-1] - tail["E"][0]) / (len(tail) * T)
    assert drain == pytest.approx(-sim_config.wall.damping * dv ** 2, rel=0.2)  # ≈ -B_e δv²
