"""The per-sample state topic ``/hapticd/state``: protobuf ``hapticd.State``, one message
per sample at ``log.state_rate``, every field a scalar.

``/hapticd/samples`` packs ``log.batch`` samples per message: lossless and compact, but
Foxglove's timestamp Plot, its timeline and its State Transitions panel want one value
per message. ``/hapticd/state`` gives them that: plot ``/hapticd/state.x`` against time,
put ``/hapticd/state.contact`` or ``/hapticd/state.pc_on`` in State Transitions. It is a
decimated view (every ``k``-th tick, ``tick % k == 0``), never the record: readers and
tools that need every tick read ``/hapticd/samples``. The live view (Foxglove WebSocket)
publishes the same messages.

Every field is always written, zeros included (proto3 decoders accept explicit default
values), so every message has the same length and a batch of them is encoded with one
numpy structured array: no per-message Python work beyond handing the bytes on.
The same schema ships as ``hapticd/logs/proto/hapticd/state.proto``.
"""

from __future__ import annotations

import numpy as np

from hapticd.control.flags import FLAGS
from hapticd.control.record import RECORD_DTYPE
from hapticd.logs.format import LABEL_OPTIONAL, _varint, descriptor_set, read_varint

__all__ = ["STATE_TOPIC", "STATE_SCHEMA", "STATE_SCHEMA_DATA", "STATE_FIELDS", "state_every",
           "encode_states", "decode_states", "decode_state", "read_states"]

STATE_TOPIC = "/hapticd/state"
STATE_SCHEMA = "hapticd.State"

# (field number, name, kind): kind is a numpy dtype string, or "bool" for a flag bit.
# Numbers follow SampleBatch's where the field is the same signal.
_SIGNAL_FIELDS = [(1, "tick", "<i8"), (3, "t", "<f8")] + [
    (n + 2, name, RECORD_DTYPE[name].str) for n, name in enumerate(RECORD_DTYPE.names)
    if name not in ("tick", "t_ns")]
STATE_FIELDS = _SIGNAL_FIELDS + [(30 + i, name, "bool") for i, name in enumerate(FLAGS)]
_PROTO_TYPE = {"<i8": 16, "<f8": 1, "<u4": 7, "bool": 8}  # SFIXED64 DOUBLE FIXED32 BOOL
_WIRE = {"<i8": 1, "<f8": 1, "<u4": 5, "bool": 0}
_VALUE_DTYPE = {"<i8": "<i8", "<f8": "<f8", "<u4": "<u4", "bool": "u1"}


# hapticd/state.proto: plain proto3 scalars
STATE_SCHEMA_DATA = descriptor_set("hapticd/state.proto", "State",
                                   [(num, name, _PROTO_TYPE[kind], LABEL_OPTIONAL)
                                    for num, name, kind in STATE_FIELDS])

# One message as a packed numpy record: (key bytes, value) per field.
_LAYOUT = []
_KEYS = {}
for _num, _name, _kind in STATE_FIELDS:
    _key = _varint(_num << 3 | _WIRE[_kind])
    _KEYS[_name] = np.frombuffer(_key, np.uint8)
    _LAYOUT += [(f"k_{_name}", "u1", (len(_key),)), (_name, _VALUE_DTYPE[_kind])]
_MESSAGE = np.dtype(_LAYOUT)
MESSAGE_BYTES = _MESSAGE.itemsize


def state_every(rate_hz: float, state_rate: float) -> int:
    """Ticks per state message: ``rate_hz / state_rate`` rounded, at least 1 (full rate)."""
    return max(1, round(rate_hz / state_rate)) if state_rate > 0 else 1


def encode_states(records: np.ndarray, every: int) -> tuple[np.ndarray, bytes]:
    """The ``State`` messages of the records whose ``tick % every == 0``: (their t_ns, the
    messages back to back, :data:`MESSAGE_BYTES` each)."""
    picked = records[records["tick"] % every == 0] if every > 1 else records
    out = np.empty(len(picked), _MESSAGE)
    for name, key in _KEYS.items():
        out["k_" + name] = key
    for name in RECORD_DTYPE.names:
        if name in _MESSAGE.names:
            out[name] = picked[name]
    out["t"] = picked["t_ns"] * 1e-9
    flags = picked["flags"]
    for name, bit in FLAGS.items():
        out[name] = (flags & bit) != 0
    return picked["t_ns"], out.tobytes()


def decode_states(data: bytes) -> dict[str, np.ndarray]:
    """Back-to-back ``State`` messages as written by :func:`encode_states` (every field,
    in order) -> one column per field. Messages in another layout: :func:`decode_state`."""
    if len(data) % MESSAGE_BYTES:
        raise ValueError(f"State: {len(data)} bytes is not a whole number of "
                         f"{MESSAGE_BYTES}-byte messages")
    msgs = np.frombuffer(data, _MESSAGE)
    for name, key in _KEYS.items():
        if len(msgs) and not (msgs["k_" + name] == key).all():
            raise ValueError(f"State: field {name!r} is not where hapticd writes it")
    return {name: (msgs[name] != 0) if kind == "bool" else msgs[name].copy()
            for _, name, kind in STATE_FIELDS}


def read_states(path: str) -> dict[str, np.ndarray]:
    """The ``/hapticd/state`` channel of a log as columns (plus ``log_time``, epoch ns),
    through mcap's own reader."""
    from mcap.reader import make_reader

    times, blobs = [], []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[STATE_TOPIC]):
            times.append(message.log_time)
            blobs.append(message.data)
    cols = decode_states(b"".join(blobs))
    cols["log_time"] = np.array(times, np.int64)
    return cols


def decode_state(data: bytes) -> dict[str, float | int | bool]:
    """One ``State`` message as a dict (any field order; unknown fields skipped)."""
    kinds = {num: (name, kind) for num, name, kind in STATE_FIELDS}
    out: dict[str, float | int | bool] = {}
    pos = 0
    while pos < len(data):
        key, pos = read_varint(data, pos)
        num, wire = key >> 3, key & 7
        name, kind = kinds.get(num, (None, None))
        if wire == 0:
            value, pos = read_varint(data, pos)
            if name is not None:
                out[name] = bool(value) if kind == "bool" else value
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            if name is not None:
                out[name] = np.frombuffer(data, kind, 1, pos)[0].item()
            pos += size
        elif wire == 2:
            size, pos = read_varint(data, pos)
            pos += size
        else:
            raise ValueError(f"State: unsupported protobuf wire type {wire}")
    return out
