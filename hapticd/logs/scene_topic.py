"""The scene topic ``/hapticd/scene``: protobuf ``hapticd.Scene``, each object's force of
a run with a ``scene:``, one message per sample at ``log.state_rate`` (the ticks of
``/hapticd/state``), every field a scalar.

Fields: ``tick``, ``t`` (s since the start) and ``f_1`` … ``f_8`` (N, the force of scene
object 1 … 8, f_e's sign; 0 past the scene's last object): one layout for every scene,
so a Foxglove Plot of ``/hapticd/scene.f_2`` works on any log; which object is which is
in the metadata ``hapticd.config`` (``scene.N.kind``). Each is the object's force law at
the tick's x and v_m, computed from the record by the objects' batch forms (bit for
bit the forces the loop summed; a virtual mass's state carried from batch to batch); in
an interactive session f_e is their sum before the protocol's ramp and force limit.
"""

from __future__ import annotations

import numpy as np

from hapticd.control.scene import scene_objects
from hapticd.control.scene_params import MAX_OBJECTS
from hapticd.logs.format import LABEL_OPTIONAL, _varint, descriptor_set

__all__ = ["SCENE_TOPIC", "SCENE_SCHEMA", "SCENE_SCHEMA_DATA", "SceneForces", "decode_scene",
           "read_scene", "scene_labels"]

SCENE_TOPIC = "/hapticd/scene"
SCENE_SCHEMA = "hapticd.Scene"
_FIELDS = [(1, "tick", "<i8"), (2, "t", "<f8")] + [
    (2 + n, f"f_{n}", "<f8") for n in range(1, MAX_OBJECTS + 1)]
_PROTO_TYPE = {"<i8": 16, "<f8": 1}  # SFIXED64, DOUBLE
SCENE_SCHEMA_DATA = descriptor_set("hapticd/scene.proto", "Scene",
                                   [(num, name, _PROTO_TYPE[kind], LABEL_OPTIONAL)
                                    for num, name, kind in _FIELDS])
_KEYS = {name: np.frombuffer(_varint(num << 3 | 1), np.uint8) for num, name, _ in _FIELDS}
_MESSAGE = np.dtype([item for num, name, kind in _FIELDS
                     for item in ((f"k_{name}", "u1", (len(_KEYS[name]),)), (name, kind))])
MESSAGE_BYTES = _MESSAGE.itemsize


def _environment(flat: dict[str, str]):
    """The environment of a run from its metadata ``hapticd.config``, or None without
    a scene. The config and the controller are imported only then (no cycle: a heavy
    import that light commands reading logs, ``plot`` and ``info``, never need)."""
    if "scene.1.kind" not in flat:
        return None
    from hapticd.config import config_from_dict
    from hapticd.control.controller import make_controller

    sets = [f"{k}={v}" for k, v in flat.items() if not k.startswith("driver.")]
    config = config_from_dict({}, "metadata hapticd.config", sets)
    return make_controller(config).wall  # placed as the run's protocol placed it


class SceneForces:
    """Each object's force for the records a log writer is given, every ``every``-th tick."""

    def __init__(self, env, every: int):
        self.env, self.every = env, max(1, int(every))
        self.count = len(scene_objects(env))
        self.keep = False  # the live view: keep what encode() made until take()
        self._kept: list[tuple[np.ndarray, np.ndarray]] = []

    @classmethod
    def for_metadata(cls, metadata: dict, every: int) -> "SceneForces | None":
        env = _environment(metadata.get("hapticd.config", {}))
        return None if env is None else cls(env, every)

    def encode(self, records: np.ndarray) -> tuple[np.ndarray, bytes]:
        """(t_ns, the ``Scene`` messages back to back) of the records whose tick is a
        multiple of ``every``."""
        x, v_m = records["x"].astype(np.float64), records["v_m"].astype(np.float64)
        pick = records["tick"] % self.every == 0
        # an object with a state (a virtual mass) steps through every tick; the others
        # are element by element, so only the ticks logged are computed
        forces = [obj.batch(x, v_m)[pick] if hasattr(obj, "reset") else
                  obj.batch(x[pick], v_m[pick]) for obj in scene_objects(self.env)]
        out = np.zeros(int(pick.sum()), _MESSAGE)
        for name, key in _KEYS.items():
            out["k_" + name] = key
        out["tick"] = records["tick"][pick]
        out["t"] = records["t_ns"][pick] * 1e-9
        for n, f in enumerate(forces, 1):
            out[f"f_{n}"] = f
        if self.keep:
            self._kept.append((records["t_ns"][pick], out))
        return records["t_ns"][pick], out.tobytes()

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns, messages as records) that encode() made since the last take(), when
        ``keep`` (the live view publishes them)."""
        kept, self._kept = self._kept, []
        if not kept:
            return np.zeros(0, np.int64), np.zeros(0, _MESSAGE)
        return np.concatenate([k[0] for k in kept]), np.concatenate([k[1] for k in kept])


def decode_scene(data: bytes) -> dict[str, np.ndarray]:
    """Back-to-back ``Scene`` messages as :class:`SceneForces` writes them -> columns."""
    if len(data) % MESSAGE_BYTES:
        raise ValueError(f"Scene: {len(data)} bytes is not a whole number of "
                         f"{MESSAGE_BYTES}-byte messages")
    msgs = np.frombuffer(data, _MESSAGE)
    for name, key in _KEYS.items():
        if len(msgs) and not (msgs["k_" + name] == key).all():
            raise ValueError(f"Scene: field {name!r} is not where hapticd writes it")
    return {name: msgs[name].copy() for _, name, _ in _FIELDS}


def read_scene(path: str) -> dict[str, np.ndarray]:
    """The ``/hapticd/scene`` channel of a log as columns (empty ones without it)."""
    from mcap.reader import make_reader

    blobs = []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[SCENE_TOPIC]):
            blobs.append(message.data)
    return decode_scene(b"".join(blobs))


def scene_labels(flat: dict[str, str]) -> list[str]:
    """``N kind`` of each object of a log's scene (its metadata hapticd.config)."""
    out = []
    while f"scene.{len(out) + 1}.kind" in flat:
        out.append(f"{len(out) + 1} {flat[f'scene.{len(out) + 1}.kind']}")
    return out
