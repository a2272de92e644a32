"""A sustained oscillation in contact, down to one encoder count.

The handle's turning points are found with a hysteresis of two counts: the position
turns when it comes back by at least two counts from its running extreme (1.5 counts, on
quantised readings, so that float rounding of ``n × count`` cannot hide a two-count
move). So the oscillation seen has a peak-to-peak of at least two counts, an amplitude of
at least one: a reading that toggles between two adjacent counts can be motion of far
less than a count about their boundary, and is not taken for one. Consecutive turning points form a *train*; a train breaks where a half period
(the time from one turning point to the next) leaves ``[m / GAP, GAP × m]``, ``m`` the
train's mean half period so far (the new train starts at the turning point before the
break), and when the handle leaves the wall. The oscillation is **sustained** when, at the
end of the run, the handle is in contact and the last train has at least ``MIN_TURNS``
turning points, the last no more than ``GAP × m`` before the last tick: it is still going.

Its figures: the frequency ``(turns - 1) / (2 × span)`` over the train's turning points,
the amplitude (half the mean swing between consecutive turning points, in m and in
counts) and the share of the run's contact time from the train's first turning point to
the end. A ±1-count oscillation is amplitude 1 count; position noise of a count or more
reads as an oscillation too (it is motion the encoder sees).

Two forms with one state, as :class:`~hapticd.control.metrics.WallHitMeter` (which holds
one): :meth:`sample` per tick (plain numbers; numba compiles it in the sweep's loop) and
:meth:`update` per batch. The state changes only at a contact tick whose reading differs
from the tick before (or that follows a tick out of contact) and at the first tick out of
contact, so :meth:`update` finds those ticks with numpy and takes them one by one through
the same code as :meth:`sample`: bit for bit the same state (tested).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import math

import numpy as np

__all__ = ["ContactOscillation", "SustainedOscillation", "sustained_figures", "MIN_TURNS",
           "GAP"]

MIN_TURNS = 8  # turning points (four cycles) before a train can count as sustained
GAP = 4.0  # a half period outside [m / GAP, GAP m] breaks the train (m: its mean so far)


@dataclass(frozen=True)
class SustainedOscillation:
    hz: float  # frequency
    amplitude: float  # m: half the mean swing between consecutive turning points
    counts: float  # the amplitude in encoder counts
    share: float  # of the run's contact time, from the train's first turning point to the end


class ContactOscillation:
    """Turning points of the position in contact, two ``count`` (m) of hysteresis, ticks
    of ``period`` s."""

    def __init__(self, count: float, period: float):
        self.count = float(count)
        self.period = float(period)
        self.threshold = 1.5 * self.count  # a move of at least two counts
        self._x_prev = math.nan  # the last tick's reading (NaN: none yet)
        self._c_prev = False  # the last tick was in contact
        self._contact_ticks = 0
        self._has_x = False  # a reading in this contact
        self._dir = 0  # +1 rising, -1 falling, 0 not yet moved by a count
        self._ext = self._ext_t = 0.0  # the running extreme since the last turn, its time
        self._turns = 0  # turning points of the current train
        self._train_t = 0.0  # s: its first turning point
        self._turn_t = self._turn_x = 0.0  # its last turning point
        self._swings = 0.0  # Σ |x_turn(k) - x_turn(k-1)| over the train, in order

    def sample(self, t: float, x: float, contact: bool) -> None:
        """Take one tick (the per-sample form of :meth:`update`)."""
        if contact:
            self._contact_ticks += 1
            if x != self._x_prev or not self._c_prev:
                self._reading(t, x)
        elif self._c_prev:
            self._left()
        self._x_prev = x
        self._c_prev = contact

    def update(self, t_ns: np.ndarray, x: np.ndarray, contact: np.ndarray) -> None:
        """Take a batch of consecutive ticks (times in ns, readings in m, contact)."""
        n = len(x)
        if not n:
            return
        prev_x = np.concatenate(([self._x_prev], x[:-1]))
        prev_c = np.concatenate(([self._c_prev], contact[:-1]))
        moved = x != prev_x
        for i in np.flatnonzero((contact & (moved | ~prev_c)) | (~contact & prev_c)):
            if contact[i]:
                self._reading(float(t_ns[i] * 1e-9), float(x[i]))
            else:
                self._left()
        self._contact_ticks += int(np.count_nonzero(contact))
        self._x_prev = float(x[-1])
        self._c_prev = bool(contact[-1])

    def _left(self) -> None:
        """The handle left the wall: the oscillation in contact breaks off."""
        self._has_x = False
        self._dir = 0
        self._turns = 0

    def _reading(self, t: float, x: float) -> None:
        if x != x:  # NaN
            return
        if not self._has_x:
            self._has_x = True
            self._ext, self._ext_t, self._dir = x, t, 0
            return
        d = x - self._ext
        if self._dir == 0:
            if d >= self.threshold:
                self._dir = 1
            elif -d >= self.threshold:
                self._dir = -1
            else:
                return
            self._ext, self._ext_t = x, t
        elif self._dir * d > 0.0:  # further the same way: a new extreme
            self._ext, self._ext_t = x, t
        elif -self._dir * d >= self.threshold:  # back by two counts: the extreme turned
            self._turned(self._ext_t, self._ext)
            self._dir = -self._dir
            self._ext, self._ext_t = x, t

    def _turned(self, t: float, x: float) -> None:
        if self._turns >= 2:
            mean = (self._turn_t - self._train_t) / (self._turns - 1)
            gap = t - self._turn_t
            if gap > GAP * mean or gap * GAP < mean:  # a new train, from the last turn
                self._turns = 1
                self._train_t = self._turn_t
                self._swings = 0.0
        if self._turns == 0:
            self._train_t = t
            self._swings = 0.0
        else:
            self._swings += abs(x - self._turn_x)
        self._turns += 1
        self._turn_t, self._turn_x = t, x

    def result(self, last_t: float) -> SustainedOscillation | None:
        """The sustained oscillation at a run's end (``last_t``: the last tick's time), or
        None (:func:`sustained_figures` of this one state)."""
        state = {name: np.asarray([value]) for name, value in vars(self).items()}
        present, figures = sustained_figures(state, np.asarray([float(last_t)]))
        if not present[0]:
            return None
        return SustainedOscillation(**{k: float(v[0]) for k, v in figures.items()})


def sustained_figures(state: Mapping[str, np.ndarray], last_t: np.ndarray,
                      ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The sustained oscillation at the end of many runs at once: ``state`` the
    :class:`ContactOscillation` states (a record array of them, or their attributes as
    columns), ``last_t`` each run's last tick (s). Returns where there is one, and its
    figures (hz, amplitude, counts, share: SustainedOscillation's; arbitrary where
    there is none). The batch form of :meth:`ContactOscillation.result`."""
    turns, turn_t, train_t = state["_turns"], state["_turn_t"], state["_train_t"]
    period, count = state["period"], state["count"]
    span = turn_t - train_t
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = span / (turns - 1)
        # in contact at the end, a train of MIN_TURNS, not stopped before the end
        present = state["_c_prev"] & (turns >= MIN_TURNS) & (span > 0.0) \
            & ~(last_t - turn_t > GAP * mean)
        amplitude = 0.5 * state["_swings"] / (turns - 1)
        share = (last_t + period - train_t) / (state["_contact_ticks"] * period)
        figures = {
            "hz": (turns - 1) / (2.0 * span),
            "amplitude": amplitude,
            "counts": np.where(count > 0.0, amplitude / count, math.inf),
            "share": np.where(1.0 < share, 1.0, share),  # min(share, 1.0)
        }
    return present, figures
