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

__all__ = ["Identification", "identify", "gaussian_kernels", "check_settings", "MIN_R2",
           "MAX_RESIDUAL_CORRELATION"]

_PARAMS = ("mass", "damping", "coulomb")

# A fit is poor (``Identification.problems``) when its delay is at the end of the scan,
# when R² is below MIN_R2, or when its residual is not white: correlated with itself, by
# more than MAX_RESIDUAL_CORRELATION, at one or two filter lengths, where the filter
# alone leaves no correlation (a model that fits leaves filtered white error there).
MIN_R2 = 0.95
MAX_RESIDUAL_CORRELATION = 0.3
_REACH = 7.0  # the kernels reach ±7 std (gaussian_kernels)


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
    max_delay: int = 0  # samples: the end of the delay scan
    residual_correlation: float | None = None  # at one or two filter lengths (largest |.|)
    problems: list[str] = field(default_factory=list)  # why the fit is poor; [] if none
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
        rho = self.residual_correlation
        white = "" if rho is None else \
            f", residual correlation beyond the filter {rho:+.2f}"
        lines.append(f"  fit: R² {self.r2:.6f}, residual {self.residual_rms:.3g} N rms "
                     f"(filtered){white}")
        lines += [f"  POOR FIT: {p}" for p in self.problems]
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
        head += [f"# POOR FIT, written anyway (--force): {p}" for p in self.problems]
        return "\n".join(head) + "\n" + yaml.safe_dump(data, sort_keys=False)


def _round(v: float) -> float:
    return float(f"{v:.6g}")


def gaussian_kernels(sigma: float, period: float) -> tuple[np.ndarray, ...]:
    """(g0, g1, g2, h): the Gaussian of std ``sigma`` (s), its first and second time
    derivatives, sampled every ``period`` s and scaled so that ``np.convolve(x, g)`` is
    the continuous convolution; and h, the Gaussian integrated over each sample, for a
    signal held over each sample (ZOH). All have odd length, centred."""
    half = int(math.ceil(_REACH * sigma / period))  # where g2 is ~1e-10 of its peak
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


def check_settings(smooth: float, min_speed: float, max_delay: int, rate: float,
                   samples: int, count: float) -> None:
    """Refuse settings no fit can use, before anything is allocated: ValueError with one
    line naming the option (in the CLI's units, ms and mm/s). ``smooth`` (s) must be
    finite and at least one sample period; its filter (±7 std) and the delay scan must
    leave 50 filter lengths of the log's ``samples``. ``min_speed`` (m/s) is 0 (keep
    everything) or finite and at least one encoder ``count`` (m) per second: slower is
    standing still to any filter."""
    ms = smooth * 1e3
    if not (math.isfinite(smooth) and smooth > 0.0):
        raise ValueError(f"--smooth {ms:g} ms: the filter's width must be a finite "
                         f"number of ms above 0")
    if not rate > 0.0 or smooth < 1.0 / rate:
        raise ValueError(f"--smooth {ms:g} ms: narrower than one sample "
                         f"({1e3 / rate:g} ms at {rate:g} Hz); the filter would not smooth")
    if not (math.isfinite(min_speed) and min_speed >= 0.0):
        raise ValueError(f"--min-speed {min_speed * 1e3:g} mm/s: must be a finite speed, "
                         f"0 or more (0 keeps every sample)")
    if 0.0 < min_speed < count:
        raise ValueError(f"--min-speed {min_speed * 1e3:g} mm/s: below one encoder count "
                         f"per second ({count * 1e3:g} mm/s), which no filter tells from "
                         f"standing still; use 0 to keep every sample")
    if max_delay < 0:
        raise ValueError(f"--max-delay {max_delay}: must be 0 samples or more")
    half = math.ceil(_REACH * smooth * rate)
    length = 2 * half + 1
    if _widest(samples, max_delay, rate) < 1.0 / rate:
        raise ValueError(f"{samples} samples are too few to identify from with any "
                         f"smoothing and up to {max_delay} samples of delay; record longer")
    if length > samples:
        raise ValueError(f"--smooth {ms:g} ms: its filter ({length} samples, ±7 std) is "
                         f"longer than the log ({samples} samples); at most "
                         f"{_widest(samples, max_delay, rate) * 1e3:.3g} ms for this log")
    if samples - 2 * half - max_delay < 50 * length:
        raise ValueError(f"{samples} samples are too few to identify from with {ms:g} ms "
                         f"smoothing and up to {max_delay} samples of delay (need "
                         f"{50 * length + 2 * half + max_delay}); record longer, or "
                         f"--smooth at most {_widest(samples, max_delay, rate) * 1e3:.3g} ms")


def _widest(samples: int, max_delay: int, rate: float) -> float:
    """The widest smoothing (s) a log of ``samples`` leaves enough of (see above)."""
    half = max((samples - max_delay - 50) // 102, 0)  # n - 2 h - d >= 50 (2 h + 1)
    return half / (_REACH * rate)


def identify(log: Log, smooth: float = 2e-3, max_delay: int = 20,
             coulomb: bool = True, min_speed: float = 2e-3,
             span: tuple[int, int] | None = None) -> Identification:
    """Fit M, B, F_c (``coulomb``: False fits M and B only) and the delay to ``log``,
    leaving out what is within the filter's reach of a speed below ``min_speed`` (m/s).
    ``span``: the samples [start, stop) to fit to (a bring-up log's chirp), else all.
    Settings no fit can use raise LogError with :func:`check_settings`' line, before the
    filter is made; a poor fit is returned with its ``problems`` said."""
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
    count = 1.0 / float(flat.get("device.counts_per_m", 1e6))
    try:
        check_settings(smooth, min_speed, max_delay, rate, len(x), count)
    except ValueError as exc:
        raise LogError(f"{log.path}: {exc}") from None
    g0, g1, g2, h = gaussian_kernels(smooth, period)
    half = len(g0) // 2
    n = len(x) - 2 * half - max_delay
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
        moving = int(np.count_nonzero(~slow[lo:lo + n]))
        raise LogError(f"{log.path}: {int(keep.sum())} samples are left, fewer than the "
                       f"{20 * len(g0)} (20 filter lengths) a fit with {smooth * 1e3:g} ms "
                       f"smoothing needs: the handle moved faster than {min_speed * 1e3:g} "
                       f"mm/s in {moving} of {n}, and the filter's reach ({len(g0)} "
                       f"samples) around each slow one leaves out the rest; narrow "
                       f"--smooth, lower --min-speed, or excite it harder (protocol.force, "
                       f"chirp_f1)")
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
    lags = int(math.ceil(len(g0) / step))
    cov = _hac_cov(X, e, lags)
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not coulomb:
        theta, se = np.append(theta, 0.0), np.append(se, 0.0)
    r2 = 1.0 - float(e @ e) / float(((y - y.mean()) ** 2).sum())
    rho = _residual_correlation(e, rows, n, lags * step)
    return Identification(
        source=Path(log.path), mass=float(theta[0]), damping=float(theta[1]),
        coulomb=float(theta[2]), mass_se=float(se[0]), damping_se=float(se[1]),
        coulomb_se=float(se[2]), delay=d, rate_hz=rate, samples_used=len(rows) * step,
        samples_total=len(log), r2=r2,
        residual_rms=math.sqrt(rss[d] / len(rows)), smooth=smooth, rss_by_delay=rss,
        max_delay=max_delay, residual_correlation=rho,
        problems=_problems(d, max_delay, r2, rho, lags * step),
        device=_section(flat, "device"), safety=_section(flat, "safety"))


def _residual_correlation(e: np.ndarray, rows: np.ndarray, n: int,
                          width: int) -> float | None:
    """The residual's correlation with itself ``width`` and ``2 width`` samples on (the
    filter's length: the filter alone correlates nothing that far), the larger in
    magnitude; None when too few pairs of kept rows are that far apart."""
    r = np.zeros(n)
    have = np.zeros(n, bool)
    r[rows], have[rows] = e, True
    best = None
    for lag in (width, 2 * width):
        both = have[:-lag] & have[lag:]
        if lag >= n or np.count_nonzero(both) < 20:
            continue
        a, b = r[:-lag][both], r[lag:][both]
        denom = math.sqrt(float(a @ a) * float(b @ b))
        rho = float(a @ b) / denom if denom > 0.0 else 0.0
        if best is None or abs(rho) > abs(best):
            best = rho
    return best


def _problems(d: int, max_delay: int, r2: float, rho: float | None,
              width: int) -> list[str]:
    """Why a fit is poor (see MIN_R2, MAX_RESIDUAL_CORRELATION); [] if it is not."""
    out = []
    if max_delay > 0 and d == max_delay:
        out.append(f"the delay is at the end of its scan ({d} of 0 to {max_delay} "
                   f"samples): the true delay may be longer (raise --max-delay), or the "
                   f"model does not fit this log")
    if not r2 >= MIN_R2:
        out.append(f"R² {r2:.3g} is below {MIN_R2:g}: the model explains too little of "
                   f"the force")
    if rho is not None and abs(rho) > MAX_RESIDUAL_CORRELATION:
        out.append(f"the residual is not white: correlated {rho:+.2f} with itself "
                   f"{width} samples on, beyond the filter's reach (more than "
                   f"{MAX_RESIDUAL_CORRELATION:g}): dynamics the model lacks, or "
                   f"--smooth too narrow for the noise")
    return out


def _section(flat: dict[str, str], name: str) -> dict:
    out = {}
    for key, text in flat.items():
        section, _, sub = key.partition(".")
        if section == name:
            out[sub] = yaml.safe_load(text)
    return out
