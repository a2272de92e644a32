"""Simulated plant: a mass-damper handle behind a current amplifier and an encoder.

    M ẍ = F - B ẋ,    F = force_per_amp · clip(i, ±max_current)

stepped with the exact zero-order-hold solution over each interval between reads (the
current is held constant over it, as a DAC holds it), then quantised to whole encoder
counts (``device.counts_per_m``). Each run (``enable()``) starts with the handle at rest
at x = 0 and loop time 0.

**Device model.** Each effect below is off by default; with all of them off the plant is
the ZOH above, bit for bit (``read``/``write`` are then the ideal ones, untouched):

* ``coulomb``, ``stiction``, ``stiction_band``: Coulomb friction F_c against the motion,
  and Karnopp's stiction band: below ``stiction_band`` (m/s) the handle sticks (v = 0)
  unless the motor pushes harder than F_s (``stiction``; at least F_c). Viscous friction
  is ``damping`` (B). The friction force is held over each interval, like the current.
* ``amp_bandwidth``: the current amplifier as a first-order lag of this -3 dB bandwidth,
  solved exactly with the mass-damper (:func:`hapticd.drivers.plant.amp_coefficients`).
* ``max_current``: amplifier saturation (acts only below ``device.current_limit``).
* ``delay``: the command reaches the amplifier this many whole samples late (DAQ
  read-to-write latency, transport delay).
* ``noise``, ``noise_seed``: Gaussian noise of this standard deviation (m) on the position
  read, before quantisation, the same for a seed every run (Box-Muller on L'Ecuyer's
  generator, :meth:`SimDriver._uniform`: the compiled sweep draws the same numbers).

Every effect is a method of this class in plain floats and ints, so that numba compiles
the device model as it compiles the ideal plant (:mod:`hapticd.sweep.jit`).

**A hand** (``hand_*``, off by default) holds the handle, for an interactive session
(``protocol.kind: interactive``) without a person, and for Z-width with a hand coupled
to the device: the hand's mass M_h and damping B_h move with the handle, and its spring
K_h pulls it towards the hand's set-point x_d (a person's intent)::

    (M + M_h) ẍ = F - (B + B_h) ẋ - K_h (x - x_d) + B_h ẋ_d

solved exactly over each interval with x_d held (:func:`hapticd.drivers.plant.hand_coefficients`).
The set-point script: x_d = 0 until ``hand_at`` s, then at ``hand_speed`` (m/s) to
``hand_target`` (m, towards the wall), there ``hand_hold`` s, and back to 0 at the same
speed. Typical hands (Hogan, Kuchenbecker): M_h 0.1-0.5 kg, B_h 1-10 N·s/m, K_h 100-1000 N/m.

``encoder_sign`` and ``output_sign`` (1 or -1, as the quanser and daqmx drivers have
them) wire the encoder or the motor backwards: a device for ``hapticd bringup`` to find.
For tests, the plant injects one fault per run (``inject``) at ``inject_at`` s:
``encoder_jump`` (the reading jumps by ``jump_size`` and stays off), ``read_error``
(``read`` raises DriverFault) or ``stall`` (``read`` blocks ``stall_time``: a hung bus).
"""

from __future__ import annotations

import dataclasses
import math
import time

from hapticd.drivers.base import Driver, DriverFault, spec
from hapticd.drivers.plant import amp_coefficients, hand_coefficients, zoh_coefficients

__all__ = ["SimDriver", "zoh_coefficients"]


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
        coulomb: float = spec(0.0, unit="N", ge=0.0, le=1000.0,
                              doc="Coulomb friction F_c against the motion; 0: none")
        stiction: float = spec(0.0, unit="N", ge=0.0, le=1000.0,
                               doc="static friction F_s: the push the handle resists at rest "
                                   "(taken as at least coulomb)")
        stiction_band: float = spec(1.0e-3, unit="m/s", gt=0.0, le=100.0,
                                    doc="Karnopp band: slower than this the handle sticks "
                                        "unless pushed harder than F_s")
        amp_bandwidth: float = spec(0.0, unit="Hz", ge=0.0, le=1.0e6,
                                    doc="current amplifier bandwidth (first order, -3 dB); "
                                        "0: ideal")
        delay: int = spec(0, unit="samples", ge=0, le=10000,
                          doc="transport delay of the current command (DAQ), whole samples")
        noise: float = spec(0.0, unit="m", ge=0.0, le=1.0,
                            doc="std of Gaussian noise on the position read; 0: none")
        noise_seed: int = spec(0, ge=0, le=2**32 - 1, doc="seed of the position noise (same every run)")
        hand_mass: float = spec(0.0, unit="kg", ge=0.0, le=100.0,
                                doc="hand: mass M_h moving with the handle; 0: none")
        hand_damping: float = spec(0.0, unit="N·s/m", ge=0.0, le=1.0e5,
                                   doc="hand: damping B_h of the arm; 0: none")
        hand_stiffness: float = spec(0.0, unit="N/m", ge=0.0, le=1.0e7,
                                     doc="hand: spring K_h towards the set-point; 0: none")
        hand_target: float = spec(0.004, unit="m", ge=-1.0, le=1.0,
                                  doc="hand: where the set-point goes (towards the wall)")
        hand_speed: float = spec(0.02, unit="m/s", gt=0.0, le=100.0,
                                 doc="hand: how fast the set-point moves there and back")
        hand_at: float = spec(0.2, unit="s", ge=0.0, le=604800.0,
                              doc="hand: when the set-point starts moving")
        hand_hold: float = spec(1.0, unit="s", ge=0.0, le=604800.0,
                                doc="hand: how long the set-point stays at hand_target")
        encoder_sign: int = spec(1, choices=(1, -1),
                                 doc="wiring: -1 counts the encoder the other way (a "
                                     "device to bring up)")
        output_sign: int = spec(1, choices=(1, -1),
                                doc="wiring: -1 turns the motor the other way (a device "
                                    "to bring up)")

    @property
    def hand_on(self) -> bool:
        """A hand holds the handle (any of hand_mass, hand_damping, hand_stiffness)."""
        p = self.params
        return bool(p.hand_mass or p.hand_damping or p.hand_stiffness)

    @property
    def model_on(self) -> bool:
        """Any device-model effect on (friction, amplifier lag, delay, noise, a hand)."""
        p = self.params
        return bool(p.coulomb or p.stiction or p.amp_bandwidth or p.delay or p.noise
                    or self.hand_on)

    def _open(self) -> None:
        p = self.params
        self._cpm = self.device.counts_per_m * p.encoder_sign  # a backwards encoder
        self._kf = self.device.force_per_amp * p.output_sign  # a motor wired backwards
        self._period_ns = round(1e9 / self.rate_hz)
        self._nominal = self._coefficients(self._period_ns)
        self.x = 0.0  # true position (m)
        self.v = 0.0  # true velocity (m/s)
        self.force = 0.0  # actuator force over the last interval (N)
        self.friction = 0.0  # friction force over the last interval (N), device model
        self._current = 0.0  # what the amplifier delivers now (A)
        self._enabled = False
        self._imax = p.max_current
        self._t_ns = 0
        self._offset = 0  # counts added to the reading (an injected encoder jump)
        self._let_go = False  # the hand let go (let_go()): the plant without it
        self._inject_ns = 1 << 62  # no fault to inject
        if self.model_on:  # the ideal read/write stay as they are when every effect is off
            self._open_model()
            self.read = self._read_model  # type: ignore[method-assign]
            self.write = self._write_model  # type: ignore[method-assign]

    def _open_model(self) -> None:
        p = self.params
        kf = self._kf
        self._late: dict[int, tuple[float, ...]] = {}  # hand: coefficients by step length
        self._hand = self.hand_on
        self._model = self._model_coefficients(self._period_ns)
        self._fc = p.coulomb
        friction = bool(p.coulomb or p.stiction)
        self._fs = max(p.stiction, p.coulomb) if friction else math.inf
        self._band = p.stiction_band if friction else math.inf  # no friction: f = 0 always
        # the motor force that static friction must hold: kf·i, or kf·u (ideal amplifier)
        self._w_i, self._w_u = (kf, 0.0) if p.amp_bandwidth else (0.0, kf)
        self._line = [0.0] * p.delay  # commands on their way to the amplifier
        self._noise = p.noise
        self._hand_at, self._hand_hold = p.hand_at, p.hand_hold
        self._hand_target = p.hand_target
        self._k_h, self._b_h = p.hand_stiffness, p.hand_damping
        self._hand_rise = abs(p.hand_target) / p.hand_speed  # s to reach the target
        self._hand_v = math.copysign(p.hand_speed, p.hand_target)
        self._xd = self._vd = 0.0  # the hand's set-point over this interval (m, m/s)
        self.hand_force = 0.0  # what the hand pushed with over the last interval (N)
        self._reset_model()

    def _reset_model(self) -> None:
        self._u = 0.0  # the command the amplifier sees now (A), after the delay
        self._i = 0.0  # the current it delivers (A)
        for k in range(len(self._line)):
            self._line[k] = 0.0
        self._k = 0
        # the generator's two states from the seed, mixed (splitmix64's finaliser) so
        # that neighbouring seeds give unrelated streams
        h = (self.params.noise_seed + 0x9E3779B97F4A7C15) % 2**64
        h = (h ^ (h >> 30)) * 0xBF58476D1CE4E5B9 % 2**64
        h = (h ^ (h >> 27)) * 0x94D049BB133111EB % 2**64
        h ^= h >> 31
        self._s1 = h % (_M1 - 1) + 1
        self._s2 = (h >> 32) % (_M2 - 1) + 1
        self._spare = 0.0  # Box-Muller's second number, for the next read
        self._has_spare = False
        self.hand_force = 0.0

    def _enable(self) -> None:
        """A new run: the handle at rest at x = 0, loop time 0, the fault armed again."""
        self.x = self.v = self.force = 0.0
        self._current = 0.0
        self._t_ns = 0
        self._offset = 0
        p = self.params
        self._inject_ns = round(p.inject_at * 1e9) if p.inject != "none" else 1 << 62
        if self.model_on:
            if self._let_go:  # a new run: the hand holds the handle again
                self._let_go = False
                self._hand = self.hand_on
                self._model = self._model_coefficients(self._period_ns)
            self._reset_model()
        self._enabled = True

    def let_go(self) -> None:
        """The hand lets go of the handle (``hapticd bringup`` asks the person to, once the
        encoder step is over): from the next read on, the plant without it. Called
        between ticks, never from the per-tick path; a new run (``enable``) grips again."""
        if self.hand_on and not self._let_go:
            self._let_go = True
            self._hand = False
            self.hand_force = 0.0
            self._model = self._model_coefficients(self._period_ns)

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
        kf = self._kf
        return a_vv, c_xv, c_xF * kf, c_vF * kf

    def _model_coefficients(self, dt_ns: int) -> tuple[float, ...]:
        p = self.params
        if self._hand:  # twelve: the hand's spring adds (c_xx, c_vx); False once let go
            late = self._late
            c = late.get(dt_ns)
            if c is None:  # a matrix exponential: computed once per step length
                if len(late) > 64:
                    late.clear()
                c = late[dt_ns] = hand_coefficients(
                    p.mass + p.hand_mass, p.damping + p.hand_damping, p.hand_stiffness,
                    self._kf, p.amp_bandwidth, dt_ns * 1e-9)
            return c
        return amp_coefficients(p.mass, p.damping, self._kf,
                                p.amp_bandwidth, dt_ns * 1e-9) + (0.0, 0.0)  # no spring

    def hand_setpoint(self, t: float) -> tuple[float, float]:
        """The hand's set-point x_d (m) and its velocity (m/s) at ``t`` s of the run."""
        self._hand_to(t)
        return self._xd, self._vd

    def _hand_to(self, t: float) -> None:
        """Move the hand's set-point (``_xd``, ``_vd``) to ``t`` s: the script."""
        s, rise, hold = t - self._hand_at, self._hand_rise, self._hand_hold
        if s <= 0.0 or s >= 2.0 * rise + hold:  # not yet, or let go
            self._xd = self._vd = 0.0
        elif s < rise:  # moving to the target
            self._xd, self._vd = self._hand_v * s, self._hand_v
        elif s < rise + hold:  # holding
            self._xd, self._vd = self._hand_target, 0.0
        else:  # going back
            self._xd = self._hand_target - self._hand_v * (s - rise - hold)
            self._vd = -self._hand_v

    def _close(self) -> None:
        vars(self).pop("read", None)  # the model's bound methods: no cycle left behind
        vars(self).pop("write", None)

    def _safe(self) -> None:
        self._enabled = False
        self._current = 0.0
        if hasattr(self, "_line"):  # the amplifier is off: nothing on its way to it counts
            self._u = self._i = 0.0
            for k in range(len(self._line)):
                self._line[k] = 0.0

    # -- the ideal plant (every effect off) --------------------------------------------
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

    # -- the device model (any effect on) ----------------------------------------------
    def _read_model(self, t_ns: int) -> int:
        if t_ns >= self._inject_ns:
            self._inject()
        dt_ns = t_ns - self._t_ns
        if dt_ns:
            coefficients = self._model if dt_ns == self._period_ns \
                else self._model_coefficients(dt_ns)  # a late or skipped tick
            hand = self._hand
            (a_vv, c_xv, c_xu, c_vu, c_xi, c_vi, a_ii, c_iu, c_xf, c_vf, c_xx,
             c_vx) = coefficients
            u = self._u
            i = self._i
            v = self.v
            xt = f_hand = 0.0  # (defined on every path: numba inlines this method)
            if hand:  # the hand's spring, and its damper's pull along the set-point
                self._hand_to(self._t_ns * 1e-9)  # the set-point, held over the interval
                xt = self.x - self._xd
                f_hand = self._b_h * self._vd
                self.hand_force = f_hand - self._k_h * xt - self._b_h * v
            band = self._band
            if v > band:  # sliding: Coulomb friction against the motion
                f = -self._fc
            elif v < -band:
                f = self._fc
            else:  # in the stiction band: held unless pushed harder than F_s
                push = self._w_i * i + self._w_u * u
                if hand:
                    push += f_hand - self._k_h * xt
                if push > self._fs:
                    f = -self._fc
                elif push < -self._fs:
                    f = self._fc
                elif band != math.inf:  # stuck: the handle holds still
                    f = v = c_xu = c_vu = c_xi = c_vi = 0.0
                    if hand:
                        c_xx = c_vx = f_hand = 0.0
                else:  # no friction at all
                    f = 0.0
            dx = c_xv * v + c_xu * u + c_xi * i + c_xf * f
            v_next = a_vv * v + c_vu * u + c_vi * i + c_vf * f
            if hand:
                dx += c_xx * xt + c_xf * f_hand
                v_next += c_vx * xt + c_vf * f_hand
            self.x += dx
            self.v = v_next
            self._i = a_ii * i + c_iu * u
            self.friction = f
            self._t_ns = t_ns
        x = self.x
        if self._noise:
            x += self._noise * self._normal()
        return math.floor(x * self._cpm + 0.5) + self._offset

    def _uniform(self) -> float:
        """A uniform number in (0, 1): L'Ecuyer's combined multiplicative generator
        (CACM 31(6), 1988; period ~2.3e18), in integers below 2^47, so that Python and
        numba step it alike."""
        s1 = 40014 * self._s1 % _M1
        s2 = 40692 * self._s2 % _M2
        self._s1, self._s2 = s1, s2
        z = s1 - s2
        if z < 1:  # (one return each way: numba inlines this method)
            return (z + _M1 - 1) / _M1
        return z / _M1

    def _normal(self) -> float:
        """A standard normal number: Box-Muller, two per pair of uniforms."""
        if self._has_spare:
            self._has_spare = False
            return self._spare
        r = math.sqrt(-2.0 * math.log(self._uniform()))
        phi = 2.0 * math.pi * self._uniform()
        self._spare = r * math.sin(phi)
        self._has_spare = True
        return r * math.cos(phi)

    def _write_model(self, current: float) -> None:
        _write_ideal(self, current)  # saturation and the disabled amplifier, as ever
        current = self._current
        line = self._line
        if len(line):  # the command leaves now and reaches the amplifier len(line) writes later
            k = self._k
            self._u = line[k]
            line[k] = current
            k += 1
            self._k = 0 if k == len(line) else k
        else:
            self._u = current


_write_ideal = SimDriver.write
_M1, _M2 = 2147483563, 2147483399  # the moduli of L'Ecuyer's two generators
