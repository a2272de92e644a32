"""Identify the device from its log: M, B, Coulomb friction F_c and the transport delay.

The model is the sim driver's (:mod:`hapticd.drivers.sim`)::

    M ẍ(t) + B ẋ(t) + F_c sign(ẋ(t)) = kf · i(t - d T)

with i the logged current command, held over each sample (ZOH), kf the logged
``device.force_per_amp`` and d a whole number of samples T. Both sides are filtered by
one zero-phase Gaussian of width ``smooth`` (s): the equation is linear and
time-invariant, so it holds for the filtered signals too, and the filter's derivatives
give ẍ and ẋ from the quantised, noisy position without a noise-amplifying difference.
The input side is filtered exactly as a ZOH signal (the Gaussian integrated over each
sample). M, B and F_c are then linear least squares; d is the delay, of 0 ... max_delay,
whose fit leaves the smallest residual. Uncertainties are Newey-West (HAC) standard errors,
since filtering correlates the residuals over the filter's width.

Samples after a fault, and within the filter's reach of a saturated current or of a
speed below ``min_speed``, are left out: where the handle turns or sticks, static friction
holds whatever the motor pushes, not ±F_c, and keeping those samples biases all three
figures (by ~1 % on B and ~3 % on F_c in ``tests/test_identify.py``'s log).
The log should excite the device richly: the ``chirp`` protocol (``protocol.kind``) is made
for it. An amplifier's own lag shows up as part of the delay: the whole lag, in samples
and between them, is where a parabola through the residuals at the best delay and its two
neighbours is least (``lag``); the model written (:meth:`Identification.fragment`) renders
its whole samples as ``delay`` and the rest, if more than a twentieth of a sample, as a
first-order amplifier of that time constant (``amp_bandwidth``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from hapticd.control.flags import CURRENT_SATURATED, FAULT
from hapticd.logs.reader import Log, LogError
from hapticd.units import utc_iso

__all__ = ["Identification", "identify", "gaussian_kernels"]

_PARAMS = ("mass", "damping", "coulomb")


@dataclass
class Identification:
    """What :func:`identify` fitted, with standard errors (same units)."""

    source: Path
    mass: float  # kg
    damping: float  # N·s/m
    coulomb: float  # N
    mass_se: float
    damping_se: float
    coulomb_se: float
    delay: int  # samples
    rate_hz: float
    samples_used: int
    samples_total: int
    r2: float  # of the filtered force
    residual_rms: float  # N, filtered
    smooth: float  # s
    rss_by_delay: list[float] = field(default_factory=list)
    device: dict = field(default_factory=dict)  # the log's device: section
    safety: dict = field(default_factory=dict)

    @property
    def lag(self) -> float:
        """The whole lag (samples, fractional): the least of the parabola through the
        residuals at the best delay and its neighbours (the best delay at either end)."""
        rss, d = self.rss_by_delay, self.delay
        if not 0 < d < len(rss) - 1:
            return float(d)
        a, b, c = rss[d - 1], rss[d], rss[d + 1]
        curv = a - 2.0 * b + c
        return d + 0.5 * (a - c) / curv if curv > 0 else float(d)

    def plant_lag(self) -> tuple[int, float]:
        """(delay in whole samples, amplifier bandwidth in Hz, 0: none) that render
        :attr:`lag`: a first-order lag of time constant τ delays slow signals by τ."""
        lag = self.lag
        whole = round(lag)
        if abs(lag - whole) < 0.05:
            return int(whole), 0.0
        whole = math.floor(lag)
        return int(whole), self.rate_hz / (2.0 * math.pi * (lag - whole))

    def summary(self) -> str:
        rows = [("M", self.mass, self.mass_se, "kg"),
                ("B", self.damping, self.damping_se, "N·s/m"),
                ("F_c", self.coulomb, self.coulomb_se, "N")]
        lines = [f"identified from {self.source}: {self.samples_used} of "
                 f"{self.samples_total} samples at {self.rate_hz:g} Hz, smoothing "
                 f"{self.smooth * 1e3:g} ms"]
        for name, value, se, unit in rows:
            rel = f" ({se / abs(value) * 100:.2g} %)" if value else ""
            lines.append(f"  {name:<4}{value:>12.6g} ± {se:.2g} {unit}{rel}")
        ms = self.delay / self.rate_hz * 1e3
        second = sorted(self.rss_by_delay)[1] / min(self.rss_by_delay) \
            if len(self.rss_by_delay) > 1 else float("nan")
        delay, bandwidth = self.plant_lag()
        lines.append(f"  lag {self.lag:.3g} samples: a delay of {delay} and "
                     + (f"a {bandwidth:.4g} Hz amplifier" if bandwidth else "no amplifier lag"))
        lines.append(f"  delay {self.delay} samples ({ms:g} ms; the next best leaves "
                     f"{second:.3g}× the residual)")
        lines.append(f"  fit: R² {self.r2:.6f}, residual {self.residual_rms:.3g} N rms "
                     f"(filtered)")
        return "\n".join(lines)

    def fragment(self, sections: dict | None = None) -> str:
        """A config of the sim plant with these figures: ``hapticd run`` takes it as it
        is, or copy its ``driver:`` section into another config. ``sections``: more
        config sections to carry (``hapticd bringup``: the device config's wall,
        estimator, passivity and protocol)."""
        dev = dict(self.device)
        dev["name"] = f"{dev.get('name', 'device')}-model"
        delay, bandwidth = self.plant_lag()
        data = {
            "device": dev,
            "driver": {"kind": "sim", "mass": _round(self.mass),
                       "damping": _round(max(self.damping, 0.0)),
                       "coulomb": _round(max(self.coulomb, 0.0)), "delay": delay},
            "loop": {"rate_hz": self.rate_hz},
        }
        if bandwidth:
            data["driver"]["amp_bandwidth"] = _round(bandwidth)
        if self.safety:
            data["safety"] = dict(self.safety)
        data.update(sections or {})
        head = [f"# The device model hapticd identify fitted to {self.source.name}"
                f" ({utc_iso(time.time_ns())}).",
                f"# M = {self.mass:.6g} ± {self.mass_se:.2g} kg, B = {self.damping:.6g} ± "
                f"{self.damping_se:.2g} N·s/m, F_c = {self.coulomb:.6g} ± "
                f"{self.coulomb_se:.2g} N,",
                f"# lag {self.lag:.3g} samples: delay {delay}"
                + (f" and an amplifier of {bandwidth:.4g} Hz" if bandwidth else "")
                + ". Negative "
                f"figures are written as 0.",
                "# Run it as it is (hapticd run THIS.yaml) or copy driver: into a config."]
        return "\n".join(head) + "\n" + yaml.safe_dump(data, sort_keys=False)


def _round(v: float) -> float:
    return float(f"{v:.6g}")


def gaussian_kernels(sigma: float, period: float) -> tuple[np.ndarray, ...]:
    """(g0, g1, g2, h): the Gaussian of std ``sigma`` (s), its first and second time
    derivatives, sampled every ``period`` s and scaled so that ``np.convolve(x, g)`` is
    the continuous convolution; and h, the Gaussian integrated over each sample, for a
    signal held over each sample (ZOH). All have odd length, centred."""
    half = int(math.ceil(7.0 * sigma / period))  # truncated where g2 is ~1e-10 of its peak
    t = np.arange(-half, half + 1) * period
    g0 = np.exp(-0.5 * (t / sigma) ** 2) / (math.sqrt(2 * math.pi) * sigma) * period
    g1 = -t / sigma ** 2 * g0
    g2 = (t ** 2 / sigma ** 4 - 1 / sigma ** 2) * g0
    # (g * F_zoh)(t_k) = Σ_j F_j ∫_{t_j}^{t_j+T} g(t_k - s) ds = Σ_m F_{k-m} (Φ(m) - Φ(m-1))
    cdf = np.vectorize(lambda z: 0.5 * (1.0 + math.erf(z / math.sqrt(2.0))))
    h = cdf(t / sigma) - cdf((t - period) / sigma)
    return g0, g1, g2, h


def _signals(log: Log, span: tuple[int, int] | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    for name in ("x", "current", "flags"):
        if name not in log:
            raise LogError(f"{log.path}: identification needs the signal {name!r}, which "
                           f"this log lacks")
    part = slice(*span) if span is not None else slice(None)
    x = np.asarray(log["x"], dtype=float)[part]
    i = np.asarray(log["current"], dtype=float)[part]
    flags = np.asarray(log["flags"])[part]
    fault = np.flatnonzero(flags & FAULT)
    end = int(fault[0]) if len(fault) else len(x)
    return x[:end], i[:end], flags[:end]


def _hac_cov(X: np.ndarray, e: np.ndarray, lags: int) -> np.ndarray:
    """Newey-West covariance of least-squares coefficients (Bartlett weights)."""
    Xe = X * e[:, None]
    S = Xe.T @ Xe
    for lag in range(1, min(lags, len(e) - 1) + 1):
        G = Xe[lag:].T @ Xe[:-lag]
        S += (1.0 - lag / (lags + 1.0)) * (G + G.T)
    inv = np.linalg.inv(X.T @ X)
    return inv @ S @ inv


def identify(log: Log, smooth: float = 2e-3, max_delay: int = 20,
             coulomb: bool = True, min_speed: float = 2e-3,
             span: tuple[int, int] | None = None) -> Identification:
    """Fit M, B, F_c (``coulomb``: False fits M and B only) and the delay to ``log``,
    leaving out what is within the filter's reach of a speed below ``min_speed`` (m/s).
    ``span``: the samples [start, stop) to fit to (a bring-up log's chirp), else all."""
    if not smooth > 0.0:
        raise ValueError(f"smooth must be > 0 s, got {smooth!r}")
    if not min_speed >= 0.0:
        raise ValueError(f"min_speed must be >= 0 m/s, got {min_speed!r}")
    if max_delay < 0:
        raise ValueError(f"max_delay must be >= 0 samples, got {max_delay!r}")
    # from the metadata alone: a log of a device whose driver is not installed here
    # (a vendor SDK) identifies as well as a sim log
    flat = log.metadata.get("hapticd.config", {})
    rate = log.rate_hz
    try:
        kf = float(flat["device.force_per_amp"])
    except (KeyError, ValueError):
        raise LogError(f"{log.path}: the metadata has no device.force_per_amp; "
                       f"identification needs the N/A the current was sent with") from None
    if not rate or not kf > 0.0:
        raise LogError(f"{log.path}: no loop rate or force_per_amp in the metadata")
    period = 1.0 / rate
    x, current, flags = _signals(log, span)
    g0, g1, g2, h = gaussian_kernels(smooth, period)
    half = len(g0) // 2
    n = len(x) - 2 * half - max_delay
    if n < 50 * len(g0):
        raise LogError(f"{log.path}: {len(x)} samples are too few to identify from with "
                       f"{smooth * 1e3:g} ms smoothing and up to {max_delay} samples of "
                       f"delay (need {50 * len(g0) + 2 * half + max_delay}); record longer")
    lo = half + max_delay  # the first row every delay can use
    acc = np.convolve(x, g2, "same")[lo:lo + n]
    vel = np.convolve(x, g1, "same")
    cols = [acc, vel[lo:lo + n]]
    if coulomb:
        cols.append(np.convolve(np.sign(vel), g0, "same")[lo:lo + n])
    X = np.column_stack(cols)
    sat = (flags & CURRENT_SATURATED) != 0
    near_sat = np.convolve(sat.astype(float), np.ones(len(g0) + max_delay), "same") > 0
    slow = np.abs(vel) < min_speed
    near_slow = np.convolve(slow.astype(float), np.ones(len(g0)), "same") > 0
    if (~near_sat[lo:lo + n]).sum() < 20 * len(g0):
        raise LogError(f"{log.path}: the current was saturated in nearly every sample; "
                       f"lower the excitation (protocol.force) and record again")
    keep = ~(near_sat | near_slow)[lo:lo + n]
    if keep.sum() < 20 * len(g0):
        raise LogError(f"{log.path}: the handle moved slower than {min_speed * 1e3:g} mm/s "
                       f"nearly all the time; excite it harder (protocol.force, chirp_f1) "
                       f"or lower the minimum speed")
    # decimate: the filtered signals hardly change within a quarter of the filter's width
    step = max(1, int(smooth * rate / 4))
    rows = np.flatnonzero(keep)[::step]
    X = X[rows]
    force = kf * current
    fits, rss = [], []
    for d in range(max_delay + 1):
        shifted = np.convolve(np.concatenate((np.zeros(d), force[:len(force) - d])), h,
                              "same")
        y = shifted[lo:lo + n][rows]
        theta, *_ = np.linalg.lstsq(X, y, rcond=None)
        e = y - X @ theta
        fits.append((theta, e, y))
        rss.append(float(e @ e))
    d = int(np.argmin(rss))
    theta, e, y = fits[d]
    cov = _hac_cov(X, e, int(math.ceil(len(g0) / step)))
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not coulomb:
        theta, se = np.append(theta, 0.0), np.append(se, 0.0)
    return Identification(
        source=Path(log.path), mass=float(theta[0]), damping=float(theta[1]),
        coulomb=float(theta[2]), mass_se=float(se[0]), damping_se=float(se[1]),
        coulomb_se=float(se[2]), delay=d, rate_hz=rate, samples_used=len(rows) * step,
        samples_total=len(log), r2=1.0 - float(e @ e) / float(((y - y.mean()) ** 2).sum()),
        residual_rms=math.sqrt(rss[d] / len(rows)), smooth=smooth, rss_by_delay=rss,
        device=_section(flat, "device"), safety=_section(flat, "safety"))


def _section(flat: dict[str, str], name: str) -> dict:
    out = {}
    for key, text in flat.items():
        section, _, sub = key.partition(".")
        if section == name:
            out[sub] = yaml.safe_load(text)
    return out
