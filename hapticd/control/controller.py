"""One tick of the paper's Fig. 2: encoder counts in, current command out.

    counts ─► x ─► estimator ─► v_e ─► ΔP-PC ─► v_m ─► wall ─► f_e ─► ΔP-PC ─► f_c
    current = (f_h - f_c) / force_per_amp          (f_h: the wall-hit protocol's push)

:class:`InteractiveController` is the same tick for a person at the handle (f_h = 0),
the wall's force ramped and limited before the ΔP-PC sees it. :func:`make_controller`
builds the one a config's ``protocol.kind`` needs.

Plain floats throughout; the values of the last tick stay readable as attributes for
the logger. Signs are stated in :mod:`hapticd`. :meth:`WallHitController.batch` is the same
for a block of ticks (arrays in, arrays out, bit for bit), from the boxes' batch forms.
"""

from __future__ import annotations

import math
from array import array

import numpy as np

from hapticd.control.estimators import Estimator, FiniteDifference, Levant
from hapticd.control.implicit import ImplicitLevant
from hapticd.control.linear import HighGainObserver, LowPassFDM
from hapticd.control.passivity_variants import make_pc
from hapticd.control.flags import CONTACT, FORCE_LIMITED, PC_ON, STOPPING, VC_SATURATED
from hapticd.control.protocol import make_protocol
from hapticd.control.params import ControlSettings
from hapticd.control.scene import make_environment

__all__ = ["WallHitController", "InteractiveController", "make_controller", "ESTIMATORS",
           "make_estimator"]

# estimator.kind -> class; each builds itself from the estimator section (from_section).
ESTIMATORS: dict[str, type] = {
    "levant": Levant,
    "fdm": FiniteDifference,
    "implicit": ImplicitLevant,
    "fdm_lowpass": LowPassFDM,
    "hgo": HighGainObserver,
}


def make_estimator(section, period: float) -> Estimator:
    """The estimator ``section.kind`` names, with its gains from ``section`` (an
    :class:`~hapticd.control.params.EstimatorSection`), at sample period ``period`` (s)."""
    try:
        cls = ESTIMATORS[section.kind]
    except KeyError:
        raise ValueError(f"unknown estimator {section.kind!r}; allowed: "
                         f"{', '.join(map(repr, ESTIMATORS))}") from None
    return cls.from_section(section, period)


class WallHitController:
    """Estimator + ΔP-PC + virtual wall + protocol (wall hit or in contact), as configured.

    ``pc`` overrides ``config.passivity.enabled``; the energy observer runs either way.
    ``protocol`` replaces the one ``config.protocol`` names (a bring-up's phases).
    """

    def __init__(self, config: ControlSettings, pc: bool | None = None, protocol=None):
        self.config = config
        period = config.period
        self.estimator = make_estimator(config.estimator, period)
        enabled = config.passivity.enabled if pc is None else bool(pc)
        self.pc = make_pc(config.passivity.variant, period, config.passivity.dv, enabled)
        # the wall hit, the in-contact test (preloaded on this wall) or a chirp (no wall)
        self.protocol = protocol if protocol is not None else \
            make_protocol(config.protocol, config.wall.stiffness)
        # the environment: the wall, or a scene whose first wall ahead the protocol placed
        self.wall, self._x_wall = make_environment(config, self.protocol.wall_position,
                                                   period)
        self._m_per_count = 1.0 / config.device.counts_per_m
        self._amp_per_newton = 1.0 / config.device.force_per_amp
        self._flags_pc = PC_ON if enabled else 0
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first tick."""
        self.estimator.reset()
        self.pc.reset()
        if hasattr(self.wall, "reset"):  # a scene's virtual mass back at rest
            self.wall.reset()
        self.x = self.v_e = self.v_m = self.f_e = self.f_c = self.f_h = 0.0
        self.current = 0.0
        self.flags = 0

    @property
    def pc_enabled(self) -> bool:
        return self.pc.enabled

    def stop(self, t: float) -> float:
        """A stop asked for at ``t`` (s): when the run ends (s); the ticks before that
        still run. The wall hit ends at once (``t``: no tick more)."""
        return t

    def step(self, counts: int, t: float) -> float:
        """Advance one tick with the encoder reading at time ``t`` (s); return amperes."""
        pc = self.pc
        x = counts * self._m_per_count
        v_e = self.estimator.update(x)  # eq. 3-5 (or FDM)
        v_m = pc.velocity(x, v_e)  # eq. 8-10, 12, 13
        f_e = self.wall.force(x, v_m)
        f_c = pc.force(f_e)  # eq. 11
        f_h = self.protocol.push(t, x, v_e)
        current = (f_h - f_c) * self._amp_per_newton
        flags = self._flags_pc
        if pc.saturated:
            flags |= VC_SATURATED
        if x > self._x_wall:
            flags |= CONTACT
        self.x = x
        self.v_e = v_e
        self.v_m = v_m
        self.f_e = f_e
        self.f_c = f_c
        self.f_h = f_h
        self.current = current
        self.flags = flags
        return current

    #: The record's signals that :meth:`batch` returns (the controller's part of a tick).
    SIGNALS = ("x", "v_e", "v_c", "v_m", "f_e", "f_c", "f_h", "current", "E", "dE", "flags")

    def batch(self, counts: np.ndarray, t: np.ndarray | None = None,
              f_h: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """``len(counts)`` calls of :meth:`step`, bit for bit, from and to this object's
        state: :data:`SIGNALS` as arrays. ``t`` (s) gives f_h from the protocol; or pass
        ``f_h`` (N) itself (a replay uses the recorded push). ``current`` is the request,
        before the safety layer; ``flags`` the controller's bits."""
        pc = self.pc
        x = np.asarray(counts, np.int64) * self._m_per_count
        v_e = self.estimator.batch(x)  # eq. 3-5 (or FDM)
        blk = pc.batch(x, v_e, self.wall)  # eq. 8-13 and the wall
        if f_h is None:
            if t is None:
                raise ValueError("WallHitController.batch needs t (s) or f_h (N)")
            f_h = self.protocol.batch(t)
        f_h = np.asarray(f_h, np.float64)
        current = (f_h - blk.f_e) * self._amp_per_newton
        flags = np.full(len(x), self._flags_pc, np.uint32)
        if pc.enabled:
            np.bitwise_or(flags, VC_SATURATED, out=flags, where=blk.saturated)
        np.bitwise_or(flags, CONTACT, out=flags, where=x > self._x_wall)
        if len(x):
            self.x, self.v_e, self.v_m = float(x[-1]), float(v_e[-1]), float(blk.v_m[-1])
            self.f_e = self.f_c = float(blk.f_e[-1])
            self.f_h, self.current, self.flags = float(f_h[-1]), float(current[-1]), \
                int(flags[-1])
        return {"x": x, "v_e": v_e, "v_c": blk.v_c, "v_m": blk.v_m, "f_e": blk.f_e,
                "f_c": blk.f_e, "f_h": f_h, "current": current, "E": blk.E, "dE": blk.dE,
                "flags": flags}


class InteractiveController(WallHitController):
    """The wall for a person at the handle: :class:`~hapticd.control.protocol.Interactive`.

    The same boxes as the wall hit, with what is rendered of the wall ``f_e = g(t) ·
    clip(wall(x, v_m), ±force_limit)``: the interactive force limit (N) and then the
    protocol's ramp ``g`` (so that the ramp-out takes the force felt down to 0) act on
    the wall's output *before* the ΔP-PC, so that f_c = f_e (eq. 11)
    holds for the force really rendered and the observer's E counts the work of that
    force (a ramp applied after the PC would make it count work no one felt). The
    FORCE_LIMITED flag marks the ticks clipped, STOPPING those from a stop on (which
    is how a replay finds when the ramp-out began). f_h = 0: the person supplies the push.
    """

    def __init__(self, config: ControlSettings, pc: bool | None = None,
                 force_limit: float = math.inf):
        if not force_limit > 0.0:
            raise ValueError(f"force_limit must be > 0 N, got {force_limit!r}")
        super().__init__(config, pc)
        self.force_limit = float(force_limit)

    def reset(self) -> None:
        super().reset()
        self.protocol.reset()
        self._flags_pc &= ~STOPPING
        self.t_stop = math.inf  # when the first stop was asked for (s)

    def stop(self, t: float) -> float:
        """Ramp the wall out from ``t`` s on; returns when it reaches 0 (s): the ticks
        before that still run."""
        self.t_stop = min(self.t_stop, t)
        self._flags_pc |= STOPPING
        return self.protocol.stop(t)

    def step(self, counts: int, t: float) -> float:
        """Advance one tick with the encoder reading at time ``t`` (s); return amperes."""
        pc = self.pc
        x = counts * self._m_per_count
        v_e = self.estimator.update(x)  # eq. 3-5 (or FDM)
        v_m = pc.velocity(x, v_e)  # eq. 8-10, 12, 13
        f_e = self.wall.force(x, v_m)
        flags = self._flags_pc
        limit = self.force_limit
        if f_e > limit:
            f_e = limit
            flags |= FORCE_LIMITED
        elif f_e < -limit:
            f_e = -limit
            flags |= FORCE_LIMITED
        f_e = self.protocol.gain(t) * f_e  # the wall as rendered
        f_c = pc.force(f_e)  # eq. 11
        current = (0.0 - f_c) * self._amp_per_newton  # f_h = 0
        if pc.saturated:
            flags |= VC_SATURATED
        if x > self._x_wall:
            flags |= CONTACT
        self.x = x
        self.v_e = v_e
        self.v_m = v_m
        self.f_e = f_e
        self.f_c = f_c
        self.f_h = 0.0
        self.current = current
        self.flags = flags
        return current

    def batch(self, counts: np.ndarray, t: np.ndarray | None = None,
              f_h: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """``len(counts)`` calls of :meth:`step` (:data:`SIGNALS` as arrays), with the
        stop as it stands: to replay a stopped session call :meth:`stop` with its time
        first (the ticks before it come out as they were, STOPPING from it on). ``t``
        (s) is needed: the ramp depends on it. Each tick's correction needs the last
        tick's rendered force, and the ramp and the limit sit inside that loop, so this
        runs :meth:`step` itself, tick by tick: nothing here is coded twice."""
        if t is None:
            raise ValueError("InteractiveController.batch needs t (s): the rendered "
                             "force ramps in and out with it")
        if f_h is not None and np.any(np.asarray(f_h) != 0.0):
            raise ValueError("an interactive session has f_h = 0; the person's push is "
                             "not in the log, only its effect on the handle")
        t = np.asarray(t, np.float64)
        pc, step = self.pc, self.step
        names = ("x", "v_e", "v_c", "v_m", "f_e", "current", "E", "dE")
        cols = {name: array("d") for name in names}
        flag = array("I")
        for k, tk in zip(np.asarray(counts, np.int64).tolist(), t.tolist()):
            current = step(k, tk)
            for name, value in zip(names, (self.x, self.v_e, pc.v_c, self.v_m, self.f_e,
                                           current, pc.E, pc.dE)):
                cols[name].append(value)
            flag.append(self.flags)
        out = {name: np.frombuffer(col, np.float64) if len(col) else np.zeros(0)
               for name, col in cols.items()}
        flags = np.frombuffer(flag, np.uint32) if len(flag) else np.zeros(0, np.uint32)
        flags = flags & np.uint32(~STOPPING & 0xFFFFFFFF)  # STOPPING from the stop on
        np.bitwise_or(flags, STOPPING, out=flags, where=t >= self.t_stop)
        if len(flags):
            self.flags = int(flags[-1])
        return {"x": out["x"], "v_e": out["v_e"], "v_c": out["v_c"], "v_m": out["v_m"],
                "f_e": out["f_e"], "f_c": out["f_e"], "f_h": np.zeros(len(flags)),
                "current": out["current"], "E": out["E"], "dE": out["dE"], "flags": flags}


def make_controller(config, pc: bool | None = None) -> WallHitController:
    """The controller of ``config``'s ``protocol.kind``; an interactive one is limited to
    ``config.safety.interactive_force_limit`` (N) and the device's force limit."""
    if config.protocol.kind == "interactive":
        device = config.device
        limit = min(config.safety.interactive_force_limit,
                    device.current_limit * device.force_per_amp)
        return InteractiveController(config, pc, limit)
    return WallHitController(config, pc)
