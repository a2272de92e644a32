"""The ``scene:`` config section: a list of 1-DOF virtual objects, each a force law with its
parameters declared by :func:`~hapticd.control.params.spec` (unit, range, doc).

Positions are in scene coordinates (m, positive towards the wall, as ``x``): the protocol
shifts the whole scene so that its *first wall ahead* sits where it puts the wall (the
wall hit: ``protocol.start_distance`` ahead of the handle's start; ``in_contact``:
preloaded ``f_h / K_e`` deep; interactive: ``start_distance`` ahead). A scene without a
wall ahead has its 0 at ``protocol.start_distance``. The force laws are in
:mod:`hapticd.control.objects`; every force is f_e's sign: positive pushes towards −x.
"""

from __future__ import annotations

import dataclasses

from hapticd.control.params import spec

__all__ = ["WallObject", "SpringObject", "DamperObject", "FrictionObject", "DetentObject",
           "BumpObject", "TextureObject", "ProfileObject", "MassObject", "OBJECT_KINDS",
           "SceneSection", "MAX_OBJECTS", "MAX_PROFILE"]

MAX_OBJECTS = 8  # objects in one scene (the log's /hapticd/scene has a field for each)


def _position(doc: str):
    return spec(0.0, unit="m", ge=-1.0, le=1.0, doc=doc)


@dataclasses.dataclass(frozen=True)
class WallObject:
    """f_e = K (x - p) + B v while the handle is inside (ahead: x > p; behind: x < p)."""

    position: float = _position("the wall's surface")
    stiffness: float = spec(10000.0, unit="N/m", ge=0.0, le=1.0e7, doc="wall spring K")
    damping: float = spec(10.0, unit="N·s/m", ge=0.0, le=1.0e5, doc="wall damper B")
    side: str = spec("ahead", choices=("ahead", "behind"),
                     doc="ahead: solid for x > position (the paper's wall); behind: "
                         "solid for x < position")


@dataclasses.dataclass(frozen=True)
class SpringObject:
    """f_e = K (x - p): a spring to the set point p, everywhere."""

    position: float = _position("the set point the spring pulls to")
    stiffness: float = spec(200.0, unit="N/m", ge=0.0, le=1.0e7, doc="spring K")


@dataclasses.dataclass(frozen=True)
class DamperObject:
    """f_e = B v: linear damping, everywhere."""

    damping: float = spec(5.0, unit="N·s/m", ge=0.0, le=1.0e5, doc="damper B")


@dataclasses.dataclass(frozen=True)
class FrictionObject:
    """f_e = F_c clip(v / v_s, ±1) + B v: Coulomb friction (linear inside ±v_s) and viscous."""

    coulomb: float = spec(0.5, unit="N", ge=0.0, le=1000.0, doc="Coulomb friction F_c")
    viscous: float = spec(0.0, unit="N·s/m", ge=0.0, le=1.0e5, doc="viscous friction B")
    band: float = spec(0.005, unit="m/s", gt=0.0, le=100.0,
                       doc="v_s: below this speed the Coulomb part grows linearly (no "
                           "chatter at rest)")


@dataclasses.dataclass(frozen=True)
class DetentObject:
    """f_e = K (d - s·⌊d/s + ½⌋), d = x - p: a spring to the nearest notch, notches every s."""

    position: float = _position("a notch")
    spacing: float = spec(0.002, unit="m", gt=0.0, le=1.0, doc="distance s between notches")
    stiffness: float = spec(2000.0, unit="N/m", ge=0.0, le=1.0e7,
                            doc="K of the spring to the nearest notch (peak force K s / 2)")


@dataclasses.dataclass(frozen=True)
class BumpObject:
    """f_e = -F √e (d/w) exp(-(d/w)²/2), d = x - p: the slope of a Gaussian hill (F > 0)
    or valley (F < 0) of width w; the largest force is |F|, at d = ±w."""

    position: float = _position("the top of the bump (bottom of the valley)")
    width: float = spec(0.002, unit="m", gt=0.0, le=1.0, doc="w: the Gaussian's σ")
    force: float = spec(1.0, unit="N", ge=-1000.0, le=1000.0,
                        doc="F: the largest force on its slopes; negative: a valley")


@dataclasses.dataclass(frozen=True)
class TextureObject:
    """f_e = A sin(2π (x - p) / λ): a spatial sinusoid (a grating), everywhere."""

    position: float = _position("a point where the force is zero, rising")
    wavelength: float = spec(0.001, unit="m", gt=0.0, le=1.0, doc="λ: the spatial period")
    amplitude: float = spec(0.5, unit="N", ge=0.0, le=1000.0, doc="A: the force's amplitude")


MAX_PROFILE = 64  # points of a profile texture


@dataclasses.dataclass(frozen=True)
class ProfileObject:
    """A texture of any shape: the forces F_0 … F_{n-1} at n evenly spaced points over one
    spatial period λ (F_i at p + i λ / n), linear between them, repeating (F_n = F_0):
    u = ((x - p) mod λ) n / λ, i = ⌊u⌋, f_e = F_i + (u - i) (F_{i+1} - F_i)."""

    position: float = _position("where the profile starts (F_0), and every λ from there")
    wavelength: float = spec(0.002, unit="m", gt=0.0, le=1.0,
                             doc="λ: the spatial period the profile covers")
    forces: tuple[float, ...] = spec((0.0, 0.5, 0.0, -0.5), unit="N", ge=-1000.0, le=1000.0,
                                     length=(2, MAX_PROFILE),
                                     doc="F_0 … F_{n-1}: the force at n evenly spaced points "
                                         "of one period")


@dataclasses.dataclass(frozen=True)
class MassObject:
    """A virtual mass m at y, coupled to the handle by a spring K and damper B, with a
    damper b to the ground: f_e = K (x - y) + B (v - ẏ), m ÿ = f_e - b ẏ; simulated
    exactly over each tick (the handle moving at v over it)."""

    position: float = _position("where the mass starts, at rest")
    mass: float = spec(0.2, unit="kg", gt=0.0, le=1000.0, doc="m")
    stiffness: float = spec(500.0, unit="N/m", ge=0.0, le=1.0e7, doc="coupling spring K")
    damping: float = spec(2.0, unit="N·s/m", ge=0.0, le=1.0e5, doc="coupling damper B")
    friction: float = spec(0.0, unit="N·s/m", ge=0.0, le=1.0e5,
                           doc="b: the mass's damping to the ground")


# kind -> its parameters; the order is the docs'
OBJECT_KINDS: dict[str, type] = {
    "wall": WallObject, "spring": SpringObject, "damper": DamperObject,
    "friction": FrictionObject, "detents": DetentObject, "bump": BumpObject,
    "texture": TextureObject, "profile": ProfileObject, "mass": MassObject,
}


@dataclasses.dataclass(frozen=True)
class SceneSection:
    """The objects of the scene, in the order given (``scene.1`` is the first); empty:
    the ``wall:`` section's one wall."""

    objects: tuple = ()

    def kind(self, i: int) -> str:
        """The kind of object ``i`` (from 0)."""
        return next(k for k, cls in OBJECT_KINDS.items() if type(self.objects[i]) is cls)

    def first_wall(self) -> int | None:
        """The index (from 0) of the first wall ahead, or None."""
        for i, obj in enumerate(self.objects):
            if type(obj) is WallObject and obj.side == "ahead":
                return i
        return None
