"""Simulated plant: a mass-damper handle behind an ideal current amplifier and an encoder.

    M ẍ = F - B ẋ,    F = force_per_amp · clip(i, ±max_current)

stepped with the exact zero-order-hold solution over each interval between reads (the
current is held constant over it, as a DAC holds it), then quantised to whole encoder
counts. Each run (``enable()``) starts with the handle at rest at x = 0 and loop time 0.

For tests of what happens when things go wrong, the plant can inject one fault per run
(``inject``) at ``inject_at`` seconds: ``encoder_jump`` (the reading jumps by
``jump_size`` and stays off), ``read_error`` (``read`` raises DriverFault) or ``stall``
(``read`` blocks for ``stall_time``, as a hung bus would).
"""

from __future__ import annotations

import dataclasses
import math
import time

from hapticd.drivers.base import Driver, DriverFault, spec

__all__ = ["SimDriver", "zoh_coefficients"]


def zoh_coefficients(mass: float, damping: float, dt: float) -> tuple[float, float, float, float]:
    """Exact ZOH step of M ẍ = F - B ẋ over dt: returns (a_vv, c_xv, c_xF, c_vF) with

        x' = x + c_xv v + c_xF F,    v' = a_vv v + c_vF F.
    """
    a = damping / mass
    u = a * dt
    # x' - x - c_xv v = F dt²/M · g(u), g(u) = (u - 1 + e^{-u}) / u²; the series avoids
    # the cancellation of the closed form when u = B dt / M is small (it is ~5e-4 here).
    if u < 0.1:
        g, term, n = 0.0, 0.5, 2
        while abs(term) > 1e-18:
            g += term
            term *= -u / (n + 1)
            n += 1
    else:
        g = (u + math.expm1(-u)) / (u * u)
    if damping == 0.0:
        return 1.0, dt, dt * dt * g / mass, dt / mass
    c_xv = -math.expm1(-u) / a  # (1 - e^{-u}) / a
    return math.exp(-u), c_xv, dt * dt * g / mass, -math.expm1(-u) / damping


class SimDriver(Driver):
    """The plant of the paper's simulation (M = 0.1 kg, B = 0.5 N·s/m by default)."""

    kind = "sim"

    @dataclasses.dataclass(frozen=True)
    class Params:
        mass: float = spec(0.1, unit="kg", gt=0.0, le=1000.0, doc="moving mass M of the handle")
        damping: float = spec(0.5, unit="N·s/m", ge=0.0, le=1.0e5, doc="viscous friction B")
        max_current: float = spec(20.0, unit="A", gt=0.0, le=1000.0,
                                  doc="amplifier saturation: largest current it delivers")
        inject: str = spec("none", choices=("none", "encoder_jump", "read_error", "stall"),
                           doc="a fault to inject, for tests")
        inject_at: float = spec(0.1, unit="s", ge=0.0, le=604800.0, doc="when, from the start of the run")
        jump_size: float = spec(0.01, unit="m", ge=-10.0, le=10.0, doc="encoder_jump: how far the reading jumps")
        stall_time: float = spec(0.2, unit="s", gt=0.0, le=60.0, doc="stall: how long read() blocks")

    def _open(self) -> None:
        p = self.params
        self._cpm = self.device.counts_per_m
        self._period_ns = round(1e9 / self.rate_hz)
        self._nominal = self._coefficients(self._period_ns)
        self.x = 0.0  # true position (m)
        self.v = 0.0  # true velocity (m/s)
        self.force = 0.0  # actuator force over the last interval (N)
        self._current = 0.0  # what the amplifier delivers now (A)
        self._enabled = False
        self._imax = p.max_current
        self._t_ns = 0
        self._offset = 0  # counts added to the reading (an injected encoder jump)
        self._inject_ns = 1 << 62  # no fault to inject

    def _enable(self) -> None:
        """A new run: the handle at rest at x = 0, loop time 0, the fault armed again."""
        self.x = self.v = self.force = 0.0
        self._current = 0.0
        self._t_ns = 0
        self._offset = 0
        p = self.params
        self._inject_ns = round(p.inject_at * 1e9) if p.inject != "none" else 1 << 62
        self._enabled = True

    def _inject(self) -> None:
        """Off the fast path: the configured fault, once per run."""
        p = self.params
        self._inject_ns = 1 << 62
        if p.inject == "encoder_jump":
            self._offset = round(p.jump_size * self._cpm)
        elif p.inject == "read_error":
            raise DriverFault(f"sim driver: encoder read failed (injected at {p.inject_at:g} s)")
        elif p.inject == "stall":
            time.sleep(p.stall_time)

    def _coefficients(self, dt_ns: int) -> tuple[float, float, float, float]:
        """ZOH coefficients over dt_ns, with F in amperes folded in (force_per_amp)."""
        p = self.params
        a_vv, c_xv, c_xF, c_vF = zoh_coefficients(p.mass, p.damping, dt_ns * 1e-9)
        kf = self.device.force_per_amp
        return a_vv, c_xv, c_xF * kf, c_vF * kf

    def _safe(self) -> None:
        self._enabled = False
        self._current = 0.0

    def read(self, t_ns: int) -> int:
        if t_ns >= self._inject_ns:
            self._inject()
        dt_ns = t_ns - self._t_ns
        if dt_ns == self._period_ns:
            a_vv, c_xv, c_xi, c_vi = self._nominal
        elif dt_ns:  # a late or skipped tick: the handle kept moving meanwhile
            a_vv, c_xv, c_xi, c_vi = self._coefficients(dt_ns)
        else:
            return math.floor(self.x * self._cpm + 0.5) + self._offset
        i = self._current
        v = self.v
        x = self.x + c_xv * v + c_xi * i
        self.v = a_vv * v + c_vi * i
        self.x = x
        self._t_ns = t_ns
        return math.floor(x * self._cpm + 0.5) + self._offset

    def write(self, current: float) -> None:
        imax = self._imax
        if not self._enabled:  # amplifier off: no current whatever is asked
            current = 0.0
        elif current > imax:
            current = imax
        elif current < -imax:
            current = -imax
        self._current = current
