"""The paper's simulated wall hit (Figs. 4-5), measured from the logs it writes."""

import numpy as np
import pytest

from hapticd.logs.reader import read_log
from hapticd.control.metrics import wall_hit_metrics
from hapticd.control.record import CONTACT, PC_ON
from hapticd.runs.offline import run_wall_hit
from hapticd.runs.report import speed_text
from hapticd.plan import config_settle_position as settle_position


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The default config run with the PC off and on; each log read back and measured."""
    from hapticd.config import load_config
    config = load_config()
    out = tmp_path_factory.mktemp("logs")
    result = {}
    for pc in (False, True):
        report = run_wall_hit(config, pc, out)
        log = read_log(report.log_path)
        metrics = wall_hit_metrics(log.signals, config.period, settle_position(config),
                                   config.protocol.settle_band)
        result[pc] = (report, log, metrics)
    return config, result


def test_pc_off_keeps_bouncing_to_the_end(runs):
    config, r = runs
    _, log, m = r[False]
    assert m.first_contact is not None
    assert m.contact_exits >= 10
    assert m.settling_time is None
    contact = (log["flags"] & CONTACT) != 0
    late = contact[len(contact) // 2:]
    assert np.count_nonzero(late[:-1] & ~late[1:]) >= 5  # still leaving the wall late on


def test_pc_on_settles_within_about_0_3_s_of_contact(runs):
    config, r = runs
    _, _, m = r[True]
    assert m.contact_exits < r[False][2].contact_exits / 3
    assert m.settling_time is not None and m.settling_time <= 0.3


def test_pc_off_drains_far_more_energy_and_pc_on_levels_off_negative(runs):
    _, r = runs
    off, on = r[False][2], r[True][2]
    assert off.E_final < 5 * on.E_final  # both negative; off drains >5x more
    assert on.E_final < 0.0  # the initial active phase leaves E negative
    assert off.E_drift < 0 and abs(on.E_drift) < 0.1 * abs(off.E_drift)  # levelled off


def test_logs_hold_every_tick_and_say_how_they_were_made(runs):
    config, r = runs
    for pc, (report, log, metrics) in r.items():
        n = round(config.protocol.duration * config.loop.rate_hz)
        assert len(log) == n
        np.testing.assert_array_equal(log["tick"], np.arange(n))
        assert bool(log["flags"][0] & PC_ON) == pc
        assert log.run["pc"] == ("on" if pc else "off")
        assert log.config().to_dict() == config.to_dict()
        assert metrics == report.metrics  # the run's own figures are the log's
        assert float(log.summary["contact_exits"]) == metrics.contact_exits
        kinds = [e["kind"] for e in log.events]
        assert kinds[0] == "start" and kinds[-1] == "stop"


@pytest.mark.parametrize("speed, text", [(15.2, "15x"), (9.6, "10x"), (1.0, "1x"),
                                         (0.22, "0.22x"), (0.04, "0.04x")])
def test_a_run_slower_than_real_time_says_how_much_not_0x(speed, text):
    assert speed_text(speed) == text
