"""Levant's 2-sliding differentiator discretised implicitly (backward Euler).

The continuous differentiator of eq. 3-5, ``ż = u1 - λ⌈z - f⌋^½``, ``u̇1 = -α sign(z - f)``,
stepped with the implicit Euler rule of Acary & Brogliato (2010): the set-valued
``sign`` and the ``|e|^½`` are taken at the *new* sample, ``σ = z(k) - f(k)``::

    u1(k) = u1(k-1) - T α ν,  ν ∈ Sign(σ)            (eq. 5, implicit)
    z(k)  = z(k-1) + T (u1(k) - λ ⌈σ⌋^½)             (eq. 3-4, implicit)

With ``b = f(k) - z(k-1) - T u1(k-1)`` (the sample minus the explicit prediction) this is
``σ + Tλ⌈σ⌋^½ + T²α ν = -b``, solved in closed form each sample:

* ``|b| <= T²α``: the *sliding set*, ``σ = 0``, ``ν = -b / (T²α)``; then ``z(k) = f(k)``
  and ``u1(k) = (f(k) - z(k-1)) / T``. No chattering: the discontinuous term is replaced
  by the multiplier that keeps ``σ`` exactly zero, whatever α and T.
* ``|b| > T²α``: ``ν = -sign b`` and ``r = |σ|^½`` is the positive root of
  ``r² + Tλ r + T²α - |b| = 0``.

Two outputs (``output``):

* ``"u1"`` (default): the state ``u1(k)``, taken as Seeber's (2024) *proper* implicit
  discretisation for this order: he computes the outputs as designed linear combinations
  of the states; for the first order there is no higher state to combine, and ``u1`` is
  already quasi-exact (docs/method/estimators.md: how this reading was reached). In the
  sliding set it is ``(f(k) - f(k-1)) / T`` exactly: error ``<= C T / 2`` for
  ``|f̈| <= C < α``.
* ``"u"``: the increment of the observer position, ``(z(k) - z(k-1)) / T =
  u1(k) - λ⌈σ⌋^½``: the output of the plain implicit Euler differentiator of Mojallizadeh,
  Brogliato & Acary (2021, "I-STD"). It equals ``u1`` in the sliding set and carries the
  ``λ|σ|^½`` term (the measurement noise, through a square root) outside it.
"""

from __future__ import annotations

from array import array
from math import sqrt

import numpy as np

from hapticd.control.estimators import Levant

__all__ = ["ImplicitLevant"]


class ImplicitLevant(Levant):
    """The implicit (backward-Euler) 2-sliding differentiator: :class:`Levant`'s gains,
    output choice, state and reset; its own update and batch form."""

    kind = "implicit"

    def __init__(self, alpha: float, lam: float, period: float, output: str = "u1"):
        super().__init__(alpha, lam, period, output)
        T = self.period
        self._tta = T * T * self.alpha  # half-width of the sliding set in b
        self._tl = T * self.lam
        self._tl2 = self._tl * self._tl

    def update(self, f: float) -> float:
        z = self._z
        if z != z:  # first sample: start on the measurement (NaN check)
            z = f
        u1 = self._u1
        T = self.period
        b = f - z - T * u1  # the sample minus the explicit prediction
        tta = self._tta
        if b > tta:  # σ < 0: r = |σ|^½ > 0 solves r² + Tλ r + T²α = b
            db = b - tta
            r = 2.0 * db / (self._tl + sqrt(self._tl2 + 4.0 * db))
            u1 = u1 + self._du1  # eq. 5, ν = -1
            u = u1 + self.lam * r  # eq. 4 at σ(k) = -r²
            z = f - r * r
        elif b < -tta:  # σ > 0
            db = -b - tta
            r = 2.0 * db / (self._tl + sqrt(self._tl2 + 4.0 * db))
            u1 = u1 - self._du1  # eq. 5, ν = +1
            u = u1 - self.lam * r  # eq. 4 at σ(k) = +r²
            z = f + r * r
        else:  # sliding set: σ(k) = 0, ν = -b / (T²α)
            u1 = u1 + b / T
            u = u1
            z = f
        self._z = z
        self._u1 = u1
        self._u = u
        return u if self._use_u else u1

    def batch(self, xs) -> np.ndarray:
        """``len(xs)`` update() calls: the same operations, in order, on floats in locals."""
        z, u1, u = self._z, self._u1, self._u
        T, lam, du1, tta = self.period, self.lam, self._du1, self._tta
        tl, tl2, use_u = self._tl, self._tl2, self._use_u
        out = array("d")
        put = out.append
        for f in (xs.tolist() if isinstance(xs, np.ndarray) else xs):
            if z != z:
                z = f
            b = f - z - T * u1
            if b > tta:
                db = b - tta
                r = 2.0 * db / (tl + sqrt(tl2 + 4.0 * db))
                u1 = u1 + du1
                u = u1 + lam * r
                z = f - r * r
            elif b < -tta:
                db = -b - tta
                r = 2.0 * db / (tl + sqrt(tl2 + 4.0 * db))
                u1 = u1 - du1
                u = u1 - lam * r
                z = f + r * r
            else:
                u1 = u1 + b / T
                u = u1
                z = f
            put(u if use_u else u1)
        self._z, self._u1, self._u = z, u1, u
        return np.frombuffer(out, np.float64)
