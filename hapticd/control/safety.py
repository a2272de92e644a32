"""The safety layer between the controller and the driver: always on, the sim included.

Every tick the loop passes the encoder reading, the controller's current request and the
tick's deadline through :meth:`Safety.limit`. It returns the current that may go to the
device — the request clipped to the device's ``current_limit`` (for an interactive
session, to ``interactive_force_limit`` if that is lower) — or, when a limit is
broken, latches a :class:`Fault` and raises :class:`SafetyFault`; the loop then puts the
driver in the safe state (zero current, amplifier disabled) in the same tick. The fault
stays latched, refusing every later tick, until :meth:`clear`.

Checks, in this order: e-stop, encoder jump (a change no handle can make in one tick),
workspace, velocity (from the change in counts, independent of the estimator under test).
A stalled loop is the real-time clock's overrun policy (``realtime:`` section), and a
stalled real-time process the daemon's watchdog (``daemon.watchdog``).

:meth:`Safety.batch` is :meth:`Safety.limit` over arrays of ticks (the same checks, the
same fault, the same state after); :meth:`Safety.clip` is its current clipping alone, for
an open-loop replay of recorded counts.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hapticd.control.arrays import clip
from hapticd.control.fault import Fault, FaultError
from hapticd.control.flags import CURRENT_SATURATED
# the safety: section is declared with the other sections (params imports no numpy, so a
# config is read without it); it is this layer's input, and importable from here too
from hapticd.control.params import Device, SafetySection

__all__ = ["Safety", "SafetySection", "Fault", "SafetyFault"]


class SafetyFault(FaultError):
    """Raised from the tick path when a limit is broken; carries the latched Fault."""


class Safety:
    """Limits applied to every command, whatever the controller asked for."""

    def __init__(self, device: Device, limits: SafetySection, rate_hz: float,
                 interactive: bool = False):
        self.device = device
        self.limits = limits
        self.current_limit = float(device.current_limit)
        if interactive:  # a person holds the handle: the lower of the two limits
            self.current_limit = min(self.current_limit,
                                     limits.interactive_force_limit * (1.0 / device.force_per_amp))
        cpm = device.counts_per_m
        self._m_per_count = 1.0 / cpm
        self._rate_hz = float(rate_hz)
        # Thresholds in counts and ns, so the tick compares integers.
        self._x_min = math.floor(limits.workspace_min * cpm)
        self._x_max = math.ceil(limits.workspace_max * cpm)
        self._jump = limits.max_jump * cpm
        self._dmax = limits.velocity_limit * cpm / rate_hz
        self._dfast = min(self._jump, self._dmax)  # one test covers both on the fast path
        self._period_ns = 1e9 / rate_hz
        self.flags = 0
        self.fault: Fault | None = None
        self._estop: str | None = None
        self._stop = False  # a fault is latched or an e-stop is pending
        self._prev = 0  # the encoder is zeroed where the handle rests at the start
        self._t_read = 0  # when the last reading was taken (ns of loop time)

    @classmethod
    def for_config(cls, config: Any) -> "Safety":
        """The safety layer of a :class:`hapticd.config.Config`: its device, limits, rate
        (and the interactive force limit for an interactive session)."""
        return cls(config.device, config.safety, config.loop.rate_hz,
                   config.protocol.kind == "interactive")

    def reset(self, counts: int = 0) -> None:
        """A new run starts from ``counts``; a latched fault stays latched."""
        self._prev = counts
        self._t_read = 0
        self.flags = 0

    def estop(self, why: str = "e-stop") -> None:
        """Trip on the next tick (from the command path, between ticks)."""
        self._estop = why
        self._stop = True

    def clear(self) -> Fault | None:
        """Unlatch the fault; returns the one that was latched."""
        fault, self.fault, self._estop, self._stop = self.fault, None, None, False
        return fault

    def latch(self, fault: Fault) -> Fault:
        """Latch a fault found outside the safety layer (a driver fault, an overrun, an
        e-stop while idle); the first fault latched stays until :meth:`clear`. A fault the
        safety layer latched itself is the same value and stays as it is."""
        if self.fault is None:
            self.fault = fault
        self._stop = True
        return self.fault

    def trip(self, reason: str, message: str, **values: Any) -> None:
        """Latch a fault found at the tick being limited and raise SafetyFault."""
        tick = round(self._t_read / self._period_ns)  # t_ns is tick × period
        self.fault = Fault(reason, message, tick, values, "SafetyFault")
        self._stop = True
        raise SafetyFault(self.fault)

    def limit(self, counts: int, current: float, t_ns: int = 0) -> float:
        """The command that may go to the device for this reading and request (A).

        ``t_ns`` is the tick's deadline: after skipped periods, the jump and velocity
        limits are judged over the periods since the last reading (as the driver's
        reading covers them; the sim plant is stepped deadline to deadline).
        """
        d = counts - self._prev
        self._prev = counts
        dt_ns = t_ns - self._t_read
        self._t_read = t_ns
        if self._stop or not self._x_min <= counts <= self._x_max or \
                not -self._dfast <= d <= self._dfast:
            self._explain(counts, d, dt_ns)
        limit = self.current_limit
        if current > limit:
            self.flags = CURRENT_SATURATED
            return limit
        if current < -limit:
            self.flags = CURRENT_SATURATED
            return -limit
        self.flags = 0
        return current

    def batch(self, counts, current, t_ns):
        """``len(counts)`` calls of :meth:`limit`: ``(currents, flags)`` as arrays.

        The ticks up to the first one that fails the fast-path test are done in numpy;
        that one goes through :meth:`limit` itself, which says what broke (and raises) or
        lets it pass; then the rest in numpy again."""
        counts = np.asarray(counts, np.int64)
        t_ns = np.asarray(t_ns, np.int64)
        current = np.asarray(current, np.float64)
        n = len(counts)
        outs, flags = [], []
        i = 0
        while True:
            c = counts[i:]
            if self._stop:
                k = i
            else:
                d = np.diff(c, prepend=self._prev)
                bad = (c < self._x_min) | (c > self._x_max) | (d < -self._dfast) | \
                    (d > self._dfast)
                k = i + int(np.argmax(bad)) if bad.any() else n
            out, flag = self.clip(current[i:k])
            outs.append(out)
            flags.append(flag)
            if k > i:
                self._prev, self._t_read = int(counts[k - 1]), int(t_ns[k - 1])
            if k == n:
                break
            outs.append(np.array([self.limit(int(counts[k]), float(current[k]),
                                             int(t_ns[k]))]))
            flags.append(np.array([self.flags], np.uint32))
            i = k + 1
        return np.concatenate(outs), np.concatenate(flags)

    def clip(self, current):
        """The current clipping of :meth:`limit` alone, over an array: ``(currents,
        flags)``; ``flags`` are CURRENT_SATURATED where the request was clipped."""
        limit = self.current_limit
        out, saturated = clip(np.asarray(current, np.float64), -limit, limit)
        flags = np.multiply(saturated, np.uint32(CURRENT_SATURATED), dtype=np.uint32)
        if len(out):
            self.flags = int(flags[-1])
        return out, flags

    def _explain(self, counts: int, d: int, dt_ns: int) -> None:
        """Off the fast path: say which limit broke, latch it, raise."""
        lim, m = self.limits, self._m_per_count
        x, dx = counts * m, d * m
        # The fast path allows one period's motion; after skipped periods the reading
        # covers more of them, and the handle may have moved that much more.
        periods = max(1.0, dt_ns / self._period_ns)
        if self.fault is not None:
            raise SafetyFault(self.fault)  # still latched: refuse every tick
        if self._estop is not None:
            self.trip("estop", f"e-stop: {self._estop}", x=x)
        if abs(d) > self._jump * periods:
            self.trip("encoder_jump", f"encoder jumped {dx * 1e3:+.3f} mm in one tick "
                      f"(limit {lim.max_jump * 1e3:g} mm)", x=x, jump=dx, counts=counts)
        if not self._x_min <= counts <= self._x_max:
            self.trip("workspace", f"position {x * 1e3:.3f} mm outside the workspace "
                      f"[{lim.workspace_min * 1e3:g}, {lim.workspace_max * 1e3:g}] mm", x=x)
        if abs(d) > self._dmax * periods:
            v = dx * self._rate_hz / periods
            self.trip("velocity", f"velocity {v:+.3f} m/s over the limit "
                      f"{lim.velocity_limit:g} m/s", x=x, v=v)
        # more than one period's worth, but not for the time the reading covers: no fault
