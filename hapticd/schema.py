"""Config sections as data: reading a section's keys from plain YAML data into its frozen
dataclass, checking each value against what its :func:`hapticd.control.params.spec`
declares (type, range, choices), and back to plain data."""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from typing import Any

import yaml

from hapticd.yamlsafe import show

__all__ = ["build_section", "section_to_dict", "yaml_scalar", "section_keys", "section_types",
           "KEY_ALIASES"]

# YAML keys that are Python keywords.
KEY_ALIASES = {"lam": "lambda"}
# Number text YAML 1.1 leaves a string (1e6, 1.0e6, -.5, 1_0e6, 0o17), in Python's syntax.
_DIGITS = r"[0-9](?:_?[0-9])*"  # ASCII digits only (\d takes other scripts' too)
_DECIMAL_TEXT = re.compile(rf"[+-]?(?:{_DIGITS}\.?(?:{_DIGITS})?|\.{_DIGITS})"
                           rf"(?:[eE][+-]?{_DIGITS})?")
_BASED_TEXT = re.compile(r"[+-]?0(?:[xX](?:_?[0-9a-fA-F])+|[oO](?:_?[0-7])+|[bB](?:_?[01])+)")
_NONFINITE_TEXT = re.compile(r"[+-]?\.?(?:inf(?:inity)?|nan)", re.IGNORECASE)
MAX_TEXT = 4096  # characters in one string value (a path, a name, an option string)


def yaml_scalar(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return text[:-4].rstrip() if text.endswith("\n...") or text.endswith(" ...") else text


def section_keys(cls: Any) -> dict[str, dataclasses.Field]:
    return {KEY_ALIASES.get(f.name, f.name): f for f in dataclasses.fields(cls)}


_TYPES: dict[Any, dict[str, Any]] = {}


def section_types(cls: Any) -> dict[str, Any]:
    """The fields' types of a section class (resolved once: resolving the annotations
    compiles each of them, ~0.4 ms a section)."""
    types = _TYPES.get(cls)
    if types is None:
        types = _TYPES[cls] = typing.get_type_hints(cls)
    return types


def section_to_dict(obj: Any) -> dict[str, Any]:
    return {KEY_ALIASES.get(f.name, f.name): _plain(getattr(obj, f.name))
            for f in dataclasses.fields(obj)}


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _describe(f: dataclasses.Field, typ: type) -> str:
    m = f.metadata
    if m.get("choices"):
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    if _is_numbers(typ):  # a scene's profile: its length, then each item's range
        lo, hi = m.get("length") or (1, MAX_NUMBERS)
        return f"a list of {lo} to {hi} numbers, each " + _describe(f, float)[len("a number "):]
    parts = [{float: "a number", int: "an integer", bool: "true or false",
              str: "a string"}.get(typ, "a list of names" if _is_names(typ) else str(typ))]
    if m.get("pattern"):
        parts.append(f"of {m['pattern'][1]}")
    bounds = [f"{op} {_num(m[key])}" for key, op in (("gt", ">"), ("ge", ">="), ("le", "<="))
              if m.get(key) is not None]
    if bounds:
        parts.append(" and ".join(bounds))
    if m.get("unit"):
        parts.append(f"({m['unit']})")
    return " ".join(parts)


def _num(x: float) -> str:
    return f"{x:g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _is_names(typ: Any) -> bool:
    return typing.get_origin(typ) is tuple and typing.get_args(typ) == (str, ...)


MAX_NUMBERS = 256  # items of a list of numbers without a length of its own


def _is_numbers(typ: Any) -> bool:
    return typing.get_origin(typ) is tuple and typing.get_args(typ) == (float, ...)


def _coerce_numbers(value: Any, f: dataclasses.Field, allowed: str) -> tuple[float, ...]:
    """A list of numbers (a scene's profile) as a float tuple, its length and each item
    checked; the refusal names the item (from 1)."""
    lo, hi = f.metadata.get("length") or (1, MAX_NUMBERS)
    if not isinstance(value, (list, tuple)) or not lo <= len(value) <= hi:
        what = f"{len(value)} item{'s' * (len(value) != 1)}" \
            if isinstance(value, (list, tuple)) else show(value)
        raise ValueError(f"must be {allowed}, e.g. [0, 0.5, 0, -0.5], got {what}")
    out = []
    m = f.metadata
    each = _describe(f, float)  # what one item may be
    for n, item in enumerate(value, 1):
        try:
            number = _coerce_number(item, float, each)
        except ValueError as exc:
            raise ValueError(f"item {n}: {exc}") from None
        if (m.get("gt") is not None and not number > m["gt"]) or \
                (m.get("ge") is not None and not number >= m["ge"]) or \
                (m.get("le") is not None and not number <= m["le"]):
            raise ValueError(f"item {n}: {_refused(each, number)}")
        out.append(number)
    return tuple(out)


def _number(value: Any) -> int | float | None:
    """``value`` as a number, whatever notation it was written in: as YAML read it (an int
    or a float), or number text YAML 1.1 leaves a string (1e6, 1.0e6, -.5, 0o17, '5');
    None if it is not a number. Infinities and NaN come back as such, for the caller."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return value
    if not isinstance(value, str) or len(value) > 400:
        return None
    text = value.strip()
    if _DECIMAL_TEXT.fullmatch(text):
        return float(text) if any(c in text for c in ".eE") else int(text)
    if _BASED_TEXT.fullmatch(text):
        return int(text, 0)
    if _NONFINITE_TEXT.fullmatch(text):
        return float(text.replace(".", ""))
    return None


def _refused(allowed: str, value: Any, why: str = "") -> ValueError:
    """What is allowed and the value refused; a number shown the same whatever its
    notation (1e6, 1_000_000 and 1000000 all as 1000000), other values as repr."""
    if why:
        shown = value
    elif isinstance(value, float) and value.is_integer() and abs(value) < 1e16:
        shown = str(int(value))
    else:
        shown = show(value)
    return ValueError(f"must be {allowed}, got {shown}{why}")


def _coerce_number(value: Any, typ: type, allowed: str) -> int | float:
    """``value`` as a finite number of type ``typ`` (float, or int for a whole number in
    any notation), or ValueError showing it as the number it was read as."""
    number = _number(value)
    if number is None:
        raise _refused(allowed, value)
    try:
        as_float = float(number)
    except OverflowError:  # an integer beyond any double
        raise _refused(allowed, number) from None
    if not math.isfinite(as_float):  # inf, nan, or text beyond any double (1e400)
        text = value.strip()[:60] if isinstance(value, str) else repr(number)
        raise _refused(allowed, text, " (not a finite number)")
    if typ is float:
        return as_float
    if isinstance(number, float):
        if not number.is_integer():
            raise _refused(allowed, repr(number), " (not a whole number)")
        return int(number)
    return number


def _coerce(value: Any, f: dataclasses.Field, typ: type) -> Any:
    """The value as the field's type, or raise ValueError saying what is allowed."""
    allowed = _describe(f, typ)
    if _is_numbers(typ):
        return _coerce_numbers(value, f, allowed)
    if typ is float or typ is int:
        value = _coerce_number(value, typ, allowed)
    elif typ is bool:
        if not isinstance(value, bool):
            raise _refused(allowed, value)
    elif typ is str:
        if not isinstance(value, str) or len(value) > MAX_TEXT or "\0" in value:
            raise _refused(allowed, value)
    elif _is_names(typ):
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or len(value) > 256 or not all(
                isinstance(v, str) and v and len(v) <= 256 for v in value):
            raise ValueError(f"must be {allowed}, e.g. [alice, bob], got {show(value)}")
        value = tuple(value)
    m = f.metadata
    if m.get("choices") and value not in m["choices"]:
        raise _refused(allowed, value)
    if m.get("pattern") and not re.fullmatch(m["pattern"][0], value):
        raise _refused(allowed, value)
    if (m.get("gt") is not None and not value > m["gt"]) or \
            (m.get("ge") is not None and not value >= m["ge"]) or \
            (m.get("le") is not None and not value <= m["le"]):
        raise _refused(allowed, value)
    return value


def build_section(cls: Any, raw: Any, where: str, origins: dict[str, str],
                   problems: list[str], skip: tuple = ()) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        problems.append(f"{origins.get(where, origins['@file'])}: {where}: must be a "
                        f"mapping of keys, got {type(raw).__name__}")
        return None
    keys = section_keys(cls)
    hints = section_types(cls)
    values: dict[str, Any] = {}
    for key, value in raw.items():
        path = f"{where}.{key if isinstance(key, str) and len(key) <= 64 else show(key, 40)}"
        if key in skip:
            continue
        if key not in keys:
            known = ", ".join(sorted(set(keys) | set(skip)))
            problems.append(f"{origins.get(path, origins['@file'])}: {path}: unknown key "
                            f"(known keys: {known})")
            continue
        f = keys[key]
        try:
            values[f.name] = _coerce(value, f, hints[f.name])
        except ValueError as exc:
            problems.append(f"{origins.get(path, origins['@file'])}: {path}: {exc}")
    try:
        return cls(**values)
    except TypeError as exc:  # a field without a default left out
        problems.append(f"{origins['@file']}: {where}: {exc}")
        return None
