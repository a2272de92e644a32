"""Reading hapticd logs back into numpy arrays: fast, and tolerant of a crash mid-write.

:func:`read_log` walks the MCAP file itself, record by record, instead of going through
``mcap``'s ``iter_messages``: each chunk is decompressed (and its CRC checked) once, and
the ``SampleBatch`` messages of a chunk, which share one field layout, are cut into
columns with a few numpy copies per chunk rather than a protobuf parse per message. The
result is the same as decoding every message with
:func:`hapticd.logs.format.decode_batch` (the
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

import os
import warnings
from pathlib import Path
from typing import Callable, Iterable

from hapticd import __version__
from hapticd.extras import UPGRADE_HINT
from hapticd.logs.decode import (CHUNK_HEAD, MAGIC, OP_CHANNEL, OP_CHUNK, OP_FOOTER, OP_HEADER,
                                 OP_MESSAGE, OP_METADATA, OP_SCHEMA, RECORD_HEAD, SAMPLE_BYTES,
                                 RecordDecoder)
from hapticd.logs.format import DTYPE_BY_FIELD, LOG_FORMAT, SAMPLE_SCHEMA, SAMPLES_TOPIC
from hapticd.logs.log import (Log, LogDamagedWarning, LogError, LogFormatError,  # noqa: F401
                              NotHapticdLogError, NotMcapError)

__all__ = ["Log", "read_log", "LogError", "NotMcapError", "LogFormatError",
           "NotHapticdLogError", "LogDamagedWarning", "MAGIC"]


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
class _Reader(RecordDecoder):
    """Walks one file: finds the records that can be trusted, feeds them to the decoder."""

    def __init__(self, path: Path, topics: Iterable[str] | None,
                 signals: Iterable[str] | None, progress: Callable[[int], None] | None):
        if signals is not None:
            unknown = set(signals) - {name for name, _ in DTYPE_BY_FIELD.values()}
            if unknown:
                raise LogError(f"{path}: unknown signal(s) {', '.join(sorted(unknown))}; "
                               f"signals: {', '.join(n for n, _ in DTYPE_BY_FIELD.values())}")
        super().__init__(path, topics, signals)
        self.progress = progress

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
            head = f.read(RECORD_HEAD.size + CHUNK_HEAD.size)
            if not head:
                self.problems.append(
                    f"{self.path}: the file ends at byte {pos} without MCAP's footer: its "
                    f"writer did not finish it (killed, crashed, or still writing)")
                return records, False, pos
            if len(head) < RECORD_HEAD.size:
                self.problems.append(f"{self.path}: cut off at byte {size}, inside the "
                                     f"head of a record at byte {pos}")
                return records, False, pos
            op, length = RECORD_HEAD.unpack_from(head)
            body = pos + RECORD_HEAD.size
            if op == 0:
                self.problems.append(f"{self.path}: bytes from {pos} on are not MCAP "
                                     f"records (opcode 0); the file is damaged there")
                return records, False, pos
            if body + length > size:
                what = {OP_CHUNK: "a chunk"}.get(op, f"a record (opcode {op:#04x})")
                self.problems.append(
                    f"{self.path}: cut off at byte {size}, inside {what} that starts at "
                    f"byte {pos} and needs {body + length - size} more bytes: its writer "
                    f"did not finish it (killed or crashed)")
                return records, False, pos
            if op == OP_FOOTER:
                f.seek(body + length)
                if f.read(len(MAGIC)) != MAGIC:
                    self.problems.append(f"{self.path}: the MCAP footer at byte {pos} is "
                                         f"not followed by MCAP's closing magic bytes (the "
                                         f"file is cut off or damaged at its very end)")
                return records, True, pos
            if op == OP_CHUNK and len(head) >= RECORD_HEAD.size + CHUNK_HEAD.size:
                uncompressed += CHUNK_HEAD.unpack_from(head, RECORD_HEAD.size)[2]
            if op in (OP_HEADER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA):
                records.append((op, body, length))
            if op == OP_MESSAGE:
                uncompressed += length
            pos = body + length
            # Past DataEnd comes the summary section, repeating what the data section
            # holds; it is walked only to reach the footer.
            self.capacity = uncompressed // SAMPLE_BYTES + 1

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
                if op in (OP_METADATA, OP_HEADER):
                    f.seek(off)
                    self._record(op, f.read(length), off)
            self._check_format()
            done = 0
            for op, off, length in records:
                if op in (OP_METADATA, OP_HEADER):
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
                f"hapticd to {writer} or newer to read it ({UPGRADE_HINT})")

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