"""The safety layer: each limit trips, zero current in the same tick, latched until cleared."""

import subprocess
import sys

import numpy as np
import pytest

from hapticd.drivers.base import Device
from hapticd.drivers.sim import SimDriver
from hapticd.config import ConfigError, load_config
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.control.record import CURRENT_SATURATED, FAULT
from hapticd.control.safety import Safety, SafetyFault, SafetySection

DEVICE = Device(counts_per_m=1e6, force_per_amp=1.0, current_limit=5.0)
LIMITS = SafetySection(workspace_min=-0.01, workspace_max=0.02, velocity_limit=1.0,
                       max_jump=0.001)


def safety():
    return Safety(DEVICE, LIMITS, rate_hz=10_000.0)


def trip(s, counts):
    with pytest.raises(SafetyFault) as info:
        s.limit(counts, 1.0, 0)
    return info.value.fault


def test_within_limits_the_request_passes_clipped_to_the_current_limit():
    s = safety()
    assert s.limit(50, 1.5) == 1.5 and s.flags == 0
    assert s.limit(100, 9.0) == 5.0 and s.flags == CURRENT_SATURATED
    assert s.limit(150, -9.0) == -5.0


def test_an_encoder_jump_names_itself():
    f = trip(safety(), 1500)
    assert f.reason == "encoder_jump"
    assert f.message == "encoder jumped +1.500 mm in one tick (limit 1 mm)"
    assert f.values["counts"] == 1500


def test_velocity_is_judged_from_the_counts():
    s = safety()
    for c in (90, 180, 270):  # 90 counts a tick at 10 kHz = 0.9 m/s: under the limit
        s.limit(c, 0.0)
    f = trip(s, 380)  # 110 counts = 1.1 m/s
    assert f.reason == "velocity"
    assert f.message == "velocity +1.100 m/s over the limit 1 m/s"


def test_after_skipped_periods_the_motion_is_judged_over_the_periods_it_covers():
    s = safety()
    P = 100_000  # ns: one period at 10 kHz
    s.limit(0, 0.0, 0)
    assert s.limit(900, 0.0, 10 * P) == 0.0  # 10 periods later: 0.9 m/s, fine
    with pytest.raises(SafetyFault) as info:  # the next period: 150 counts is 1.5 m/s
        s.limit(1050, 0.0, 11 * P)
    assert info.value.fault.reason == "velocity"


def test_workspace():
    s = safety()
    for c in range(0, 20_000, 90):
        s.limit(c, 0.0)
    f = trip(s, 20_050)
    assert f.reason == "workspace" and "outside the workspace [-10, 20] mm" in f.message


def test_faults_latch_until_cleared_and_estop_trips_the_next_tick():
    s = safety()
    s.estop("operator")
    f = trip(s, 0)
    assert f.reason == "estop" and f.message == "e-stop: operator"
    assert trip(s, 0) is f  # latched: every tick refused
    assert s.clear() is f
    assert s.limit(0, 1.0) == 1.0


def test_contradicting_limits_are_refused_by_the_config():
    with pytest.raises(ConfigError, match="safety.workspace_min: the workspace .* must "
                                          "contain the start position 0"):
        load_config(None, ["safety.workspace_min=0.01"])


class JumpyPlant(SimDriver):
    """The sim plant whose encoder jumps by 5 mm at one tick; records what it was told."""

    jump_at = 3000

    def _open(self):
        super()._open()
        self.log = []

    def read(self, t_ns):
        counts = super().read(t_ns)
        return counts + 5000 if t_ns >= self.jump_at * self._period_ns else counts

    def write(self, current):
        self.log.append(("write", current))
        super().write(current)

    def _safe(self):
        self.log.append(("safe", None))
        super()._safe()


def test_a_breach_zeroes_the_current_in_the_same_tick_and_is_recorded():
    c = load_config(None, ["safety.max_jump=0.002"])
    driver = JumpyPlant(c.device, c.driver.params, c.loop.rate_hz)
    driver.open()
    driver.enable()
    safety = Safety.for_config(c)
    batches = []
    result = run_loop(driver, WallHitController(c, True), safety,
                      VirtualClock(c.loop.rate_hz),
                      BatchSink(500, [lambda r: batches.append(r.copy())]), 10_000)
    rec = np.concatenate(batches)
    assert result.fault_tick == 3000 and "encoder jumped +5." in result.fault
    assert safety.fault.reason == "encoder_jump"
    assert len(rec) == 3001 and rec["flags"][-1] & FAULT and rec["current"][-1] == 0.0
    writes = [i for i, (what, _) in enumerate(driver.log) if what == "write"]
    assert len(writes) == 3000  # tick 3000 wrote nothing...
    assert driver.log[writes[-1] + 1] == ("safe", None)  # ...the next call was safe()
    assert driver.state == "open" and driver._current == 0.0


def test_reading_a_config_imports_neither_numpy_nor_the_safety_layer(tmp_path):
    """The safety: section sits with the other sections (hapticd.control.params), so the
    daemon's clients that validate a --set (session start) read a config without numpy,
    and the safety layer imports numpy at its top."""
    code = ("import sys, hapticd.config as c; c.load_config(overrides=['safety.max_jump=0.01']);"
            "print(sorted(m for m in ('numpy', 'hapticd.control.safety') if m in sys.modules))")
    # from a directory of its own: in a clone's root, `-c` would import the repository's
    # hapticd/ (which lacks drivers/, installed into the package) over the installed one
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"
