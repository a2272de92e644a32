"""The wall hit over CAN (in-process simulated CiA 402 drive, 1 kHz), PC off and on,
measured from the MCAP logs it writes, against the sim driver at the same rate."""

import numpy as np
import pytest

from hapticd.config import bundled_config, load_config
from hapticd.logs.reader import read_log
from hapticd.control.metrics import wall_hit_metrics
from hapticd.runs.offline import run_wall_hit
from hapticd.plan import config_settle_position as settle_position


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{(driver, pc): (report, log, metrics)} for can_sim and sim, both at 1 kHz."""
    out = tmp_path_factory.mktemp("logs")
    can_config = load_config(bundled_config("can-sim"))
    sim_config = load_config(overrides=["loop.rate_hz=1000"])
    result = {}
    for name, config in (("can", can_config), ("sim", sim_config)):
        for pc in (False, True):
            report = run_wall_hit(config, pc, out, stamp=f"{name}-{int(pc)}")
            log = read_log(report.log_path)
            metrics = wall_hit_metrics(log.signals, config.period, settle_position(config),
                                       config.protocol.settle_band)
            result[name, pc] = (report, log, metrics)
    return can_config, result


def test_the_can_config_is_the_papers_simulation_at_1_khz(runs):
    can_config, _ = runs
    sim = load_config()
    assert can_config.loop.rate_hz == 1000 and can_config.driver.kind == "can_sim"
    for section in ("estimator", "wall", "passivity", "protocol"):
        assert getattr(can_config, section) == getattr(sim, section)
    p = can_config.driver.params
    assert (p.mass, p.damping) == (0.1, 0.5)


def test_logs_hold_every_tick_of_every_run(runs):
    config, r = runs
    for (name, pc), (report, log, metrics) in r.items():
        assert report.fault is None
        np.testing.assert_array_equal(log["tick"], np.arange(1000))
        assert log.run["driver"] == ("can_sim" if name == "can" else "sim")
        assert metrics == report.metrics


def test_first_contact_comes_when_the_sim_drivers_does(runs):
    _, r = runs
    for pc in (False, True):
        can_t, sim_t = r["can", pc][2].first_contact, r["sim", pc][2].first_contact
        assert abs(can_t - sim_t) <= 0.0015  # within a cycle and a half


def test_at_1_khz_neither_driver_settles_and_the_pc_drains_less_over_can_too(runs):
    """At 1 kHz the paper's wall is active with the PC off and on, on the sim driver and
    over CAN alike (CAN adds a cycle of delay: more so). The PC still takes the edge off:
    less energy generated, a smaller drift at the end."""
    _, r = runs
    for name in ("can", "sim"):
        off, on = r[name, False][2], r[name, True][2]
        assert off.settling_time is None and on.settling_time is None
        assert off.E_final < on.E_final < 0.0
        assert abs(on.E_drift) < 0.6 * abs(off.E_drift)
    # the delay makes the CAN runs the more active ones
    assert r["can", False][2].E_final < r["sim", False][2].E_final
    assert r["can", True][2].E_final < r["sim", True][2].E_final


def test_hapticd_run_over_can_from_the_command_line(cli, tmp_path):
    p = cli("run", "can-sim", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "driver can_sim, 1000 Hz" in p.stdout
    assert len(list(tmp_path.glob("can-sim-*.mcap"))) == 2
    p = cli("run", "can-sim", "--pc", "on", "--set", "driver.fault=emcy", "--out",
            str(tmp_path), cwd=tmp_path)
    assert p.returncode == 1
    assert "DriverFault: can driver, node 1: EMCY 0x2310 (continuous over-current)" in p.stdout
