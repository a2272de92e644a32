"""The estimator bench (``hapticd estimators``): every velocity estimator on the same
sampled signals, against the simulated plant's true velocity.

Two signals, each at every loop rate and encoder resolution asked for:

* ``wall hit``: the configured wall hit, closed loop on the sim plant, rendered with the
  plant's *true* velocity in the wall's damper (an ideal estimator, PC off), so that the
  trajectory is the same whichever estimator is then measured on it;
* ``chirp``: the handle driven open loop (no wall) by a force ``M ω(t) V0 cos φ(t)`` whose
  frequency sweeps linearly from ``f0`` to ``f1``: a velocity of about ``V0`` at every
  frequency.

Each estimator runs open loop (its batch form) on the encoder positions; the figures of
its error ``v_est - v_true``: RMS, largest, the lag (the delay of the true velocity that
fits the estimate best) and the noise (the RMS error once that lag is taken out).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from hapticd.config import Config
from hapticd.control.controller import make_estimator
from hapticd.control.protocol import ConstantForce
from hapticd.control.wall import VirtualWall
from hapticd.drivers.sim import SimDriver
from hapticd.output import write_output

__all__ = ["Trace", "BenchRow", "ESTIMATOR_SET", "wall_hit_trace", "chirp_trace",
           "estimate", "estimator_error", "run_bench", "bench_samples", "MAX_SAMPLES",
           "bench_table", "bench_figure"]

# label -> estimator-section overrides, on top of the config's gains
ESTIMATOR_SET: dict[str, dict] = {
    "levant": {"kind": "levant"},
    "implicit (Seeber)": {"kind": "implicit", "output": "u1"},
    "implicit Euler (u)": {"kind": "implicit", "output": "u"},
    "fdm": {"kind": "fdm"},
    "fdm_lowpass": {"kind": "fdm_lowpass"},
    "hgo": {"kind": "hgo"},
    # eq. 7's gains for C = 200 m/s² (α = 1.1 C, λ = C^½), above the wall hit's peak
    # deceleration (~130 m/s²): the explicit form chatters at ±Tα, the implicit does not
    "levant, α 220": {"kind": "levant", "alpha": 220.0, "lam": 14.14},
    "implicit, α 220": {"kind": "implicit", "alpha": 220.0, "lam": 14.14, "output": "u1"},
    "implicit Euler (u), α 220": {"kind": "implicit", "alpha": 220.0, "lam": 14.14,
                                  "output": "u"},
}
MAX_LAG_S = 0.01  # the lag search spans -MAX_LAG_S / 10 to this
CHIRP_S = 1.0  # s: the chirp's length
# samples of all the bench's signals together (rates × encoders × both signals): each
# costs ~1 µs to simulate and ~100 bytes while its estimators run; 1e7 is ~20 s, ~1 GB
MAX_SAMPLES = 10_000_000


@dataclass(frozen=True)
class Trace:
    """One sampled signal: encoder positions and the plant's true velocity per sample."""

    signal: str
    rate_hz: float
    resolution: float  # m per encoder count
    x: np.ndarray  # m, as the encoder reads it
    v: np.ndarray  # m/s, the plant's at the same instants


@dataclass(frozen=True)
class BenchRow:
    signal: str
    rate_hz: float
    resolution: float
    estimator: str
    rms: float  # m/s
    max: float  # m/s
    lag: float  # s
    noise: float  # m/s


def _sim_config(config: Config, rate_hz: float, resolution: float) -> Config:
    device = dataclasses.replace(config.device, counts_per_m=1.0 / resolution)
    loop = dataclasses.replace(config.loop, rate_hz=float(rate_hz))
    return config.replace(device=device, loop=loop)


def _plant(config: Config) -> SimDriver:
    params = config.driver.params if config.driver.kind == "sim" else SimDriver.Params()
    params = dataclasses.replace(params, inject="none")
    return SimDriver(config.device, params, config.loop.rate_hz)


def _sample(config: Config, n: int, force_at) -> tuple[np.ndarray, np.ndarray]:
    """``n`` ticks of the sim plant under ``force_at(tick, x, v)`` (N): (x, v) per tick."""
    plant = _plant(config)
    m_per_count = 1.0 / config.device.counts_per_m
    amp_per_n = 1.0 / config.device.force_per_amp
    period_ns = round(1e9 / config.loop.rate_hz)
    xs, vs = np.empty(n), np.empty(n)
    with plant:
        plant.open()
        plant.enable()
        for k in range(n):
            x = plant.read(k * period_ns) * m_per_count
            v = plant.v
            xs[k], vs[k] = x, v
            plant.write(force_at(k, x, v) * amp_per_n)
        plant.safe()
    return xs, vs


def wall_hit_trace(config: Config, rate_hz: float, resolution: float) -> Trace:
    """The configured wall hit at ``rate_hz`` through an encoder of ``resolution`` (m),
    rendered with the plant's true velocity (no estimator, no PC)."""
    cfg = _sim_config(config, rate_hz, resolution)
    proto = cfg.protocol
    push = ConstantForce(proto.force, proto.start_distance, proto.ramp)
    wall = VirtualWall(cfg.wall.stiffness, cfg.wall.damping, push.wall_position)
    period = cfg.period
    n = max(round(proto.duration * rate_hz), 2)
    x, v = _sample(cfg, n, lambda k, x, v: push.force_at(k * period) - wall.force(x, v))
    return Trace("wall hit", float(rate_hz), resolution, x, v)


def chirp_trace(config: Config, rate_hz: float, resolution: float, f0: float = 1.0,
                f1: float = 100.0, duration: float = CHIRP_S, v0: float = 0.05) -> Trace:
    """The handle swept from ``f0`` to ``f1`` Hz over ``duration`` s at about ``v0`` m/s."""
    cfg = _sim_config(config, rate_hz, resolution)
    mass = _plant(cfg).params.mass
    period = cfg.period
    rate = (f1 - f0) / duration  # Hz/s

    def force(k, x, v):
        t = k * period
        w = 2.0 * math.pi * (f0 + rate * t)
        phase = 2.0 * math.pi * (f0 * t + 0.5 * rate * t * t)
        return mass * w * v0 * math.cos(phase)

    n = max(round(duration * rate_hz), 2)
    x, v = _sample(cfg, n, force)
    return Trace("chirp", float(rate_hz), resolution, x, v)


def estimate(config: Config, keys: dict, trace: Trace) -> np.ndarray:
    """The velocity estimates of the estimator ``config.estimator`` with ``keys`` changed,
    on ``trace``'s encoder positions (its batch form)."""
    section = dataclasses.replace(config.estimator, **keys)
    est = make_estimator(section, 1.0 / trace.rate_hz)
    return est.batch(trace.x)


def estimator_error(v_est: np.ndarray, v_true: np.ndarray, period: float
                    ) -> tuple[float, float, float, float]:
    """(RMS, max, lag, noise) of ``v_est`` against ``v_true``: the lag is the delay of
    ``v_true`` (refined between samples by a parabola) that fits ``v_est`` best, the noise
    the RMS error at the best whole-sample delay."""
    err = v_est - v_true
    rms = float(np.sqrt(np.mean(err * err)))
    n = len(v_true)
    most = min(int(MAX_LAG_S / period), n // 4)
    least = max(most // 10, 2)
    lags = np.arange(-least, most + 1)
    ks = slice(most, n - least)  # the same estimates for every lag: v_est[k] ~ v_true[k - d]
    fit = np.array([np.mean((v_est[ks] - v_true[most - d:n - least - d]) ** 2)
                    for d in lags])
    i = int(np.argmin(fit))
    lag = float(lags[i])
    if 0 < i < len(fit) - 1:
        a, b, c = fit[i - 1], fit[i], fit[i + 1]
        curv = a - 2.0 * b + c
        if curv > 0:
            lag += 0.5 * (a - c) / curv
    return rms, float(np.abs(err).max()), lag * period, float(np.sqrt(fit[i]))


def bench_samples(config: Config, rates: Sequence[float], resolutions: Sequence[float]) -> int:
    """The samples :func:`run_bench` would simulate (checked against MAX_SAMPLES first)."""
    per_encoder = sum(max(round(config.protocol.duration * r), 2) + max(round(CHIRP_S * r), 2)
                      for r in rates)
    return per_encoder * len(resolutions)


def run_bench(config: Config, rates: Sequence[float] = (1000, 2000, 5000, 10000),
              resolutions: Sequence[float] = (1e-6, 1e-5),
              estimators: dict[str, dict] | None = None) -> tuple[list[BenchRow], list[Trace]]:
    """Every estimator on both signals at every rate and resolution; the rows and traces."""
    estimators = ESTIMATOR_SET if estimators is None else estimators
    rows, traces = [], []
    for resolution in resolutions:
        for rate in rates:
            for trace in (wall_hit_trace(config, rate, resolution),
                          chirp_trace(config, rate, resolution)):
                traces.append(trace)
                for label, keys in estimators.items():
                    v_est = estimate(config, keys, trace)
                    figs = estimator_error(v_est, trace.v, 1.0 / rate)
                    rows.append(BenchRow(trace.signal, trace.rate_hz, resolution, label,
                                         *figs))
    return rows, traces


def bench_table(rows: Sequence[BenchRow]) -> str:
    """The rows as a fixed-width table, velocities in mm/s and lags in ms."""
    head = ("signal", "encoder", "rate", "estimator", "RMS mm/s", "max mm/s", "lag ms",
            "noise mm/s")
    body = [(r.signal, f"{r.resolution * 1e6:g} µm", f"{r.rate_hz / 1000:g} kHz", r.estimator,
             f"{r.rms * 1e3:.3g}", f"{r.max * 1e3:.3g}", f"{r.lag * 1e3:.3g}",
             f"{r.noise * 1e3:.3g}") for r in rows]
    widths = [max(len(str(c)) for c in col) for col in zip(head, *body)]
    return "\n".join("  ".join(f"{c:<{w}}" for c, w in zip(line, widths)).rstrip()
                     for line in (head, *body))


def bench_figure(rows: Sequence[BenchRow], traces: Sequence[Trace], config: Config,
                 out, estimators: dict[str, dict] | None = None):
    """RMS error against loop rate, one panel per signal and encoder, and the wall hit's
    velocity around first contact at the highest rate and finest encoder; saved to
    ``out`` (PNG, SVG or PDF by its suffix)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    estimators = ESTIMATOR_SET if estimators is None else estimators
    signals = list(dict.fromkeys(r.signal for r in rows))
    resolutions = sorted({r.resolution for r in rows})
    fig = plt.figure(figsize=(11, 10), constrained_layout=True)
    grid = fig.add_gridspec(len(signals) + 1, len(resolutions))
    for i, signal in enumerate(signals):
        for j, res in enumerate(resolutions):
            ax = fig.add_subplot(grid[i, j])
            for label in estimators:
                pts = sorted((r.rate_hz, r.rms) for r in rows
                             if (r.signal, r.resolution, r.estimator) == (signal, res, label))
                ax.plot([p[0] / 1000 for p in pts], [p[1] * 1e3 for p in pts],
                        "o--" if "α" in label else "o-", label=label, ms=3)
            ax.set(xscale="log", yscale="log", xlabel="loop rate (kHz)",
                   ylabel="RMS velocity error (mm/s)",
                   title=f"{signal}, {res * 1e6:g} µm encoder")
            ax.grid(True, which="both", alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    best = [t for t in traces if t.signal == "wall hit"]
    if best:
        tr = max(best, key=lambda t: (t.rate_hz, -t.resolution))
        ax = fig.add_subplot(grid[len(signals), :])
        t = np.arange(len(tr.x)) / tr.rate_hz
        contact = np.flatnonzero(tr.x > config.protocol.start_distance)
        t0 = t[contact[0]] if len(contact) else 0.0
        window = (t >= t0 - 0.005) & (t <= t0 + 0.06)
        ax.plot((t[window] - t0) * 1e3, tr.v[window], "k", lw=2, label="plant (true)")
        for label, keys in estimators.items():
            v = estimate(config, keys, tr)
            ax.plot((t[window] - t0) * 1e3, v[window], lw=1, label=label)
        ax.set(xlabel="time from first contact (ms)", ylabel="velocity (m/s)",
               title=f"wall hit at {tr.rate_hz / 1000:g} kHz, {tr.resolution * 1e6:g} µm")
        ax.set_ylim(1.5 * tr.v[window].min(), 1.5 * tr.v[window].max())
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    try:
        write_output(out, lambda name: fig.savefig(
            name, format=Path(out).suffix[1:].lower() or "png", dpi=110))
    finally:
        plt.close(fig)
    return out
