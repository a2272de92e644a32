"""Linear velocity estimators: finite differences through a low-pass, and a high-gain observer.

* :class:`LowPassFDM` — the common practice in haptics (Colgate & Brown 1994 studied its
  cut-off's effect on Z-width): the backward difference ``d(k) = (x(k) - x(k-1)) / T``
  through a first-order low-pass ``τ v̇ = d - v``, ``τ = 1 / (2π f_c)``, discretised exactly
  for ``d`` held over the sample (step-invariant)::

      v(k) = v(k-1) + a (d(k) - v(k-1)),   a = 1 - exp(-2π f_c T)

* :class:`HighGainObserver` — the linear Luenberger observer for the chain of two
  integrators that the paper (§2.1, its ref. [8]) compares with Levant's differentiator,
  in Khalil's high-gain form ``ż0 = z1 + (2/ε)(f - z0)``, ``ż1 = (1/ε²)(f - z0)``: both
  poles at ``-1/ε``. Discretised as a current-estimate observer (predict, then correct with
  the new sample), its two error poles placed at ``p = exp(-T/ε)``, the image of ``-1/ε``::

      ẑ0 = z0 + T z1,   e = f(k) - ẑ0
      z0 = ẑ0 + (1 - p²) e,   z1 = z1 + ((1 - p)² / T) e

  It tracks a ramp exactly; under a constant acceleration ``a`` its velocity lags by
  ``a (g1/g2 - 1/2) T`` (``g1 = 1 - p²``, ``g2 = (1 - p)²``), about ``2 ε a`` as in
  continuous time.

Both start from the first sample (velocity 0, observer position on the measurement).
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from hapticd.control.estimators import Estimator

__all__ = ["LowPassFDM", "HighGainObserver"]


def _floats(xs):
    """The samples as Python floats (numpy scalars are slow in a loop)."""
    return xs.tolist() if isinstance(xs, np.ndarray) else xs


class LowPassFDM(Estimator):
    """Backward difference through a first-order low-pass with cut-off ``cutoff_hz``."""

    kind = "fdm_lowpass"

    def __init__(self, cutoff_hz: float, period: float):
        if not cutoff_hz > 0.0:
            raise ValueError(f"cutoff must be > 0 Hz, got {cutoff_hz!r}")
        self.cutoff_hz = float(cutoff_hz)
        super().__init__(period)
        self._a = -math.expm1(-2.0 * math.pi * self.cutoff_hz * self.period)
        self._inv_T = 1.0 / self.period

    @classmethod
    def from_section(cls, section, period: float) -> "LowPassFDM":
        return cls(section.cutoff_hz, period)

    def reset(self) -> None:
        self._x_prev = math.nan
        self._v = 0.0

    def update(self, x: float) -> float:
        x_prev = self._x_prev
        self._x_prev = x
        if x_prev != x_prev:  # first sample (NaN): no difference yet
            return self._v
        v = self._v
        v = v + self._a * ((x - x_prev) * self._inv_T - v)  # FDM, then the low-pass
        self._v = v
        return v

    def batch(self, xs) -> np.ndarray:
        """``len(xs)`` update() calls: the same operations, in order."""
        x_prev, v, a, inv_T = self._x_prev, self._v, self._a, self._inv_T
        out = array("d")
        put = out.append
        for x in _floats(xs):
            if x_prev == x_prev:
                v = v + a * ((x - x_prev) * inv_T - v)
            x_prev = x
            put(v)
        self._x_prev, self._v = x_prev, v
        return np.frombuffer(out, np.float64)


class HighGainObserver(Estimator):
    """Khalil's linear high-gain observer, both poles at ``-1/epsilon`` (s)."""

    kind = "hgo"

    def __init__(self, epsilon: float, period: float):
        if not epsilon > 0.0:
            raise ValueError(f"epsilon must be > 0 s, got {epsilon!r}")
        self.epsilon = float(epsilon)
        super().__init__(period)
        p = math.exp(-self.period / self.epsilon)
        self._g1 = 1.0 - p * p
        self._g2T = (1.0 - p) * (1.0 - p) / self.period

    @classmethod
    def from_section(cls, section, period: float) -> "HighGainObserver":
        return cls(section.epsilon, period)

    def reset(self) -> None:
        self._z0 = math.nan
        self._z1 = 0.0

    @property
    def state(self) -> tuple:
        """(z0, z1): observer position and velocity after the last sample."""
        return self._z0, self._z1

    def update(self, f: float) -> float:
        z0 = self._z0
        if z0 != z0:  # first sample: start on the measurement (NaN check)
            z0 = f
        z1 = self._z1
        zp = z0 + self.period * z1  # predict
        e = f - zp
        self._z0 = zp + self._g1 * e  # correct
        z1 = z1 + self._g2T * e
        self._z1 = z1
        return z1

    def batch(self, xs) -> np.ndarray:
        """``len(xs)`` update() calls: the same operations, in order."""
        z0, z1, T, g1, g2T = self._z0, self._z1, self.period, self._g1, self._g2T
        out = array("d")
        put = out.append
        for f in _floats(xs):
            if z0 != z0:
                z0 = f
            zp = z0 + T * z1
            e = f - zp
            z0 = zp + g1 * e
            z1 = z1 + g2T * e
            put(z1)
        self._z0, self._z1 = z0, z1
        return np.frombuffer(out, np.float64)
