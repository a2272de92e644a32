"""Stable or not: the criteria of a Z-width map, per protocol, with the figures behind them.

* Any point that ends in a fault (the safety layer's velocity, workspace or encoder-jump
  limit) is **unstable**: the loop ran away until the device's limits stopped it.
* ``in_contact`` (the linear Z-width test): **stable** when the handle never leaves the
  wall and the envelope of its oscillation about x_eq decays: A2 < A1, the largest
  |x - x_eq| over the second half of the run smaller than over the first (envelope
  growth ln(A2/A1)/(duration/2) < 0). A slowly decaying point counts as stable, a slowly
  growing one as unstable, whatever the run's length. **Equal** amplitudes (A2 = A1,
  growth exactly 0, which the encoder's counts make common) are not growth: with no
  oscillation about x_eq (no ``oscillation_hz``, no ``sustained_hz``) the handle is **at
  rest** in contact, e.g. held by friction a few counts off x_eq after the kick, which is
  stable; with one it is a **sustained oscillation** (a limit cycle, marginal), which is
  not (as a sustained oscillation is not settled in the wall hit).
* ``wall_hit`` (the paper's experiment): **stable** when the handle settles in contact
  within the run (in contact and within ``protocol.settle_band`` of x_eq from some tick to
  the end). This is a finite-time criterion: a point that would settle after the run, or
  a slow limit cycle inside the band, is counted by what happened within the run; a
  sustained oscillation (to one encoder count) is not settled.

Beside stable or not, each wall-hit point is held against **the paper's hardware result**
(Chawda & O'Malley 2012, Figs. 6-7; :func:`paper_figure`, the ``paper`` and ``paper_why``
columns), for its own PC setting:

* PC off (Fig. 6): a small, sustained, high-frequency oscillation in contact, no
  bouncing: no fault, no contact exit, and a sustained oscillation
  (:mod:`hapticd.control.oscillation`) of at least ``PAPER_MIN_HZ``, amplitude at most
  ``PAPER_MAX_AMPLITUDE``, over at least ``PAPER_MIN_SHARE`` of the contact time.
* PC on (Figs. 6-7): no sustained oscillation, no bouncing, and E reaching a level: over
  the last quarter of the run E changes by less than ``PAPER_E_LEVEL`` of its size
  (``|E_drift| × duration/4 < PAPER_E_LEVEL × max(|E_final|, |E_min|)``). (The chatter
  on that level is in the figures, not scored.)

Both halves hold for a parameter set when its PC-off point and its PC-on point both match
(:func:`hapticd.sweep.zmap.paper_sets`).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from hapticd.control.metrics import WallHitMetrics
from hapticd.control.wall_hit_figures import WallHitFigures

__all__ = ["classify", "classify_points", "CRITERIA", "FIGURES", "paper_figure", "paper_points",
           "PAPER_MIN_HZ", "PAPER_MAX_AMPLITUDE", "PAPER_MIN_SHARE", "PAPER_E_LEVEL"]

PAPER_MIN_HZ = 100.0  # Hz: "high frequency" (the device's bandwidth is 30 Hz), audible
PAPER_MAX_AMPLITUDE = 1e-4  # m: "small with respect to the range of motion" (0.15 m)
PAPER_MIN_SHARE = 0.5  # of the contact time: "sustained"
PAPER_E_LEVEL = 0.05  # E's change over the last quarter, of its size: "a constant value"

CRITERIA = {
    "fault": "a fault (safety limit) ends the run: unstable",
    "in_contact": "stable iff no contact exit and the envelope decays: "
                  "A2 < A1 (envelope_growth < 0), A = max |x - x_eq| in contact over the "
                  "first/second half of the run; A2 = A1 is at rest (stable) with no "
                  "oscillation about x_eq (oscillation_hz and sustained_hz empty), a "
                  "sustained oscillation (unstable) with one",
    "wall_hit": "stable iff the handle settles in contact within the run "
                "(settling_time defined, no sustained oscillation): a finite-time criterion",
    "paper": "column paper: the point looks like the paper's Figs. 6-7 for its PC "
             f"setting. PC off: no fault, no contact exit, a sustained oscillation of "
             f">= {PAPER_MIN_HZ:g} Hz, amplitude <= {PAPER_MAX_AMPLITUDE:g} m, over >= "
             f"{PAPER_MIN_SHARE:g} of the contact time. PC on: no fault, no contact exit, "
             f"no sustained oscillation, |E_drift| duration/4 < {PAPER_E_LEVEL:g} "
             "max(|E_final|, |E_min|)",
}

# The figures of each point, in the CSV's order (WallHitMetrics fields).
FIGURES = ("first_contact", "contact_exits", "settling_time", "E_final", "E_min",
           "E_drift", "peak_wall_force", "oscillation_hz", "envelope_growth",
           "amplitude_first", "amplitude_last", "sustained_hz", "sustained_amplitude",
           "sustained_counts", "sustained_share", "ticks")


def classify(protocol: str, metrics: WallHitMetrics, fault: str | None) -> tuple[bool, str]:
    """(stable, why) for a point's figures (:func:`classify_points` of one)."""
    stable, why = classify_points([protocol], WallHitFigures.of([metrics]), [fault])
    return stable[0], why[0]


def classify_points(protocols: Sequence[str], figs: WallHitFigures,
                    faults: Sequence[str | None]) -> tuple[list[bool], list[str]]:
    """(stable, why) of each point: its protocol kind, its figures, its fault."""
    v, m = figs.values, figs.measured
    fault = np.array([bool(f) for f in faults], bool)
    in_contact = np.array([p == "in_contact" for p in protocols], bool)
    a1, a2 = v["amplitude_first"], v["amplitude_last"]
    both = m["amplitude_first"] & m["amplitude_last"]
    no_oscillation = ~m["oscillation_hz"] & ~m["sustained_hz"]
    why = np.select(
        [fault,
         in_contact & (v["contact_exits"] != 0), in_contact & ~both,
         in_contact & (a2 < a1), in_contact & (a2 > a1),
         in_contact & no_oscillation, in_contact,  # A2 = A1: marginal, not growth
         ~m["first_contact"], m["settling_time"]],
        ["fault", "left the wall", "no contact", "envelope decays", "envelope grows",
         "at rest", "sustained oscillation", "no contact", "settled"],
        "not settled").tolist()
    return [w in _STABLE for w in why], why


_STABLE = frozenset(("envelope decays", "at rest", "settled"))


def paper_figure(metrics: WallHitMetrics, fault: str | None, pc: bool) -> tuple[bool, str]:
    """(matches, why): does this wall hit look like the paper's Fig. 6-7 with the PC
    ``pc``? (See the module's text; :func:`paper_points` of one.)"""
    ok, why = paper_points(WallHitFigures.of([metrics]), [fault], [pc])
    return ok[0], why[0]


def paper_points(figs: WallHitFigures, faults: Sequence[str | None], pcs: Sequence[bool],
                 ) -> tuple[list[bool], list[str]]:
    """(matches, why) of each wall-hit point against the paper's figure for its PC."""
    v, m = figs.values, figs.measured
    fault = np.array([bool(f) for f in faults], bool)
    pc = np.array(pcs, bool)
    off = ~pc
    hz, sustained = v["sustained_hz"], m["sustained_hz"]
    e_final, e_min = np.abs(v["E_final"]), np.abs(v["E_min"])
    size = np.where(e_min > e_final, e_min, e_final)  # max(|E_final|, |E_min|)
    with np.errstate(invalid="ignore"):
        levels = np.abs(v["E_drift"]) * v["duration"] / 4 < PAPER_E_LEVEL * size
    why = np.select(
        [fault, ~m["first_contact"], v["contact_exits"] != 0,
         off & ~sustained, off & (hz < PAPER_MIN_HZ),
         off & (v["sustained_amplitude"] > PAPER_MAX_AMPLITUDE),
         off & (v["sustained_share"] < PAPER_MIN_SHARE), off,
         sustained, ~m["E_drift"], ~levels],
        ["fault", "no contact", "bounces", "no sustained oscillation",
         "oscillation too slow", "oscillation too large", "oscillation too short",
         "small sustained oscillation", "sustained oscillation", "too short to tell E",
         "E drifts"],
        "no oscillation, E levels").tolist()
    return [w in _MATCH for w in why], why


_MATCH = frozenset(("small sustained oscillation", "no oscillation, E levels"))


def figures(metrics: WallHitMetrics) -> dict[str, Any]:
    return {name: getattr(metrics, name) for name in FIGURES}
