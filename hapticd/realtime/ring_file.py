"""The shared-memory file behind a ring of per-tick records: its layout and the
:class:`Ring` that creates it or attaches to it. Its two ends, the producer's sink and
the consumer's reader, are in :mod:`hapticd.realtime.ring`.

Layout of the shared file (little-endian, 8-byte words)::

    header (4096 B)   magic, version, geometry, pids, write/read sequence numbers,
                      drop count, high-water mark, producer state, control words
    slot table        per slot: seq, records in it, records dropped before it, first
                      dropped tick (-1: none)
    records           slots × batch × RECORD.size

The ring lives in a file under ``/dev/shm`` (RAM). The creator unlinks it once both
processes have mapped it, so nothing is left behind whoever dies.

The control words (``Ring.control``) carry requests to the real-time loop, which polls
word 0 once per tick (see :class:`hapticd.realtime.clock.RealtimeClock`).
"""

from __future__ import annotations

import mmap
import os
import struct
import tempfile
from pathlib import Path

from hapticd.control.record import RECORD

__all__ = ["Ring", "RingError", "ring_geometry", "IDLE", "RUNNING", "DONE", "HEADER_BYTES",
           "SLOT_HEADER", "CONTROL_WORDS"]

MAGIC = 0x676E6972_64697068  # "hpidring"
VERSION = 1
HEADER_BYTES = 4096
SLOT_HEADER = struct.Struct("<qqqq")  # seq, n, dropped before, first dropped tick

# header word indices (int64); the producer's and the consumer's words on separate lines
_MAGIC, _VERSION, _RECORD_SIZE, _BATCH, _SLOTS, _PRODUCER_PID, _CONSUMER_PID, _STATE = range(8)
_WRITE = 8  # byte 64: slots published (producer)
_READ = 16  # byte 128: slots consumed (consumer)
_DROPPED, _HIGH_WATER, _TAIL_FIRST = 24, 25, 26  # byte 192: producer statistics (records)
_CONTROL = 32  # byte 256: control words, written by anyone, polled by the loop
CONTROL_WORDS = 8

# producer state
IDLE, RUNNING, DONE = 0, 1, 2


class RingError(RuntimeError):
    """The ring file is not a hapticd ring, or its contents are inconsistent."""


def ring_geometry(rate_hz: float, seconds: float, batch: int) -> tuple[int, int]:
    """(records per slot, slots) for a ring holding ``seconds`` of ticks at ``rate_hz``."""
    batch = max(int(batch), 1)
    slots = max(-(-round(rate_hz * seconds) // batch), 2)
    return batch, slots


class Ring:
    """The shared ring: create it in one process, ``attach`` to it by path in the others."""

    def __init__(self, path: Path, fd: int, mm: mmap.mmap, owner: bool):
        self.path = path
        self._fd = fd
        self._mm = mm
        self.owner = owner
        self.buf = memoryview(mm)
        self.words = self.buf[:HEADER_BYTES].cast("q")
        if self.words[_MAGIC] != MAGIC:
            self._release()
            raise RingError(f"{path}: not a hapticd ring (bad magic number)")
        if self.words[_VERSION] != VERSION or self.words[_RECORD_SIZE] != RECORD.size:
            version, size = self.words[_VERSION], self.words[_RECORD_SIZE]
            self._release()
            raise RingError(f"{path}: ring version {version} with {size}-byte records; "
                            f"this hapticd reads version {VERSION}, {RECORD.size}-byte records")
        self.batch = self.words[_BATCH]
        self.slots = self.words[_SLOTS]
        self.slot_bytes = self.batch * RECORD.size
        self.table_offset = HEADER_BYTES
        self.records_offset = _align(HEADER_BYTES + self.slots * SLOT_HEADER.size, 64)
        self.control = self.words[_CONTROL:_CONTROL + CONTROL_WORDS]
        self._unlinked = not owner

    # -- life cycle ----------------------------------------------------------------------
    @classmethod
    def create(cls, batch: int, slots: int, directory: str | Path | None = None) -> "Ring":
        """A new, empty ring of ``slots`` slots of ``batch`` records, in RAM."""
        if batch < 1 or slots < 2:
            raise ValueError(f"ring: need batch >= 1 and slots >= 2, got {batch}, {slots}")
        directory = Path(directory) if directory else _shm_dir()
        fd, name = tempfile.mkstemp(prefix="hapticd-ring-", dir=directory)
        path = Path(name)
        size = _align(HEADER_BYTES + slots * SLOT_HEADER.size, 64) + slots * batch * RECORD.size
        try:
            os.ftruncate(fd, size)
            mm = mmap.mmap(fd, size)
        except OSError:
            os.close(fd)
            path.unlink(missing_ok=True)
            raise
        words = memoryview(mm)[:HEADER_BYTES].cast("q")
        words[_VERSION], words[_RECORD_SIZE] = VERSION, RECORD.size
        words[_BATCH], words[_SLOTS] = batch, slots
        words[_MAGIC] = MAGIC
        words.release()
        return cls(path, fd, mm, owner=True)

    @classmethod
    def attach(cls, path: str | Path) -> "Ring":
        path = Path(path)
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError as exc:
            raise RingError(f"{path}: cannot open the ring: {exc.strerror}") from None
        size = os.fstat(fd).st_size
        if size < HEADER_BYTES:
            os.close(fd)
            raise RingError(f"{path}: not a hapticd ring ({size} bytes)")
        return cls(path, fd, mmap.mmap(fd, size), owner=False)

    def unlink(self) -> None:
        """Remove the file; the processes that mapped it keep their mapping."""
        if not self._unlinked:
            self._unlinked = True
            self.path.unlink(missing_ok=True)

    def close(self) -> None:
        """Unmap (and, for the creator, remove the file). Safe to repeat."""
        if self.owner:
            self.unlink()
        self._release()

    def _release(self) -> None:
        if self._mm is None:
            return
        try:
            for view in ("control", "words", "buf"):
                v = getattr(self, view, None)
                if v is not None:
                    v.release()
            self._mm.close()
        except BufferError:  # a numpy view still points into it: the GC unmaps it later
            pass
        os.close(self._fd)
        self._mm = None

    def __enter__(self) -> "Ring":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- state, readable from either side -------------------------------------------------
    @property
    def capacity(self) -> int:
        """Records the ring holds."""
        return self.batch * self.slots

    @property
    def write_seq(self) -> int:
        return self.words[_WRITE]

    @property
    def read_seq(self) -> int:
        return self.words[_READ]

    @property
    def dropped(self) -> int:
        """Records dropped because the ring was full."""
        return self.words[_DROPPED]

    @property
    def high_water(self) -> int:
        """Most records ever waiting in the ring (counted in whole slots)."""
        return self.words[_HIGH_WATER] * self.batch

    @property
    def beat(self) -> int:
        """The loop's heartbeat: slots published plus records dropped. Every commit of
        the producer advances one or the other (the ring takes the batch, or it is full
        and the batch is dropped), so it advances while the loop runs however far behind
        the logger is, at no cost to the tick: both words are stored anyway."""
        return self.words[_WRITE] + self.words[_DROPPED]

    @property
    def state(self) -> int:
        """The producer's state: IDLE, RUNNING or DONE (it finished and published all)."""
        return self.words[_STATE]

    @property
    def producer_pid(self) -> int:
        return self.words[_PRODUCER_PID]

    @property
    def consumer_pid(self) -> int:
        return self.words[_CONSUMER_PID]


def _align(n: int, to: int) -> int:
    return -(-n // to) * to


def _shm_dir() -> Path:
    shm = Path("/dev/shm")
    return shm if shm.is_dir() and os.access(shm, os.W_OK) else Path(tempfile.gettempdir())
