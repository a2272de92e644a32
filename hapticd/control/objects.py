"""The force laws of a scene's objects (:mod:`hapticd.control.scene_params` declares their
parameters), each a class with its per-sample form beside its batch form, as every box
of Fig. 2 has (:class:`~hapticd.control.wall.VirtualWall`).

``force(x, v)``: f_e (N, positive pushes towards −x) at position ``x`` (m) and the
velocity the PC hands on, v_m (m/s); plain floats and ``math``. ``batch(x, v)``: the same
over arrays, element by element, with the same IEEE operations in the same order (a
libm function, sin or exp, is called element by element: numpy's own may differ in
the last bit). Positions come in scene coordinates plus ``origin`` (m), where the
protocol put the scene. :class:`VirtualMass` is the one with a state. A wall is
:class:`~hapticd.control.wall.VirtualWall` (ahead) or :class:`~hapticd.control.wall.WallBehind`.
"""

from __future__ import annotations

import math
from array import array
from math import exp, sin  # one global load each in the tick

import numpy as np

from hapticd.control.arrays import clip

__all__ = ["Spring", "Damper", "Friction", "Detents", "Bump", "Texture", "Profile",
           "VirtualMass", "expm"]


def _libm(fn, a: np.ndarray) -> np.ndarray:
    """``fn`` (a libm function of :mod:`math`) of each element of ``a``."""
    return np.fromiter(map(fn, a.tolist()), np.float64, len(a))


class Spring:
    """f_e = K (x - p)."""

    def __init__(self, p, origin: float = 0.0):
        self.position, self.stiffness = p.position + origin, p.stiffness

    def force(self, x: float, v: float) -> float:
        return self.stiffness * (x - self.position)

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return self.stiffness * (x - self.position)


class Damper:
    """f_e = B v."""

    def __init__(self, p, origin: float = 0.0):
        self.damping = p.damping

    def force(self, x: float, v: float) -> float:
        return self.damping * v

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return self.damping * v


class Friction:
    """f_e = F_c clip(v / v_s, ±1) + B v."""

    def __init__(self, p, origin: float = 0.0):
        self.coulomb, self.viscous, self.band = p.coulomb, p.viscous, p.band

    def force(self, x: float, v: float) -> float:
        q = v / self.band
        if q > 1.0:
            q = 1.0
        elif q < -1.0:
            q = -1.0
        return self.coulomb * q + self.viscous * v

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            q, _ = clip(v / self.band, -1.0, 1.0)
            return self.coulomb * q + self.viscous * v


class Detents:
    """f_e = K r, r = d - s·n the distance to the nearest notch (d = x - p, notches every
    s): Python's float ``%`` (fmod's exact remainder moved into [0, s), as numpy's
    remainder and numba's ``%`` do it), then folded into (-s/2, s/2]."""

    def __init__(self, p, origin: float = 0.0):
        self.position, self.spacing, self.stiffness = p.position + origin, p.spacing, p.stiffness
        self.half = 0.5 * p.spacing

    def force(self, x: float, v: float) -> float:
        s = self.spacing
        r = (x - self.position) % s
        if r > self.half:
            r -= s
        return self.stiffness * r

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        r = np.remainder(x - self.position, self.spacing)
        return self.stiffness * np.where(r > self.half, r - self.spacing, r)


class Bump:
    """f_e = g u e^{-u²/2}, u = (x - p) / w, g = -F √e: the slope of a Gaussian hill of
    height F w √e (J), largest force |F| at u = ±1."""

    def __init__(self, p, origin: float = 0.0):
        self.position, self.width = p.position + origin, p.width
        self.gain = -p.force * math.sqrt(math.e)

    def force(self, x: float, v: float) -> float:
        u = (x - self.position) / self.width
        return self.gain * u * exp(-0.5 * u * u)

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        u = (x - self.position) / self.width
        return self.gain * u * _libm(math.exp, -0.5 * u * u)


class Texture:
    """f_e = A sin(k (x - p)), k = 2π / λ."""

    def __init__(self, p, origin: float = 0.0):
        self.position, self.amplitude = p.position + origin, p.amplitude
        self.wavenumber = 2.0 * math.pi / p.wavelength

    def force(self, x: float, v: float) -> float:
        return self.amplitude * sin(self.wavenumber * (x - self.position))

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.amplitude * _libm(math.sin, self.wavenumber * (x - self.position))


class Profile:
    """f_e = F_i + (u - i) D_i, u = ((x - p) mod λ) n / λ, i = ⌊u⌋ (n - 1 where u rounds
    to n), D_i = F_{i+1} - F_i (F_n = F_0): the profile's forces, linear between points.
    The remainder is Python's float ``%`` (numpy's remainder), as the detents'."""

    def __init__(self, p, origin: float = 0.0):
        self.position, self.wavelength = p.position + origin, p.wavelength
        f = tuple(map(float, p.forces))
        self.scale = len(f) / p.wavelength  # points per metre
        self.last = len(f) - 1
        self.points = f
        self.slopes = tuple(b - a for a, b in zip(f, f[1:] + f[:1]))

    def force(self, x: float, v: float) -> float:
        u = (x - self.position) % self.wavelength * self.scale
        i = int(u)
        if i > self.last:
            i = self.last
        return self.points[i] + (u - i) * self.slopes[i]

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            u = np.remainder(x - self.position, self.wavelength) * self.scale
        if not np.isfinite(u).all():  # as int(u) refuses them
            raise ValueError("a profile's position must be finite")
        i = np.minimum(u.astype(np.int64), self.last)
        return np.asarray(self.points)[i] + (u - i) * np.asarray(self.slopes)[i]


def expm(a: np.ndarray) -> np.ndarray:
    """e^A of a small square matrix: scaling and squaring of a Taylor series (its terms
    to 1e-18 of the scaled matrix, whose norm is at most 1/2)."""
    a = np.asarray(a, np.float64)
    norm = float(np.abs(a).sum(axis=1).max())
    s = max(0, math.frexp(norm)[1] + 1) if norm > 0.0 else 0
    b = a * 0.5 ** s
    e, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 40):
        term = term @ b / k
        e = e + term
        if np.abs(term).max() < 1e-18:
            break
    for _ in range(s):
        e = e @ e
    return e


class VirtualMass:
    """A mass m at y coupled by a spring K and damper B to the handle, damped by b to the
    ground::

        f_e = K (x - y) + B (v - ẏ),    m ÿ = K (x - y) + B (v - ẏ) - b ẏ

    Each tick renders f_e from the state and steps (y, ẏ) over one period T exactly: the
    linear system with the handle moving at v over the tick (x(t) = x + v t, a ramp, the
    triangle-hold equivalent), as one matrix exponential of the state (y, ẏ, x, v)
    (Franklin, Powell & Workman, *Digital Control of Dynamic Systems*, 3rd ed., §6.3.2;
    Van Loan 1978 for the augmented matrix). The mass starts at rest at its position.
    """

    def __init__(self, p, origin: float = 0.0, period: float = 1e-4):
        self.position = p.position + origin
        self.stiffness, self.damping = p.stiffness, p.damping
        m, k, b, g = p.mass, p.stiffness, p.damping, p.friction
        a = np.array([[0.0, 1.0, 0.0, 0.0], [-k / m, -(b + g) / m, k / m, b / m],
                      [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
        phi = expm(a * period)
        # Φ's first two rows: y' = y + Φ02 (x - y) + Φ01 ẏ + Φ03 v and ẏ' = Φ11 ẏ +
        # Φ12 (x - y) + Φ13 v (the system depends on x - y only: Φ00 = 1 - Φ02 and
        # Φ10 = -Φ12); plain float attributes, which a scene's inlined force reads as locals
        self.c_yr, self.c_yw, self.c_yv = float(phi[0, 2]), float(phi[0, 1]), float(phi[0, 3])
        self.c_ww, self.c_wr, self.c_wv = float(phi[1, 1]), float(phi[1, 2]), float(phi[1, 3])
        self.reset()

    def reset(self) -> None:
        """The mass at rest at its position."""
        self.y = self.position
        self.w = 0.0

    def force(self, x: float, v: float) -> float:
        y, w = self.y, self.w
        r = x - y
        self.y = y + self.c_yr * r + self.c_yw * w + self.c_yv * v
        self.w = self.c_ww * w + self.c_wr * r + self.c_wv * v
        return self.stiffness * r + self.damping * (v - w)

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """force() tick by tick, from and to this object's state (each tick's force
        needs the last tick's state: a recursion, so nothing here is coded twice)."""
        out = array("d", map(self.force, np.asarray(x, np.float64).tolist(),
                             np.asarray(v, np.float64).tolist()))
        return np.frombuffer(out, np.float64) if len(out) else np.zeros(0)
