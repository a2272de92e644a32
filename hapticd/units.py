"""Numbers and times as people read them: SI prefixes, UTC timestamps."""

from __future__ import annotations

from datetime import datetime, timezone

__all__ = ["si", "utc_iso"]


def si(value: float | None, unit: str, none: str = "—") -> str:
    """A value with an SI prefix chosen for readability: 0.0144 s -> '14.4 ms'."""
    if value is None:
        return none
    mag = abs(value)
    for factor, prefix in ((1.0, ""), (1e-3, "m")):
        if mag >= factor:
            return f"{value / factor:.4g} {prefix}{unit}"
    return f"{value / 1e-6:.4g} µ{unit}" if mag else f"0 {unit}"


def utc_iso(epoch_ns: int) -> str:
    """Epoch nanoseconds as an ISO 8601 UTC timestamp."""
    return datetime.fromtimestamp(epoch_ns / 1e9, timezone.utc).isoformat()
