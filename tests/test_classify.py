"""The in-contact criterion on equal half-run amplitudes (sweep/classify.py): A2 = A1 is
not growth. The handle at rest in contact (no oscillation about x_eq) is stable; a
sustained oscillation of constant amplitude (a limit cycle) is not."""

from __future__ import annotations

import dataclasses

from sim_devices import CONTROL, true_device

from hapticd.config import config_from_dict
from hapticd.control.metrics import WallHitMetrics
from hapticd.control.wall_hit_figures import WallHitFigures
from hapticd.sweep.classify import classify, classify_points
from hapticd.sweep.runner import run_chunk

QUIET = WallHitMetrics(ticks=800, duration=0.4, first_contact=0.0, contact_exits=0,
                       settling_time=None, E_final=0.0, E_min=0.0, E_drift=0.0,
                       peak_wall_force=1.0)


def _with(**kw) -> WallHitMetrics:
    return dataclasses.replace(QUIET, **kw)


def test_equal_amplitudes_without_oscillation_are_at_rest_and_stable():
    a = 3 / 5.0e5  # three counts, both halves
    assert classify("in_contact", _with(amplitude_first=a, amplitude_last=a,
                                        envelope_growth=0.0), None) == (True, "at rest")
    # never a count off x_eq: no growth figure (A1 = 0), still measured, still at rest
    assert classify("in_contact", _with(amplitude_first=0.0, amplitude_last=0.0), None) \
        == (True, "at rest")


def test_equal_amplitudes_with_an_oscillation_are_a_sustained_one_and_unstable():
    a = 2e-5
    hz = _with(amplitude_first=a, amplitude_last=a, envelope_growth=0.0, oscillation_hz=80.0)
    assert classify("in_contact", hz, None) == (False, "sustained oscillation")
    counts = _with(amplitude_first=a, amplitude_last=a, envelope_growth=0.0,
                   sustained_hz=300.0, sustained_amplitude=a, sustained_counts=1.0,
                   sustained_share=0.9)
    assert classify("in_contact", counts, None) == (False, "sustained oscillation")


def test_decay_growth_contact_and_faults_keep_their_meaning():
    assert classify("in_contact", _with(amplitude_first=2e-5, amplitude_last=1e-5,
                                        envelope_growth=-3.4), None) == (True, "envelope decays")
    assert classify("in_contact", _with(amplitude_first=1e-5, amplitude_last=2e-5,
                                        envelope_growth=3.4), None) == (False, "envelope grows")
    assert classify("in_contact", _with(amplitude_first=1e-5, amplitude_last=1e-5,
                                        contact_exits=1), None) == (False, "left the wall")
    assert classify("in_contact", QUIET, None) == (False, "no contact")
    assert classify("in_contact", _with(amplitude_first=1e-5, amplitude_last=1e-5),
                    "velocity") == (False, "fault")


def test_a_chunk_of_mixed_protocols_is_judged_point_by_point():
    """classify_points over points of both protocols, faulted or not, at once gives each
    point what it gets alone."""
    cases = [("in_contact", _with(amplitude_first=2e-6, amplitude_last=1e-6), None),
             ("wall_hit", QUIET, None),
             ("in_contact", _with(amplitude_first=1e-6, amplitude_last=2e-6), None),
             ("wall_hit", _with(settling_time=0.1), None),
             ("in_contact", _with(amplitude_first=1e-6, amplitude_last=1e-6), "velocity"),
             ("in_contact", _with(contact_exits=1, amplitude_first=1e-6,
                                  amplitude_last=1e-6), None),
             ("wall_hit", _with(first_contact=None), None)]
    stable, why = classify_points([p for p, _, _ in cases],
                                  WallHitFigures.of([m for _, m, _ in cases]),
                                  [f for _, _, f in cases])
    assert list(zip(stable, why)) == [classify(*case) for case in cases] == [
        (True, "envelope decays"), (False, "not settled"), (False, "envelope grows"),
        (True, "settled"), (False, "fault"), (False, "left the wall"), (False, "no contact")]


def test_a_heavy_handle_held_by_friction_after_the_default_kick_is_stable():
    # 0.5 kg, stiction 0.12 N, 2 µm counts: the default 1 mN·s kick moves the handle a few
    # counts and friction holds it there, A2 = A1, no oscillation (was: "envelope grows")
    cfg = config_from_dict(true_device("heavy"), "heavy", CONTROL)
    assert cfg.protocol.kick == 0.001
    rows = run_chunk(cfg, ["wall.stiffness", "wall.damping"],
                     [(0, (5000.0, 3.0)), (1, (10000.0, 0.0))])
    for row in rows:
        assert row["amplitude_first"] == row["amplitude_last"] > 0.0, row
        assert row["oscillation_hz"] is None and row["sustained_hz"] is None, row
        assert (row["stable"], row["why"]) == (True, "at rest"), row
