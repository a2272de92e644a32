"""MkDocs hook: the configuration reference, rendered from the schema at build time.

Every section of :class:`hapticd.config.Config` and every built-in driver's ``Params``
is a frozen dataclass whose fields are declared with :func:`hapticd.control.params.spec`
(default, unit, range, one-line doc). This hook turns them into the tables of
``docs/reference/configuration.md`` where the page says ``<!-- config-reference -->``,
so a key is documented by existing; ``tests/test_docs_reference.py`` checks that every
key is there.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from typing import Any

MARKER = "<!-- config-reference -->"


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, render())
    return markdown


def sections() -> list[tuple[str, Any]]:
    """(section name, dataclass) in the order of the Config; ``driver`` is its DriverSection."""
    from hapticd.config import Config

    hints = typing.get_type_hints(Config)
    return [(f.name, hints[f.name]) for f in dataclasses.fields(Config) if f.name != "source"]


def drivers() -> list[tuple[str, Any]]:
    """(kind, driver class) of the drivers that ship with hapticd."""
    from hapticd.drivers.base import BUILTIN_DRIVERS, load_driver

    return [(kind, load_driver(kind)) for kind in BUILTIN_DRIVERS]


def render() -> str:
    out: list[str] = []
    for name, cls in sections():
        out.append(f"## `{name}:`\n")
        if name == "driver":
            kinds = ", ".join(f"[`{kind}`](#driver-{kind.replace('_', '-')})"
                              for kind, _ in drivers())
            out.append(f"`kind`: which driver, one of {kinds} (default `sim`), or a driver "
                       "a lab's own package registers in the `hapticd.drivers` entry-point "
                       "group. The other keys are that driver's:\n")
            for kind, driver in drivers():
                out.append(f"### `kind: {kind}` {{#driver-{kind.replace('_', '-')}}}\n")
                doc = _summary(driver)
                if doc:
                    out.append(doc + "\n")
                out.append(table(driver.Params, skip=("kind",)))
            continue
        if name == "scene":
            out.append(scene_text())
            continue
        doc = _summary(cls)
        if doc:
            out.append(doc + "\n")
        out.append(table(cls))
    return "\n".join(out)


def scene_kinds() -> list[tuple[str, Any]]:
    """(kind, parameters dataclass) of a scene's objects."""
    from hapticd.control.scene_params import OBJECT_KINDS

    return list(OBJECT_KINDS.items())


def scene_text() -> str:
    """The scene: a list of objects, each a ``kind`` and that kind's keys."""
    from hapticd.control.scene_params import MAX_OBJECTS

    out = [f"A list of at most {MAX_OBJECTS} objects instead of the one `wall:`, each a "
           "mapping with a `kind` and that kind's keys (`--set scene.N.key`, N from 1); "
           "see [Scenes](../tutorials/scenes/index.md). Empty (the default): the `wall:` "
           "section's wall.\n"]
    for kind, cls in scene_kinds():
        out.append(f"### `kind: {kind}` {{#scene-{kind}}}\n")
        doc = _summary(cls)
        if doc:
            out.append(doc + "\n")
        out.append(table(cls))
    return "\n".join(out)


def table(cls: Any, skip: tuple[str, ...] = ()) -> str:
    """A Markdown table of a section's keys: key, default, unit, allowed, meaning."""
    from hapticd.schema import section_keys

    hints = typing.get_type_hints(cls)
    rows = ["| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
    for key, f in section_keys(cls).items():
        if key in skip:
            continue
        m = f.metadata
        rows.append(f"| `{key}` | {_default(f)} | {_cell(m.get('unit') or '')} | "
                    f"{_cell(allowed(f, hints[f.name]))} | {_cell(m.get('doc') or '')} |")
    return "\n".join(rows) + "\n"


def allowed(f: dataclasses.Field, typ: Any) -> str:
    m = f.metadata
    if m.get("choices"):
        return ", ".join(f"`{_scalar(c)}`" for c in m["choices"])
    if m.get("pattern"):
        return m["pattern"][1]
    kind = {float: "number", int: "integer", bool: "true, false", str: "text"}.get(
        typ, "list of names" if typing.get_origin(typ) is tuple else str(typ))
    if typing.get_args(typ) == (float, ...):  # a scene's profile: its length, each item
        lo, hi = m.get("length") or (1, 256)
        kind = f"list of {lo} to {hi} numbers, each"
    bounds = [f"{op} {_num(m[key])}" for key, op in (("gt", ">"), ("ge", "≥"), ("le", "≤"))
              if m.get(key) is not None]
    return kind + (": " + ", ".join(bounds) if bounds else "")


def _default(f: dataclasses.Field) -> str:
    value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(value, tuple):
        value = list(value)
    if value == "" or value == []:
        return "(empty)" if value == "" else "`[]`"
    return f"`{_scalar(value)}`"


def _scalar(value: Any) -> str:
    from hapticd.schema import yaml_scalar

    if isinstance(value, float):
        return _num(value)
    return yaml_scalar(value)


def _num(x: float) -> str:
    if isinstance(x, int):
        return str(x)
    text = f"{x:g}"
    return text.replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _summary(cls: Any) -> str:
    """The first paragraph of a class's own docstring (not dataclass's generated one)."""
    doc = cls.__dict__.get("__doc__") or ""
    if not doc or doc.startswith(cls.__name__ + "("):
        return ""
    text = " ".join(doc.strip().split("\n\n")[0].split())
    return re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text).replace("``", "`")
