"""Numbers and times as people read them: SI prefixes, UTC timestamps."""

from __future__ import annotations

import math
from datetime import datetime, timezone

__all__ = ["si", "si_amplitude", "growth_text", "utc_iso"]


def si(value: float | None, unit: str, none: str = "—") -> str:
    """A value with an SI prefix chosen for readability: 0.0144 s -> '14.4 ms'."""
    if value is None:
        return none
    mag = abs(value)
    for factor, prefix in ((1.0, ""), (1e-3, "m")):
        if mag >= factor:
            return f"{value / factor:.4g} {prefix}{unit}"
    return f"{value / 1e-6:.4g} µ{unit}" if mag else f"0 {unit}"


def si_amplitude(value: float | None, count: float | None, none: str = "—") -> str:
    """An amplitude of the handle's x (m) as :func:`si`, but below one encoder count
    (``count``, m; None: unknown) ``< 1 count``: x is known to a count, and what is left
    under it is floating-point residue (``4.337e-13 µm``) or x_eq lying between counts."""
    if value is None:
        return none
    if _below_count(value, count):
        return "< 1 count"
    return si(value, "m")


def _below_count(value: float | None, count: float | None) -> bool:
    return bool(count) and value is not None and abs(value) < count * (1.0 - 1e-9)


def growth_text(growth: float | None, a1: float | None, a2: float | None,
                duration: float | None, count: float | None) -> str:
    """The envelope growth ln(A2/A1) / (duration/2) (1/s) as a person reads it. With A2
    below one encoder ``count`` (m) its value is floating-point residue's, and only a
    bound holds, the growth with A2 one count: ``< -8.4 /s (A2 below one count)``; with
    A1 below one count too, there is no figure: ``— (within one count)``."""
    if growth is None:
        return "—"
    if _below_count(a2, count):
        if _below_count(a1, count) or a1 is None or not duration:
            return "— (within one count)"
        return f"< {math.log(count / abs(a1)) / (duration / 2):+.4g} /s (A2 below one count)"
    return f"{growth:+.4g} /s"


def utc_iso(epoch_ns: int) -> str:
    """Epoch nanoseconds as an ISO 8601 UTC timestamp."""
    return datetime.fromtimestamp(epoch_ns / 1e9, timezone.utc).isoformat()
