"""Finished copies of logs: recovery of a file whose writer was killed, and the writer
behind replay files.

A writer killed with SIGKILL (or a crash, or a full disk) leaves an MCAP file without
its summary section and footer, perhaps cut inside a chunk. :func:`hapticd.logs.reader.read_log`
reads such a file up to its last complete chunk; :func:`recover` writes what it read into
a new, finished log — the same metadata, samples and events, plus metadata
``hapticd.recovery`` saying where it came from and what was lost — which every MCAP
tool opens, Foxglove included (the idea of ``mcap recover``). Messages of a chunk that
was cut off are not salvaged: only complete chunks, whose CRC holds, are trusted.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from hapticd.logs.format import LOG_LEVELS, SAMPLES_TOPIC
from hapticd.logs.state import state_every
from hapticd.logs.writer import LogWriter
from hapticd.logs.reader import Log, read_log
from hapticd.control.record import RECORD_DTYPE
from hapticd.output import check_target, derived_path, write_output

__all__ = ["recover", "write_log_copy", "check_output", "write_atomically"]


def write_atomically(path: Path, write: Callable[[str], None],
                     make_parent: bool = False) -> Path:
    """Call ``write(tmp)`` with a temporary file beside ``path``, then rename it into
    place: a reader never sees half a file, and a failure leaves nothing behind
    (:func:`hapticd.output.write_output`)."""
    return write_output(path, write, make_parent=make_parent)


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two paths name one file (also through links, or before ``b`` exists)."""
    a, b = Path(a), Path(b)
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def check_output(out: Path, inputs, make_parent: bool = False) -> Path:
    """``out`` if it may be written: not an input, not something other than a regular
    file, in a directory that exists (:func:`hapticd.output.check_target`)."""
    return check_target(out, inputs, make_parent=make_parent)


def _block(cols: Mapping[str, np.ndarray], i: int, j: int) -> np.ndarray:
    """Ticks i..j-1 of columns as records (missing signals 0), a block at a time so the
    conversion stays in cache."""
    out = np.zeros(j - i, RECORD_DTYPE)
    for name in RECORD_DTYPE.names:
        if name in cols:
            out[name] = cols[name][i:j]
    return out


def write_log_copy(log: Log, out: str | Path, metadata: Mapping[str, Mapping[str, str]],
                   streams: Mapping[str, Mapping[str, np.ndarray]] | None = None,
                   progress: Callable[[int], None] | None = None,
                   make_parent: bool = False) -> Path:
    """Write ``log``'s samples and events with ``metadata`` into a new finished MCAP
    file, plus ``streams`` (topic -> signals, tick for tick with the samples) on
    SampleBatch channels of their own. Written to a temporary file and renamed: ``out``
    is either complete or untouched, and never the input."""
    out = check_output(Path(out), [log.path], make_parent)
    n = len(log)
    streams = dict(streams or {})
    try:
        start_ns = int(log.run.get("start_ns", 0))
    except ValueError:
        start_ns = 0
    cfg = log.metadata.get("hapticd.config", {})
    try:
        batch = int(cfg.get("log.batch", 100))
    except ValueError:
        batch = 100
    try:
        every = state_every(log.rate_hz or 10000.0, float(cfg.get("log.state_rate", 1000.0)))
    except ValueError:
        every = 10
    def write(tmp: str) -> None:
        with LogWriter(tmp, batch=max(batch, 1), flush_interval=1e9, state_every=every) as w:
            w.start({k: dict(v) for k, v in metadata.items()}, start_ns)
            ids = {topic: w.add_samples_channel(topic) for topic in streams
                   if topic != SAMPLES_TOPIC}
            step = 10_000
            for i in range(0, n, step):
                j = min(i + step, n)
                w.add_batch(_block(log.signals, i, j))
                for topic, cols in streams.items():
                    w.add_batch(_block(cols, i, j), channel=ids[topic])
                if progress is not None:
                    progress(j - i)
            names = {v: k for k, v in LOG_LEVELS.items()}
            for ev in log.events:
                t = ev.get("timestamp", {})
                t_ns = t.get("sec", 0) * 1_000_000_000 + t.get("nsec", 0) - start_ns
                w.add_event(max(t_ns, 0), names.get(ev.get("level"), "info"),
                            ev.get("kind", ""), ev.get("message", ""), ev.get("tick"))

    write_output(out, write, [log.path], make_parent=make_parent)
    return out


def recover(path: str | Path, out: str | Path | None = None,
            progress: Callable[[int], None] | None = None) -> tuple[Log, Path | None]:
    """Write a finished copy of a damaged log (default:
    ``derived/<log>-recovered.mcap`` beside it).

    Returns the log as read and the copy's path, or None when the log was intact (then
    nothing is written). Raises :class:`LogError` when nothing can be read.
    """
    path = Path(path)
    target = Path(out) if out is not None else derived_path(path, "-recovered.mcap")
    check_output(target, [path], make_parent=out is None)
    log = read_log(path, warn=False)
    if log.finished and not log.problems:
        return log, None
    meta = {k: dict(v) for k, v in log.metadata.items()}
    meta["hapticd.recovery"] = {
        "source": str(path), "source_bytes": str(log.file_size),
        "bytes_trusted": str(log.bytes_read), "chunks": str(log.chunks),
        "samples": str(len(log)), "problems": "\n".join(log.problems)}
    streams = {topic: cols for topic, cols in log.streams.items() if topic != SAMPLES_TOPIC}
    written = write_log_copy(log, target, meta, streams, progress, make_parent=out is None)
    return log, written
