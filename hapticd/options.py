"""Command-line options that set a config key (``--pc`` sets ``passivity.enabled``,
``--duration`` ``protocol.duration`` ...), merged with ``--set`` so that an explicit
setting is never dropped: the same key given both ways with different values is refused,
naming the option, and a key given only by ``--set`` is honoured."""

from __future__ import annotations

from typing import Any, Iterable

from hapticd.config import ConfigError, parse_override

__all__ = ["set_value", "with_options"]


def _same(key: str, a: Any, b: Any) -> bool:
    if key == "protocol.kind" and isinstance(a, str) and isinstance(b, str):
        return a.replace("-", "_") == b.replace("-", "_")
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


def set_value(overrides: Iterable[str], key: str) -> tuple[str, Any] | None:
    """The last ``--set KEY=VALUE`` of ``key`` in ``overrides``: (its text, the value
    parsed), or None when ``key`` is not set there. A malformed item is skipped: the
    config's loading names it."""
    found = None
    for text in overrides:
        try:
            path, value = parse_override(text)
        except ConfigError:
            continue
        if ".".join(path) == key:
            found = (text, value)
    return found


def with_options(overrides: Iterable[str], options: Iterable[tuple[str, str, str | None]]
                 ) -> tuple[str, ...]:
    """``overrides`` plus ``KEY=VALUE`` for each ``(option, KEY, VALUE)`` given (VALUE
    not None). ConfigError when ``--set`` gives KEY another value: one line naming both
    and the option that sets the key."""
    out = tuple(overrides)
    added = []
    for option, key, value in options:
        if value is None:
            continue
        given = set_value(out, key)
        if given is not None and not _same(key, given[1], parse_override(f"{key}={value}")[1]):
            raise ConfigError([f"--set {given[0]} and {option} disagree: {option} sets "
                               f"{key}; give one of them (nothing was run)"])
        added.append(f"{key}={value}")
    return out + tuple(added)
