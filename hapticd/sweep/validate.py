"""Checking a sweep's axes before anything runs: the size of the map against its bound,
and each value as ``--set KEY=VALUE`` would check it, fast enough for long axes.

A number axis (a float or int key, values written as plain decimals, as every
``START:STOP:N`` axis is) is checked at once against the key's schema range (type,
finite, the ``gt``/``ge``/``le`` of its spec), in numpy; the whole config is then
validated at the axis's least and largest values, and at the corners of the number axes
together, so that the checks across keys (a run's ticks, a chirp within the force limit,
the driver's rate) see the extremes. Those checks are bounds on each key (a value
between two accepted ones is accepted), so the values in between need no config of
their own. Any other value (a name, a bool, a number in another notation) is validated
alone, as before; a value refused gets ``--set``'s own words.

Bounds (documented in docs/tutorials/zwidth.md): a map has at most :data:`MAX_POINTS`
points, checked from the axes' lengths before any value is made or validated.
"""

from __future__ import annotations

import itertools
import math
import re
import time
from typing import Any, Callable

import numpy as np

from hapticd.config import Config, ConfigError, config_from_dict, section_class
from hapticd.schema import KEY_ALIASES, section_keys, section_types

__all__ = ["MAX_POINTS", "check_size", "validate_axes"]

MAX_POINTS = 100_000  # points in one map (a 316 × 316 K_e–B_e plane); see the module doc
_FIELDS = {alias: name for name, alias in KEY_ALIASES.items()}  # YAML key -> field
# decimal text that YAML and float() read as the same number (no leading zeros: YAML 1.1
# reads 010 as octal; no underscores, no sexagesimal 1:30)
_PLAIN = re.compile(r"[+-]?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?")
_INT = re.compile(r"[+-]?(?:0|[1-9][0-9]*)")
_MAX_CORNERS = 64  # configs validated at the corners of the number axes together

Progress = Callable[[int, int], None]


def check_size(counts: list[tuple[str, int]], limit: int = MAX_POINTS) -> None:
    """Refuse a map of more than ``limit`` points, from (axis, values) counts."""
    total = math.prod(n for _, n in counts)
    if total > limit:
        sizes = " × ".join(f"{n} ({key})" for key, n in counts)
        raise ConfigError([f"--axis: {sizes} = {total} points; a map has at most "
                           f"{limit} points (sweep fewer values, or split the map)"])


def _field(key: str) -> tuple[str, str]:
    section, name = key.split(".", 1)
    return section, _FIELDS.get(name, name)


def _number_field(key: str) -> tuple[Any, type] | None:
    """(field, float or int) of a number key of a config section, or None."""
    section, name = key.split(".", 1)
    cls = section_class(section)
    if cls is None:
        return None
    f = section_keys(cls).get(name)
    if f is None:
        return None
    typ = section_types(cls)[f.name]
    return (f, typ) if typ in (float, int) else None


def _value(cfg: Config, key: str) -> Any:
    section, name = _field(key)
    return getattr(getattr(cfg, section), name)


def _full(raw: dict, source: str, key: str, text: str, value_of=_value) -> Any:
    """The value of ``key`` as ``--set key=text`` gives it, or ConfigError."""
    return value_of(config_from_dict(raw, source, [f"{key}={text}"]), key)


def _numbers(key: str, texts: list[str]) -> tuple[np.ndarray, type] | None:
    """The values of a number axis as an array, or None when the key is not a number
    key or a text is not a plain decimal (those go value by value)."""
    number = _number_field(key)
    if number is None:
        return None
    f, typ = number
    if typ is int:
        if not all(_INT.fullmatch(t.strip()) for t in texts):
            return None
        values = np.array([int(t) for t in texts], dtype=object)
        if any(abs(v) >= 2**53 for v in values):
            return None
        return values.astype(np.float64), int
    if not all(_PLAIN.fullmatch(t.strip()) or t in ("inf", "-inf", "nan") for t in texts):
        return None  # (repr gives inf and nan for a range through them: refused below)
    return np.array([float(t) for t in texts]), float


def _in_range(key: str, values: np.ndarray) -> np.ndarray:
    """Which values the key's schema takes: finite, within its gt/ge/le."""
    f, _ = _number_field(key)
    m = f.metadata
    ok = np.isfinite(values)
    with np.errstate(invalid="ignore"):
        if m.get("gt") is not None:
            ok &= values > m["gt"]
        if m.get("ge") is not None:
            ok &= values >= m["ge"]
        if m.get("le") is not None:
            ok &= values <= m["le"]
    return ok


def validate_axes(base: Config, axes: list[tuple[str, list[str]]],
                  progress: Progress | None = None, value_of: Callable = _value,
                  ) -> tuple[list[tuple[str, tuple]], list[str]]:
    """Each axis's values as the config's types, and the problems found (``--set``'s
    words, one line each). ``progress(done, total)`` is called as values are validated
    one by one (names, bools), at most every 0.2 s. ``value_of(config, key)``: a key's
    value in a config (the grid's, which knows scene keys)."""
    raw = base.to_dict()
    source = base.source
    problems: list[str] = []
    built: list[tuple[str, tuple]] = []
    numeric: list[tuple[str, float, float, type]] = []  # (key, least, largest, type)
    slow = [(key, texts) for key, texts in axes if _numbers(key, texts) is None]
    total, done = sum(len(set(t)) for _, t in slow), 0
    shown = time.monotonic()
    for key, texts in axes:
        parsed = _numbers(key, texts)
        if parsed is not None:
            values, typ = parsed
            ok = _in_range(key, values)
            if not ok.all():  # --set's own words for the first few refused
                for i in np.flatnonzero(~ok)[:3]:
                    try:
                        _full(raw, source, key, texts[i], value_of)
                    except ConfigError as exc:
                        problems.extend(str(exc).splitlines())
                continue
            least, largest = float(values.min()), float(values.max())
            for v in {least, largest}:
                try:
                    _full(raw, source, key, repr(typ(v)), value_of)
                except ConfigError as exc:
                    problems.extend(str(exc).splitlines())
            numeric.append((key, least, largest, typ))
            built.append((key, tuple(typ(v) for v in values.tolist())))
            continue
        seen: dict[str, Any] = {}
        values_out = []
        for text in texts:
            if text not in seen:
                try:
                    seen[text] = _full(raw, source, key, text, value_of)
                except ConfigError as exc:
                    problems.extend(str(exc).splitlines())
                    seen[text] = None
                done += 1
                if progress is not None and time.monotonic() - shown >= 0.2:
                    progress(done, total)
                    shown = time.monotonic()
            if seen[text] is not None:
                values_out.append(seen[text])
        built.append((key, tuple(values_out)))
    if not problems and 1 < len(numeric) and 2 ** len(numeric) <= _MAX_CORNERS:
        problems.extend(_corners(raw, source, numeric))
    return built, problems


def _corners(raw: dict, source: str, numeric: list[tuple[str, float, float, type]]
             ) -> list[str]:
    """The checks across keys at the corners of the number axes together (e.g. the
    longest run at the highest rate)."""
    for corner in itertools.product(*[sorted({lo, hi}) for _, lo, hi, _ in numeric]):
        sets = [f"{key}={typ(v)!r}" for (key, _, _, typ), v in zip(numeric, corner)]
        try:
            config_from_dict(raw, source, sets)
        except ConfigError as exc:
            return [f"--axis {', '.join(sets)} (a corner of the map): {line}"
                    for line in str(exc).splitlines()]
    return []
