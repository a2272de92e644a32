"""The points of a sweep: axes over config keys, their product, and each point's config.

An axis is a config key and its values, written on the command line as
``KEY=START:STOP:N`` (N evenly spaced values, both ends included) or ``KEY=V1,V2,...``.
Each value is validated as ``--set KEY=VALUE`` would be, once, before anything runs
(:mod:`hapticd.sweep.validate`: number axes at once, in numpy; at most
:data:`~hapticd.sweep.validate.MAX_POINTS` points); a
point's config is then the base config with its sections' fields replaced, and
:func:`set_line` gives the ``hapticd run`` command that runs that point alone.
``passivity.enabled`` is the PC switch: ``hapticd run --pc on|off``.
"""

from __future__ import annotations

import dataclasses
import itertools
import shlex
from dataclasses import dataclass
from typing import Any, Iterator

from hapticd.config import Config, ConfigError, parse_override
from hapticd.scene_config import replace_scene_key, scene_wall
from hapticd.schema import KEY_ALIASES, yaml_scalar
from hapticd.sweep.validate import MAX_POINTS, Progress, check_size, validate_axes

__all__ = ["Axis", "Grid", "parse_axis", "PC_KEY"]

PC_KEY = "passivity.enabled"
_FIELDS = {alias: name for name, alias in KEY_ALIASES.items()}  # YAML key -> field


@dataclass(frozen=True)
class Axis:
    key: str  # section.key, as in the config file
    values: tuple  # as validated: the config's own types (float, str, bool)

    @property
    def texts(self) -> list[str]:
        return [yaml_scalar(v) for v in self.values]


def _range(text: str) -> list[str] | None:
    parts = text.split(":")
    if len(parts) != 3:
        return None
    try:
        start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ValueError(f"{text}: START:STOP:N takes two numbers and a whole number "
                         f"of points N, e.g. 0:40000:41") from None
    if n < 1:
        raise ValueError(f"{text}: N must be at least 1")
    if n > MAX_POINTS:  # before a value is made: the bound of a whole map
        raise ValueError(f"N is {n}; a map has at most {MAX_POINTS} points")
    if n == 1:
        return [repr(start)]
    step = (stop - start) / (n - 1)
    # start + i·step, the last one exactly stop: the same values on every machine
    return [repr(start + i * step if i < n - 1 else stop) for i in range(n)]


def parse_axis(text: str) -> tuple[str, list[str]]:
    """``KEY=START:STOP:N`` or ``KEY=V1,V2,...`` -> (key, value texts)."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep or "." not in key or not spec.strip():
        raise ValueError(f"--axis {text}: expected KEY=START:STOP:N or KEY=V1,V2,..., "
                         f"e.g. wall.stiffness=0:40000:41 or estimator.kind=levant,fdm")
    try:
        values = _range(spec.strip())
    except ValueError as exc:
        raise ValueError(f"--axis {text}: {exc}") from None
    if values is None:
        if ":" in spec and "," not in spec:
            raise ValueError(f"--axis {text}: expected START:STOP:N (three parts), or a "
                             f"list V1,V2,..., e.g. wall.stiffness=0:40000:41")
        values = [v.strip() for v in spec.split(",")]
        if not all(values):
            raise ValueError(f"--axis {text}: an empty value in the list; expected "
                             f"KEY=V1,V2,..., e.g. estimator.kind=levant,fdm")
    return key, values


def _value(cfg: Config, key: str) -> Any:
    """The value of ``key`` in ``cfg`` (``scene.N.name``: object N's, from 1)."""
    section, name = _field(key)
    if section == "scene":
        number, name = name.split(".", 1)
        return getattr(cfg.scene.objects[int(number) - 1], name)
    return getattr(getattr(cfg, section), name)


def _field(key: str) -> tuple[str, str]:
    section, name = key.split(".", 1)
    return section, _FIELDS.get(name, name)


class Grid:
    """The product of ``axes`` over ``base`` (a validated config and the ``--set``
    overrides it was loaded with, which every point's ``hapticd run`` line repeats)."""

    def __init__(self, base: Config, source: str | None, sets: tuple[str, ...],
                 axes: list[tuple[str, list[str]]], progress: Progress | None = None,
                 max_points: int | None = MAX_POINTS):
        self.base = base
        self.source = source  # the CONFIG argument as given (None: the bundled default)
        self.sets = tuple(sets)
        problems: list[str] = []
        seen = set()
        todo = []
        for key, texts in axes:
            if key in seen:
                problems.append(f"--axis {key}: given twice")
                continue
            seen.add(key)
            if key.startswith("scene.") and key.endswith(".kind"):
                problems.append(f"--axis {key}: sweep an object's keys, not its kind (a "
                                f"scene per kind is a config each)")
                continue
            if key.startswith("driver."):
                problems.append(f"--axis {key}: the plant is the sweep's fixed part; "
                                f"sweep the control keys (device, loop, estimator, wall, "
                                f"passivity, protocol)")
                continue
            todo.append((key, texts))
        if max_points is not None:  # before any validation (None: a grid only sampled)
            check_size([(key, len(texts)) for key, texts in todo], max_points)
        checked, found = validate_axes(base, todo, progress, value_of=_value)
        problems += found
        built = [Axis(key, values) for key, values in checked]
        kinds = next((a.values for a in built if a.key == "protocol.kind"),
                     (base.protocol.kind,))
        springs = next((a.values for a in built if a.key == "wall.stiffness"),
                       (base.wall.stiffness,))
        if "in_contact" in kinds and min(springs) <= 0.0:
            problems.append("wall.stiffness: the in_contact protocol starts preloaded on the "
                            "wall's spring; sweep stiffness > 0 N/m (e.g. "
                            "wall.stiffness=1000:40000:40)")
        if problems:
            raise ConfigError(problems)
        self.axes = built

    @property
    def keys(self) -> list[str]:
        return [a.key for a in self.axes]

    def __len__(self) -> int:
        n = 1
        for a in self.axes:
            n *= len(a.values)
        return n

    def points(self) -> Iterator[tuple[int, tuple]]:
        """(index, values in axis order), in the grid's order."""
        return enumerate(itertools.product(*(a.values for a in self.axes)))

    def config(self, values: tuple) -> tuple[Config, bool]:
        """The config of a point and its PC switch."""
        return point_config(self.base, self.keys, values)

    def set_line(self, values: tuple) -> str:
        """The ``hapticd run`` command that runs this point alone, with the same figures."""
        words = ["hapticd", "run"]
        if self.source is not None:
            words.append(self.source)
        pc = self.base.passivity.enabled
        sets = list(self.sets)
        for key, value in zip(self.keys, values):
            if key == PC_KEY:
                pc = value
            else:
                sets.append(f"{key}={yaml_scalar(value)}")
        words += ["--pc", "on" if pc else "off"]
        for s in sets:
            words += ["--set", s]
        return " ".join(shlex.quote(w) for w in words)


def point_config(base: Config, keys: list[str], values: tuple) -> tuple[Config, bool]:
    """``base`` with each ``keys[i]`` set to ``values[i]`` (validated values), and the PC
    switch (``passivity.enabled``)."""
    changes: dict[str, dict[str, Any]] = {}
    scene = base.scene
    for key, value in zip(keys, values):
        section, name = _field(key)
        if section == "scene" or (section == "wall" and scene.objects):  # scene_config
            scene = replace_scene_key(scene, name if section == "scene" else key, value)
            continue
        changes.setdefault(section, {})[name] = value
    sections = {s: _section(base, s, kw) for s, kw in changes.items()}
    if scene is not base.scene:
        sections["scene"] = scene
        sections["wall"] = scene_wall(scene, base.wall)
    cfg = base.replace(**sections) if sections else base
    return cfg, cfg.passivity.enabled


_SECTIONS: dict[tuple, Any] = {}  # (base section, changes) -> section: points share them


def _section(base: Config, name: str, changes: dict[str, Any]) -> Any:
    old = getattr(base, name)
    key = (id(old), tuple(changes.items()))
    new = _SECTIONS.get(key)
    if new is None or new[0] is not old:
        if len(_SECTIONS) > 100_000:
            _SECTIONS.clear()
        new = _SECTIONS[key] = (old, dataclasses.replace(old, **changes))
    return new[1]


def parse_values(key: str, texts: list[str]) -> list[Any]:
    """The YAML values of ``texts`` (as --set reads them), for messages and tests."""
    return [parse_override(f"{key}={t}")[1] for t in texts]
