"""ΔP passivity observer and controller (ΔP-PC), eq. 8-13 of Chawda & O'Malley 2012.

The block sits between the velocity estimator and the virtual environment (Fig. 2). Each
tick is two calls, in this order::

    v_m = pc.velocity(x, v_e)   # observe the last sample's energy, correct the velocity
    f_e = wall(x, v_m)
    f_c = pc.force(f_e)         # pass the force on, remember it for the next tick

The observer runs whether or not the controller is ``enabled``, so a run with the PC off
still shows how much energy the estimator leaked. See :mod:`hapticd` for the signs.

The batch form runs those three calls for a block of ticks, the wall (or a scene,
:mod:`hapticd.control.scene`, tick by tick) included::

    blk = pc.batch(x, v_e, wall)   # arrays in: blk.v_m, blk.f_e, blk.E, ... out

With the PC on, the correction of each tick depends on the wall force of the last
(``v_m → f_e → ΔE → v_c → v_m``), so that loop runs tick by tick in plain Python; the rest
is numpy, element by element, with the same IEEE operations in the same order.
"""

from array import array
from typing import NamedTuple

import numpy as np

from hapticd.control.arrays import clip, shifted
from hapticd.control.wall import VirtualWall

__all__ = ["DeltaPPC", "PCBlock"]


class PCBlock(NamedTuple):
    """What :meth:`DeltaPPC.batch` computes, one element per tick."""

    v_c: np.ndarray  # velocity correction (m/s), eq. 10, 13
    v_m: np.ndarray  # corrected velocity (m/s), eq. 12
    f_e: np.ndarray  # wall force = f_c (N), eq. 11
    dE: np.ndarray  # energy of the last sample (J), eq. 8
    E: np.ndarray  # stored energy (J), eq. 9
    saturated: np.ndarray  # bool: |v_c| was clipped to dv


class DeltaPPC:
    """ΔP passivity controller with the velocity correction bounded by ``dv`` (m/s).

    After each :meth:`velocity` call the attributes ``E``, ``dE`` (J), ``v_c`` (m/s) and
    ``saturated`` (``|v_c|`` was clipped to ``dv``) describe the tick.
    """

    def __init__(self, period: float, dv: float, enabled: bool = True):
        if not period > 0.0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        if not dv >= 0.0:
            raise ValueError(f"dv must be >= 0 m/s, got {dv!r}")
        self.period = float(period)
        self.dv = float(dv)
        self.enabled = bool(enabled)
        self.reset()

    def reset(self) -> None:
        """E(0) = 0; the first sample sees f_c = f_e = 0 before it, so its ΔE is 0."""
        self.E = 0.0
        self.dE = 0.0
        self.v_c = 0.0
        self.saturated = False
        self._x_prev = 0.0
        self._f_c = 0.0
        self._f_e = 0.0
        self._v_m = 0.0

    def velocity(self, x: float, v_e: float) -> float:
        """Observe the energy of the last sample and return the corrected velocity v_m."""
        f_e = self._f_e
        period = self.period
        dE = (x - self._x_prev) * self._f_c - period * f_e * self._v_m  # eq. 8
        self._x_prev = x
        self.dE = dE
        self.E += dE  # eq. 9
        if f_e != 0.0 and self.enabled:
            v_c = dE / (period * f_e)  # eq. 10: v_c = ΔP / f_e, ΔP = ΔE / T_s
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
        v_m = v_e + v_c  # eq. 12: v_m(k+1) = v_e(k+1) + v_c(k)
        self._v_m = v_m
        return v_m

    def force(self, f_e: float) -> float:
        """Pass the environment force on to the device, f_c = f_e (eq. 11)."""
        self._f_e = f_e
        self._f_c = f_e
        return f_e

    def batch(self, x: np.ndarray, v_e: np.ndarray, wall: VirtualWall) -> PCBlock:
        """``len(x)`` ticks of ``velocity(x, v_e)``, ``f_e = wall.force(x, v_m)``,
        ``force(f_e)``, bit for bit, from and to this object's state."""
        x = np.asarray(x, np.float64)
        v_e = np.asarray(v_e, np.float64)
        if type(wall) is not VirtualWall:  # a scene: its force closes the loop
            return self._batch_by_ticks(x, v_e, wall)
        n = len(x)
        period, dv = self.period, self.dv
        f_prev, vm_prev = self._f_e, self._v_m  # f_c = f_e (eq. 11)
        with np.errstate(all="ignore"):
            dx = x - shifted(x, self._x_prev)
        if self.enabled and n:
            v_m = self._corrected_velocity(dx, v_e, x - wall.position, wall)
        else:
            v_m = v_e + 0.0  # v_c = 0.0 (eq. 12)
        f_e = wall.batch(x, v_m)
        f_before = shifted(f_e, f_prev)
        with np.errstate(all="ignore"):  # inf and NaN in, as velocity() takes them
            p_f = period * f_before
            dE = dx * f_before - p_f * shifted(v_m, vm_prev)  # eq. 8
            E = np.add.accumulate(np.concatenate(([self.E], dE)))[1:]  # eq. 9, in order
            if self.enabled:
                active = f_before != 0.0
                raw = self._correction_energy(dx, f_before, p_f, dE, v_e) \
                    / np.where(active, p_f, 1.0)  # eq. 10 (where f_e != 0)
                v_c, saturated = clip(raw, -dv, dv)  # eq. 13
                v_c = np.where(active, v_c, 0.0)
                saturated &= active
            else:
                saturated = np.zeros(n, bool)
                v_c = np.zeros(n)
        if n:
            self.E, self.dE, self.v_c = float(E[-1]), float(dE[-1]), float(v_c[-1])
            self.saturated = bool(saturated[-1])
            self._x_prev, self._v_m = float(x[-1]), float(v_m[-1])
            self._f_e = self._f_c = float(f_e[-1])
        return PCBlock(v_c, v_m, f_e, dE, E, saturated)

    def _batch_by_ticks(self, x: np.ndarray, v_e: np.ndarray, env) -> PCBlock:
        """:meth:`batch` for any environment (a scene, a virtual mass with its state):
        ``velocity``, ``env.force``, ``force`` tick by tick, nothing coded twice."""
        cols = [array("d") for _ in range(5)]
        sat = array("b")
        velocity, force, law = self.velocity, self.force, env.force
        put_c, put_m, put_f, put_d, put_e = (c.append for c in cols)
        for x_k, ve_k in zip(x.tolist(), v_e.tolist()):
            v_m = velocity(x_k, ve_k)
            put_f(force(law(x_k, v_m)))
            put_c(self.v_c)
            put_m(v_m)
            put_d(self.dE)
            put_e(self.E)
            sat.append(self.saturated)
        v_c, v_m, f_e, dE, E = (np.frombuffer(c, np.float64) if len(c) else np.zeros(0)
                                for c in cols)
        return PCBlock(v_c, v_m, f_e, dE, E, np.frombuffer(sat, np.bool_) if len(sat)
                       else np.zeros(0, bool))

    def _correction_energy(self, dx: np.ndarray, f_before: np.ndarray, p_f: np.ndarray,
                           dE: np.ndarray, v_e: np.ndarray) -> np.ndarray:
        """The energy eq. 10 divides by T f_e: the measured ΔE (a variant measures
        another; :mod:`hapticd.control.passivity_variants`)."""
        return dE

    def _corrected_velocity(self, dx: np.ndarray, v_e: np.ndarray, d: np.ndarray,
                            wall: VirtualWall) -> np.ndarray:
        """v_m, tick by tick: velocity()'s operations in order, with the wall's force law
        (VirtualWall.force) closing the loop, on floats in locals. ``dx = x - x_prev`` and
        ``d = x - x_wall``, which do not depend on the loop, come in from numpy."""
        period, dv = self.period, self.dv
        k_e, b_e = wall.stiffness, wall.damping
        f_prev, v_m = self._f_e, self._v_m
        out = array("d")
        put = out.append
        for dx_k, ve_k, d_k in zip(memoryview(dx), memoryview(np.ascontiguousarray(v_e)),
                                   memoryview(d)):  # floats, no lists
            if f_prev != 0.0:
                p_f = period * f_prev
                v_c = (dx_k * f_prev - p_f * v_m) / p_f  # eq. 8, 10
                if v_c > dv:  # eq. 13
                    v_c = dv
                elif v_c < -dv:
                    v_c = -dv
            else:
                v_c = 0.0
            v_m = ve_k + v_c  # eq. 12
            f_prev = k_e * d_k + b_e * v_m if d_k > 0.0 else 0.0  # VirtualWall.force
            put(v_m)
        return np.frombuffer(out, np.float64)
