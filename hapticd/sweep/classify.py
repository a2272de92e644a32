"""Stable or not: the criteria of a Z-width map, per protocol, with the figures behind them.

* Any point that ends in a fault (the safety layer's velocity, workspace or encoder-jump
  limit) is **unstable**: the loop ran away until the device's limits stopped it.
* ``in_contact`` (the linear Z-width test): **stable** when the handle never leaves the
  wall and the envelope of its oscillation about x_eq decays: A2 < A1, the largest
  |x - x_eq| over the second half of the run smaller than over the first (envelope
  growth ln(A2/A1)/(duration/2) < 0). A slowly decaying point counts as stable, a slowly
  growing one as unstable, whatever the run's length.
* ``wall_hit`` (the paper's experiment): **stable** when the handle settles in contact
  within the run (in contact and within ``protocol.settle_band`` of x_eq from some tick to
  the end). This is a finite-time criterion: a point that would settle after the run, or
  a slow limit cycle inside the band, is counted by what happened within the run.
"""

from __future__ import annotations

from typing import Any

from hapticd.control.metrics import WallHitMetrics

__all__ = ["classify", "CRITERIA", "FIGURES"]

CRITERIA = {
    "fault": "a fault (safety limit) ends the run: unstable",
    "in_contact": "stable iff no contact exit and the envelope decays: "
                  "A2 < A1 (envelope_growth < 0), A = max |x - x_eq| in contact over the "
                  "first/second half of the run",
    "wall_hit": "stable iff the handle settles in contact within the run "
                "(settling_time defined): a finite-time criterion",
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
        g = metrics.envelope_growth
        if g is None:
            return False, "no contact"
        return (True, "envelope decays") if g < 0 else (False, "envelope grows")
    if metrics.first_contact is None:
        return False, "no contact"
    if metrics.settling_time is not None:
        return True, "settled"
    return False, "not settled"


def figures(metrics: WallHitMetrics) -> dict[str, Any]:
    return {name: getattr(metrics, name) for name in FIGURES}
