"""The virtual environment of a run: the ``wall:`` section's one wall, or a ``scene:`` of
objects (:mod:`hapticd.control.objects`) whose forces add up to one f_e.

The ΔP-PC sees the scene as it sees the wall: one ``force(x, v_m)`` per tick, one f_e,
one energy (eq. 8-13 do not care what the environment is). A scene of n objects is a
:class:`Scene` of that count, whose ``force`` calls each object's in turn and adds them
left to right, written out (no loop, no list: a tick allocates nothing, and numba
compiles it as it compiles the wall); ``batch`` adds the objects' batch forms in the
same order, so the two agree to the bit. ``forces`` gives each object's column (the
log's ``/hapticd/scene``). :func:`make_environment` gives the scene whose ``force`` has
the objects' methods inlined and their constants literals
(:mod:`hapticd.control.scene_inline`: the same operations in the same order, no call
per object, no attribute load per constant), its batch form and state the scene's own.
"""

from __future__ import annotations

import math

import numpy as np

from hapticd.control.objects import (Bump, Damper, Detents, Friction, Profile, Spring,
                                     Texture, VirtualMass)
from hapticd.control.scene_inline import inlined
from hapticd.control.scene_params import (MAX_OBJECTS, BumpObject, DamperObject,
                                          DetentObject, FrictionObject, MassObject,
                                          ProfileObject, SceneSection, SpringObject,
                                          TextureObject, WallObject)
from hapticd.control.wall import VirtualWall, WallBehind

__all__ = ["Scene", "SCENES", "make_object", "make_environment", "scene_objects"]

# the parameters of a kind -> its force law (a wall and a mass: make_object)
_LAWS = {SpringObject: Spring, DamperObject: Damper, FrictionObject: Friction,
         DetentObject: Detents, BumpObject: Bump, TextureObject: Texture,
         ProfileObject: Profile}


def make_object(params, origin: float, period: float):
    """The force law of one object's parameters (a ``scene_params`` dataclass), placed
    ``origin`` (m) along; ``period`` (s) is the tick a virtual mass is stepped over."""
    if type(params) is WallObject:
        cls = VirtualWall if params.side == "ahead" else WallBehind
        return cls(params.stiffness, params.damping, params.position + origin)
    if type(params) is MassObject:
        return VirtualMass(params, origin, period)
    return _LAWS[type(params)](params, origin)


class Scene:
    """Objects ``o0`` … ``o{count-1}``; ``position``: the first wall ahead's surface (m),
    inf without one (the CONTACT flag's)."""

    def __init__(self, objects: list, position: float = math.inf):
        if len(objects) != self.count:
            raise ValueError(f"{type(self).__name__} holds {self.count} objects, got "
                             f"{len(objects)}")
        for i, obj in enumerate(objects):
            setattr(self, f"o{i}", obj)
        self.position = float(position)

    count = 0

    def objects(self) -> list:
        return [getattr(self, f"o{i}") for i in range(self.count)]

    def reset(self) -> None:
        """Back to the state before the first tick (a virtual mass at rest)."""
        for obj in self.objects():
            if hasattr(obj, "reset"):
                obj.reset()

    def forces(self, x: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
        """Each object's batch form, in order (a virtual mass steps its state)."""
        x, v = np.asarray(x, np.float64), np.asarray(v, np.float64)
        return [obj.batch(x, v) for obj in self.objects()]

    def batch(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """f_e (N) for arrays of ``x`` (m) and ``v`` (m/s): force() element by element."""
        cols = self.forces(x, v)
        total = cols[0]
        with np.errstate(all="ignore"):
            for col in cols[1:]:
                total = total + col
        return total


# force(): the objects' forces added left to right, written out for each count
class Scene2(Scene):
    count = 2

    def force(self, x: float, v: float) -> float:
        return self.o0.force(x, v) + self.o1.force(x, v)


class Scene3(Scene):
    count = 3

    def force(self, x: float, v: float) -> float:
        return self.o0.force(x, v) + self.o1.force(x, v) + self.o2.force(x, v)


class Scene4(Scene):
    count = 4

    def force(self, x: float, v: float) -> float:
        return (self.o0.force(x, v) + self.o1.force(x, v) + self.o2.force(x, v)
                + self.o3.force(x, v))


class Scene5(Scene):
    count = 5

    def force(self, x: float, v: float) -> float:
        return (self.o0.force(x, v) + self.o1.force(x, v) + self.o2.force(x, v)
                + self.o3.force(x, v) + self.o4.force(x, v))


class Scene6(Scene):
    count = 6

    def force(self, x: float, v: float) -> float:
        return (self.o0.force(x, v) + self.o1.force(x, v) + self.o2.force(x, v)
                + self.o3.force(x, v) + self.o4.force(x, v) + self.o5.force(x, v))


class Scene7(Scene):
    count = 7

    def force(self, x: float, v: float) -> float:
        return (self.o0.force(x, v) + self.o1.force(x, v) + self.o2.force(x, v)
                + self.o3.force(x, v) + self.o4.force(x, v) + self.o5.force(x, v)
                + self.o6.force(x, v))


class Scene8(Scene):
    count = 8

    def force(self, x: float, v: float) -> float:
        return (self.o0.force(x, v) + self.o1.force(x, v) + self.o2.force(x, v)
                + self.o3.force(x, v) + self.o4.force(x, v) + self.o5.force(x, v)
                + self.o6.force(x, v) + self.o7.force(x, v))


SCENES: dict[int, type] = {cls.count: cls for cls in (Scene2, Scene3, Scene4, Scene5,
                                                      Scene6, Scene7, Scene8)}
assert max(SCENES) == MAX_OBJECTS


def scene_objects(env) -> list:
    """The objects of an environment: a scene's, or the one wall (or object) it is."""
    return env.objects() if isinstance(env, Scene) else [env]


def make_environment(config, wall_position: float, period: float):
    """The environment of ``config`` with the protocol's wall at ``wall_position`` (m):
    (the object ``force(x, v)`` is called on, the first wall ahead's surface for the
    CONTACT flag). No scene, or no wall at all (a chirp: inf): the ``wall:`` section's
    wall there, as ever. A scene is shifted so that its first wall ahead lands on
    ``wall_position`` (its 0 there without one); one object is its own environment."""
    scene: SceneSection | None = getattr(config, "scene", None)
    if scene is None or not scene.objects or wall_position == math.inf:
        wall = VirtualWall(config.wall.stiffness, config.wall.damping, wall_position)
        return wall, wall.position
    first = scene.first_wall()
    origin = wall_position - (scene.objects[first].position if first is not None else 0.0)
    objects = [make_object(p, origin, period) for p in scene.objects]
    x_wall = objects[first].position if first is not None else math.inf
    if len(objects) == 1:
        return objects[0], x_wall
    return inlined(SCENES[len(objects)](objects, x_wall)), x_wall
