"""The layout of a hapticd MCAP log: topics, schemas, and the SampleBatch protobuf
encoding of per-tick records (by hand: packed fixed-size repeated fields map 1:1 onto
numpy columns).

* ``/hapticd/samples``: protobuf ``hapticd.SampleBatch``, one message per batch of ticks
  (``log.batch``, 100 by default). Each signal of :data:`hapticd.control.record.SIGNALS` is a
  packed repeated field of fixed-size numbers, plus ``t`` (s since start) for plotting.
  The message's log time is the first tick's time. In Foxglove's Plot panel choose
  "Message path" for the x-axis with ``/hapticd/samples.t[:]`` and plot e.g.
  ``/hapticd/samples.x[:]``, time range "All".
* ``/hapticd/events``: ``foxglove.Log`` JSON messages: start, stop, faults, warnings.
* metadata ``hapticd`` (version, host, start time, run parameters), ``hapticd.config``
  (the resolved config, ``section.key`` -> YAML value) and, when the run ended cleanly,
  ``hapticd.summary``.
"""

from __future__ import annotations

import json

import numpy as np

from hapticd.control.record import RECORD_DTYPE, SIGNALS

__all__ = ["encode_batch", "decode_batch", "columns", "encode_parts", "read_varint",
           "SAMPLE_SCHEMA", "SAMPLE_SCHEMA_DATA", "SAMPLES_TOPIC", "EVENTS_TOPIC",
           "LOG_SCHEMA", "LOG_LEVELS", "LOG_FORMAT", "DTYPE_BY_FIELD", "event_message"]

SAMPLES_TOPIC = "/hapticd/samples"
EVENTS_TOPIC = "/hapticd/events"
SAMPLE_SCHEMA = "hapticd.SampleBatch"
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
# Written as metadata hapticd.log_format. Bumped only by a change old readers would
# misread; new protobuf fields and metadata keys are not such a change (readers skip
# what they do not know). Logs without the key (hapticd 0.1.0) are format 1.
LOG_FORMAT = 1

# -- protobuf, by hand: packed fixed-size repeated fields map 1:1 onto numpy columns ---
_PROTO_TYPE = {"i8": 16, "f8": 1, "u4": 7}  # TYPE_SFIXED64, TYPE_DOUBLE, TYPE_FIXED32
# (field number, name, numpy dtype); "t" is derived from t_ns when encoding.
_COLUMNS = [(1, "tick", "<i8"), (2, "t_ns", "<i8"), (3, "t", "<f8")] + [
    (n + 2, name, RECORD_DTYPE[name].str) for n, (name, *_rest) in enumerate(SIGNALS)
    if name not in ("tick", "t_ns")]
DTYPE_BY_FIELD = {num: (name, np.dtype(dt)) for num, name, dt in _COLUMNS}


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _len_field(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _int_field(number: int, value: int) -> bytes:
    return _varint(number << 3) + _varint(value)


LABEL_OPTIONAL, LABEL_REPEATED = 1, 3


def descriptor_set(file: str, message: str, fields: list[tuple[int, str, int, int]]) -> bytes:
    """google.protobuf.FileDescriptorSet of one proto3 message in package ``hapticd``;
    ``fields``: (number, name, FieldDescriptorProto type, label)."""
    body = b"".join(
        _len_field(2, _len_field(1, name.encode()) + _int_field(3, num) +
                   _int_field(4, label) + _int_field(5, type_) + _len_field(10, name.encode()))
        for num, name, type_, label in fields)
    proto = (_len_field(1, file.encode()) + _len_field(2, b"hapticd") +
             _len_field(4, _len_field(1, message.encode()) + body) +
             _len_field(12, b"proto3"))
    return _len_field(1, proto)


# hapticd/sample_batch.proto; every field repeated (packed: the proto3 default)
SAMPLE_SCHEMA_DATA = descriptor_set(
    "hapticd/sample_batch.proto", "SampleBatch",
    [(num, name, _PROTO_TYPE[np.dtype(dt).str[1:]], LABEL_REPEATED) for num, name, dt in _COLUMNS])
_KEYS = {num: _varint(num << 3 | 2) for num, _, _ in _COLUMNS}


def encode_batch(records: np.ndarray) -> bytes:
    """A ``SampleBatch`` protobuf message from records of :data:`RECORD_DTYPE`."""
    return b"".join(encode_parts(columns(records), 0, len(records)))


def columns(records: np.ndarray) -> dict[str, np.ndarray]:
    """The records' signals as column views (``tobytes`` of a slice copies it packed),
    plus ``t`` (s)."""
    cols = {name: records[name] for name in RECORD_DTYPE.names}
    cols["t"] = records["t_ns"] * 1e-9
    return cols


_ITEMSIZE = [(num, name, np.dtype(dt).itemsize) for num, name, dt in _COLUMNS]


def encode_parts(cols: dict[str, np.ndarray], i: int, j: int) -> list[bytes]:
    """The parts of the ``SampleBatch`` of rows ``i:j`` (the columns' lengths encoded once
    per item size: every column has the same number of rows)."""
    n = len(cols["tick"][i:j])
    lengths = {size: _varint(size * n) for size in (4, 8)}
    parts = []
    for num, name, size in _ITEMSIZE:
        parts += (_KEYS[num], lengths[size], cols[name][i:j].tobytes())
    return parts


def decode_batch(data: bytes) -> dict[str, np.ndarray]:
    """The columns of one ``SampleBatch`` message, as read-only numpy views of ``data``."""
    out: dict[str, np.ndarray] = {}
    pos, end = 0, len(data)
    while pos < end:
        key, pos = read_varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 2:
            length, pos = read_varint(data, pos)
            if number in DTYPE_BY_FIELD:
                name, dt = DTYPE_BY_FIELD[number]
                out[name] = np.frombuffer(data, dt, length // dt.itemsize, pos)
            pos += length
        elif wire == 0:  # a scalar field of a later version: skip it
            _, pos = read_varint(data, pos)
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        else:
            raise ValueError(f"SampleBatch: unsupported protobuf wire type {wire}")
    return out


def read_varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7


def event_message(t: int, level: str, kind: str, message: str, tick: int | None = None
                  ) -> bytes:
    """A ``/hapticd/events`` message (``foxglove.Log`` JSON) at epoch time ``t`` (ns);
    ``level`` of :data:`LOG_LEVELS`."""
    doc: dict[str, object] = {
        "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
        "level": LOG_LEVELS[level], "message": message, "name": "hapticd",
        "file": "", "line": 0, "kind": kind}
    if tick is not None:
        doc["tick"] = int(tick)
    return json.dumps(doc).encode()


LOG_SCHEMA = json.dumps({
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, "
                                                    "4 error, 5 fatal"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
        "kind": {"type": "string", "description": "hapticd event kind"},
        "tick": {"type": "integer", "description": "tick the event refers to"},
    },
}).encode()
