"""The simulated plant: exact ZOH steps, encoder quantisation, saturation, lifecycle."""

import math
from decimal import Decimal, getcontext

import pytest

from hapticd.drivers.base import Device, DriverError, available_drivers, load_driver
from hapticd.drivers.sim import SimDriver, zoh_coefficients

RATE = 10_000.0
P_NS = 100_000


def make(mass=0.1, damping=0.5, max_current=20.0, counts_per_m=1e6, force_per_amp=1.0):
    device = Device(counts_per_m=counts_per_m, force_per_amp=force_per_amp,
                    current_limit=max_current)
    drv = SimDriver(device, SimDriver.Params(mass, damping, max_current), RATE)
    drv.open()
    drv.enable()
    return drv


def analytic(F, M, B, t):
    """x(t), v(t) from rest under a constant force F, in 50-digit decimals."""
    getcontext().prec = 50
    F, M, B, t = (Decimal(repr(float(q))) for q in (F, M, B, t))
    a = B / M
    e = (-a * t).exp()
    return float(F / B * t - F / B * (1 - e) / a), float(F / B * (1 - e))


@pytest.mark.parametrize("steps", [1, 10, 5000])
def test_exact_zoh_step_matches_the_analytic_solution(steps):
    drv = make()
    drv.read(0)
    drv.write(1.5)  # 1.5 N held
    for k in range(1, steps + 1):
        drv.read(k * P_NS)
    x, v = analytic(1.5, 0.1, 0.5, steps * 1e-4)
    assert drv.x == pytest.approx(x, rel=1e-12, abs=1e-18)
    assert drv.v == pytest.approx(v, rel=1e-12, abs=1e-18)


def test_massless_damping_limit_is_the_free_mass():
    e, c_xv, c_xF, c_vF = zoh_coefficients(0.1, 0.0, 1e-3)
    assert (e, c_xv) == (1.0, 1e-3)
    assert c_xF == pytest.approx(1e-6 / 0.2) and c_vF == pytest.approx(1e-3 / 0.1)


def test_a_skipped_tick_steps_the_whole_interval():
    a, b = make(), make()
    for d in (a, b):
        d.read(0)
        d.write(2.0)
    a.read(P_NS)
    a.read(2 * P_NS)
    b.read(2 * P_NS)  # one read across two periods
    assert b.x == pytest.approx(a.x, rel=1e-12)
    assert b.v == pytest.approx(a.v, rel=1e-12)


def test_encoder_quantises_to_whole_counts():
    drv = make(counts_per_m=1e6)
    drv.x = 12.4e-6
    assert drv.read(0) == 12
    drv.x = 12.6e-6
    assert drv.read(0) == 13
    drv.x = -3.6e-6
    assert drv.read(0) == -4


def test_amplifier_saturates_and_disabled_amplifier_gives_no_force():
    drv = make(max_current=2.0)
    drv.read(0)
    drv.write(50.0)
    drv.read(P_NS)
    x_sat, _ = analytic(2.0, 0.1, 0.5, 1e-4)
    assert drv.x == pytest.approx(x_sat, rel=1e-12)
    drv.safe()  # zero current, amplifier disabled
    assert drv.state == "open"
    v = drv.v
    drv.write(5.0)  # ignored: the amplifier is off
    drv.read(2 * P_NS)
    assert drv.v == pytest.approx(v * math.exp(-5.0 * 1e-4), rel=1e-12)


def test_lifecycle_is_checked_and_close_is_safe_to_repeat():
    drv = SimDriver(Device(), SimDriver.Params(), RATE)
    with pytest.raises(DriverError, match="enable\\(\\) called while closed"):
        drv.enable()
    drv.open()
    with pytest.raises(DriverError, match="open\\(\\) called while open"):
        drv.open()
    drv.close()
    drv.close()
    assert drv.state == "closed"


def test_the_driver_table_names_the_sim_and_refuses_unknown_names():
    assert load_driver("sim") is SimDriver
    assert "sim" in available_drivers()
    with pytest.raises(DriverError, match="unknown driver 'nope'; available: .*sim"):
        load_driver("nope")
