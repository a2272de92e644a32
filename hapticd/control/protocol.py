"""Protocols: the force f_h that stands in for the human operator, and where the wall is.

* ``wall_hit`` (:class:`ConstantForce`): the paper's experiment. The handle starts at rest
  ``start_distance`` in front of the wall and is pushed into it.
* ``in_contact`` (:class:`InContact`): the linear Z-width test. The handle starts in
  contact, at rest at its preloaded equilibrium ``f_h / K_e`` into the wall, and gets a
  small velocity kick (an impulse ``kick`` N·s spread over ``kick_time``), small enough
  that it never leaves the wall: what follows is the in-contact loop's own oscillation,
  decaying (stable) or growing (unstable).

Both put the handle's start at ``x = 0`` and the wall at ``wall_position``.
"""

__all__ = ["ConstantForce", "InContact", "make_protocol", "settle_position", "PROTOCOLS"]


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

    def force_at(self, t: float) -> float:
        """f_h (N) at ``t`` s after the start."""
        if t < self.kick_time:
            return self.kick_force
        return self.force


PROTOCOLS = ("wall_hit", "in_contact")


def make_protocol(section, stiffness: float):
    """The protocol of a ``protocol:`` config section, for a wall of ``stiffness`` N/m."""
    if section.kind == "in_contact":
        return InContact(section.force, stiffness, section.kick, section.kick_time)
    if section.kind == "wall_hit":
        return ConstantForce(section.force, section.start_distance, section.ramp)
    raise ValueError(f"unknown protocol {section.kind!r}; allowed: {', '.join(PROTOCOLS)}")


def settle_position(stiffness: float, start_distance: float, force: float) -> float:
    """Static equilibrium of the wall hit: x_w + f_h / K_e (m); inf without a spring."""
    return start_distance + force / stiffness if stiffness > 0 else float("inf")
