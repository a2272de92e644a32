"""Velocity estimators: Levant's differentiator (eq. 3-5) and finite differences.

Both take sampled positions and return a velocity, one call per sample, or one call per
block of samples::

    est = Levant(alpha=12.0, lam=5.0, period=1e-4)
    v = est.update(x)    # plain floats in and out, no allocation (the real-time loop)
    vs = est.batch(xs)   # an array in, an array out: the same as len(xs) update() calls

The first sample initialises the state from that measurement. ``reset()`` forgets it.
``batch`` continues from the state ``update`` (or an earlier ``batch``) left and leaves it
as the same number of ``update`` calls would, bit for bit, so blocks chain.
"""

import math
from array import array
from math import sqrt

import numpy as np

from hapticd.control.arrays import shifted

__all__ = ["Estimator", "Levant", "FiniteDifference"]


class Estimator:
    """One velocity estimate per position sample, at a fixed sample period (s)."""

    def __init__(self, period: float):
        if not period > 0.0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.period = float(period)
        self.reset()

    def reset(self) -> None:
        """Forget all state; the next sample initialises it again."""
        raise NotImplementedError

    def update(self, x: float) -> float:
        """The velocity estimate (m/s) after position sample ``x`` (m)."""
        raise NotImplementedError

    def batch(self, xs) -> np.ndarray:
        """The estimates after each of the samples ``xs`` (m): ``len(xs)`` update() calls."""
        raise NotImplementedError


class FiniteDifference(Estimator):
    """Backward difference ``(x(k) - x(k-1)) / T_s``: the passive baseline (FDM).

    Returns 0 for the first sample, which has no predecessor.
    """

    @classmethod
    def from_section(cls, section, period: float) -> "FiniteDifference":
        return cls(period)

    def reset(self) -> None:
        self._x_prev = math.nan

    def update(self, x: float) -> float:
        x_prev = self._x_prev
        self._x_prev = x
        if x_prev != x_prev:  # first sample (NaN)
            return 0.0
        return (x - x_prev) / self.period

    def batch(self, xs) -> np.ndarray:
        x = np.asarray(xs, np.float64)
        if not len(x):
            return np.empty(0)
        prev = shifted(x, self._x_prev)
        self._x_prev = float(x[-1])
        with np.errstate(all="ignore"):  # inf and NaN in, as update() takes them
            v = (x - prev) / self.period
            if not math.isfinite(float(np.add.reduce(prev))):  # a NaN (or inf) in prev
                v[prev != prev] = 0.0  # where it is NaN: a first sample
        return v


class Levant(Estimator):
    """Levant's 2-sliding robust exact differentiator, explicit sampled form.

    State: the observer position ``z`` (x of eq. 3) and ``u1`` (eq. 5). For each sample
    ``f(t_i)``, with ``e = z - f(t_i)`` held over the sample period ``τ``::

        u  = u1 - λ |e|^½ sign(e)        (eq. 4)
        z  += τ u                         (eq. 3, exact for u constant over τ)
        u1 += -τ α sign(e)                (eq. 5, exact for e held over τ)

    Both ``u`` and ``u1`` converge to ḟ when |f̈| ≤ C < α and λ satisfies eq. 6.
    ``output`` picks which one is returned as the velocity estimate:

    * ``"u1"`` (default): the integral state. It carries no ``λ|e|^½`` term, so it is
      smoother and lags more. With the paper's simulation gains (α = 12, λ = 5 at 10 kHz)
      this is the estimate that reproduces the paper's Fig. 4-5: a sustained bouncing
      wall hit with the PC off, settled with it on.
    * ``"u"``: eq. 4's output, with the instantaneous ``λ|e|^½`` correction. At the
      same gains it is damped enough that the wall hit settles without the PC too.

    The state is initialised from the first sample: ``z = f(t_0)``, ``u1 = 0``.
    """

    def __init__(self, alpha: float, lam: float, period: float, output: str = "u1"):
        if not alpha > 0.0:
            raise ValueError(f"alpha must be > 0 m/s², got {alpha!r}")
        if not lam > 0.0:
            raise ValueError(f"lambda must be > 0, got {lam!r}")
        if output not in ("u1", "u"):
            raise ValueError(f"output must be 'u1' or 'u', got {output!r}")
        self.alpha = float(alpha)
        self.lam = float(lam)
        self.output = output
        self._use_u = output == "u"
        super().__init__(period)
        self._du1 = self.period * self.alpha  # |change of u1| per sample, eq. 5

    @classmethod
    def from_section(cls, section, period: float) -> "Levant":
        return cls(section.alpha, section.lam, period, section.output)

    def reset(self) -> None:
        self._z = math.nan
        self._u1 = 0.0
        self._u = 0.0

    @property
    def state(self) -> tuple:
        """(z, u1, u) after the last sample: observer position, eq. 5 state, eq. 4 output."""
        return self._z, self._u1, self._u

    def update(self, f: float) -> float:
        z = self._z
        if z != z:  # first sample: start on the measurement (NaN check)
            z = f
        u1 = self._u1
        e = z - f
        if e > 0.0:
            u = u1 - self.lam * sqrt(e)  # eq. 4
            self._u1 = u1 - self._du1  # eq. 5
        elif e < 0.0:
            u = u1 + self.lam * sqrt(-e)  # eq. 4
            self._u1 = u1 + self._du1  # eq. 5
        else:
            u = u1  # sign(0) = 0
        self._z = z + self.period * u  # eq. 3
        self._u = u
        return u if self._use_u else u1

    def batch(self, xs) -> np.ndarray:
        # Sequential and nonlinear: update()'s operations, in order, on floats in locals.
        z, u1, u = self._z, self._u1, self._u
        lam, du1, period, use_u = self.lam, self._du1, self.period, self._use_u
        out = array("d")
        put = out.append
        for f in memoryview(np.ascontiguousarray(xs, np.float64)):  # floats, no list
            if z != z:  # first sample: start on the measurement (NaN check)
                z = f
            e = z - f
            if e > 0.0:
                u = u1 - lam * sqrt(e)  # eq. 4
                u1n = u1 - du1  # eq. 5
            elif e < 0.0:
                u = u1 + lam * sqrt(-e)  # eq. 4
                u1n = u1 + du1  # eq. 5
            else:
                u = u1n = u1  # sign(0) = 0
            z = z + period * u  # eq. 3
            put(u if use_u else u1)
            u1 = u1n
        self._z, self._u1, self._u = z, u1, u
        return np.frombuffer(out, np.float64)
