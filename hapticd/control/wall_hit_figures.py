"""A wall hit's figures (:class:`WallHitMetrics`) from the state its meter reached, for
one run or many at once.

:func:`wall_hit_figures` takes the states of many :class:`~hapticd.control.metrics.WallHitMeter`
at once — a record array of them (the sweep's rows, :mod:`hapticd.sweep.jit`), or one
meter's attributes as columns — and computes every figure with numpy, column by column:
:class:`WallHitFigures`. ``WallHitMeter.result()`` is that function on its own state, so
a sweep point's figures and ``hapticd run``'s are the same operations on the same
numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping, Sequence

import math

import numpy as np

from hapticd.control.oscillation import sustained_figures

__all__ = ["WallHitMetrics", "WallHitFigures", "wall_hit_figures", "OPTIONAL"]


@dataclass(frozen=True)
class WallHitMetrics:
    ticks: int
    duration: float  # s of loop time covered
    first_contact: float | None  # s since start; None: the handle never reached the wall
    contact_exits: int  # times the handle left the wall after touching it (bounces)
    settling_time: float | None  # s after first contact; None: not settled by the end
    E_final: float  # J
    E_min: float  # J (0 if E never went negative)
    E_drift: float | None  # J/s over the last quarter of the run: ~0 once E has levelled
    #                        off; None: the run stopped before its last quarter
    peak_wall_force: float  # N, largest f_e
    # The oscillation about the equilibrium x_eq = x_w + f_h/K_e, while in contact:
    oscillation_hz: float | None = None  # from the crossings of x_eq; None: < 3 crossings
    envelope_growth: float | None = None  # 1/s: ln(A2/A1) / (duration/2); None: no contact
    amplitude_first: float | None = None  # m: A1, largest |x - x_eq| in contact, first
    #                  half; None: not in contact then, or no finite x_eq (K_e = 0)
    amplitude_last: float | None = None  # m: A2, the same over the second half; None also
    #                  when the run stopped before its second half
    # RMS of v_m's component alternating at half the sample rate, (v_m(k) - v_m(k-1)) / 2
    # with v_m(-1) = 0: the ΔP-PC's period-two mode shows here (m/s)
    vm_alt_rms: float = 0.0
    # Σ T f_e v_c: the energy the PC's correction itself took out of E, i.e. made the
    # wall inject (J; > 0: the PC injected energy, < 0: it dissipated)
    pc_injected: float = 0.0
    sustained_hz: float | None = None  # in contact, to one count (control.oscillation)
    sustained_amplitude: float | None = None  # m
    sustained_counts: float | None = None  # the amplitude in encoder counts
    sustained_share: float | None = None  # of the contact time it lasts

    def as_strings(self) -> dict[str, str]:
        return {k: ("" if v is None else repr(v)) for k, v in asdict(self).items()}


NAMES = tuple(f.name for f in fields(WallHitMetrics))
# the figures that may be unmeasured (None)
OPTIONAL = ("first_contact", "settling_time", "E_drift", "oscillation_hz", "envelope_growth",
            "amplitude_first", "amplitude_last", "sustained_hz", "sustained_amplitude",
            "sustained_counts", "sustained_share")
_INTS = ("ticks", "contact_exits")


class WallHitFigures:
    """The WallHitMetrics of many runs as columns: ``values[name]`` an array per figure,
    ``measured[name]`` where an :data:`OPTIONAL` one is set (None elsewhere)."""

    def __init__(self, values: dict[str, np.ndarray], measured: dict[str, np.ndarray]):
        self.values, self.measured = values, measured

    def __len__(self) -> int:
        return len(self.values["ticks"])

    def column(self, name: str) -> list[Any]:
        """A figure's values as Python numbers, None where not measured."""
        out = self.values[name].tolist()
        if name in self.measured:
            for i in np.flatnonzero(~self.measured[name]).tolist():
                out[i] = None
        return out

    def metrics(self, i: int) -> WallHitMetrics:
        """Run ``i``'s figures."""
        return WallHitMetrics(**{
            name: None if name in self.measured and not self.measured[name][i]
            else self.values[name][i].item() for name in NAMES})

    @classmethod
    def of(cls, metrics: Sequence[WallHitMetrics]) -> WallHitFigures:
        """The columns of runs measured one by one."""
        values, measured = {}, {}
        for name in NAMES:
            column = [getattr(m, name) for m in metrics]
            if name in OPTIONAL:
                measured[name] = np.array([v is not None for v in column], bool)
                column = [0.0 if v is None else v for v in column]
            values[name] = np.array(column, np.int64 if name in _INTS else np.float64)
        return cls(values, measured)

    @classmethod
    def scatter(cls, parts: Sequence[tuple[Sequence[int], WallHitFigures]], n: int,
                ) -> WallHitFigures:
        """``n`` runs' columns from parts of them (the runs' indices, their figures)."""
        values = {name: np.zeros(n, np.int64 if name in _INTS else np.float64)
                  for name in NAMES}
        measured = {name: np.zeros(n, bool) for name in OPTIONAL}
        for indices, part in parts:
            at = np.asarray(indices, np.int64)
            for name in NAMES:
                values[name][at] = part.values[name]
            for name in OPTIONAL:
                measured[name][at] = part.measured[name]
        return cls(values, measured)

    def put(self, i: int, metrics: WallHitMetrics) -> None:
        """Run ``i``'s figures replaced by ``metrics``."""
        for name in NAMES:
            value = getattr(metrics, name)
            if name in self.measured:
                self.measured[name][i] = value is not None
            self.values[name][i] = 0.0 if value is None else value


def wall_hit_figures(state: Mapping[str, Any]) -> WallHitFigures:
    """The figures of many wall hits from their meters' states (WallHitMeter's
    attributes by name, ``_osc`` nested, each a column: a record array of meters, or
    one meter's attributes as 1-element arrays): the batch form of
    ``WallHitMeter.result()``, the same operations in the same order, per column."""
    s = state
    ticks, period = s["ticks"], s["period"]
    first_t, last_t = s["_first_t"], s["_last_t"]
    ran = ticks > 0
    has_contact = s["_has_contact"] & ran
    first_contact = s["_first_contact"]
    osc, sustained = sustained_figures(s["_osc"], last_t)
    osc &= ran
    # settled: in contact and in the band from some tick to the end, not oscillating
    since = np.where(s["_has_bad"], s["_last_bad_t"] + period, first_t)
    settling = since - first_contact
    with np.errstate(divide="ignore", invalid="ignore"):
        span = last_t - s["_t_q"]  # the drift over the last quarter (once it began)
        drift = np.where(span > 0, (s["_E_final"] - s["_E_q"]) / span, 0.0)
        duration = np.where(ran, last_t - first_t + period, 0.0)
        # A1, A2: not measured where that half was not in contact, or the run stopped
        # before it; no finite x_eq, as with K_e = 0
        a1, a2 = s["_amp_first"], s["_amp_last"]
        has_a1 = s["_seen_first"] & (a1 < math.inf) & ran
        has_a2 = s["_seen_last"] & (a2 < math.inf) & ran
        growth = np.where(a2 > 0.0, np.log(a2 / a1) / (duration / 2), -math.inf)
        crossings, t0, t1 = s["_crossings"], s["_t_cross_first"], s["_t_cross_last"]
        hz = (crossings - 1) / (2.0 * (t1 - t0))
        f_peak = s["_f_peak"]
        values = {
            "ticks": ticks, "duration": duration, "first_contact": first_contact,
            "contact_exits": np.where(ran, s["_exits"], 0),
            "settling_time": np.where(0.0 > settling, 0.0, settling),  # max(settling, 0.0)
            "E_final": np.where(ran, s["_E_final"], 0.0),
            "E_min": np.where(ran, s["_E_min"], 0.0), "E_drift": drift,
            "peak_wall_force": np.where(ran & ~(0.0 > f_peak), f_peak, 0.0),
            "oscillation_hz": hz, "envelope_growth": growth,
            "amplitude_first": a1, "amplitude_last": a2,
            "vm_alt_rms": np.where(ran, np.sqrt(s["_alt_sq"] / ticks), 0.0),
            "pc_injected": np.where(ran, period * s["_pc_sum"], 0.0),
            **{f"sustained_{k}": v for k, v in sustained.items()},
        }
    measured = {
        "first_contact": has_contact,
        "settling_time": has_contact & s["_last_ok"] & ~osc,
        "E_drift": s["_has_q"] & ran,
        "oscillation_hz": (crossings >= 3) & (t1 > t0) & ran,
        "envelope_growth": has_a1 & has_a2 & (a1 > 0.0),
        "amplitude_first": has_a1, "amplitude_last": has_a2,
        **{f"sustained_{k}": osc for k in sustained},
    }
    return WallHitFigures({k: np.array(v) for k, v in values.items()}, measured)
