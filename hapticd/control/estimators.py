"""Velocity estimators: Levant's differentiator (eq. 3-5) and finite differences.

Both take sampled positions and return a velocity, one call per sample::

    est = Levant(alpha=12.0, lam=5.0, period=1e-4)
    v = est.update(x)   # plain floats in and out, no allocation

The first call initialises the state from that measurement. ``reset()`` forgets it.
"""

import math
from math import sqrt

__all__ = ["Estimator", "Levant", "FiniteDifference", "make_estimator"]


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


def make_estimator(kind: str, period: float, alpha: float = 0.0, lam: float = 0.0,
                   output: str = "u1") -> Estimator:
    """Build an estimator by its config name: ``"levant"`` or ``"fdm"``."""
    if kind == "levant":
        return Levant(alpha, lam, period, output)
    if kind == "fdm":
        return FiniteDifference(period)
    raise ValueError(f"unknown estimator {kind!r}; allowed: 'levant', 'fdm'")
