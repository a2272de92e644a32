"""Z-width maps from a sweep's rows: the area of each combination's stable region in the
K_e–B_e plane (the summary table), and the classic figure (matplotlib).

A combination is one value of every axis other than ``wall.stiffness`` and
``wall.damping`` (estimator, PC, δv, rate, ...). Its Z-width area is the number of stable
grid points times the grid cell ΔK_e·ΔB_e (N²·s/m²): the stable region, to one cell.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from hapticd.output import write_output

__all__ = ["K_KEY", "B_KEY", "combinations", "summary_rows", "summary_table", "plot_map",
           "passivity_bound", "paper_sets"]

K_KEY, B_KEY = "wall.stiffness", "wall.damping"


def _step(values: tuple) -> float:
    vals = sorted(set(float(v) for v in values))
    return (vals[-1] - vals[0]) / (len(vals) - 1) if len(vals) > 1 else 1.0


def _label(combo: tuple, keys: list[str]) -> str:
    parts = []
    for key, value in zip(keys, combo):
        if key == "passivity.enabled":
            parts.append(f"PC {'on' if value else 'off'}")
        else:
            parts.append(f"{key.split('.', 1)[1]} {value:g}" if isinstance(value, float)
                         else f"{value}")
    return ", ".join(parts) or "all points"


def combinations(rows: list[dict[str, Any]], keys: list[str]) -> dict[tuple, list[dict]]:
    """Rows grouped by their values of the axes other than K_e and B_e."""
    other = [k for k in keys if k not in (K_KEY, B_KEY)]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        groups[tuple(row[k] for k in other)].append(row)
    return dict(groups)


def paper_sets(rows: list[dict[str, Any]], keys: list[str]) -> list[dict[str, Any]]:
    """The PC-off rows whose parameter set (every axis but passivity.enabled) has both
    halves of the paper's Figs. 6-7: its PC-off and PC-on rows both ``paper``."""
    other = [k for k in keys if k != "passivity.enabled"]
    on = {tuple(r[k] for k in other) for r in rows
          if r["passivity.enabled"] and _true(r["paper"])}
    return sorted((r for r in rows if not r["passivity.enabled"] and _true(r["paper"])
                   and tuple(r[k] for k in other) in on), key=lambda r: r["point"])


def _true(cell: Any) -> bool:
    return cell is True or cell == "true"


def summary_rows(rows: list[dict[str, Any]], axes: dict[str, tuple]) -> list[dict]:
    """Per combination: its label, stable points, and Z-width area."""
    keys = list(axes)
    other = [k for k in keys if k not in (K_KEY, B_KEY)]
    dk = _step(axes[K_KEY]) if K_KEY in axes else 1.0
    db = _step(axes[B_KEY]) if B_KEY in axes else 1.0
    out = []
    for combo, group in sorted(combinations(rows, keys).items(), key=lambda kv: str(kv[0])):
        stable = [r for r in group if r["stable"]]
        b_at_k_max = None  # the least damping that renders the stiffest wall of the grid
        if K_KEY in axes and B_KEY in axes:
            k_max = max(float(k) for k in axes[K_KEY])
            bs = [float(r[B_KEY]) for r in stable if float(r[K_KEY]) == k_max]
            b_at_k_max = min(bs) if bs else None
        out.append({"combination": _label(combo, other), **dict(zip(other, combo)),
                    "points": len(group), "stable": len(stable),
                    "area": len(stable) * dk * db, "b_min_at_k_max": b_at_k_max})
    return out


def summary_table(summary: list[dict]) -> str:
    head = ("combination", "stable", "Z-width area", "least stable B_e at the largest K_e")
    lines = [(s["combination"], f"{s['stable']}/{s['points']}",
              f"{s['area']:.4g} N²·s/m²",
              "none stable" if s["b_min_at_k_max"] is None else f"{s['b_min_at_k_max']:g} N·s/m")
             for s in summary]
    widths = [max(len(h), *(len(l[i]) for l in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head)] + [fmt.format(*l).rstrip() for l in lines])


def passivity_bound(plant_damping: float, period: float) -> tuple[list[float], list[float]]:
    """The Colgate–Schenkel passivity bound B > K_e T/2 + |B_e|, as the line
    B_e = B - K_e T/2 from (0, B) to (2B/T, 0) in the K_e–B_e plane."""
    return [0.0, 2.0 * plant_damping / period], [plant_damping, 0.0]


def plot_map(rows: list[dict[str, Any]], axes: dict[str, tuple], path: str | Path, *,
             title: str, plant_damping: float | None, period: float | None) -> Path:
    """The K_e–B_e plane, each combination's stable region outlined and shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = list(axes)
    other = [k for k in keys if k not in (K_KEY, B_KEY)]
    ks = sorted(set(float(v) for v in axes[K_KEY]))
    bs = sorted(set(float(v) for v in axes[B_KEY]))
    fig, ax = plt.subplots(figsize=(7.5, 5.2), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    handles = []
    groups = sorted(combinations(rows, keys).items(), key=lambda kv: str(kv[0]))
    for n, (combo, group) in enumerate(groups):
        grid = np.zeros((len(bs), len(ks)))
        for r in group:
            grid[bs.index(float(r[B_KEY])), ks.index(float(r[K_KEY]))] = 1.0 if r["stable"] else 0.0
        c = colors[n % len(colors)]
        ax.contourf(ks, bs, grid, levels=[0.5, 1.5], colors=[c], alpha=0.12)
        if grid.min() < 0.5 < grid.max():
            ax.contour(ks, bs, grid, levels=[0.5], colors=[c], linewidths=1.8)
        stable = np.argwhere(grid > 0.5)
        ax.plot([ks[j] for _, j in stable], [bs[i] for i, _ in stable], ".", ms=2.5,
                color=c, alpha=0.6)
        handles.append(plt.Line2D([], [], color=c, lw=2,
                                  label=f"{_label(combo, other)}: {int(grid.sum())} stable"))
    if plant_damping is not None and period is not None:
        kx, by = passivity_bound(plant_damping, period)
        ax.plot(kx, by, "k--", lw=1.2)
        handles.append(plt.Line2D([], [], color="k", ls="--",
                                  label="passivity bound B > K_e T/2 + |B_e|"))
    ax.set_xlim(ks[0], ks[-1])
    ax.set_ylim(bs[0], bs[-1])
    ax.set_xlabel("virtual stiffness K_e (N/m)")
    ax.set_ylabel("virtual damping B_e (N·s/m)")
    ax.set_title(title, fontsize=10)
    ax.legend(handles=handles, fontsize=8, loc="upper left", framealpha=0.85)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    try:
        write_output(path, lambda name: fig.savefig(name, format=path.suffix[1:] or "png"))
    finally:
        plt.close(fig)
    return path
