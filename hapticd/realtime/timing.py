"""Timing of a real-time run: lateness and compute time of every tick, and the summary.

:class:`TimingStats` takes the records as the logger receives them and keeps histograms
(fixed memory, however long the run), so percentiles come from every logged tick.
:func:`timing_summary` joins them with what the real-time process counted itself (late
ticks, missed periods, the exact maximum lateness) and what the ring saw (high-water
mark, drops) into a :class:`TimingSummary`, printed at the end of a run and stored in the
log as the ``hapticd.realtime.timing`` metadata record.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from hapticd.control.record import FAULT

__all__ = ["Histogram", "TimingStats", "TimingSummary", "timing_summary"]


class Histogram:
    """Counts of non-negative ns values: 10 ns bins to 100 µs, 1 µs bins to 100 ms,
    1 ms bins to 10 s, one bin beyond; the exact maximum is kept as well."""

    EDGES = np.concatenate([np.arange(0, 100_000, 10), np.arange(100_000, 100_000_000, 1_000),
                            np.arange(100_000_000, 10_000_000_001, 1_000_000)])

    def __init__(self) -> None:
        self.counts = np.zeros(len(self.EDGES), np.int64)
        self.n = 0
        self.max = 0

    def add(self, values: np.ndarray) -> None:
        if not len(values):
            return
        values = np.maximum(values, 0)
        idx = np.searchsorted(self.EDGES, values, side="right") - 1
        binned = np.bincount(idx)
        self.counts[:len(binned)] += binned
        self.n += len(values)
        self.max = max(self.max, int(values.max()))

    def percentile(self, q: float) -> float:
        """The q-th percentile (ns): the middle of the bin that holds it; 0 when empty."""
        if not self.n:
            return 0.0
        rank = max(int(np.ceil(q / 100.0 * self.n)), 1)
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        if i + 1 >= len(self.EDGES):
            return float(self.max)
        return min((self.EDGES[i] + self.EDGES[i + 1]) / 2.0, float(self.max))


class TimingStats:
    """Lateness and compute time of the logged ticks (faulted ticks left out), the late
    ones, and the tick numbers that never arrived."""

    def __init__(self, late_ns: int):
        self.late_ns = int(late_ns)
        self.lateness = Histogram()
        self.compute = Histogram()
        self.ticks = 0
        self.late = 0
        self.absent = 0  # tick numbers skipped between logged ticks (missed or dropped)
        self.last_tick: int | None = None

    def update(self, records: np.ndarray) -> None:
        if not len(records):
            return
        ok = records[(records["flags"] & FAULT) == 0]
        self.lateness.add(ok["lateness_ns"])
        self.compute.add(ok["compute_ns"])
        self.late += int(np.count_nonzero(ok["lateness_ns"] >= self.late_ns))
        ticks = records["tick"]
        first = ticks[0] if self.last_tick is None else self.last_tick + 1
        self.absent += int(ticks[-1] - first + 1 - len(ticks))
        self.last_tick = int(ticks[-1])
        self.ticks += len(records)


@dataclass
class TimingSummary:
    """The end-of-run timing figures (ns unless said otherwise)."""

    rate_hz: float
    ticks_planned: int
    ticks_covered: int  # run or skipped, up to where the run ended
    ticks_run: int
    ticks_logged: int
    lateness_p50: float
    lateness_p99: float
    lateness_p999: float
    lateness_max: int
    late_threshold: int
    late_ticks: int
    missed_periods: int
    longest_late_run: int
    compute_p50: float
    compute_p99: float
    compute_max: int
    dropped: int
    ring_capacity: int
    ring_high_water: int
    rt_cpu: float | None  # fraction of one CPU the real-time process used
    wait: str
    setup: dict[str, str] = field(default_factory=dict)
    source: str = "real-time process"  # where the tick counts come from

    @property
    def late_fraction(self) -> float:
        return self.late_ticks / self.ticks_run if self.ticks_run else 0.0

    def as_metadata(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for k, v in asdict(self).items():
            if k == "setup":
                out.update({f"setup.{name}": text for name, text in v.items()})
            else:
                out[k] = "" if v is None else repr(v) if isinstance(v, float) else str(v)
        out["late_percent"] = repr(100.0 * self.late_fraction)
        return out

    def rows(self) -> list[tuple[str, str]]:
        us = lambda ns: f"{ns / 1e3:.3g}"  # noqa: E731
        rows = [
            ("lateness p50 / p99 / p99.9 / max",
             f"{us(self.lateness_p50)} / {us(self.lateness_p99)} / {us(self.lateness_p999)} / "
             f"{us(self.lateness_max)} µs"),
            (f"late ticks (>= {us(self.late_threshold)} µs)",
             f"{self.late_ticks} of {self.ticks_run} ({100 * self.late_fraction:.3f} %)"),
            ("missed periods (skipped)",
             f"{self.missed_periods} ({100 * self.missed_periods / max(self.ticks_covered, 1):.3f} %)"),
            ("longest run late/after missed", str(self.longest_late_run)),
            ("compute p50 / p99 / max",
             f"{us(self.compute_p50)} / {us(self.compute_p99)} / {us(self.compute_max)} µs"),
            ("samples logged / dropped", f"{self.ticks_logged} / {self.dropped}"),
            ("ring high-water",
             f"{self.ring_high_water} of {self.ring_capacity} samples "
             f"({self.ring_high_water / self.rate_hz:.3g} s of {self.ring_capacity / self.rate_hz:.3g} s)"),
            ("real-time CPU use",
             "unknown" if self.rt_cpu is None else f"{100 * self.rt_cpu:.0f} % of one CPU"),
            ("wait", self.wait),
            ("real-time set-up", "; ".join(f"{k} {v}" for k, v in self.setup.items())),
        ]
        if self.source != "real-time process":
            rows.append(("tick counts from", self.source))
        return rows

    def table(self, title: str = "timing") -> str:
        rows = self.rows()
        width = max(len(label) for label, _ in rows)
        return "\n".join([title] + [f"  {label:<{width}}  {value}" for label, value in rows])


def timing_summary(stats: TimingStats, rt: dict[str, Any] | None, *, rate_hz: float,
                   ticks_planned: int, dropped: int, ring_capacity: int, ring_high_water: int,
                   wait: str, setup: dict[str, str]) -> TimingSummary:
    """The summary from the logger's ``stats`` and the real-time process's own counters
    ``rt`` (None when that process died: then the counts come from the logged ticks)."""
    lat, comp = stats.lateness, stats.compute
    if rt is not None:
        covered, run, late = rt["ticks"], rt["ticks_run"], rt["late"]
        missed, max_lat, longest = rt["missed"], rt["max_lateness_ns"], rt["max_late_run"]
        cpu = rt["cpu_time"] / rt["wall_time"] if rt.get("wall_time") else None
        source = "real-time process"
    else:
        run, late = stats.ticks, stats.late
        missed = max(stats.absent - dropped, 0)
        covered, max_lat, longest, cpu = run + missed + dropped, lat.max, 0, None
        source = "the logged ticks (the real-time process did not report)"
    return TimingSummary(
        rate_hz=float(rate_hz), ticks_planned=int(ticks_planned), ticks_covered=int(covered),
        ticks_run=int(run), ticks_logged=stats.ticks,
        lateness_p50=lat.percentile(50), lateness_p99=lat.percentile(99),
        lateness_p999=lat.percentile(99.9), lateness_max=int(max(max_lat, lat.max)),
        late_threshold=stats.late_ns, late_ticks=int(late), missed_periods=int(missed),
        longest_late_run=int(longest),
        compute_p50=comp.percentile(50), compute_p99=comp.percentile(99),
        compute_max=comp.max, dropped=int(dropped), ring_capacity=int(ring_capacity),
        ring_high_water=int(ring_high_water), rt_cpu=cpu, wait=wait, setup=dict(setup),
        source=source)
