"""The paper's figures from logs: position vs time and ΔP-PC energy vs time (Figs. 4-7).

One figure, panels sharing the time axis: by default the handle position x (mm) with the
wall at x_w, the energy E in the ΔP-PC block (mJ), and a strip showing when each run was
in contact with the wall; ``signals`` picks other panels (any logged signal, and
``contact``). Several runs are overlaid (PC off vs on), each in its own colour; faults
are red lines. A replay file's replayed signal is drawn dashed beside the recorded one.
The gains the runs share are printed under the title (those that differ are in each
run's label), and one legend below the panels names runs, wall, first contact and faults
with their reasons, so that no label sits on a trace. Long runs are drawn from a min/max
envelope per pixel column, so a 10-minute log plots in about a second and its
oscillations still show. PDFs and EPS embed TrueType (Type 42) fonts, not Type 3.

matplotlib is imported when a figure is made (with the Agg backend: no display needed).
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

import numpy as np

from hapticd.control.record import CONTACT, FAULT
from hapticd.logs.reader import Log, LogError
from hapticd.logs.scene_topic import read_scene, scene_labels
from hapticd.output import write_output

__all__ = ["FORMATS", "PANELS", "DEFAULT_PANELS", "plot_logs", "envelope", "run_label",
           "gains_line", "panel_signals"]

FORMATS = ("png", "svg", "pdf")
_WIDTH_PX = 2000  # envelope columns: about the figure's width in pixels at 200 dpi
_REPLAY_TOPIC = "/hapticd/replay"
# panel -> (axis label, scale from the logged unit)
PANELS = {
    "x": ("position x (mm)", 1e3), "E": ("ΔP-PC energy E (mJ)", 1e3),
    "dE": ("dE (µJ)", 1e6),
    "v_e": ("v_e (mm/s)", 1e3), "v_m": ("v_m (mm/s)", 1e3),
    "v_c": ("v_c (mm/s)", 1e3), "f_e": ("wall force f_e (N)", 1.0),
    "f_c": ("f_c (N)", 1.0), "f_h": ("push f_h (N)", 1.0),
    "current": ("current (A)", 1.0), "counts": ("encoder (counts)", 1.0),
    "lateness_ns": ("lateness (µs)", 1e-3), "compute_ns": ("compute time (µs)", 1e-3),
    "contact": ("in contact", 1.0),
    "scene": ("scene object forces (N)", 1.0),  # /hapticd/scene, one line per object
}
# The figure's title, by the runs' protocol.kind.
_PROTOCOL_TITLES = {"wall_hit": "Wall hit", "in_contact": "In-contact test", "chirp": "Chirp",
                    "interactive": "Interactive session"}

DEFAULT_PANELS = ("x", "E", "contact")
# (config key, name, unit, the estimator kinds it belongs to; None: every run)
_GAINS = (("estimator.kind", "estimator", "", None),
          ("estimator.alpha", "α", "m/s²", ("levant", "implicit")),
          ("estimator.lambda", "λ", "", ("levant", "implicit")),
          ("estimator.cutoff_hz", "cut-off", "Hz", ("fdm_lowpass",)),
          ("estimator.epsilon", "ε", "s", ("hgo",)),
          ("wall.stiffness", "K_e", "N/m", None), ("wall.damping", "B_e", "N·s/m", None),
          ("passivity.dv", "δv", "m/s", None), ("passivity.variant", "PC variant", "", None),
          ("protocol.force", "f_h", "N", None), ("loop.rate_hz", "rate", "Hz", None))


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


def _config(log: Log) -> dict[str, str]:
    return log.metadata.get("hapticd.config", {})


def run_label(log: Log, others: Sequence[Log] = ()) -> str:
    """'PC on' / 'PC off', plus what tells this run apart from the others."""
    pc = {True: "PC on", False: "PC off", None: "PC ?"}[log.pc]
    cfg = _config(log)
    keys = ("estimator.kind", "estimator.alpha", "estimator.lambda", "estimator.output",
            "estimator.cutoff_hz", "estimator.epsilon", "passivity.dv", "passivity.variant",
            "wall.stiffness", "wall.damping", "driver.kind")
    differing = [k for k in keys if len({_config(o).get(k) for o in (log, *others)}) > 1]
    extra = ", ".join(f"{k.split('.')[1]} {cfg.get(k, '?')}" for k in differing)
    same_pc = sum(1 for o in others if o.pc == log.pc and o is not log)
    if not extra and same_pc:
        extra = log.path.stem
    return f"{pc} ({extra})" if extra else pc


def _number(text: str) -> str:
    try:
        return f"{float(text):g}"
    except ValueError:
        return text


def gains_line(logs: Sequence[Log]) -> str:
    """The settings every run shares, in words: 'estimator levant, α 12 m/s², ...'."""
    parts = []
    kinds = {_config(log).get("estimator.kind", "levant") for log in logs}
    pushed = all(_config(log).get("protocol.kind") != "interactive" for log in logs)
    for key, name, unit, only in _GAINS:
        values = {_config(log).get(key) for log in logs}
        if len(values) != 1 or None in values or (only and not kinds <= set(only)):
            continue  # differs between runs (see the labels), or not this estimator's
        if key == "protocol.force" and not pushed:
            continue  # an interactive session's protocol pushes with nothing (f_h = 0)
        value = values.pop()
        parts.append(f"{name} {_number(value)} {unit}".rstrip())
    return ", ".join(parts)


def panel_signals(panels: Sequence[str]) -> list[str]:
    """The signals a figure of ``panels`` reads from each log."""
    return sorted({"t", "flags", *(p for p in panels if p not in ("contact", "scene"))})


def _need(log: Log, panels: Sequence[str]) -> None:
    if "scene" in panels and "scene.1.kind" not in _config(log):
        raise LogError(f"{log.path}: the scene panel needs a run with a scene: (this "
                       f"log's run had the one wall of its wall: section)")
    missing = [n for n in panel_signals(panels) if n not in log.signals]
    if missing:
        raise LogError(f"{log.path}: plotting needs the signal(s) {', '.join(missing)}, "
                       f"which this log lacks (it has: {', '.join(log.signals) or 'none'})")


def _window(t: np.ndarray, time_range: tuple[float | None, float | None] | None) -> slice:
    if time_range is None:
        return slice(None)
    lo, hi = time_range
    a = 0 if lo is None else int(np.searchsorted(t, lo, "left"))
    b = len(t) if hi is None else int(np.searchsorted(t, hi, "right"))
    return slice(a, b)


def plot_logs(logs: Sequence[Log], out: str | Path, title: str | None = None, *,
              signals: Sequence[str] | None = None, size: tuple[float, float] | None = None,
              time_range: tuple[float | None, float | None] | None = None) -> Path:
    """Draw ``signals`` (panels, default :data:`DEFAULT_PANELS`) of ``logs`` into ``out``
    (the format from its suffix: .png, .svg or .pdf), ``size`` (width, height) inches,
    over ``time_range`` (start, end) s, either end None for the log's own."""
    out = Path(out)
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise LogError(f"{out}: unknown figure format {out.suffix or '(no suffix)'!r}; "
                       f"allowed: {', '.join('.' + f for f in FORMATS)}")
    panels = list(signals) if signals else list(DEFAULT_PANELS)
    unknown = [p for p in panels if p not in PANELS]
    if unknown:
        raise LogError(f"no panel {', '.join(unknown)}; panels: {', '.join(PANELS)}")
    if not logs:
        raise LogError("no logs to plot")
    for log in logs:
        _need(log, panels)
    try:
        import matplotlib
    except ImportError:  # a regular dependency; missing only after pip install --no-deps
        raise LogError("hapticd plot needs matplotlib, which is not installed: "
                       "pip install matplotlib") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Type 42 (TrueType) fonts: IEEE's PDF checks refuse matplotlib's default Type 3.
    # The type scales with the width: 10 pt at 9 in, 7 pt in one 3.5-in IEEE column.
    width = size[0] if size else 9.0
    with matplotlib.rc_context({"pdf.fonttype": 42, "ps.fonttype": 42,
                                "font.size": min(max(width / 9.0 * 10.0, 6.5), 10.0)}):
        fig = _figure(plt, logs, panels, title, size, time_range)
        write_output(out, lambda name: fig.savefig(name, format=fmt,
                                                   dpi=200 if fmt == "png" else None),
                     [log.path for log in logs])
    plt.close(fig)
    return out


def _figure(plt, logs, panels, title, size, time_range):
    strip = 0.35 + 0.25 * len(logs)
    ratios = [strip if p == "contact" else 3.0 for p in panels]
    if size is None:  # title, gains and legend; 2.9 in a signal; the contact strip
        size = (9.0, 1.5 + sum(2.9 if p != "contact" else strip + 0.2 for p in panels))
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=size, squeeze=False,
                             layout="constrained", gridspec_kw={"height_ratios": ratios})
    axes = dict(zip(panels, axes[:, 0]))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    handles: list = []  # (handle, label) for the one legend
    walls, ends, fault_notes, first_contact = set(), [], [], False
    scenes = any(scene_labels(_config(log)) for log in logs)  # f_e: the objects' sum
    for i, log in enumerate(logs):
        color = colors[i % len(colors)]
        label = run_label(log, logs)
        s = log.signals
        win = _window(s["t"], time_range)
        t, flags = s["t"][win], s["flags"][win]
        if len(t):
            ends.append(float(t[-1]))
        rate = log.rate_hz or (1.0 / np.median(np.diff(t)) if len(t) > 1 else 1.0)
        for name, ax in axes.items():
            if name == "contact":
                ax.broken_barh(_intervals(t, (flags & CONTACT) != 0, 1.0 / rate),
                               (i - 0.35, 0.7), color=color)
                continue
            if name == "scene":
                _scene_lines(ax, log, time_range, i, len(logs), handles)
                continue
            scale = PANELS[name][1]
            (line,) = ax.plot(*envelope(t, s[name][win] * scale), color=color, lw=1.1)
            if name == panels[0]:
                handles.append((line, label))
            replayed = log.streams.get(_REPLAY_TOPIC)
            if replayed is not None and name in replayed and name not in ("x", "counts"):
                rt = replayed["t"]
                rwin = _window(rt, time_range)
                what = log.metadata.get("hapticd.logs.replay", {}).get("changed") or \
                    "same settings"
                (dashed,) = ax.plot(*envelope(rt[rwin], replayed[name][rwin] * scale),
                                    color=color, lw=1.1, ls="--")
                replay_label = f"{label}, replayed ({what})"
                if replay_label not in (lbl for _, lbl in handles):
                    handles.append((dashed, replay_label))
        contact = np.flatnonzero(flags & CONTACT)
        if len(contact) and "x" in axes:
            axes["x"].axvline(t[contact[0]], color=color, lw=0.8, ls=":", alpha=0.8)
            first_contact = True
        reasons = [e.get("message", "") for e in log.events if e.get("kind") == "fault"]
        for k in np.flatnonzero(flags & FAULT)[:20]:
            for ax in axes.values():
                ax.axvline(t[k], color="red", lw=1.2)
            fault_notes.append(f"fault, {label}, at {t[k]:.4g} s"
                               + (f": {reasons[0]}" if reasons else ""))
        try:
            if _has_wall_ahead(_config(log)):
                walls.add(float(_config(log)["protocol.start_distance"]))
        except (KeyError, ValueError):
            pass
    if "x" in axes:
        for w in sorted(walls):
            wl = axes["x"].axhline(w * 1e3, color="0.35", lw=1.0, ls="--")
            handles.append((wl, f"wall x_w = {w * 1e3:g} mm"))
        if first_contact:
            handles.append((plt.Line2D([], [], color="0.3", lw=0.8, ls=":"),
                            "first contact"))
    for note in dict.fromkeys(fault_notes[:4]):  # the first few, once each
        handles.append((plt.Line2D([], [], color="red", lw=1.2), note))
    for name, ax in axes.items():
        if name == "contact":
            ax.set_yticks(range(len(logs)))
            ax.set_yticklabels([run_label(log, logs) for log in logs], fontsize="small")
            ax.set_ylim(-0.6, len(logs) - 0.4)
            ax.invert_yaxis()
            ax.set_ylabel("in contact", fontsize="small")
            ax.grid(True, axis="x", alpha=0.3)
        else:
            ax.set_ylabel("rendered force f_e (N)" if name == "f_e" and scenes
                          else PANELS[name][0])
            ax.grid(True, alpha=0.3)
            if name == "E":
                ax.axhline(0.0, color="0.6", lw=0.8)
    bottom = axes[panels[-1]]
    bottom.set_xlabel("time (s)")
    lo = 0.0 if time_range is None or time_range[0] is None else time_range[0]
    hi = max(ends, default=None) if time_range is None or time_range[1] is None \
        else time_range[1]
    if hi is not None and hi > lo:  # a little room past the end: a last-tick fault shows
        bottom.set_xlim(lo, hi + (0.015 * (hi - lo) if fault_notes else 0.0))
    else:
        bottom.set_xlim(left=lo)
    if title is None:
        devices = sorted({log.run.get("device", "?") for log in logs})
        shown = ", ".join(("rendered force f_e" if p == "f_e" and scenes
                           else PANELS[p][0].split(" (")[0]) for p in panels if p != "contact")
        runs = " / ".join(dict.fromkeys(
            _PROTOCOL_TITLES.get(log.run.get("protocol", "wall_hit"), "Run") for log in logs))
        title = f"{runs} on {', '.join(devices)}: {shown}"
    chars = int(size[0] * 13 * 10 / plt.rcParams["font.size"])  # of small text, across
    fig.suptitle(textwrap.fill(title, int(chars * 0.8)), fontsize="medium")
    gains = gains_line(logs)
    if gains:
        axes[panels[0]].set_title(textwrap.fill(gains, chars - 10), fontsize="small",
                                  color="0.25")
    longest = max((len(lbl) for _, lbl in handles), default=1)
    ncols = max(1, min(3, len(handles), chars // (longest + 8)))
    labels = [textwrap.fill(lbl, chars // ncols - 8) for _, lbl in handles]
    fig.legend([h for h, _ in handles], labels, loc="outside lower center", ncols=ncols,
               fontsize="small", frameon=False)
    return fig


def _has_wall_ahead(flat: dict[str, str]) -> bool:
    """The log's run rendered a wall at x_w = protocol.start_distance: the ``wall:``
    section, or a scene with a wall ahead (a chirp renders none)."""
    if flat.get("protocol.kind") == "chirp":
        return False
    kinds = [label.split(" ", 1)[1] for label in scene_labels(flat)]
    return not kinds or any(kind == "wall" and flat.get(f"scene.{n}.side", "ahead") == "ahead"
                            for n, kind in enumerate(kinds, 1))


def _scene_lines(ax, log: Log, time_range, run: int, runs: int, handles: list) -> None:
    """Each scene object's force from the log's /hapticd/scene, a colour per object (a
    line style per run when there are several)."""
    import matplotlib.pyplot as plt

    cols = read_scene(str(log.path))
    if not len(cols["t"]):
        raise LogError(f"{log.path}: no /hapticd/scene messages (a log written before "
                       f"hapticd logged each object's force)")
    win = _window(cols["t"], time_range)
    style = ("-", "--", ":", "-.")[run % 4]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, label in enumerate(scene_labels(_config(log)), 1):
        (line,) = ax.plot(*envelope(cols["t"][win], cols[f"f_{n}"][win]), lw=0.9, ls=style,
                          color=colors[(runs + n - 1) % len(colors)])  # not a run's colour
        text = f"scene {label}" + (f", {run_label(log)}" if runs > 1 else "")
        if text not in (lbl for _, lbl in handles):
            handles.append((line, text))
