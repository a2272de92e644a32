"""The MCAP log writer: every tick, losslessly, in the layout of :mod:`hapticd.logs.format`.

The writer mirrors mcap's own lifecycle: ``start()`` -> ``add_batch()`` / ``add_event()``
-> ``finish()``; times are integer nanoseconds. A chunk is flushed to the file (and the
file's buffer to the kernel) at least every ``flush_interval`` seconds of wall time and
of log time alike, so a crash, a full disk or a run faster than real time (offline)
loses at most that much of the log: a file cut there recovers (``hapticd recover``) to
within ``flush_interval`` plus one batch of the cut.

Storage faults: a write that fails (ENOSPC, EROFS, EIO, ...) or a file no longer at its
path when a chunk is flushed (its directory removed: ENOENT) is a
:class:`~hapticd.logs.storage.StorageError`, raised once (or handed to ``on_error``);
from then on the writer writes nothing more and ``finish()`` only closes the file, so
what reached the disk stays a readable, cut log.

Memory stays flat however long the log. mcap's writer keeps one chunk index entry per
chunk in a list until ``finish()`` writes the summary section — at a chunk every 0.1 s,
~35 MB an hour (it keeps them even when told to write no chunk index). The log writer
hands it a :class:`SpilledChunkIndex` instead: each entry goes to an unlinked temporary
file beside the log as the chunk is written, and is read back one at a time by
``finish()``. The file is the same standard, fully indexed MCAP as before (seekable by
mcap's reader and Foxglove), one file per run however long.
"""

from __future__ import annotations

import errno
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

from hapticd import __version__
from hapticd.logs.bulk import add_fixed_messages
from hapticd.logs.format import (EVENTS_TOPIC, LOG_FORMAT, LOG_SCHEMA, SAMPLE_SCHEMA,
                                 SAMPLE_SCHEMA_DATA, SAMPLES_TOPIC, columns, encode_parts,
                                 event_message)
from hapticd.logs.scene_topic import MESSAGE_BYTES as SCENE_BYTES
from hapticd.logs.scene_topic import SCENE_SCHEMA, SCENE_SCHEMA_DATA, SCENE_TOPIC, SceneForces
from hapticd.logs.storage import StorageError
from hapticd.logs.state import (MESSAGE_BYTES, STATE_SCHEMA, STATE_SCHEMA_DATA, STATE_TOPIC,
                                encode_states)

__all__ = ["LogWriter", "SpilledChunkIndex"]

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


class SpilledChunkIndex:
    """Stands in for the list of chunk indexes mcap's Writer holds in memory: ``append``
    writes each entry, as an MCAP ChunkIndex record, to an unlinked temporary file in
    ``directory``; iterating reads them back in order (what ``Writer.finish`` does)."""

    def __init__(self, directory: str | Path):
        self._file = tempfile.TemporaryFile(dir=directory, prefix=".hapticd-index-")
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._file.write(builder.end())
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __iter__(self):
        self._file.flush()
        self._file.seek(0)
        stream = ReadDataStream(self._file)
        for _ in range(self._count):
            stream.read1()  # opcode
            stream.read8()  # record length
            yield ChunkIndex.read(stream)
        self._file.seek(0, 2)

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:  # unlinked already: what it could not write is of no use now
            pass


# Where mcap's Writer keeps its chunk indexes (a private attribute: if a later mcap moves
# it, the writer keeps them in memory as before, and tests/test_log.py says so).
_CHUNK_INDICES = "_Writer__chunk_indices"


class LogWriter:
    """Writes one hapticd MCAP log, ``batch`` samples per message.

    ``start_ns`` (given to :meth:`start`) is the epoch time of tick 0; message log times
    are ``start_ns + t_ns`` of their first sample. Every ``state_every``-th tick also goes
    to ``/hapticd/state``, one message per sample (:mod:`hapticd.logs.state`).
    """

    def __init__(self, path: str | Path, compression: str = "zstd", batch: int = 100,
                 flush_interval: float = 0.1, chunk_size: int = 4 << 20,
                 state_every: int = 10,
                 on_error: Callable[[StorageError], None] | None = None):
        self.path = Path(path)
        self.on_error = on_error  # None: raise the StorageError
        self.failed: StorageError | None = None  # the storage fault, once there was one
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise StorageError.of(exc, self.path) from None
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression])
        self._index = None
        if isinstance(getattr(self._writer, _CHUNK_INDICES, None), list):
            try:
                self._index = SpilledChunkIndex(self.path.resolve().parent)
            except OSError as exc:
                self._file.close()
                raise StorageError.of(exc, self.path) from None
            setattr(self._writer, _CHUNK_INDICES, self._index)
        self.batch = int(batch)  # samples per message
        self.state_every = max(1, int(state_every))  # ticks per /hapticd/state message
        self.states = 0
        self.flush_interval = float(flush_interval)
        self.start_ns = 0
        self.samples = 0
        self.events = 0
        self._sequence = 0
        self._last_flush = 0.0
        self._flush_ns = round(self.flush_interval * 1e9)  # log time between flushes
        self._flushed_t_ns = 0  # log time of the last flush
        self._finished = False
        self._scene = None

    def _fail(self, exc: OSError | StorageError) -> None:
        """A write failed: remember it, write nothing more, raise it or hand it on."""
        if self.failed is None:
            self.failed = StorageError.of(exc, self.path)
            if self.on_error is None:
                raise self.failed from None
            self.on_error(self.failed)

    def _flush(self) -> None:
        """The chunk so far to the file, the file's buffer to the kernel; and the file
        must still be where it was written (ENOENT when its directory was removed)."""
        self._writer.flush()
        self._file.flush()
        try:
            here = os.stat(self.path).st_ino == os.fstat(self._file.fileno()).st_ino
        except FileNotFoundError:
            here = False
        if not here:
            raise StorageError(self.path, errno.ENOENT, "the log file is gone from its "
                               "directory (removed or moved away while it was written)")

    def start(self, metadata: dict[str, dict[str, str]], start_ns: int | None = None,
              scene: Any = None) -> None:
        """Write the header, schemas and metadata (name -> {key: value} strings).

        Metadata ``hapticd`` gets ``log_format`` (:data:`LOG_FORMAT`) unless given.
        ``scene``: the run's scene, fresh (:func:`~hapticd.control.scene.make_environment`),
        for ``/hapticd/scene``; None: built from the metadata's config if it has one."""
        metadata = dict(metadata)
        metadata["hapticd"] = {"log_format": LOG_FORMAT, **metadata.get("hapticd", {})}
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        try:
            self._start(metadata, scene)
        except OSError as exc:
            self._fail(exc)
        self._last_flush = time.monotonic()

    def _start(self, metadata: dict[str, dict[str, str]], scene: Any) -> None:
        w = self._writer
        w.start(profile="", library=f"hapticd {__version__}")
        sid = self._sample_schema_id = w.register_schema(SAMPLE_SCHEMA, "protobuf",
                                                         SAMPLE_SCHEMA_DATA)
        self._samples_id = w.register_channel(SAMPLES_TOPIC, "protobuf", sid)
        lid = w.register_schema("foxglove.Log", "jsonschema", LOG_SCHEMA)
        self._events_id = w.register_channel(EVENTS_TOPIC, "json", lid)
        self._state_id = w.register_channel(
            STATE_TOPIC, "protobuf", w.register_schema(STATE_SCHEMA, "protobuf",
                                                       STATE_SCHEMA_DATA))
        self._scene = SceneForces(scene, self.state_every) if scene is not None else \
            SceneForces.for_metadata(metadata, self.state_every)
        if self._scene is not None:  # a run with a scene: each object's force
            self._scene_id = w.register_channel(
                SCENE_TOPIC, "protobuf", w.register_schema(SCENE_SCHEMA, "protobuf",
                                                           SCENE_SCHEMA_DATA))
            self.scenes = 0
        for name, data in metadata.items():
            w.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_samples_channel(self, topic: str) -> int:
        """Register another SampleBatch channel (e.g. a replay beside the recording);
        returns its id for :meth:`add_batch`."""
        return self._writer.register_channel(topic, "protobuf", self._sample_schema_id)

    def add_batch(self, records: np.ndarray, channel: int | None = None) -> None:
        """Log consecutive ticks (records of :data:`RECORD_DTYPE`), ``batch`` per message,
        on ``/hapticd/samples`` or the channel of :meth:`add_samples_channel`."""
        n = len(records)
        if not n or self.failed is not None:
            return
        try:
            self._add_batch(records, n, channel)
        except (OSError, StorageError) as exc:
            self._fail(exc)

    def _add_batch(self, records: np.ndarray, n: int, channel: int | None) -> None:
        # in pieces of whole messages, each ending at or past the next flush due in log
        # time: a run faster than real time is flushed as often in log time as one in it
        t_ns = records["t_ns"]
        at = 0 if self._flush_ns > 0 else n
        if at:  # flush_interval 0: a flush after every batch anyway
            self._add_piece(records, channel)
        while at < n:
            due = int(np.searchsorted(t_ns, self._flushed_t_ns + self._flush_ns))
            whole = max(-(-(due + 1 - at) // self.batch), 1)  # messages to reach it
            end = n if due >= n else min(n, at + whole * self.batch)
            self._add_piece(records[at:end], channel)
            at = end

    def _add_piece(self, records: np.ndarray, channel: int | None) -> None:
        cols = columns(records)
        t_ns = cols["t_ns"]
        add, start = self._writer.add_message, self.start_ns
        cid = self._samples_id if channel is None else channel
        for i in range(0, len(records), self.batch):
            t = start + int(t_ns[i])
            add(cid, t, b"".join(encode_parts(cols, i, i + self.batch)), t, self._sequence)
            self._sequence += 1
        if channel is None:
            self._add_states(records)
            if self._scene is not None:  # each scene object's force
                scene_t, data = self._scene.encode(records)
                add_fixed_messages(self._writer, self._scene_id, self.start_ns + scene_t,
                                   data, SCENE_BYTES, self.scenes)
                self.scenes += len(scene_t)
        self.samples += len(records)
        now = time.monotonic()
        t_end = int(t_ns[-1])
        if now - self._last_flush >= self.flush_interval or \
                t_end - self._flushed_t_ns >= self._flush_ns:
            self._flush()
            self._last_flush = now
            self._flushed_t_ns = t_end

    def _add_states(self, records: np.ndarray) -> None:
        t_ns, data = encode_states(records, self.state_every)
        add_fixed_messages(self._writer, self._state_id, self.start_ns + t_ns, data,
                           MESSAGE_BYTES, self.states)
        self.states += len(t_ns)

    def add_event(self, t_ns: int, level: str, kind: str, message: str,
                  tick: int | None = None) -> None:
        """Log an event at loop time ``t_ns`` (ns since start): ``level`` of LOG_LEVELS."""
        if self.failed is not None:
            return
        t = self.start_ns + int(t_ns)
        try:
            self._writer.add_message(self._events_id, t,
                                     event_message(t, level, kind, message, tick), t,
                                     self.events)
        except (OSError, StorageError) as exc:
            self._fail(exc)
        self.events += 1

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        if self.failed is not None:
            return
        try:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        except (OSError, StorageError) as exc:
            self._fail(exc)

    def finish(self) -> None:
        """Write the summary section and close the file. Safe to repeat. After a storage
        fault it only closes the file (what reached the disk is a cut, readable log)."""
        if self._finished:
            return
        self._finished = True
        try:
            if self.failed is None:
                self._writer.finish()
                self._file.flush()
        except (OSError, StorageError) as exc:
            self._fail(exc)
        finally:
            try:
                self._file.close()
            except OSError:  # the buffer could not be written either: the log is cut
                pass
            if self._index is not None:
                self._index.close()

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.finish()
