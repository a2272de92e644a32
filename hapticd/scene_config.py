"""The ``scene:`` section of a config file: a YAML list of objects, each a mapping with a
``kind`` and that kind's keys (:mod:`hapticd.control.scene_params`)::

    scene:
      - {kind: wall, stiffness: 10000, damping: 10}
      - {kind: texture, position: 0.0, wavelength: 0.001, amplitude: 0.3}

Objects are numbered from 1 in keys: ``--set scene.2.amplitude=0.5`` (a sweep's
``--axis scene.1.stiffness=…`` the same), and ``scene.N.kind=…`` one past the last adds
an object; ``--set scene.…`` on a file with a ``wall:`` section replaces its one wall by
the scene. With a scene the ``wall:`` section is the scene's first wall ahead: a file
gives its walls in the scene, and ``--set wall.stiffness=…`` sets that wall's (so the
Z-width map over wall.stiffness × wall.damping takes a scene as it is).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hapticd.control.params import WallSection
from hapticd.control.scene_params import MAX_OBJECTS, OBJECT_KINDS, SceneSection
from hapticd.schema import build_section, section_to_dict, yaml_scalar
from hapticd.yamlsafe import show

__all__ = ["copy_scene", "scene_override", "set_scene_key", "set_wall_key", "build_scene", "scene_list", "scene_flat",
           "scene_wall", "scene_problems", "replace_scene_key"]


def copy_scene(raw: Any) -> Any:
    """The raw ``scene:`` value with each object's mapping copied (overrides change them)."""
    if isinstance(raw, list):
        return [dict(o) if isinstance(o, dict) else o for o in raw]
    return raw


def _index(word: str, count: int) -> int | str:
    """Object number ``word`` (from 1) as an index from 0, or why it is not one."""
    if not word.isdigit() or not 1 <= int(word) <= MAX_OBJECTS:
        return f"objects are numbered 1 to {MAX_OBJECTS} (scene.1 is the first), got {word!r}"
    i = int(word) - 1
    if i > count:
        return (f"the scene has {count} object{'s' * (count != 1)}: scene.{count + 1}.kind "
                f"adds one, scene.{int(word)} would leave a gap")
    return i


def scene_override(raw: dict, path: list[str], value: Any) -> tuple[bool, str | None]:
    """Apply ``--set`` of ``path`` to ``raw`` if it is the scene's: (whether it was, why
    it is refused or None). ``scene.N.key`` always is; ``wall.key`` when there is a
    scene (its first wall ahead's)."""
    if path[0] == "scene":
        return True, set_scene_key(raw, path, value)
    if path[0] == "wall" and len(path) == 2:
        return set_wall_key(raw, path[1], value), None
    return False, None


def set_scene_key(raw: dict, path: list[str], value: Any) -> str | None:
    """Apply the override ``scene.N.key=value`` (``path``) to ``raw``; why not, or None."""
    if len(path) != 3:
        return "scene keys are scene.N.key, N the object's number from 1 (scene.1.stiffness)"
    objects = raw.get("scene")
    if objects is None:
        objects = raw["scene"] = []
    if not isinstance(objects, list):
        return "the scene is not a list of objects"
    i = _index(path[1], len(objects))
    if isinstance(i, str):
        return i
    if i == len(objects):
        objects.append({})
    if not isinstance(objects[i], dict):
        return f"scene.{i + 1} is not a mapping"
    objects[i][path[2]] = value
    return None


def set_wall_key(raw: dict, key: str, value: Any) -> bool:
    """``wall.key=value`` on a config with a scene: set on its first wall ahead (True), or
    False (no scene: the ``wall:`` section's own key)."""
    objects = raw.get("scene")
    if not isinstance(objects, list) or not objects:
        return False
    for obj in objects:
        if isinstance(obj, dict) and obj.get("kind") == "wall" and \
                obj.get("side", "ahead") == "ahead":
            obj[key] = value
            return True
    return False


def build_scene(built: dict[str, Any], raw: Any, file_wall: bool, origins: dict[str, str],
                problems: list[str]) -> None:
    """``built["scene"]``: the validated scene of the raw ``scene:`` value; with one,
    ``built["wall"]`` becomes its first wall ahead's (:func:`scene_wall`). ``file_wall``:
    the file gave a ``wall:`` section beside the scene (refused)."""
    before = len(problems)
    built["scene"] = scene = _scene(raw, origins, problems)
    source = origins["@file"]
    for key, why in scene_problems(scene, built.get("protocol"), file_wall,
                                   len(problems) > before):
        problems.append(f"{origins.get(key, source)}: {key}: {why}")
    if built.get("wall") is not None:
        built["wall"] = scene_wall(scene, built["wall"])


def _scene(raw: Any, origins: dict[str, str], problems: list[str]) -> SceneSection:
    """The validated scene (empty when there is none)."""
    if raw is None:
        return SceneSection()
    where = origins.get("scene", origins["@file"])
    if not isinstance(raw, list):
        problems.append(f"{where}: scene: must be a list of objects (- kind: wall ...), "
                        f"got {type(raw).__name__}")
        return SceneSection()
    if len(raw) > MAX_OBJECTS:
        problems.append(f"{where}: scene: at most {MAX_OBJECTS} objects, got {len(raw)}")
        return SceneSection()
    objects = []
    for n, obj in enumerate(raw, 1):
        path = f"scene.{n}"
        kind = obj.get("kind") if isinstance(obj, dict) else None
        if not isinstance(kind, str) or kind not in OBJECT_KINDS:
            at = origins.get(f"{path}.kind") or next(
                (o for k, o in origins.items() if k.startswith(f"{path}.")), where)
            problems.append(f"{at}: {path}.kind: must be one of "
                            f"{', '.join(map(repr, OBJECT_KINDS))}, got {show(kind)}"
                            if isinstance(obj, dict) and "kind" in obj else
                            f"{at}: {path}: no kind (scene.{n}.kind: one of "
                            f"{', '.join(map(repr, OBJECT_KINDS))})"
                            if isinstance(obj, dict) else
                            f"{at}: {path}: must be a mapping with a kind, got {show(obj)}")
            continue
        built = build_section(OBJECT_KINDS[kind], obj, path, origins, problems, skip=("kind",))
        if built is not None:
            objects.append(built)
    return SceneSection(tuple(objects))


def scene_list(scene: SceneSection) -> list[dict[str, Any]]:
    """The scene as plain YAML data (kind first)."""
    return [{"kind": scene.kind(i), **section_to_dict(obj)}
            for i, obj in enumerate(scene.objects)]


def scene_flat(scene: SceneSection) -> dict[str, str]:
    """``scene.N.key`` -> YAML text: ``--set`` (and a log's hapticd.config) reads it back."""
    return {f"scene.{n}.{k}": yaml_scalar(v)
            for n, obj in enumerate(scene_list(scene), 1) for k, v in obj.items()}


def scene_wall(scene: SceneSection, wall: WallSection) -> WallSection:
    """The ``wall:`` section of a config with a scene: its first wall ahead's K_e and B_e
    (the in-contact test's preload, the settle position, plot labels); ``wall`` without."""
    i = scene.first_wall()
    if i is None:
        return wall
    w = scene.objects[i]
    return WallSection(stiffness=w.stiffness, damping=w.damping)


def scene_problems(scene: SceneSection, protocol: Any, file_wall: bool,
                   refused: bool = False) -> list[tuple[str, str]]:
    """(key, why) for a scene the protocol cannot run; ``file_wall``: the file gave a
    ``wall:`` section beside it; ``refused``: an object was refused (the rest is not
    the scene meant)."""
    out = []
    if file_wall:
        out.append(("wall", "a config with a scene: gives its walls as scene objects "
                            "(- kind: wall); --set wall.KEY sets the scene's first wall ahead"))
    if scene.objects and not refused and protocol is not None and \
            protocol.kind in ("wall_hit", "in_contact") and scene.first_wall() is None:
        out.append(("scene", f"protocol.kind {protocol.kind} pushes the handle into the "
                             f"scene's first wall ahead; this scene has none (add "
                             f"- kind: wall, side: ahead)"))
    return out


def replace_scene_key(scene: SceneSection, key: str, value: Any) -> SceneSection:
    """``scene`` with ``key`` (``N.name`` or, for the first wall ahead, ``wall.name``) set
    to a validated ``value``: a sweep's point."""
    head, name = key.split(".", 1)
    i = scene.first_wall() if head == "wall" else int(head) - 1
    objects = list(scene.objects)
    objects[i] = dataclasses.replace(objects[i], **{name: value})
    return SceneSection(tuple(objects))
