"""Figures of merit, measured batch by batch from the logged signals (numpy).

:class:`WallHitMeter` (the wall hit) and :class:`InteractiveMeter` (a person at the
handle) take batches of records while a run goes (or a whole log at once afterwards) and
keep only a few numbers, so a run of any length costs no memory.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

import math

import numpy as np

from hapticd.control.oscillation import ContactOscillation
from hapticd.control.record import CONTACT, FORCE_LIMITED, VC_SATURATED
from hapticd.control.wall_hit_figures import WallHitMetrics, wall_hit_figures

__all__ = ["WallHitMetrics", "WallHitMeter", "wall_hit_metrics", "InteractiveMetrics",
           "InteractiveMeter"]


class WallHitMeter:
    """Measure a wall hit of ``n_ticks`` ticks at ``period`` s.

    Settled means in contact and within ``settle_band`` of ``settle_position`` (the
    static equilibrium x_w + f_h/K_e) from some tick to the end of the run, and no
    sustained oscillation (to one ``count``, m: :mod:`hapticd.control.oscillation`);
    the settling time counts from the first contact to that tick.

    The oscillation, in contact: A1 and A2 are the largest |x - x_eq| over the first and
    the second half of the run; the envelope grows at ``ln(A2/A1) / (duration/2)`` (1/s;
    > 0: growing). Its frequency counts the crossings of x_eq, each a change of side by
    more than a quarter of ``settle_band`` (which ignores the chatter of quantisation and
    of a settled handle): ``(crossings - 1) / (2 × time from the first to the last)``.

    Two forms with one state: :meth:`update` takes a batch of records (numpy; offline
    runs, the logger, a log read back), :meth:`sample` one tick's signals (plain floats;
    the sweep's compiled loop calls it every tick). Fed the same ticks, in batches cut
    anywhere or one by one, they reach the same state bit for bit (tested), so the
    figures of a sweep point are those of ``hapticd run``. The state is plain numbers,
    so that numba can hold it as a record (``hapticd.sweep.jit``); NaN signals are
    skipped by the extremes. The ``_has_*`` flags say whether the value beside them is set.
    """

    def __init__(self, n_ticks: int, period: float, settle_position: float,
                 settle_band: float, count: float = 1e-6):
        self.period = float(period)
        self._osc = ContactOscillation(count, period)  # the sustained oscillation
        self.settle_position = float(settle_position)
        self.settle_band = float(settle_band)
        self.resolution = self.settle_band / 4  # m: a crossing goes beyond this
        self._half = int(n_ticks // 2)  # first tick of the second half
        self._quarter = int(max(n_ticks - n_ticks // 4 - 1, 0))  # drift window's first tick
        self.ticks = 0
        self._first_t = self._last_t = 0.0  # s: the first and last tick's (once ticks > 0)
        self._has_contact = False
        self._first_contact = 0.0  # s
        self._in_contact = False
        self._exits = 0
        self._has_bad = False
        self._last_bad_t = 0.0  # s: the last tick that was not settled
        self._last_ok = False
        self._has_q = False
        self._E_q = self._t_q = 0.0  # E and t at the drift window's first tick
        self._E_final = 0.0
        self._E_min = 0.0  # (0 if E never goes negative)
        self._f_peak = -math.inf
        self._amp_first = self._amp_last = 0.0  # A1, A2 (m)
        self._seen_first = self._seen_last = False  # contact in each half
        self._side = 0  # last side of x_eq seen beyond the resolution: -1, 0, 1
        self._crossings = 0
        self._t_cross_first = self._t_cross_last = 0.0  # s (once crossings > 0)
        self._vm_prev = 0.0  # v_m before the first tick, as the ΔP-PC starts
        self._alt_sq = 0.0  # Σ ((v_m(k) - v_m(k-1)) / 2)², summed in tick order
        self._pc_sum = 0.0  # Σ f_e v_c, in tick order (times T in result())

    def sample(self, tick: int, t_ns: int, x: float, E: float, f_e: float, flags: int,
               v_m: float, v_c: float) -> None:
        """Take one tick's signals (the per-sample form of :meth:`update`)."""
        t = t_ns * 1e-9
        contact = (flags & CONTACT) != 0
        if self.ticks == 0:
            self._first_t = t
        if contact and not self._has_contact:
            self._has_contact = True
            self._first_contact = t
        if self._in_contact and not contact:
            self._exits += 1
        self._in_contact = contact
        d = x - self.settle_position
        a = abs(d)
        ok = contact and a <= self.settle_band
        if not ok:
            self._has_bad = True
            self._last_bad_t = t
        self._last_ok = ok
        if not self._has_q and tick >= self._quarter:
            self._has_q = True
            self._E_q = E
            self._t_q = t
        self._E_final = E
        if E < self._E_min:
            self._E_min = E
        if f_e > self._f_peak:
            self._f_peak = f_e
        if contact:
            if tick < self._half:
                self._seen_first = True
                if a > self._amp_first:
                    self._amp_first = a
            else:
                self._seen_last = True
                if a > self._amp_last:
                    self._amp_last = a
            if a > self.resolution:
                side = 1 if d > 0.0 else -1
                if self._side != 0 and side != self._side:
                    if self._crossings == 0:
                        self._t_cross_first = t
                    self._t_cross_last = t
                    self._crossings += 1
                self._side = side
        self._osc.sample(t, x, contact)
        self._last_t = t
        alt = 0.5 * (v_m - self._vm_prev)
        self._alt_sq += alt * alt
        self._vm_prev = v_m
        self._pc_sum += f_e * v_c
        self.ticks += 1

    def update(self, records: Mapping[str, np.ndarray]) -> None:
        """Take the next batch (consecutive ticks; record array or dict of columns)."""
        t_ns = records["t_ns"]
        n = len(t_ns)
        if not n:
            return

        def t(i):  # s: the time of tick i of the batch (as t_ns * 1e-9 would have it)
            return float(t_ns[i] * 1e-9)

        contact = (records["flags"] & CONTACT) != 0
        if not self.ticks:
            self._first_t = t(0)
        if not self._has_contact and contact.any():
            self._has_contact = True
            self._first_contact = t(np.argmax(contact))
        exits = int(np.count_nonzero(contact[:-1] & ~contact[1:]))
        self._exits += exits + (self._in_contact and not contact[0])
        self._in_contact = bool(contact[-1])
        d = records["x"] - self.settle_position
        a = np.abs(d)
        ok = contact & (a <= self.settle_band)
        if not ok.all():
            self._has_bad = True
            self._last_bad_t = t(n - 1 - int(np.argmin(ok[::-1])))
        self._last_ok = bool(ok[-1])
        E = records["E"]
        ticks = records["tick"]
        if not self._has_q and ticks[-1] >= self._quarter:
            i = int(np.searchsorted(ticks, self._quarter))
            self._has_q = True
            self._E_q, self._t_q = float(E[i]), t(i)
        self._E_final = float(E[-1])
        self._E_min = _lowest(self._E_min, E)
        self._f_peak = _highest(self._f_peak, records["f_e"])
        self._oscillation(d, a, contact, ticks, t_ns)
        self._osc.update(t_ns, records["x"], contact)
        self._last_t = t(n - 1)
        self._diagnose(records)
        self.ticks += n

    def _oscillation(self, d: np.ndarray, a: np.ndarray, contact: np.ndarray,
                     ticks: np.ndarray, t_ns: np.ndarray) -> None:
        split = int(np.searchsorted(ticks, self._half))
        first, last = contact[:split], contact[split:]
        if first.any():
            self._seen_first = True
            self._amp_first = _highest(self._amp_first, a[:split][first])
        if last.any():
            self._seen_last = True
            self._amp_last = _highest(self._amp_last, a[split:][last])
        where = np.flatnonzero(contact & (a > self.resolution))  # in contact, beyond it
        if not len(where):
            return
        sides = d[where] > 0.0  # which side of x_eq
        change = np.flatnonzero(sides[1:] != sides[:-1]) + 1
        first = self._side != 0 and (self._side > 0) != sides[0]
        count = len(change) + first
        if count:
            i_first = where[0] if first else where[change[0]]
            i_last = where[change[-1]] if len(change) else where[0]
            if not self._crossings:
                self._t_cross_first = float(t_ns[i_first] * 1e-9)
            self._t_cross_last = float(t_ns[i_last] * 1e-9)
            self._crossings += int(count)
        self._side = 1 if sides[-1] else -1

    def _diagnose(self, records: Mapping[str, np.ndarray]) -> None:
        """The PC diagnostics' running sums: v_m's alternating part, the PC's energy."""
        v_m = records["v_m"]
        alt = 0.5 * np.diff(v_m, prepend=self._vm_prev)
        self._alt_sq = _sum_in_order(self._alt_sq, alt * alt)
        self._vm_prev = float(v_m[-1])
        self._pc_sum = _sum_in_order(self._pc_sum, records["f_e"] * records["v_c"])

    def result(self) -> WallHitMetrics:
        """The figures of the ticks taken so far (:func:`wall_hit_figures` of this state)."""
        return wall_hit_figures(self.state()).metrics(0)

    def state(self) -> dict[str, np.ndarray]:
        """This meter's attributes as 1-element columns (the sustained oscillation's
        under ``_osc``), as :func:`wall_hit_figures` takes many meters' states."""
        state: dict[str, Any] = {name: np.asarray([value]) for name, value in vars(self).items()
                                 if name != "_osc"}
        state["_osc"] = {name: np.asarray([value]) for name, value in vars(self._osc).items()}
        return state


def _sum_in_order(start: float, values: np.ndarray) -> float:
    """start + values[0] + values[1] + ..., left to right (np.add.accumulate sums in
    order), so the figure does not depend on how a run was cut into batches."""
    return float(np.add.accumulate(np.concatenate(([start], values)))[-1])


def _lowest(start: float, values: np.ndarray) -> float:
    """min(start, values) as ``if v < low: low = v`` takes it value by value: NaN skipped,
    the first of equal values kept (0.0 or -0.0)."""
    low = np.fmin.reduce(values)  # NaN only if every value is
    if not low < start:
        return start
    return float(values[np.argmax(values == low)])


def _highest(start: float, values: np.ndarray) -> float:
    """max(start, values), as :func:`_lowest` takes the min."""
    high = np.fmax.reduce(values)
    if not high > start:
        return start
    return float(values[np.argmax(values == high)])


def wall_hit_metrics(signals: Mapping[str, np.ndarray], period: float,
                     settle_position: float, settle_band: float,
                     count: float = 1e-6) -> WallHitMetrics:
    """Measure a whole log's signals at once."""
    meter = WallHitMeter(len(signals["t_ns"]), period, settle_position, settle_band, count)
    meter.update(signals)
    return meter.result()


@dataclass(frozen=True)
class InteractiveMetrics:
    """What a person at the handle met: how long and how hard they pressed into the wall,
    and whether the wall stayed passive while they did (E while in contact)."""

    ticks: int
    duration: float  # s of loop time covered
    contacts: int  # times the handle entered the wall
    contact_time: float  # s in contact, all contacts together
    peak_force: float  # N, largest |f_c| rendered
    peak_penetration: float  # m, deepest x - x_w (0 if never in contact)
    E_final: float  # J
    E_min: float  # J (0 if E never went negative)
    E_drift_contact: float  # J/s: the ΔE of the ticks in contact over the contact time;
    #                         < 0: the wall gave energy to the person (it felt active)
    pc_active: float  # share of the ticks in contact in which the PC corrected (v_c != 0)
    vc_saturated: int  # ticks in which |v_c| was clipped to δv
    force_limited: int  # ticks in which the rendered force was clipped to its limit

    def as_strings(self) -> dict[str, str]:
        return {k: repr(v) for k, v in asdict(self).items()}


class InteractiveMeter:
    """Measure an interactive session at ``period`` s with the wall at ``wall_position`` (m)."""

    def __init__(self, period: float, wall_position: float):
        self.period = float(period)
        self.wall_position = float(wall_position)
        self.ticks = 0
        self._first_t = self._last_t = None
        self._in_contact = False
        self._contacts = self._contact_ticks = self._pc_ticks = 0
        self._saturated = self._limited = 0
        self._dE_contact = 0.0
        self._E_final = self._E_min = 0.0
        self._f_peak = self._depth = 0.0

    def update(self, records: Mapping[str, np.ndarray]) -> None:
        """Take the next batch (consecutive ticks; record array or dict of columns)."""
        n = len(records["t_ns"])
        if not n:
            return
        t = records["t_ns"] * 1e-9
        flags = records["flags"]
        contact = (flags & CONTACT) != 0
        if self._first_t is None:
            self._first_t = float(t[0])
        prev = np.concatenate(([self._in_contact], contact[:-1]))
        self._contacts += int(np.count_nonzero(contact & ~prev))
        self._in_contact = bool(contact[-1])
        self._contact_ticks += int(np.count_nonzero(contact))
        self._pc_ticks += int(np.count_nonzero(contact & (records["v_c"] != 0.0)))
        self._saturated += int(np.count_nonzero(flags & VC_SATURATED))
        self._limited += int(np.count_nonzero(flags & FORCE_LIMITED))
        self._dE_contact += float(np.sum(records["dE"][contact]))
        E = records["E"]
        self._E_final = float(E[-1])
        self._E_min = min(self._E_min, float(E.min()))
        self._f_peak = max(self._f_peak, float(np.abs(records["f_c"]).max()))
        if contact.any():
            self._depth = max(self._depth,
                              float((records["x"][contact] - self.wall_position).max()))
        self._last_t = float(t[-1])
        self.ticks += n

    def result(self) -> InteractiveMetrics:
        contact_time = self._contact_ticks * self.period
        return InteractiveMetrics(
            ticks=self.ticks,
            duration=(self._last_t - self._first_t + self.period) if self.ticks else 0.0,
            contacts=self._contacts,
            contact_time=contact_time,
            peak_force=self._f_peak,
            peak_penetration=self._depth,
            E_final=self._E_final,
            E_min=self._E_min,
            E_drift_contact=self._dE_contact / contact_time if contact_time else 0.0,
            pc_active=self._pc_ticks / self._contact_ticks if self._contact_ticks else 0.0,
            vc_saturated=self._saturated,
            force_limited=self._limited,
        )
