"""The virtual environment: a one-sided spring-damper wall."""

import numpy as np

__all__ = ["VirtualWall", "WallBehind"]


class VirtualWall:
    """Spring ``stiffness`` K_e (N/m) and damper ``damping`` B_e (N·s/m) at ``position`` (m).

    ``force(x, v)`` returns the force f_e (N) the wall pushes the handle back with: the
    spring acts on the measured position, the damper on the velocity it is given (v_m).
    Outside the wall (``x <= position``) the force is zero. Inside, the damper may pull
    (a textbook spring-damper wall, as in the paper); nothing clips it. ``batch(x, v)``
    is the same over arrays, element by element.
    """

    def __init__(self, stiffness: float, damping: float, position: float = 0.0):
        if not stiffness >= 0.0:
            raise ValueError(f"stiffness must be >= 0 N/m, got {stiffness!r}")
        if not damping >= 0.0:
            raise ValueError(f"damping must be >= 0 N·s/m, got {damping!r}")
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.position = float(position)

    def force(self, x: float, v: float) -> float:
        """f_e (N) at measured position ``x`` (m) and velocity ``v`` (m/s)."""
        d = x - self.position
        if d > 0.0:
            return self.stiffness * d + self.damping * v
        return 0.0

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """f_e (N) for arrays of ``x`` (m) and ``v`` (m/s): force() element by element."""
        with np.errstate(all="ignore"):  # inf and NaN in, as force() takes them
            d = x - self.position
            return np.where(d > 0.0, self.stiffness * d + self.damping * v, 0.0)


class WallBehind(VirtualWall):
    """:class:`VirtualWall` mirrored: solid for ``x < position`` (a wall behind the
    handle), f_e = K_e (x - x_w) + B_e v there (negative: it pushes towards +x).

    ``side`` (-1) is the side it is solid on; it also keeps the sweep's compiled engine
    from taking it for a :class:`VirtualWall` (numba's record types are their fields:
    with the same three, one class's methods would run for both)."""

    def __init__(self, stiffness: float, damping: float, position: float = 0.0):
        super().__init__(stiffness, damping, position)
        self.side = -1.0

    def force(self, x: float, v: float) -> float:
        d = x - self.position
        if d < 0.0:
            return self.stiffness * d + self.damping * v
        return 0.0

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            d = x - self.position
            return np.where(d < 0.0, self.stiffness * d + self.damping * v, 0.0)
