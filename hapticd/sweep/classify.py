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

from typing import Any

from hapticd.control.metrics import WallHitMetrics

__all__ = ["classify", "CRITERIA", "FIGURES", "paper_figure", "PAPER_MIN_HZ",
           "PAPER_MAX_AMPLITUDE", "PAPER_MIN_SHARE", "PAPER_E_LEVEL"]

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
    """(stable, why) for a point's figures."""
    if fault:
        return False, "fault"
    if protocol == "in_contact":
        if metrics.contact_exits:
            return False, "left the wall"
        a1, a2 = metrics.amplitude_first, metrics.amplitude_last
        if a1 is None or a2 is None:
            return False, "no contact"
        if a2 < a1:
            return True, "envelope decays"
        if a2 > a1:
            return False, "envelope grows"
        # A2 = A1 (growth 0, or both 0: no growth figure): marginal, not growth
        if metrics.oscillation_hz is None and metrics.sustained_hz is None:
            return True, "at rest"
        return False, "sustained oscillation"
    if metrics.first_contact is None:
        return False, "no contact"
    if metrics.settling_time is not None:
        return True, "settled"
    return False, "not settled"


def paper_figure(metrics: WallHitMetrics, fault: str | None, pc: bool) -> tuple[bool, str]:
    """(matches, why): does this wall hit look like the paper's Fig. 6-7 with the PC
    ``pc``? (See the module's text.)"""
    m = metrics
    if fault:
        return False, "fault"
    if m.first_contact is None:
        return False, "no contact"
    if m.contact_exits:
        return False, "bounces"
    hz = m.sustained_hz
    if not pc:
        if hz is None:
            return False, "no sustained oscillation"
        if hz < PAPER_MIN_HZ:
            return False, "oscillation too slow"
        if m.sustained_amplitude > PAPER_MAX_AMPLITUDE:
            return False, "oscillation too large"
        if m.sustained_share < PAPER_MIN_SHARE:
            return False, "oscillation too short"
        return True, "small sustained oscillation"
    if hz is not None:
        return False, "sustained oscillation"
    if m.E_drift is None:
        return False, "too short to tell E"
    size = max(abs(m.E_final), abs(m.E_min))
    if not abs(m.E_drift) * m.duration / 4 < PAPER_E_LEVEL * size:
        return False, "E drifts"
    return True, "no oscillation, E levels"


def figures(metrics: WallHitMetrics) -> dict[str, Any]:
    return {name: getattr(metrics, name) for name in FIGURES}
