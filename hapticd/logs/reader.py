"""Reading hapticd logs back into numpy arrays: fast, and tolerant of a crash mid-write.

:func:`read_log` walks the MCAP file itself, record by record, instead of going through
``mcap``'s ``iter_messages``: each chunk is decompressed (and its CRC checked) once, and
the ``SampleBatch`` messages of a chunk, which share one field layout, are cut into
columns with a few numpy copies per chunk rather than a protobuf parse per message. The
result is the same as decoding every message with :func:`hapticd.logs.writer.decode_batch` (the
tests check this against ``mcap``'s own reader), at several million samples per second.

Walking the file from the front also reads what a finished file and a killed writer's
file have in common: every complete chunk. A file that ends without MCAP's footer (the
writer was killed), is cut off inside a record, or holds a chunk whose CRC fails, is
read up to what can be trusted; :attr:`Log.problems` says what was lost and
:func:`read_log` warns with :class:`LogDamagedWarning`. A file that is not MCAP, a log
in a format newer than this hapticd reads, and an MCAP file without hapticd's channels
raise a :class:`LogError` that names the file and the cause.
"""

from __future__ import annotations

import json
import os
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from hapticd import __version__
from hapticd.config import Config, config_from_dict
from hapticd.control.record import RECORD_DTYPE
from hapticd.logs.format import (DTYPE_BY_FIELD, EVENTS_TOPIC, LOG_FORMAT, SAMPLE_SCHEMA,
                                 SAMPLES_TOPIC, decode_batch, read_varint)

__all__ = ["Log", "read_log", "LogError", "NotMcapError", "LogFormatError",
           "NotHapticdLogError", "LogDamagedWarning", "MAGIC"]

MAGIC = b"\x89MCAP0\r\n"
# MCAP record opcodes (https://mcap.dev/spec)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_METADATA = 0x0C
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc
_U32 = struct.Struct("<I")
# Bytes of a SampleBatch per sample in the current layout: sizes the column arrays up front.
_SAMPLE_BYTES = sum(dt.itemsize for _, dt in DTYPE_BY_FIELD.values())


class LogError(Exception):
    """A file could not be read as a hapticd log. ``str()`` names the file and the cause."""


class NotMcapError(LogError):
    """The file is not an MCAP file at all."""


class LogFormatError(LogError):
    """The log was written in a format this hapticd does not read (a newer one)."""


class NotHapticdLogError(LogError):
    """An MCAP file without hapticd's channels (or with them in another encoding)."""


class LogDamagedWarning(UserWarning):
    """Part of a log could not be read (a truncated file, a chunk that fails its CRC)."""


@dataclass
class Log:
    """A hapticd log read back: signals as numpy arrays, metadata, events.

    ``signals`` are the columns of ``/hapticd/samples`` (name -> array, tick order);
    ``streams`` holds every ``SampleBatch`` channel by topic (a replay file has
    ``/hapticd/replay`` too). ``problems`` lists what could not be read; ``finished`` is
    False when the writer never wrote MCAP's footer (it was killed, or is still writing).
    """

    path: Path
    signals: dict[str, np.ndarray]
    metadata: dict[str, dict[str, str]]
    events: list[dict[str, Any]] = field(default_factory=list)
    streams: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    finished: bool = True
    chunks: int = 0  # complete chunks read
    bytes_read: int = 0  # bytes of the file that could be trusted
    file_size: int = 0
    channels: dict[str, str] = field(default_factory=dict)  # topic -> 'schema, encoding'
    library: str = ""  # the MCAP header's library field (the writer)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"{self.path}: no signal {name!r}; signals: "
                           f"{', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def __len__(self) -> int:
        return len(next(iter(self.signals.values()))) if self.signals else 0

    @property
    def names(self) -> list[str]:
        """Signal names, in the record's order."""
        return list(self.signals)

    @property
    def run(self) -> dict[str, str]:
        """Metadata ``hapticd``: version, host, start time, command, run parameters."""
        return self.metadata.get("hapticd", {})

    @property
    def summary(self) -> dict[str, str]:
        """Metadata ``hapticd.summary``: the figures printed at the end of a finished run."""
        return self.metadata.get("hapticd.summary", {})

    @property
    def session_id(self) -> str | None:
        """The daemon's session id, when the log came from a session."""
        return self.run.get("session_id") or self.metadata.get(
            "hapticd.session", {}).get("id")

    @property
    def rate_hz(self) -> float | None:
        """Loop rate (Hz) from the metadata, or from the tick times."""
        for text in (self.run.get("rate_hz"),
                     self.metadata.get("hapticd.config", {}).get("loop.rate_hz")):
            try:
                return float(text)
            except (TypeError, ValueError):
                pass
        t_ns, tick = self.signals.get("t_ns"), self.signals.get("tick")
        if t_ns is not None and tick is not None and len(t_ns) > 1 and tick[-1] != tick[0]:
            return 1e9 * float(tick[-1] - tick[0]) / float(t_ns[-1] - t_ns[0])
        return None

    @property
    def pc(self) -> bool | None:
        """Whether the passivity controller was on in this run (None: not recorded)."""
        text = self.run.get("pc")
        return {"on": True, "off": False}.get(text) if text else None

    def stream(self, topic: str) -> dict[str, np.ndarray]:
        """The signals of another SampleBatch channel, e.g. ``/hapticd/replay``."""
        try:
            return self.streams[topic]
        except KeyError:
            raise KeyError(f"{self.path}: no SampleBatch channel {topic!r}; channels: "
                           f"{', '.join(self.streams) or 'none'}") from None

    def records(self) -> np.ndarray:
        """The signals as one array of per-tick records (:data:`RECORD_DTYPE`)."""
        out = np.zeros(len(self), RECORD_DTYPE)
        for name in RECORD_DTYPE.names:
            if name in self.signals:
                out[name] = self.signals[name]
        return out

    def config(self, overrides: Iterable[str] = ()) -> Config:
        """The resolved config the run used (metadata ``hapticd.config``), validated
        again, with ``--set``-style ``overrides`` applied on top."""
        flat = self.metadata.get("hapticd.config", {})
        return config_from_dict({}, f"{self.path} (metadata)",
                                [f"{k}={v}" for k, v in flat.items()] + list(overrides))


def read_log(path: str | Path, topics: Iterable[str] | None = None,
             signals: Iterable[str] | None = None,
             progress: Callable[[int], None] | None = None,
             warn: bool = True) -> Log:
    """Read a hapticd log into numpy arrays (one per signal, in tick order).

    ``topics``: which channels to read (default: every SampleBatch channel and the
    events). ``signals``: read only these columns (default: all). ``progress(n)`` is
    called with the bytes of the file handled since its last call. What could not be
    read is in :attr:`Log.problems`, and warned about (:class:`LogDamagedWarning`)
    unless ``warn`` is False. Raises :class:`LogError` for a file that cannot be read
    as a hapticd log at all.
    """
    log = _Reader(Path(path), topics, signals, progress).read()
    if warn:
        for problem in log.problems:
            warnings.warn(LogDamagedWarning(problem), stacklevel=2)
    return log


# -- the reader -----------------------------------------------------------------------
class _Columns:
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


class _Reader:
    def __init__(self, path: Path, topics: Iterable[str] | None,
                 signals: Iterable[str] | None, progress: Callable[[int], None] | None):
        self.path = path
        self.topics = set(topics) if topics is not None else None
        self.wanted = set(signals) if signals is not None else None
        if self.wanted is not None:
            unknown = self.wanted - {name for name, _ in DTYPE_BY_FIELD.values()}
            if unknown:
                raise LogError(f"{path}: unknown signal(s) {', '.join(sorted(unknown))}; "
                               f"signals: {', '.join(n for n, _ in DTYPE_BY_FIELD.values())}")
        self.progress = progress
        self.schemas: dict[int, tuple[str, str]] = {}  # id -> (name, encoding)
        self.channels: dict[int, tuple[str, str, int]] = {}  # id -> (topic, enc, schema)
        self.metadata: dict[str, dict[str, str]] = {}
        self.events: list[dict[str, Any]] = []
        self.streams: dict[str, _Columns] = {}
        self.problems: list[str] = []
        self.library = ""
        self.chunks = 0
        self.capacity = 0
        self._layouts: dict[tuple[int, int, bytes], Any] = {}

    # -- pass 1: where the records are, and where the trustworthy part of the file ends --
    def _index(self, f, size: int) -> tuple[list[tuple[int, int, int]], bool, int]:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if not head:
                raise NotMcapError(f"{self.path}: empty file (0 bytes): not an MCAP log")
            raise NotMcapError(
                f"{self.path}: not an MCAP file: it starts with {head[:8]!r}, an MCAP file "
                f"with {MAGIC!r} (hapticd logs are MCAP files, written by `hapticd run`)")
        records: list[tuple[int, int, int]] = []  # (opcode, body offset, body length)
        pos = len(MAGIC)
        uncompressed = 0
        while True:
            f.seek(pos)
            head = f.read(_RECORD_HEAD.size + _CHUNK_HEAD.size)
            if not head:
                self.problems.append(
                    f"{self.path}: the file ends at byte {pos} without MCAP's footer: its "
                    f"writer did not finish it (killed, crashed, or still writing)")
                return records, False, pos
            if len(head) < _RECORD_HEAD.size:
                self.problems.append(f"{self.path}: cut off at byte {size}, inside the "
                                     f"head of a record at byte {pos}")
                return records, False, pos
            op, length = _RECORD_HEAD.unpack_from(head)
            body = pos + _RECORD_HEAD.size
            if op == 0:
                self.problems.append(f"{self.path}: bytes from {pos} on are not MCAP "
                                     f"records (opcode 0); the file is damaged there")
                return records, False, pos
            if body + length > size:
                what = {_CHUNK: "a chunk"}.get(op, f"a record (opcode {op:#04x})")
                self.problems.append(
                    f"{self.path}: cut off at byte {size}, inside {what} that starts at "
                    f"byte {pos} and needs {body + length - size} more bytes: its writer "
                    f"did not finish it (killed or crashed)")
                return records, False, pos
            if op == _FOOTER:
                f.seek(body + length)
                if f.read(len(MAGIC)) != MAGIC:
                    self.problems.append(f"{self.path}: the MCAP footer at byte {pos} is "
                                         f"not followed by MCAP's closing magic bytes (the "
                                         f"file is cut off or damaged at its very end)")
                return records, True, pos
            if op == _CHUNK and len(head) >= _RECORD_HEAD.size + _CHUNK_HEAD.size:
                uncompressed += _CHUNK_HEAD.unpack_from(head, _RECORD_HEAD.size)[2]
            if op in (_HEADER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _METADATA):
                records.append((op, body, length))
            if op == _MESSAGE:
                uncompressed += length
            pos = body + length
            # Past DataEnd comes the summary section, repeating what the data section
            # holds; it is walked only to reach the footer.
            self.capacity = uncompressed // _SAMPLE_BYTES + 1

    def read(self) -> Log:
        try:
            size = os.path.getsize(self.path)
            f = open(self.path, "rb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        with f:
            records, finished, end = self._index(f, size)
            # Metadata first: a log in an unknown format is refused before any decoding.
            for op, off, length in records:
                if op in (_METADATA, _HEADER):
                    f.seek(off)
                    self._record(op, f.read(length), off)
            self._check_format()
            done = 0
            for op, off, length in records:
                if op in (_METADATA, _HEADER):
                    continue
                f.seek(off)
                self._record(op, f.read(length), off)
                if self.progress is not None:
                    self.progress(off + length - done)
                    done = off + length
            if self.progress is not None and end > done:
                self.progress(end - done)
        streams = {topic: cols.finish() for topic, cols in self.streams.items()}
        for topic, cols in self.streams.items():
            self.problems += [f"{self.path}: {topic}: {gap}" for gap in cols.gaps]
        log = Log(path=self.path, signals=streams.get(SAMPLES_TOPIC, {}),
                  metadata=self.metadata, events=self.events, streams=streams,
                  problems=self.problems, finished=finished, chunks=self.chunks,
                  bytes_read=end, file_size=size, library=self.library,
                  channels={topic: f"{self.schemas.get(sid, ('?', '?'))[0]}, {enc}"
                            for topic, enc, sid in self.channels.values()})
        self._check_channels(log)
        if not finished and log.signals:
            t = log.signals.get("t")
            span = f", t = {t[0]:.4g} … {t[-1]:.4g} s" if t is not None and len(t) else ""
            log.problems.append(
                f"{self.path}: read {len(log)} samples from {self.chunks} complete "
                f"chunk(s){span}; `hapticd recover {self.path}` writes a finished copy")
        return log

    def _check_format(self) -> None:
        text = self.metadata.get("hapticd", {}).get("log_format")
        if text is None:
            return  # the logs of hapticd 0.1.0 carry no format number: format 1
        try:
            fmt = int(text)
        except ValueError:
            raise LogFormatError(f"{self.path}: log_format {text!r} in metadata 'hapticd' "
                                 f"is not a format number") from None
        if fmt > LOG_FORMAT:
            writer = self.metadata["hapticd"].get("version", "a newer hapticd")
            raise LogFormatError(
                f"{self.path}: log format {fmt} (written by hapticd {writer}); this "
                f"hapticd {__version__} reads log format {LOG_FORMAT} and older: upgrade "
                f"hapticd to read it (pip install -U hapticd)")

    def _check_channels(self, log: Log) -> None:
        topics = {topic: (self.schemas.get(sid, ("?", "?")), enc)
                  for topic, enc, sid in self.channels.values()}
        if SAMPLES_TOPIC in topics:
            (name, schema_enc), enc = topics[SAMPLES_TOPIC]
            if name != SAMPLE_SCHEMA or enc != "protobuf":
                raise NotHapticdLogError(
                    f"{self.path}: channel {SAMPLES_TOPIC} holds {name} ({enc}); hapticd "
                    f"reads {SAMPLE_SCHEMA} (protobuf)")
            return
        if not topics and not log.finished:
            raise LogError(f"{self.path}: the file was cut off before its first complete "
                           f"chunk: there are no samples to read ({'; '.join(self.problems)})")
        have = ", ".join(f"{t} ({s[0]}, {e})" for t, (s, e) in sorted(topics.items()))
        raise NotHapticdLogError(
            f"{self.path}: an MCAP file without hapticd's {SAMPLES_TOPIC} channel, so not "
            f"a hapticd log; its channels: {have or 'none'}")

    # -- records ----------------------------------------------------------------------
    def _record(self, op: int, body: bytes, off: int) -> None:
        try:
            if op == _CHUNK:
                self._chunk(body, off)
            elif op == _MESSAGE:
                cid, _seq, _t, _p = _MESSAGE_HEAD.unpack_from(body)
                self._messages(body, [(cid, _MESSAGE_HEAD.size, len(body))])
            else:
                self._small_record(op, body, 0)
        except (struct.error, ValueError, IndexError, UnicodeDecodeError) as exc:
            self.problems.append(f"{self.path}: the record at byte {off - 9} is damaged "
                                 f"({exc}); skipped")

    def _small_record(self, op: int, body: bytes, pos: int) -> None:
        if op == _SCHEMA:
            sid = struct.unpack_from("<H", body, pos)[0]
            name, p = _string(body, pos + 2)
            enc, p = _string(body, p)
            self.schemas[sid] = (name, enc)
        elif op == _CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, pos)
            topic, p = _string(body, pos + 4)
            enc, p = _string(body, p)
            self.channels[cid] = (topic, enc, sid)
        elif op == _METADATA:
            name, p = _string(body, pos)
            self.metadata[name] = _string_map(body, p)
        elif op == _HEADER:
            _profile, p = _string(body, pos)
            self.library, _ = _string(body, p)

    def _chunk(self, body: bytes, off: int) -> None:
        _start, _end, usize, crc = _CHUNK_HEAD.unpack_from(body)
        compression, p = _string(body, _CHUNK_HEAD.size)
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
        head, mhead, small = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from, \
            self._small_record
        while pos < n:
            op, length = head(data, pos)
            pos += 9
            if op == _MESSAGE:
                messages.append((mhead(data, pos)[0], pos + 22, pos + length))
            elif op in (_SCHEMA, _CHANNEL):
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
            cols = self.streams[topic] = _Columns(self.capacity, self.wanted)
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
        if m == 1:
            rows = buf[start0:start0 + length].reshape(1, length)
        else:
            steps = np.diff(offs)
            if np.all(steps == steps[0]):
                rows = np.lib.stride_tricks.as_strided(
                    buf[start0:], shape=(m, length), strides=(int(steps[0]), 1),
                    writeable=False)
            else:
                rows = buf[offs[:, None] + np.arange(length)]
        cols.reserve(m * k)
        n0 = cols.n
        for name, dt, p, nbytes in fields:
            if cols.wanted is not None and name not in cols.wanted:
                continue
            arr = cols.column(name, dt)
            arr[n0:n0 + m * k].view(np.uint8).reshape(m, nbytes)[...] = rows[:, p:p + nbytes]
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

    def _one_message(self, data: bytes, start: int, end: int, cols: _Columns) -> None:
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
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError("a string runs past the end of its record")
    return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n


def _string_map(buf, pos: int) -> dict[str, str]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    out = {}
    while pos < end:
        key, pos = _string(buf, pos)
        out[key], pos = _string(buf, pos)
    return out
