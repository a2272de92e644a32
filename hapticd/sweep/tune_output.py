"""What ``hapticd tune`` leaves behind (:mod:`hapticd.sweep.search`): the ranking as a
table and as data, the winner's overlay, and the winner's map beside the config's own."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hapticd import __version__
from hapticd.config import Config
from hapticd.sweep.candidates import overlay_yaml, set_words
from hapticd.sweep.search import Score, TuneResult
from hapticd.sweep.zmap import B_KEY, K_KEY, plot_map

__all__ = ["ranking_table", "ranking_data", "write_overlay", "tune_figure"]


def _fmt(v: float | None, unit: str, form: str = ".4g") -> str:
    return "—" if v is None else f"{v:{form}} {unit}"


def _settling(s: Score) -> str:
    """The wall hit's settling time, or why there is none (not settled, a fault, ...)."""
    if s.settling is not None:
        return f"{s.settling * 1e3:.3g} ms"
    return s.settle_why or "—"


def ranking_table(result: TuneResult) -> str:
    head = ("rank", "candidate", "Z-width area", "K_max at B_e", "wall-hit settling", "note")
    rows = []
    for n, s in enumerate(result.ranking, 1):
        note = s.excluded or ("the config's own" if s is result.own else "")
        rows.append((str(n), s.candidate.label, _fmt(s.area, "N²·s/m²"),
                     _fmt(s.k_max, "N/m", "g"),
                     _settling(s),
                     note))
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head).rstrip()] + [fmt.format(*r).rstrip() for r in rows])


def _score(s: Score) -> dict[str, Any]:
    return {"candidate": s.candidate.label, "overlay": s.candidate.overlay(),
            "area": s.area, "coarse_area": s.coarse_area, "k_max": s.k_max,
            "settling_time": s.settling, "wall_hit": s.settle_why or None, "rms": s.rms,
            "excluded": s.excluded or None}


def ranking_data(result: TuneResult) -> dict[str, Any]:
    o = result.options
    return {"hapticd": __version__, "protocols": list(o.protocols),
            "ranking": [_score(s) for s in result.ranking], "own": _score(result.own),
            "fine": {"stiffness": list(o.fine.ks), "damping": list(o.fine.bs)},
            "coarse": {"stiffness": list(o.coarse.ks), "damping": list(o.coarse.bs)},
            "k_line": list(o.k_line), "points": result.points, "seconds": result.seconds}


def write_overlay(result: TuneResult, base: Config, path: Path) -> list[str]:
    """Write the winner's overlay to ``path``; its ``--set`` words."""
    w = result.winner
    header = [f"hapticd tune {__version__} on {base.source}: the widest stable region of "
              f"{' and '.join(result.options.protocols)}",
              f"{w.candidate.label}: Z-width area {w.area:.4g} N²·s/m² (the config's own "
              f"gains: {result.own.area:.4g}), K_max {w.k_max} N/m at B_e "
              f"{base.wall.damping:g} N·s/m",
              "use it: hapticd run CONFIG --set THIS.yaml"]
    path.write_text(overlay_yaml(w.candidate, header), encoding="utf-8")
    return set_words(w.candidate)


def tune_figure(result: TuneResult, base: Config, path: Path) -> Path:
    """The winner's stable region beside the config's own gains', on the fine plane."""
    o = result.options
    chosen = [("tuned: " + result.winner.candidate.label, result.winner)]
    if result.own is not result.winner:
        chosen.append(("own: " + result.own.candidate.label, result.own))
    rows = [{"tune": label, K_KEY: k, B_KEY: b, "stable": stable}
            for label, s in chosen for (k, b), stable in s.stable.items()]
    axes = {"tune": tuple(label for label, _ in chosen), K_KEY: o.fine.ks, B_KEY: o.fine.bs}
    return plot_map(rows, axes, path,
                    title=f"hapticd tune: {' and '.join(o.protocols)}, "
                          f"{base.protocol.duration:g} s at {base.loop.rate_hz:g} Hz "
                          f"({base.source})",
                    plant_damping=getattr(base.driver.params, "damping", None),
                    period=base.period)
