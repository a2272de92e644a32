"""What a run reports when it ends, and the summary table ``hapticd run`` prints."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hapticd.control.metrics import InteractiveMetrics, WallHitMetrics
from hapticd.units import growth_text, si, si_amplitude

__all__ = ["RunReport", "summary_table", "wall_hit_rows", "format_table", "sustained_text",
           "NO_WALL"]

#: What the contact figures of a scene without a wall ahead say instead of numbers.
NO_WALL = "— (no wall ahead in this scene)"


@dataclass
class RunReport:
    pc: bool
    log_path: Path
    metrics: WallHitMetrics | InteractiveMetrics
    ticks: int
    wall_time: float  # s
    fault: str | None
    stopped: str | None = None  # "by SIGTERM after N of M ticks": stopped from outside
    wall_ahead: bool = True  # False: a scene without a wall ahead, never in contact
    count: float | None = None  # m: one encoder count, the resolution of x

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.metrics.duration / self.wall_time if self.wall_time > 0 else float("inf")


def wall_hit_rows(m: WallHitMetrics, count: float | None = None) -> list[tuple[str, str]]:
    """A wall hit's figures as every summary prints them (``hapticd run``, ``resim``):
    (label, text) per row, the oscillation in contact last; amplitudes below one encoder
    ``count`` (m) as such (:func:`~hapticd.units.si_amplitude`)."""
    return [
        ("first contact", si(m.first_contact, "s", "no contact")),
        ("contact exits (bounces)", str(m.contact_exits)),
        ("settling time after contact",
         si(m.settling_time, "s", "not settled" if m.first_contact is not None else "—")),
        ("E final", si(m.E_final, "J")),
        ("E min", si(m.E_min, "J")),
        ("E drift, last quarter", si(m.E_drift, "W")),
        ("peak wall force", si(m.peak_wall_force, "N")),
        ("v_m alternating, RMS", si(m.vm_alt_rms, "m/s")),
        ("energy the PC injected", si(m.pc_injected, "J")),
        ("oscillation in contact", si(m.oscillation_hz, "Hz", "none")),
        ("envelope growth", growth_text(m.envelope_growth, m.amplitude_first,
                                        m.amplitude_last, m.duration, count)),
        ("amplitude A1, first half", si_amplitude(m.amplitude_first, count)),
        ("amplitude A2, second half", si_amplitude(m.amplitude_last, count)),
        ("sustained oscillation", sustained_text(m, count)),
    ]


def sustained_text(m: WallHitMetrics, count: float | None = None) -> str:
    """The sustained oscillation in contact (down to one count) in one cell."""
    if m.sustained_hz is None:
        return "none"
    return (f"{si(m.sustained_hz, 'Hz')}, ±{m.sustained_counts:.3g} counts "
            f"({si_amplitude(m.sustained_amplitude, count)}), "
            f"{100 * m.sustained_share:.0f} % of contact")


def speed_text(speed: float) -> str:
    """Simulated seconds per wall second as ``15x``, ``1x`` or ``0.22x`` (a run slower
    than real time, a board's or a loaded host's, is not ``0x``)."""
    return f"{speed:.0f}x" if speed >= 9.5 else f"{speed:.2g}x"


def format_table(rows: list[tuple[str, list[str]]]) -> str:
    """Rows of (label, cells) as aligned columns: the labels, then a column per cell."""
    width = max(len(label) for label, _ in rows)
    col = max(len(c) for _, cells in rows for c in cells) + 2
    return "\n".join(f"{label:<{width}}  " + "".join(f"{c:<{col}}" for c in cells).rstrip()
                     for label, cells in rows)


def summary_table(reports: list[RunReport]) -> str:
    """The per-run summary, one column per run, then where the logs are."""
    rows = [("", [f"PC {'on' if r.pc else 'off'}" for r in reports])]

    def row(label: str, cells) -> None:
        rows.append((label, [cells(r) for r in reports]))

    if reports and isinstance(reports[0].metrics, InteractiveMetrics):
        _interactive_rows(row, all(getattr(r, "wall_ahead", True) for r in reports))
    elif reports:
        figures = [wall_hit_rows(r.metrics, getattr(r, "count", None)) for r in reports]
        rows += [(label, [f[i][1] for f in figures])
                 for i, (label, _) in enumerate(figures[0])]
    row("ticks simulated", lambda r: f"{r.ticks} ({r.metrics.duration:g} s)")
    row("wall time", lambda r: f"{r.wall_time:.3f} s ({speed_text(r.speed)} real time)")
    row("fault", lambda r: r.fault or "none")
    if any(getattr(r, "stopped", None) for r in reports):
        row("stopped", lambda r: getattr(r, "stopped", None) or "no")
    lines = [format_table(rows)]
    lines += [f"log ({'PC on' if r.pc else 'PC off'}): {r.log_path}" for r in reports]
    return "\n".join(lines)


def _interactive_rows(row, wall_ahead: bool = True) -> None:
    """The rows of an interactive session (:class:`InteractiveMetrics`); without a wall
    ahead (a scene of a texture, a spring ...) the contact figures measure nothing, and
    one row says so in their place."""
    if wall_ahead:
        row("contacts", lambda r: str(r.metrics.contacts))
        row("contact time", lambda r: si(r.metrics.contact_time, "s"))
    else:
        row("contacts", lambda r: NO_WALL)
    row("peak force rendered", lambda r: si(r.metrics.peak_force, "N"))
    if wall_ahead:
        row("peak penetration", lambda r: si(r.metrics.peak_penetration, "m"))
    row("E final", lambda r: si(r.metrics.E_final, "J"))
    row("E min", lambda r: si(r.metrics.E_min, "J"))
    if wall_ahead:
        row("E drift in contact", lambda r: si(r.metrics.E_drift_contact, "W"))
        row("PC active in contact", lambda r: f"{100 * r.metrics.pc_active:.1f} %")
    row("force limited", lambda r: f"{r.metrics.force_limited} ticks")
