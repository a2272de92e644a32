"""The sim plant's exact discrete-time steps, in plain floats (no numpy: the sim driver
calls these at ``open()`` and on a late tick, and the numbers must match to the bit).

Ideal amplifier (the paper's simulation), the current held over each interval::

    M ẍ = kf·u - B ẋ + f

With a first-order current amplifier of bandwidth f_a (b = 2π f_a), the delivered current
i follows the command u::

    di/dt = b (u - i),    M ẍ = kf·i - B ẋ + f

``f`` is any other force held over the interval (the friction of the device model).
Both are solved exactly over a step of ``dt`` for u and f held constant (ZOH).

A hand holding the handle (:func:`hand_coefficients`) adds its mass M_h to M, its
damping B_h to B, and a spring K_h towards the hand's set-point x_d (held over the
interval, like u)::

    (M + M_h) ẍ = kf·i - (B + B_h) ẋ - K_h (x - x_d) + f
"""

from __future__ import annotations

import math

__all__ = ["zoh_g", "zoh_coefficients", "amp_coefficients", "hand_coefficients",
           "expm_minus_identity"]


def zoh_g(u: float) -> float:
    """g(u) = (u - 1 + e^{-u}) / u², with g(0) = 1/2; the series below u = 0.1 avoids the
    cancellation of the closed form for small u."""
    if u < 0.1:
        g, term, n = 0.0, 0.5, 2
        while abs(term) > 1e-18:
            g += term
            term *= -u / (n + 1)
            n += 1
        return g
    return (u + math.expm1(-u)) / (u * u)


def zoh_coefficients(mass: float, damping: float, dt: float) -> tuple[float, float, float, float]:
    """Exact ZOH step of M ẍ = F - B ẋ over dt: returns (a_vv, c_xv, c_xF, c_vF) with

        x' = x + c_xv v + c_xF F,    v' = a_vv v + c_vF F.
    """
    a = damping / mass
    u = a * dt
    # x' - x - c_xv v = F dt²/M · g(u); u = B dt / M is ~5e-4 in the paper's simulation.
    g = zoh_g(u)
    if damping == 0.0:
        return 1.0, dt, dt * dt * g / mass, dt / mass
    c_xv = -math.expm1(-u) / a  # (1 - e^{-u}) / a
    return math.exp(-u), c_xv, dt * dt * g / mass, -math.expm1(-u) / damping


def _phi1(c: float, dt: float) -> float:
    """(1 - e^{-c dt}) / c, = dt at c = 0."""
    return dt - c * dt * dt * zoh_g(c * dt)


def amp_coefficients(mass: float, damping: float, force_per_amp: float, bandwidth_hz: float,
                     dt: float) -> tuple[float, ...]:
    """Exact step of the plant behind a first-order amplifier (module docstring) over dt.

    Returns (a_vv, c_xv, c_xu, c_vu, c_xi, c_vi, a_ii, c_iu, c_xf, c_vf) with::

        x' = x + c_xv v + c_xu u + c_xi i + c_xf f
        v' =     a_vv v + c_vu u + c_vi i + c_vf f
        i' =              c_iu u + a_ii i

    ``bandwidth_hz`` = 0 is the ideal amplifier (i = u over the whole interval).
    """
    a_vv, c_xv, c_xf, c_vf = zoh_coefficients(mass, damping, dt)
    k = force_per_amp
    if bandwidth_hz == 0.0:
        return a_vv, c_xv, c_xf * k, c_vf * k, 0.0, 0.0, 0.0, 1.0, c_xf, c_vf
    a = damping / mass
    b = 2.0 * math.pi * bandwidth_hz
    if abs(b - a) < 1e-9 * b:  # the amplifier pole on the mechanical one: nudge it off
        b *= 1.0 + 1e-6
    # i(s) = u + (i0 - u) e^{-bs}; the (i0 - u) part reaches v through
    # ψ = ∫ e^{-a(dt-s)} e^{-bs} ds and x through χ = ∫ ψ.
    psi = (a * _phi1(a, dt) - b * _phi1(b, dt)) / (a - b)
    chi = dt * dt * (b * zoh_g(b * dt) - a * zoh_g(a * dt)) / (b - a)
    kv, kx = k / mass * psi, k / mass * chi
    return (a_vv, c_xv, c_xf * k - kx, c_vf * k - kv, kx, kv,
            math.exp(-b * dt), -math.expm1(-b * dt), c_xf, c_vf)


def expm_minus_identity(a: list[list[float]]) -> list[list[float]]:
    """e^A - I of a small square matrix (lists of floats): scaling and squaring on
    e^A - I itself (Taylor series of the scaled matrix, then (I + E)² - I = 2E + E²), so
    that the small entries of a short step keep their precision."""
    n = len(a)
    norm = max(sum(abs(v) for v in row) for row in a)
    s = max(0, math.frexp(norm)[1] + 1) if norm > 0.0 else 0  # ‖A / 2^s‖ <= 1/2
    scale = 0.5 ** s
    b = [[v * scale for v in row] for row in a]
    e = [row[:] for row in b]  # the series: B + B²/2! + ...
    term = [row[:] for row in b]
    for k in range(2, 30):
        term = [[sum(term[i][m] * b[m][j] for m in range(n)) / k for j in range(n)]
                for i in range(n)]
        for i in range(n):
            for j in range(n):
                e[i][j] += term[i][j]
        if max(abs(v) for row in term for v in row) < 1e-18:
            break
    for _ in range(s):
        e = [[2.0 * e[i][j] + sum(e[i][m] * e[m][j] for m in range(n)) for j in range(n)]
             for i in range(n)]
    return e


def hand_coefficients(mass: float, damping: float, stiffness: float, force_per_amp: float,
                      bandwidth_hz: float, dt: float) -> tuple[float, ...]:
    """Exact step over dt of the plant with a hand: ``mass`` and ``damping`` are the
    handle's and the hand's together, ``stiffness`` the hand's spring K_h (module
    docstring). Returns :func:`amp_coefficients`' ten and then (c_xx, c_vx)::

        x' = x + c_xv v + c_xu u + c_xi i + c_xf f + c_xx (x - x_d)
        v' =     a_vv v + c_vu u + c_vi i + c_vf f + c_vx (x - x_d)

    With no spring (K_h = 0) these are :func:`amp_coefficients` and two zeros.
    """
    if stiffness == 0.0:
        return amp_coefficients(mass, damping, force_per_amp, bandwidth_hz, dt) + (0.0, 0.0)
    k, kf = stiffness / mass, force_per_amp / mass
    # states (x - x_d, v[, i]) and inputs (u, f), in one augmented matrix times dt
    if bandwidth_hz == 0.0:  # i = u over the interval
        a = [[0.0, 1.0, 0.0, 0.0],
             [-k, -damping / mass, kf, 1.0 / mass],
             [0.0, 0.0, 0.0, 0.0],
             [0.0, 0.0, 0.0, 0.0]]
    else:
        b = 2.0 * math.pi * bandwidth_hz
        a = [[0.0, 1.0, 0.0, 0.0, 0.0],
             [-k, -damping / mass, kf, 0.0, 1.0 / mass],
             [0.0, 0.0, -b, b, 0.0],
             [0.0, 0.0, 0.0, 0.0, 0.0],
             [0.0, 0.0, 0.0, 0.0, 0.0]]
    e = expm_minus_identity([[v * dt for v in row] for row in a])
    if bandwidth_hz == 0.0:
        (c_xx, c_xv, c_xu, c_xf), (c_vx, d_vv, c_vu, c_vf) = e[0], e[1]
        return 1.0 + d_vv, c_xv, c_xu, c_vu, 0.0, 0.0, 0.0, 1.0, c_xf, c_vf, c_xx, c_vx
    (c_xx, c_xv, c_xi, c_xu, c_xf), (c_vx, d_vv, c_vi, c_vu, c_vf) = e[0], e[1]
    d_ii, c_iu = e[2][2], e[2][3]
    return (1.0 + d_vv, c_xv, c_xu, c_vu, c_xi, c_vi, 1.0 + d_ii, c_iu, c_xf, c_vf,
            c_xx, c_vx)
