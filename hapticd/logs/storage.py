"""Where a log goes: the pre-flight check before anything is enabled, and the one error a
storage fault is.

No run, real-time run or daemon session enables the device before :func:`check_log_dir`
has found its log directory existing, writable (a file is made there and removed: a
read-only mount, missing permission or a full inode table shows up here) and with room
for the planned log (:func:`estimate_log_bytes`). A write that fails later, or a log file
that is no longer where it was written (its directory removed), is a
:class:`StorageError`: a Fault with ``reason == "storage"`` naming the errno and the path.

The estimate: bytes per tick as measured from the logs hapticd writes (the sim at 10 kHz,
the state topic at 1 kHz, a noisy encoder, so compression has work to do), with a margin,
plus a fixed allowance for the header, metadata and summary section. A session without a
duration (until stopped) needs room for :data:`UNTIL_STOPPED_MIN_S` seconds of log.
``benchmarks/bench_log_size.py`` prints the measured figures beside the estimate.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["StorageError", "check_log_dir", "estimate_log_bytes", "SAMPLE_BYTES",
           "STATE_BYTES", "COMPRESSED", "OVERHEAD_BYTES", "UNTIL_STOPPED_MIN_S"]

# Bytes a tick takes in /hapticd/samples, uncompressed (a SampleBatch row, its share of the
# message, chunk and index records), and one /hapticd/state message with its records:
# measured 134 and 213 (bench_log_size.py), rounded up.
SAMPLE_BYTES = 140
STATE_BYTES = 220
# What compression leaves of that, at worst: the largest ratio measured (a noisy encoder,
# PC on, a chunk every log.flush_interval: zstd 0.37, lz4 0.51) with a margin of 1.25.
COMPRESSED = {"zstd": 0.45, "lz4": 0.65, "none": 1.05}
OVERHEAD_BYTES = 256 << 10  # header, schemas, metadata, events, summary section
UNTIL_STOPPED_MIN_S = 120.0  # a session until stopped needs room for 2 minutes of log


class StorageError(Exception):
    """The log cannot be written: ``errno_name`` (ENOSPC, EROFS, ENOENT, EIO, ...) at
    ``path``. ``str()`` is one line naming both; :meth:`Fault.of
    <hapticd.control.fault.Fault.of>` makes it a fault with reason ``storage``."""

    reason = "storage"

    def __init__(self, path: str | Path, code: int, detail: str = ""):
        self.path = str(path)
        self.errno = int(code)
        self.errno_name = errno.errorcode.get(self.errno, f"errno {self.errno}")
        self.detail = detail or os.strerror(self.errno)
        super().__init__(f"{self.path}: {self.errno_name} ({self.detail})")

    @classmethod
    def of(cls, exc: OSError, path: str | Path) -> "StorageError":
        """The storage error an OSError writing ``path`` stands for."""
        if isinstance(exc, StorageError):
            return exc
        return cls(getattr(exc, "filename", None) or path, exc.errno or errno.EIO,
                   exc.strerror or str(exc))


def estimate_log_bytes(n_ticks: int, rate_hz: float, compression: str = "zstd",
                       state_rate: float = 1000.0) -> int:
    """Bytes the log of ``n_ticks`` ticks at ``rate_hz`` may take, at most (see above)."""
    states = min(state_rate, rate_hz) / rate_hz  # /hapticd/state messages per tick
    per_tick = (SAMPLE_BYTES + STATE_BYTES * states) * COMPRESSED.get(compression, 1.0)
    return int(OVERHEAD_BYTES + n_ticks * per_tick)


def check_log_dir(directory: str | Path, need_bytes: int, what: str = "the log") -> None:
    """Raise :class:`StorageError` unless ``directory`` exists, takes a new file, and has
    ``need_bytes`` free for ``what`` (one line naming the directory and the cause)."""
    d = Path(directory)
    if not d.exists():
        raise StorageError(d, errno.ENOENT, "the log directory does not exist")
    if not d.is_dir():
        raise StorageError(d, errno.ENOTDIR, "the log directory is not a directory")
    try:
        fd, name = tempfile.mkstemp(prefix=".hapticd-preflight-", dir=d)
    except OSError as exc:
        raise StorageError(d, exc.errno or errno.EIO,
                           f"cannot create a file in the log directory: {exc.strerror}") from None
    os.close(fd)
    os.unlink(name)
    free = shutil.disk_usage(d).free
    if free < need_bytes:
        raise StorageError(d, errno.ENOSPC, f"{_mb(free)} free, {what} needs {_mb(need_bytes)}")


def _mb(n: int) -> str:
    return f"{n / 1e6:.3g} MB"
