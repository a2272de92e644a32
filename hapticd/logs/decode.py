"""Decoding the records of a hapticd MCAP file: schemas, channels, metadata, chunks, and
the ``SampleBatch`` messages of a chunk cut into numpy columns (:class:`RecordDecoder`).
:mod:`hapticd.logs.reader` walks the file and feeds it the records it can trust."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from hapticd.logs.format import (DTYPE_BY_FIELD, EVENTS_TOPIC, SAMPLE_SCHEMA, decode_batch,
                                 read_varint)
from hapticd.logs.log import LogError

__all__ = ["RecordDecoder", "Columns", "MAGIC", "RECORD_HEAD", "MESSAGE_HEAD", "CHUNK_HEAD",
           "SAMPLE_BYTES", "OP_HEADER", "OP_FOOTER", "OP_SCHEMA", "OP_CHANNEL", "OP_MESSAGE",
           "OP_CHUNK", "OP_METADATA"]

MAGIC = b"\x89MCAP0\r\n"
# MCAP record opcodes (https://mcap.dev/spec)
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_METADATA = 0x0C
RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc
U32 = struct.Struct("<I")
# From one message's data to the next's in a chunk: the record head and the message head.
_RECORD_GAP = RECORD_HEAD.size + MESSAGE_HEAD.size
# Bytes of a SampleBatch per sample in the current layout: sizes the column arrays up front.
SAMPLE_BYTES = sum(dt.itemsize for _, dt in DTYPE_BY_FIELD.values())


class Columns:
    """The column arrays of one SampleBatch channel, filled in place, grown on demand."""

    def __init__(self, capacity: int, wanted: set[str] | None):
        self.capacity = max(int(capacity), 1024)
        self.n = 0
        self.arrays: dict[str, np.ndarray] = {}
        self.filled: dict[str, int] = {}  # name -> samples written (== n unless a gap)
        self.wanted = wanted
        self.gaps: list[str] = []

    def reserve(self, extra: int) -> None:
        need = self.n + extra
        if need <= self.capacity:
            return
        self.capacity = max(need, int(self.capacity * 1.5))
        for name, arr in self.arrays.items():
            grown = np.empty(self.capacity, arr.dtype)
            grown[:self.n] = arr[:self.n]
            self.arrays[name] = grown

    def column(self, name: str, dtype: np.dtype) -> np.ndarray:
        arr = self.arrays.get(name)
        if arr is None:
            arr = self.arrays[name] = np.empty(self.capacity, dtype)
            self.filled[name] = 0
            if self.n:  # a column that starts late: earlier samples are unknown
                arr[:self.n] = 0
                self.gaps.append(f"signal {name!r} is missing from the first {self.n} "
                                 f"samples (filled with 0)")
        return arr

    def mark(self, name: str, start: int, end: int) -> None:
        if self.filled[name] != start:
            self.gaps.append(f"signal {name!r} is missing for samples "
                             f"{self.filled[name]}..{start - 1} (filled with 0)")
            self.arrays[name][self.filled[name]:start] = 0
        self.filled[name] = end

    def finish(self) -> dict[str, np.ndarray]:
        n = self.n
        out = {}
        for name in [f[0] for f in DTYPE_BY_FIELD.values()]:  # the record's order
            if name in self.arrays:
                if self.filled[name] != n:
                    self.mark(name, n, n)
                # A view, not a trimmed copy: the capacity beyond n was never written,
                # so it costs address space only (np.empty maps pages on first touch).
                out[name] = self.arrays[name][:n]
        return out


class RecordDecoder:
    """What the records of one file say, gathered as they are fed in."""

    def __init__(self, path: Path, topics: Iterable[str] | None,
                 signals: Iterable[str] | None):
        self.path = path
        self.topics = set(topics) if topics is not None else None
        self.wanted = set(signals) if signals is not None else None
        self.schemas: dict[int, tuple[str, str]] = {}  # id -> (name, encoding)
        self.channels: dict[int, tuple[str, str, int]] = {}  # id -> (topic, enc, schema)
        self.metadata: dict[str, dict[str, str]] = {}
        self.events: list[dict[str, Any]] = []
        self.streams: dict[str, Columns] = {}
        self.problems: list[str] = []
        self.library = ""
        self.chunks = 0
        self.capacity = 0
        self._layouts: dict[tuple[int, int, bytes], Any] = {}
        self.skipped: set[int] = set()  # channels whose messages are not read

    def _record(self, op: int, body: bytes, off: int) -> None:
        try:
            if op == OP_CHUNK:
                self._chunk(body, off)
            elif op == OP_MESSAGE:
                cid, _seq, _t, _p = MESSAGE_HEAD.unpack_from(body)
                self._messages(body, [(cid, MESSAGE_HEAD.size, len(body))])
            else:
                self._small_record(op, body, 0)
        except (struct.error, ValueError, IndexError, UnicodeDecodeError) as exc:
            self.problems.append(f"{self.path}: the record at byte {off - 9} is damaged "
                                 f"({exc}); skipped")

    def _small_record(self, op: int, body: bytes, pos: int) -> None:
        if op == OP_SCHEMA:
            sid = struct.unpack_from("<H", body, pos)[0]
            name, p = _string(body, pos + 2)
            enc, p = _string(body, p)
            self.schemas[sid] = (name, enc)
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, pos)
            topic, p = _string(body, pos + 4)
            enc, p = _string(body, p)
            self.channels[cid] = (topic, enc, sid)
            if topic != EVENTS_TOPIC and self.schemas.get(sid, ("",))[0] != SAMPLE_SCHEMA:
                self.skipped.add(cid)  # e.g. /hapticd/state: not read, dropped early
        elif op == OP_METADATA:
            name, p = _string(body, pos)
            self.metadata[name] = _string_map(body, p)
        elif op == OP_HEADER:
            _profile, p = _string(body, pos)
            self.library, _ = _string(body, p)

    def _chunk(self, body: bytes, off: int) -> None:
        _start, _end, usize, crc = CHUNK_HEAD.unpack_from(body)
        compression, p = _string(body, CHUNK_HEAD.size)
        (clen,) = struct.unpack_from("<Q", body, p)
        data = memoryview(body)[p + 8:p + 8 + clen]
        where = f"{self.path}: the chunk at byte {off - 9}"
        try:
            if compression == "zstd":
                import zstandard
                data = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            elif compression == "lz4":
                try:
                    import lz4.frame
                except ImportError:
                    raise LogError(f"{where} is lz4-compressed and the lz4 package is not "
                                   f"installed: pip install lz4") from None
                data = lz4.frame.decompress(bytes(data))
            elif compression == "":
                data = bytes(data)
            else:
                self.problems.append(f"{where} uses compression {compression!r}, which "
                                     f"hapticd does not read; skipped")
                return
        except LogError:
            raise
        except Exception as exc:  # zstandard.ZstdError, lz4 errors
            self.problems.append(f"{where} does not decompress ({exc}); skipped")
            return
        if len(data) != usize:
            self.problems.append(f"{where} decompresses to {len(data)} bytes, not "
                                 f"{usize}; skipped")
            return
        if crc and zlib.crc32(data) != crc:
            self.problems.append(f"{where} fails its CRC check; its messages are skipped")
            return
        messages = []
        pos, n = 0, len(data)
        head, mhead, small = RECORD_HEAD.unpack_from, MESSAGE_HEAD.unpack_from, \
            self._small_record
        skipped = self.skipped
        while pos < n:
            op, length = head(data, pos)
            pos += 9
            if op == OP_MESSAGE:
                cid = mhead(data, pos)[0]
                if cid not in skipped:
                    messages.append((cid, pos + 22, pos + length))
            elif op in (OP_SCHEMA, OP_CHANNEL):
                small(op, data, pos)
            pos += length
        if pos != n:
            self.problems.append(f"{where}: its last record runs past its end; skipped")
            return
        self.chunks += 1
        self._messages(data, messages)

    def _messages(self, data: bytes, messages: list[tuple[int, int, int]]) -> None:
        """Messages (channel id, data start, data end) of one chunk, in file order."""
        run: list[tuple[int, int]] = []
        run_cid = run_len = -1
        for cid, start, end in messages:
            ch = self.channels.get(cid)
            if ch is None:
                continue
            topic, enc, sid = ch
            if self.topics is not None and topic not in self.topics:
                continue
            if topic == EVENTS_TOPIC:
                try:
                    self.events.append(json.loads(bytes(data[start:end])))
                except ValueError as exc:
                    self.problems.append(f"{self.path}: an event does not decode "
                                         f"({exc}); skipped")
                continue
            if self.schemas.get(sid, ("",))[0] != SAMPLE_SCHEMA or enc != "protobuf":
                continue
            if cid != run_cid or end - start != run_len:
                if run:
                    self._samples(data, run_cid, run)
                run, run_cid, run_len = [], cid, end - start
            run.append((start, end))
        if run:
            self._samples(data, run_cid, run)

    def _samples(self, data: bytes, cid: int, run: list[tuple[int, int]]) -> None:
        """Equal-length SampleBatch messages of one channel, consecutive in the file."""
        topic = self.channels[cid][0]
        cols = self.streams.get(topic)
        if cols is None:
            cols = self.streams[topic] = Columns(self.capacity, self.wanted)
        start0, end0 = run[0]
        length = end0 - start0
        buf = np.frombuffer(data, np.uint8)
        layout = self._layout(data, start0, length)
        if layout is not None and len(run) > 1:
            offs = np.fromiter((s for s, _ in run), np.int64, len(run))
            heads, expected, _, _ = layout
            if not np.array_equal(buf[offs[:, None] + heads], np.broadcast_to(
                    expected, (len(run), len(heads)))):
                layout = None  # some message differs outside its columns: one by one
        if layout is None:
            for start, end in run:
                self._one_message(data, start, end, cols)
            return
        _, _, fields, k = layout
        m = len(run)
        # Back-to-back messages sit one record apart (record and message heads + data): a
        # strided view of the chunk covers each stretch of them, without copying. Other
        # channels' messages in between (/hapticd/state) only split the stretches.
        if m == 1:
            offs, cuts = np.array([start0]), [0, 1]
        else:
            cuts = [0, *(np.flatnonzero(np.diff(offs) != _RECORD_GAP + length) + 1).tolist(),
                    m]
        cols.reserve(m * k)
        n0 = cols.n
        wanted = [f for f in fields if cols.wanted is None or f[0] in cols.wanted]
        arrays = [cols.column(name, dt) for name, dt, _, _ in wanted]
        for a, b in zip(cuts[:-1], cuts[1:]):
            rows = np.lib.stride_tricks.as_strided(
                buf[int(offs[a]):], shape=(b - a, length), strides=(_RECORD_GAP + length, 1),
                writeable=False)
            for arr, (name, dt, p, nbytes) in zip(arrays, wanted):
                arr[n0 + a * k:n0 + b * k].view(np.uint8).reshape(b - a, nbytes)[...] = \
                    rows[:, p:p + nbytes]
        for name, _, _, _ in wanted:
            cols.mark(name, n0, n0 + m * k)
        cols.n = n0 + m * k

    def _layout(self, data: bytes, start: int, length: int):
        """Field layout of a SampleBatch message: (header byte offsets, their values,
        [(name, dtype, payload offset, payload bytes)], samples), or None if the
        message is not a plain batch of equal-length columns."""
        try:
            pos, end = start, start + length
            heads: list[int] = []
            fields = []
            counts = set()
            while pos < end:
                key_at = pos
                key, pos = read_varint(data, pos)
                wire = key & 7
                if wire == 2:
                    size, pos = read_varint(data, pos)
                    heads.extend(range(key_at - start, pos - start))
                    known = DTYPE_BY_FIELD.get(key >> 3)
                    if known is not None:
                        name, dt = known
                        if size % dt.itemsize:
                            return None
                        fields.append((name, dt, pos - start, size))
                        counts.add(size // dt.itemsize)
                    else:  # a field of a later version: its bytes must match too
                        heads.extend(range(pos - start, pos - start + size))
                    pos += size
                else:
                    skip = {0: None, 1: 8, 5: 4}.get(wire, -1)
                    if skip == -1:
                        return None
                    if skip is None:
                        _, pos = read_varint(data, pos)
                    else:
                        pos += skip
                    heads.extend(range(key_at - start, pos - start))
            if pos != end or len(counts) != 1:
                return None
        except IndexError:
            return None
        heads_arr = np.array(heads, np.int64)
        expected = np.frombuffer(bytes(data[start:end]), np.uint8)[heads_arr] \
            if heads else np.zeros(0, np.uint8)
        return heads_arr, expected, fields, counts.pop()

    def _one_message(self, data: bytes, start: int, end: int, cols: Columns) -> None:
        try:
            decoded = decode_batch(bytes(data[start:end]))
        except (ValueError, IndexError) as exc:
            self.problems.append(f"{self.path}: a SampleBatch message does not decode "
                                 f"({exc}); skipped")
            return
        lengths = {len(v) for v in decoded.values()}
        if len(lengths) > 1:
            self.problems.append(f"{self.path}: a SampleBatch message has columns of "
                                 f"different lengths {sorted(lengths)}; skipped")
            return
        k = lengths.pop() if lengths else 0
        cols.reserve(k)
        n0 = cols.n
        for name, values in decoded.items():
            if cols.wanted is not None and name not in cols.wanted:
                continue
            cols.column(name, values.dtype)[n0:n0 + k] = values
            cols.mark(name, n0, n0 + k)
        cols.n = n0 + k


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError("a string runs past the end of its record")
    return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n


def _string_map(buf, pos: int) -> dict[str, str]:
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    out = {}
    while pos < end:
        key, pos = _string(buf, pos)
        out[key], pos = _string(buf, pos)
    return out
