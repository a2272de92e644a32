"""ΔP passivity observer and controller (ΔP-PC), eq. 8-13 of Chawda & O'Malley 2012.

The block sits between the velocity estimator and the virtual environment (Fig. 2). Each
tick is two calls, in this order::

    v_m = pc.velocity(x, v_e)   # observe the last sample's energy, correct the velocity
    f_e = wall(x, v_m)
    f_c = pc.force(f_e)         # pass the force on, remember it for the next tick

The observer runs whether or not the controller is ``enabled``, so a run with the PC off
still shows how much energy the estimator leaked. See :mod:`hapticd` for the signs.
"""

__all__ = ["DeltaPPC"]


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
