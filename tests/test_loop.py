"""The loop: every tick recorded, and a driver fault ends in the safe state at once."""

import numpy as np

from hapticd.drivers.base import DriverFault
from hapticd.drivers.sim import SimDriver
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.control.record import FAULT
from hapticd.control.safety import Safety


class FaultyPlant(SimDriver):
    """The sim plant, whose encoder read fails at one tick; remembers what happened."""

    fail_at = 1234

    def _open(self):
        super()._open()
        self.calls = []

    def read(self, t_ns):
        if t_ns == self.fail_at * self._period_ns:
            raise DriverFault("sim driver: encoder read failed (injected)")
        return super().read(t_ns)

    def write(self, current):
        self.calls.append(("write", current))
        super().write(current)

    def _safe(self):
        self.calls.append(("safe", None))
        super()._safe()


def run(config, driver, n):
    batches = []
    result = run_loop(driver, WallHitController(config, True), Safety.for_config(config),
                      VirtualClock(config.loop.rate_hz),
                      BatchSink(500, [lambda r: batches.append(r.copy())]), n)
    return result, np.concatenate(batches)


def test_every_tick_is_recorded_in_order(sim_config):
    driver = SimDriver(sim_config.device, sim_config.driver.params, sim_config.loop.rate_hz)
    driver.open()
    driver.enable()
    result, rec = run(sim_config, driver, 1777)  # not a multiple of the batch
    assert result.ticks == 1777 and result.fault is None
    np.testing.assert_array_equal(rec["tick"], np.arange(1777))
    np.testing.assert_array_equal(rec["t_ns"], np.arange(1777) * 100_000)
    assert driver.state == "open"  # left safe


def test_a_driver_fault_goes_safe_before_anything_else_and_is_recorded(sim_config):
    driver = FaultyPlant(sim_config.device, sim_config.driver.params,
                         sim_config.loop.rate_hz)
    driver.open()
    driver.enable()
    result, rec = run(sim_config, driver, 5000)
    assert result.fault_tick == 1234 and "encoder read failed" in result.fault
    assert len(rec) == 1235
    assert rec["flags"][-1] & FAULT and rec["current"][-1] == 0.0
    assert not (rec["flags"][:-1] & FAULT).any()
    writes = [i for i, (what, _) in enumerate(driver.calls) if what == "write"]
    first_safe = driver.calls.index(("safe", None))
    assert len(writes) == 1234 and first_safe == writes[-1] + 1  # no write after the fault
    assert driver.state == "open" and driver._current == 0.0
