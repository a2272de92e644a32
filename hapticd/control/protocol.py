"""Protocols: the force f_h that stands in for the human operator.

``push(t, x, v)`` gives f_h (N, towards the wall) at ``t`` s into the run, measured
position ``x`` (m) and estimated velocity ``v`` (m/s); ``wall_position`` is where the
virtual wall goes (inf: no wall). :func:`make_protocol` builds the one a config names:

* ``wall_hit`` (:class:`ConstantForce`): the paper's experiment. The handle starts at rest
  ``start_distance`` in front of the wall and is pushed into it.
* ``in_contact`` (:class:`InContact`): the linear Z-width test. The handle starts in
  contact, at rest at its preloaded equilibrium ``f_h / K_e`` into the wall, and gets a
  small velocity kick (an impulse ``kick`` N·s spread over ``kick_time``), small enough
  that it never leaves the wall: what follows is the in-contact loop's own oscillation,
  decaying (stable) or growing (unstable).
* ``chirp`` (:class:`Chirp`): a sine sweep on a centring spring, to identify the device.
"""

import math

__all__ = ["ConstantForce", "InContact", "Chirp", "Interactive", "make_protocol",
           "protocol_problems", "settle_position"]


class ConstantForce:
    """Constant push ``force`` (N, towards the wall), optionally ramped up over ``ramp`` s.

    ``force_at(t)`` gives f_h for t in seconds since the start of the run. The handle starts at rest at
    ``x = 0`` and the wall is placed ``start_distance`` (m) ahead of it.
    """

    def __init__(self, force: float, start_distance: float, ramp: float = 0.0):
        if not ramp >= 0.0:
            raise ValueError(f"ramp must be >= 0 s, got {ramp!r}")
        self.force = float(force)
        self.ramp = float(ramp)
        self.start_distance = float(start_distance)

    @property
    def wall_position(self) -> float:
        """Where the wall goes, in the run's coordinates (m)."""
        return self.start_distance

    def force_at(self, t: float) -> float:
        """f_h (N) at ``t`` s after the start."""
        if t < self.ramp:
            return self.force * t / self.ramp
        return self.force

    def push(self, t: float, x: float, v: float) -> float:
        """f_h (N): the constant push, whatever the handle does."""
        if t < self.ramp:
            return self.force * t / self.ramp
        return self.force


    def batch(self, t):
        """f_h (N) for an array of ``t`` (s): force_at() element by element."""
        import numpy as np  # here, not at the top: light commands import this module
        t = np.asarray(t, np.float64)
        if not self.ramp > 0.0:  # t < 0 never ramps (force_at would divide by 0)
            return np.full(len(t), self.force)
        return np.where(t < self.ramp, self.force * t / self.ramp, self.force)


class InContact:
    """Constant push ``force`` (N) on a handle that starts in contact, at rest at the
    preloaded equilibrium: the wall at ``x_w = -force / stiffness``, so that x = 0 is
    ``force / stiffness`` deep. For ``t < kick_time`` the push adds ``kick / kick_time``
    (N), an impulse of ``kick`` N·s: a velocity kick of about kick / M.
    """

    def __init__(self, force: float, stiffness: float, kick: float, kick_time: float):
        if not stiffness > 0.0:
            raise ValueError(f"the in-contact protocol needs a wall spring, got stiffness "
                             f"{stiffness!r} N/m")
        if not kick_time > 0.0:
            raise ValueError(f"kick_time must be > 0 s, got {kick_time!r}")
        self.force = float(force)
        self.start_distance = -self.force / float(stiffness)  # the wall is behind x = 0
        self.kick_force = self.force + float(kick) / float(kick_time)
        self.kick_time = float(kick_time)

    @property
    def wall_position(self) -> float:
        return self.start_distance

    def push(self, t: float, x: float, v: float) -> float:
        """f_h (N) at ``t`` s: the push, kicked at the start, whatever the handle does."""
        if t < self.kick_time:
            return self.kick_force
        return self.force

    def batch(self, t):
        """f_h (N) for an array of ``t`` (s): push() element by element."""
        import numpy as np  # here, not at the top: light commands import this module
        t = np.asarray(t, np.float64)
        return np.where(t < self.kick_time, self.kick_force, self.force)


class Chirp:
    """Excitation for identifying the device: a logarithmic sine sweep of amplitude
    ``force`` (N) from ``f0`` to ``f1`` Hz over ``duration`` s, on a centring spring
    ``stiffness`` (N/m) and damper ``damping`` (N·s/m) that keep the handle near x = 0::

        f_h = force · sin(2π f0 T / ln(f1/f0) · (e^{t ln(f1/f0) / T} - 1)) - k_c x - b_c v

    No wall. The whole f_h goes to the device, so a log of it holds the force that moved
    the handle (``current``) beside the motion it caused (``x``).
    """

    wall_position = math.inf

    def __init__(self, force: float, f0: float, f1: float, duration: float,
                 stiffness: float, damping: float = 0.0):
        if not 0.0 < f0 < f1:
            raise ValueError(f"the chirp needs 0 < f0 < f1, got f0={f0!r}, f1={f1!r}")
        self.force = float(force)
        self.f0, self.f1, self.duration = float(f0), float(f1), float(duration)
        self.stiffness, self.damping = float(stiffness), float(damping)
        self._rate = math.log(f1 / f0) / duration  # ln(f1/f0) / T (1/s)
        self._scale = 2.0 * math.pi * f0 / self._rate

    def frequency_at(self, t: float) -> float:
        """The sweep's instantaneous frequency (Hz) at ``t`` s."""
        return self.f0 * math.exp(self._rate * t)

    def force_at(self, t: float) -> float:
        """The sweep alone (N) at ``t`` s."""
        return self.force * math.sin(self._scale * math.expm1(self._rate * t))

    def push(self, t: float, x: float, v: float) -> float:
        """f_h (N): the sweep on the centring spring-damper."""
        return (self.force * math.sin(self._scale * math.expm1(self._rate * t))
                - self.stiffness * x - self.damping * v)


class Interactive:
    """A person at the handle: the protocol adds no force (f_h = 0), it only says how much
    of the wall is rendered. The wall goes ``start_distance`` (m) ahead of where the
    handle is when the session starts (the encoder is zeroed there: x = 0).

    ``gain(t)`` (0 to 1) scales the wall's force: it ramps in from 0 over ``ramp_in`` s
    and out to 0 over ``ramp_out`` s before ``t_end`` (s), the end of a fixed duration
    (inf: none). :meth:`stop` at ``t`` moves ``t_end`` so that the gain goes down from
    where it is at the ramp-out's rate, reaching 0 at the new ``t_end``.
    """

    def __init__(self, start_distance: float, ramp_in: float, ramp_out: float,
                 t_end: float = math.inf):
        if not ramp_in >= 0.0 or not ramp_out >= 0.0:
            raise ValueError(f"ramps must be >= 0 s, got {ramp_in!r} and {ramp_out!r}")
        self.start_distance = float(start_distance)
        self.ramp_in, self.ramp_out = float(ramp_in), float(ramp_out)
        self.t_end = self._planned_end = float(t_end)

    @property
    def wall_position(self) -> float:
        """Where the wall goes, in the run's coordinates (m)."""
        return self.start_distance

    def reset(self) -> None:
        """A new session: no stop asked for yet."""
        self.t_end = self._planned_end

    def push(self, t: float, x: float, v: float) -> float:
        """f_h (N): nothing; the person pushes."""
        return 0.0

    def gain(self, t: float) -> float:
        """The share of the wall's force rendered at ``t`` s (0 to 1)."""
        ramp_in, ramp_out = self.ramp_in, self.ramp_out
        if t >= ramp_in:
            g = 1.0
        else:  # ramping in (nothing before the start)
            g = t / ramp_in if t > 0.0 else 0.0
        left = self.t_end - t
        if left <= ramp_out * g:  # ramping out (ramp_out 0: a step at t_end)
            g = left / ramp_out if left > 0.0 else 0.0
        return g

    def stop(self, t: float) -> float:
        """Ramp out from ``t`` s on; returns when the gain reaches 0 (s)."""
        self.t_end = min(self.t_end, t + self.ramp_out * self.gain(t))
        return self.t_end

    def batch(self, t):
        """f_h (N) for an array of ``t`` (s): zeros."""
        import numpy as np  # as in ConstantForce.batch
        return np.zeros(len(t))

    def batch_gain(self, t):
        """gain() for an array of ``t`` (s), element by element, with this ``t_end``."""
        import numpy as np  # as in ConstantForce.batch
        t = np.asarray(t, np.float64)
        with np.errstate(all="ignore"):  # the branch not taken may divide by 0
            g = np.where(t >= self.ramp_in, 1.0, np.where(t > 0.0, t / self.ramp_in, 0.0))
            left = self.t_end - t
            out = np.where(left > 0.0, left / self.ramp_out, 0.0)
            return np.where(left <= self.ramp_out * g, out, g)


def make_protocol(section, stiffness: float = 0.0):
    """The protocol a config's ``protocol:`` section names, for a wall of ``stiffness``
    N/m (the in-contact test starts preloaded on it)."""
    if section.kind == "interactive":  # duration 0: until stopped
        return Interactive(section.start_distance, section.ramp_in, section.ramp_out,
                           section.duration or math.inf)
    if section.kind == "in_contact":
        return InContact(section.force, stiffness, section.kick, section.kick_time)
    if section.kind == "chirp":
        return Chirp(section.force, section.chirp_f0, section.chirp_f1, section.duration,
                     section.centring_stiffness, section.centring_damping)
    return ConstantForce(section.force, section.start_distance, section.ramp)


def protocol_problems(section, device, safety, wall=None) -> list[tuple[str, str]]:
    """(key, why) for a protocol that would leave the device's force or workspace limits.

    A chirp's amplitude must be within the device's force limit (current_limit ×
    force_per_amp), and its static excursion on the centring spring, force / stiffness,
    within half the nearer ``safety`` workspace limit. The in-contact test needs a wall
    spring (``wall.stiffness`` > 0) to start preloaded on. Only an interactive session
    may have no duration (0: until stopped).
    """
    if section.kind != "interactive" and not section.duration > 0.0:
        return [("duration", f"must be > 0 s for protocol.kind {section.kind}, got "
                             f"{section.duration:g} (0, until stopped, is for interactive "
                             f"sessions only)")]
    if section.kind == "in_contact":
        if wall is not None and not wall.stiffness > 0.0:
            return [("kind", "in_contact starts preloaded on the wall's spring: it needs "
                             f"wall.stiffness > 0 N/m, got {wall.stiffness:g}")]
        return []
    if section.kind != "chirp":
        return []
    force_limit = device.current_limit * device.force_per_amp
    workspace = (safety.workspace_min, safety.workspace_max)
    out = []
    if section.force > force_limit:
        out.append(("force", f"the chirp's amplitude {section.force:g} N exceeds the "
                             f"device's force limit {force_limit:g} N "
                             f"(device.current_limit × device.force_per_amp)"))
    if not section.chirp_f0 < section.chirp_f1:
        out.append(("chirp_f1", f"must be above chirp_f0 ({section.chirp_f0:g} Hz), "
                                f"got {section.chirp_f1:g}"))
    reach = min(-workspace[0], workspace[1]) / 2.0
    if section.centring_stiffness <= 0.0 or section.force / section.centring_stiffness > reach:
        out.append(("centring_stiffness",
                    f"the chirp would push the handle {section.force:g} N / "
                    f"{section.centring_stiffness:g} N/m off centre; at most {reach:g} m "
                    f"(half the nearer safety.workspace limit) is allowed: raise it to at "
                    f"least {section.force / reach:g} N/m or lower protocol.force"))
    return out


def settle_position(stiffness: float, start_distance: float, force: float) -> float:
    """Static equilibrium of the wall hit: x_w + f_h / K_e (m); inf without a spring."""
    return start_distance + force / stiffness if stiffness > 0 else float("inf")
