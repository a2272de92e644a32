"""Wall-hit protocols: the force f_h that stands in for the human operator."""

__all__ = ["ConstantForce", "settle_position"]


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

    def batch(self, t):
        """f_h (N) for an array of ``t`` (s): force_at() element by element."""
        import numpy as np  # here, not at the top: light commands import this module
        t = np.asarray(t, np.float64)
        if not self.ramp > 0.0:  # t < 0 never ramps (force_at would divide by 0)
            return np.full(len(t), self.force)
        return np.where(t < self.ramp, self.force * t / self.ramp, self.force)


def settle_position(stiffness: float, start_distance: float, force: float) -> float:
    """Static equilibrium of the wall hit: x_w + f_h / K_e (m); inf without a spring."""
    return start_distance + force / stiffness if stiffness > 0 else float("inf")
