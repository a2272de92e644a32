"""Numbers and times as people read them: SI prefixes, UTC timestamps."""

from __future__ import annotations

from datetime import datetime, timezone

__all__ = ["si", "si_amplitude", "utc_iso"]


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
    if count and abs(value) < count * (1.0 - 1e-9):
        return "< 1 count"
    return si(value, "m")


def utc_iso(epoch_ns: int) -> str:
    """Epoch nanoseconds as an ISO 8601 UTC timestamp."""
    return datetime.fromtimestamp(epoch_ns / 1e9, timezone.utc).isoformat()
