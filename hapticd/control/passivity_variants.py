"""ΔP-PC variants (``passivity.variant``), beside the paper's eq. 8-13 (:class:`DeltaPPC`).

``paper``: eq. 10 divides the last sample's measured energy ΔE(k) — the energy of the
*corrected* velocity v_m — by T f_e. Since v_m(k-1) already holds the correction before
it, in contact ``v_c(k) = Δx(k)/T - v_m(k-1)``: only ``v_m(k) + v_m(k-1)`` is held, a
component alternating at half the sample rate is free (pole at z = -1) and grows through
B_e and the plant until δv clips it.

``ve``: the same observer (eq. 8-9 on v_m, E and ΔE unchanged), but the correction is the
energy error of the *estimate* v_e over the last sample, eq. 8 with v_e in place of v_m::

    ΔE_e(k) = (x(k) - x(k-1)) f_c(k-1) - T f_e(k-1) v_e(k-1)
    v_c(k)  = clip(ΔE_e(k) / (T f_e(k-1)), ±δv) = clip(Δx(k)/T - v_e(k-1), ±δv)
    v_m(k)  = v_e(k) + v_c(k)

The derivation and what it guarantees are in docs/method/estimators.md (*PC variants*): the
PC has no state of its own (v_m is a finite combination of v_e and x: pole at z = 0,
no period-two mode), and the energy the block leaks per sample is T f_e times the
*change* of the estimator's one-sample error, so a steady estimator error leaks nothing
(eq. 10 halves it).
"""

from __future__ import annotations

from array import array

import numpy as np

from hapticd.control.arrays import shifted
from hapticd.control.passivity import DeltaPPC

__all__ = ["EstimateEnergyPC", "PC_VARIANTS", "make_pc"]


class EstimateEnergyPC(DeltaPPC):
    """The ΔP-PC with the correction from the energy error of v_e (variant ``ve``)."""

    def reset(self) -> None:
        super().reset()
        self._v_e = 0.0  # v_e of the last tick (0 before the first, like v_m)

    def velocity(self, x: float, v_e: float) -> float:
        """Observe the last sample's energy (eq. 8-9) and return v_m = v_e + v_c."""
        f_c = self._f_c
        f_e = self._f_e
        period = self.period
        dx = x - self._x_prev
        dE = dx * f_c - period * f_e * self._v_m  # eq. 8, the observer as in the paper
        self._x_prev = x
        self.dE = dE
        self.E += dE  # eq. 9
        if f_e != 0.0 and self.enabled:
            p_f = period * f_e
            v_c = (dx * f_c - p_f * self._v_e) / p_f  # eq. 8 with v_e for v_m, then eq. 10
            dv = self.dv
            if v_c > dv:  # eq. 13
                v_c = dv
                self.saturated = True
            elif v_c < -dv:
                v_c = -dv
                self.saturated = True
            else:
                self.saturated = False
        else:
            v_c = 0.0
            self.saturated = False
        self.v_c = v_c
        self._v_e = v_e
        v_m = v_e + v_c  # eq. 12
        self._v_m = v_m
        return v_m

    def batch(self, x, v_e, wall):
        """``len(x)`` ticks of ``velocity(x, v_e)``, the wall, ``force(f_e)``, bit for bit
        (:meth:`DeltaPPC.batch` with this variant's correction)."""
        blk = super().batch(x, v_e, wall)
        if len(blk.v_m):
            self._v_e = float(v_e[-1])
        return blk

    def _correction_energy(self, dx, f_before, p_f, dE, v_e):
        """Eq. 8 with v_e for v_m: the numerator of this variant's eq. 10."""
        return dx * f_before - p_f * shifted(np.asarray(v_e, np.float64), self._v_e)

    def _corrected_velocity(self, dx, v_e, d, wall):
        """v_m, tick by tick: velocity()'s operations in order, the wall closing the loop."""
        period, dv = self.period, self.dv
        k_e, b_e = wall.stiffness, wall.damping
        f_prev, ve_prev = self._f_e, self._v_e
        out = array("d")
        put = out.append
        for dx_k, ve_k, d_k in zip(memoryview(dx), memoryview(np.ascontiguousarray(v_e)),
                                   memoryview(d)):
            if f_prev != 0.0:
                p_f = period * f_prev
                v_c = (dx_k * f_prev - p_f * ve_prev) / p_f  # eq. 8 with v_e, eq. 10
                if v_c > dv:  # eq. 13
                    v_c = dv
                elif v_c < -dv:
                    v_c = -dv
            else:
                v_c = 0.0
            v_m = ve_k + v_c  # eq. 12
            ve_prev = ve_k
            f_prev = k_e * d_k + b_e * v_m if d_k > 0.0 else 0.0  # VirtualWall.force
            put(v_m)
        return np.frombuffer(out, np.float64)


PC_VARIANTS = {"paper": DeltaPPC, "ve": EstimateEnergyPC}


def make_pc(variant: str, period: float, dv: float, enabled: bool = True) -> DeltaPPC:
    """The ΔP-PC of ``passivity.variant``: ``paper`` (eq. 8-13) or ``ve``."""
    try:
        cls = PC_VARIANTS[variant]
    except KeyError:
        raise ValueError(f"unknown passivity variant {variant!r}; allowed: "
                         f"{', '.join(map(repr, PC_VARIANTS))}") from None
    return cls(period, dv, enabled)
