"""The paper's figures from logs: position vs time and ΔP-PC energy vs time (Figs. 4-7).

One figure, three panels sharing the time axis: the handle position x (mm) with the wall
at x_w, the energy E in the ΔP-PC block (mJ), and a strip showing when each run was in
contact with the wall. Several runs are overlaid (PC off vs on), each in its own colour;
faults are marked with a red line and their reason. A replay file's replayed E is drawn
dashed beside the recorded one. Long runs are drawn from a min/max envelope per pixel
column, so a 10-minute log plots in about a second and its oscillations still show.

matplotlib is imported when a figure is made (with the Agg backend: no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from hapticd.logs.reader import Log, LogError
from hapticd.control.record import CONTACT, FAULT

__all__ = ["FORMATS", "plot_logs", "envelope", "run_label"]

FORMATS = ("png", "svg", "pdf")
_WIDTH_PX = 2000  # envelope columns: about the figure's width in pixels at 200 dpi
_REPLAY_TOPIC = "/hapticd/replay"


def envelope(t: np.ndarray, y: np.ndarray, columns: int = _WIDTH_PX
             ) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to the min and max of ``y`` in each of ``columns`` bins of time,
    in time order; unchanged when there are few samples."""
    n = len(y)
    if n <= 4 * columns:
        return t, y
    per = n // columns
    m = per * columns
    yb = y[:m].reshape(columns, per)
    tb = t[:m].reshape(columns, per)
    lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
    first = np.minimum(lo, hi)
    second = np.maximum(lo, hi)
    rows = np.arange(columns)
    tt = np.column_stack((tb[rows, first], tb[rows, second])).ravel()
    yy = np.column_stack((yb[rows, first], yb[rows, second])).ravel()
    return np.concatenate((tt, t[m:])), np.concatenate((yy, y[m:]))


def _intervals(t: np.ndarray, mask: np.ndarray, period: float) -> list[tuple[float, float]]:
    """(start, width) of each run of True in ``mask``."""
    if not len(mask) or not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(float(t[a]), float(t[b - 1] - t[a] + period)) for a, b in zip(starts, ends)]


def run_label(log: Log, others: Sequence[Log] = ()) -> str:
    """'PC on' / 'PC off', plus what tells this run apart from the others."""
    pc = {True: "PC on", False: "PC off", None: "PC ?"}[log.pc]
    cfg = log.metadata.get("hapticd.config", {})
    keys = ("estimator.kind", "estimator.alpha", "estimator.lambda", "estimator.output",
            "estimator.cutoff_hz", "estimator.epsilon", "passivity.dv", "passivity.variant",
            "wall.stiffness", "wall.damping", "driver.kind")
    differing = [k for k in keys if len({o.metadata.get("hapticd.config", {}).get(k)
                                         for o in (log, *others)}) > 1]
    extra = ", ".join(f"{k.split('.')[1]} {cfg.get(k, '?')}" for k in differing)
    same_pc = sum(1 for o in others if o.pc == log.pc and o is not log)
    if not extra and same_pc:
        extra = log.path.stem
    return f"{pc} ({extra})" if extra else pc


def _need(log: Log) -> None:
    missing = [n for n in ("t", "x", "E", "flags") if n not in log.signals]
    if missing:
        raise LogError(f"{log.path}: plotting needs the signal(s) {', '.join(missing)}, "
                       f"which this log lacks (it has: {', '.join(log.signals) or 'none'})")


def plot_logs(logs: Sequence[Log], out: str | Path, title: str | None = None) -> Path:
    """Draw the position, energy and contact panels of ``logs`` into ``out`` (the format
    from its suffix: .png, .svg or .pdf)."""
    out = Path(out)
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise LogError(f"{out}: unknown figure format {out.suffix or '(no suffix)'!r}; "
                       f"allowed: {', '.join('.' + f for f in FORMATS)}")
    if not logs:
        raise LogError("no logs to plot")
    for log in logs:
        _need(log)
    try:
        import matplotlib
    except ImportError:  # a regular dependency; missing only after pip install --no-deps
        raise LogError("hapticd plot needs matplotlib, which is not installed: "
                       "pip install matplotlib") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_x, ax_e, ax_c) = plt.subplots(
        3, 1, sharex=True, figsize=(9, 7.5), constrained_layout=True,
        gridspec_kw={"height_ratios": [3, 3, 0.35 + 0.25 * len(logs)]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    walls = set()
    for i, log in enumerate(logs):
        color = colors[i % len(colors)]
        label = run_label(log, logs)
        s = log.signals
        t = s["t"]
        rate = log.rate_hz or (1.0 / np.median(np.diff(t)) if len(t) > 1 else 1.0)
        period = 1.0 / rate
        ax_x.plot(*envelope(t, s["x"] * 1e3), color=color, lw=1.0, label=label)
        ax_e.plot(*envelope(t, s["E"] * 1e3), color=color, lw=1.2, label=label)
        replayed = log.streams.get(_REPLAY_TOPIC)
        if replayed is not None and "E" in replayed:
            rep = log.metadata.get("hapticd.logs.replay", {})
            what = rep.get("changed") or "same settings"
            ax_e.plot(*envelope(replayed["t"], replayed["E"] * 1e3), color=color, lw=1.2,
                      ls="--", label=f"{label}, replayed ({what})")
        contact = (s["flags"] & CONTACT) != 0
        ax_c.broken_barh(_intervals(t, contact, period), (i - 0.35, 0.7), color=color)
        first = np.flatnonzero(contact)
        if len(first):
            ax_x.axvline(t[first[0]], color=color, lw=0.8, ls=":", alpha=0.8)
        faults = np.flatnonzero(s["flags"] & FAULT)
        reasons = [e.get("message", "") for e in log.events if e.get("kind") == "fault"]
        for k in faults[:20]:
            for ax in (ax_x, ax_e, ax_c):
                ax.axvline(t[k], color="red", lw=1.2)
            ax_x.annotate(f"fault{': ' + reasons[0] if reasons else ''}", (t[k], 1.0),
                          xycoords=("data", "axes fraction"), xytext=(3, -12),
                          textcoords="offset points", color="red", fontsize=8)
        cfg = log.metadata.get("hapticd.config", {})
        try:
            walls.add(float(cfg["protocol.start_distance"]))
        except (KeyError, ValueError):
            pass
    for w in sorted(walls):  # named in the legend: a label on the line sat on the traces
        ax_x.axhline(w * 1e3, color="0.35", lw=1.0, ls="--", label=f"wall x_w = {w * 1e3:g} mm")
    ax_e.axhline(0.0, color="0.6", lw=0.8)
    ax_x.set_ylabel("position x (mm)")
    ax_e.set_ylabel("ΔP-PC energy E (mJ)")
    ax_c.set_yticks(range(len(logs)))
    ax_c.set_yticklabels([run_label(log, logs) for log in logs], fontsize=8)
    ax_c.set_ylim(-0.6, len(logs) - 0.4)
    ax_c.invert_yaxis()
    ax_c.set_ylabel("in contact", fontsize=9)
    ax_c.set_xlabel("time (s)")
    for ax in (ax_x, ax_e):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    ax_c.grid(True, axis="x", alpha=0.3)
    ax_x.set_xlim(left=0.0)
    if title is None:
        devices = sorted({log.run.get("device", "?") for log in logs})
        title = (f"Wall hit on {', '.join(devices)}: handle position and ΔP-PC energy "
                 f"(first contact dotted, faults red)")
    ax_x.set_title(title, fontsize=10)
    fig.savefig(out, format=fmt, dpi=200 if fmt == "png" else None)
    plt.close(fig)
    return out
