"""A single-producer single-consumer ring of per-tick records in shared memory.

The real-time process writes; the logger process reads. The producer side,
:class:`RingSink`, is a sink for :func:`hapticd.realtime.loop.run_loop`: the loop packs its records
(``RECORD.pack_into``) straight into the next free slot of the ring, and ``commit()``
publishes the slot. The producer never waits: when the ring is full the loop's records go
to a scratch buffer instead, are counted as dropped, and the next slot that is published
carries the count and the first dropped tick, so the consumer logs the gap exactly.
Every commit stores ``write_seq`` or, while the ring is full, the drop count: a
supervisor watching the loop's liveness watches their sum (``Ring.beat``), not
``write_seq`` alone, which stops while the ring drops.

The shared file's layout and the :class:`Ring` that maps it are in
:mod:`hapticd.realtime.ring_file` (re-exported here).

``write_seq`` (slots published) is written only by the producer and ``read_seq`` (slots
consumed) only by the consumer, each with one aligned 8-byte store through a ``'q'``
memoryview; the producer fills a slot before it stores ``write_seq``, and the consumer
copies a slot out before it stores ``read_seq``. On x86-64 stores are seen in program
order, so that is all the ordering needed; :mod:`hapticd.realtime.setup` warns on other CPUs.
"""

from __future__ import annotations

import os
import select
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hapticd.control.record import RECORD, RECORD_DTYPE
from hapticd.realtime.ring_file import (_CONSUMER_PID, _DROPPED, _HIGH_WATER, _PRODUCER_PID,
                                        _READ, _STATE, _TAIL_FIRST, _WRITE, DONE, IDLE,
                                        RUNNING, SLOT_HEADER, Ring, RingError, ring_geometry)

__all__ = ["Ring", "RingSink", "RingReader", "Chunk", "RingError", "ring_geometry",
           "held_records", "IDLE", "RUNNING", "DONE"]


class _ProcessWatch:
    """Tells whether a process (not necessarily our child) has ended, without blocking."""

    def __init__(self, pid: int):
        self.pid = pid
        self._fd = None
        self._poll = None
        if pid <= 0:
            return
        try:
            self._fd = os.pidfd_open(pid)
        except (AttributeError, OSError):  # no pidfd (old kernel): fall back to kill(0)
            return
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLIN)

    def gone(self) -> bool:
        if self._poll is not None:
            return bool(self._poll.poll(0))  # a pidfd turns readable when the process ends
        if self.pid <= 0:
            return False
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
            self._poll = None


class RingSink:
    """The producer side of a ring, as a :class:`hapticd.realtime.loop.Sink`; never blocks.

    ``on_consumer_gone`` is called (once) when the consumer process, whose pid the reader
    put in the ring, has ended; it is checked on every ``check_every``-th commit.
    ``on_stalled`` is called (once) when ``stall_records`` records in a row were dropped
    (the consumer took nothing from the full ring that long); checked only while dropping.
    """

    def __init__(self, ring: Ring, on_consumer_gone: Callable[[], None] | None = None,
                 check_every: int = 1, on_stalled: Callable[[], None] | None = None,
                 stall_records: int = 0):
        self.ring = ring
        self.batch = ring.batch
        self._buf = ring.buf
        self._words = ring.words
        self._slots = ring.slots
        self._slot_bytes = ring.slot_bytes
        self._table = ring.table_offset
        self._records = ring.records_offset
        self._scratch = bytearray(ring.slot_bytes)
        self._seq = ring.write_seq
        self._dropping = False
        self._pending = 0  # records dropped since the last published slot
        self._first_dropped = -1
        self._dropped = ring.dropped
        self._high = 0
        self._on_gone = on_consumer_gone
        self._on_stalled = on_stalled
        self._stall_records = max(int(stall_records), 1)
        self._watch = _ProcessWatch(ring.consumer_pid) if on_consumer_gone else None
        self._check_every = max(int(check_every), 1)
        self._countdown = self._check_every
        ring.words[_PRODUCER_PID] = os.getpid()

    def begin(self) -> tuple[memoryview | bytearray, int]:
        self.ring.words[_STATE] = RUNNING
        return self._place()

    def _place(self) -> tuple[memoryview | bytearray, int]:
        used = self._seq - self._words[_READ]
        if used > self._high:
            self._high = used
            self._words[_HIGH_WATER] = used
        if used < self._slots:
            self._dropping = False
            return self._buf, self._records + (self._seq % self._slots) * self._slot_bytes
        self._dropping = True
        return self._scratch, 0

    def commit(self, n: int) -> tuple[memoryview | bytearray, int]:
        if self._dropping and self._seq - self._words[_READ] < self._slots:
            # the consumer made room meanwhile: the batch goes in after all
            start = self._records + (self._seq % self._slots) * self._slot_bytes
            size = n * RECORD.size
            self._buf[start:start + size] = self._scratch[:size]
            self._dropping = False
        if self._dropping:
            if self._first_dropped < 0:
                self._first_dropped = RECORD.unpack_from(self._scratch, 0)[0]
            self._pending += n
            self._dropped += n
            self._words[_DROPPED] = self._dropped
            if self._pending >= self._stall_records and self._on_stalled is not None:
                self._on_stalled()
                self._on_stalled = None
        else:
            seq = self._seq
            SLOT_HEADER.pack_into(self._buf, self._table + (seq % self._slots) * SLOT_HEADER.size,
                                  seq, n, self._pending, self._first_dropped)
            self._pending = 0
            self._first_dropped = -1
            self._seq = seq + 1
            self._words[_WRITE] = seq + 1  # publish: one aligned 8-byte store
        if self._watch is not None:
            self._countdown -= 1
            if not self._countdown:
                self._countdown = self._check_every
                if self._watch.gone():
                    self._watch.close()
                    self._watch = None
                    self._on_gone()
        return self._place()

    def close(self) -> None:
        """Everything is committed: tell the consumer the producer is done (and where the
        drops no published slot reported began)."""
        self._words[_TAIL_FIRST] = self._first_dropped
        self._words[_STATE] = DONE
        if self._watch is not None:
            self._watch.close()
            self._watch = None


@dataclass
class Chunk:
    """Records read from the ring, in tick order, and the gaps the producer reported.

    ``gaps``: (index in ``records`` where the gap is, first dropped tick, records dropped).
    """

    records: np.ndarray
    gaps: list[tuple[int, int, int]] = field(default_factory=list)


def held_records(ring: Ring) -> np.ndarray:
    """The records of the published slots the ring still holds (the last ``slots`` of
    them, read or not), in tick order: what the loop last did, for a supervisor whose
    logger died. Call it once the producer is done (nothing overwrites them then)."""
    end = ring.write_seq
    records = np.frombuffer(ring.buf, RECORD_DTYPE, ring.capacity, ring.records_offset)
    parts = []
    for seq in range(max(end - ring.slots, 0), end):
        i = seq % ring.slots
        got, n, _, _ = SLOT_HEADER.unpack_from(ring.buf, ring.table_offset + i * SLOT_HEADER.size)
        if got == seq and 0 <= n <= ring.batch:
            parts.append(records[i * ring.batch:i * ring.batch + n])
    out = np.concatenate(parts) if parts else np.empty(0, RECORD_DTYPE)  # a copy
    del records
    return out


class RingReader:
    """The consumer side of a ring. Registers the calling process as the consumer."""

    def __init__(self, ring: Ring):
        self.ring = ring
        self._seq = ring.read_seq
        self._records = np.frombuffer(ring.buf, RECORD_DTYPE, ring.capacity,
                                      ring.records_offset)
        self.received = 0  # records read
        self.reported_dropped = 0  # records dropped that published slots accounted for
        ring.words[_CONSUMER_PID] = os.getpid()
        self._producer: _ProcessWatch | None = None

    def read(self, max_slots: int | None = None) -> Chunk | None:
        """Copy out every published slot (at most ``max_slots``); None if there is none."""
        ring = self.ring
        end = ring.write_seq
        if max_slots is not None:
            end = min(end, self._seq + max_slots)
        if end <= self._seq:
            return None
        parts, gaps, count = [], [], 0
        batch, slots, table = ring.batch, ring.slots, ring.table_offset
        for seq in range(self._seq, end):
            i = seq % slots
            got, n, dropped, first = SLOT_HEADER.unpack_from(ring.buf, table + i * SLOT_HEADER.size)
            if got != seq or not 0 <= n <= batch:
                raise RingError(f"{ring.path}: slot {i} holds sequence {got} with {n} records, "
                                f"expected sequence {seq}: the ring is corrupted")
            if dropped:
                gaps.append((count, first, dropped))
                self.reported_dropped += dropped
            parts.append(self._records[i * batch:i * batch + n])
            count += n
        records = np.concatenate(parts)  # a copy: the slots may be reused from here on
        self._seq = end
        ring.words[_READ] = end
        self.received += count
        return Chunk(records, gaps)

    @property
    def drained(self) -> bool:
        """Whether every published slot has been read."""
        return self.ring.write_seq == self._seq

    @property
    def unreported_dropped(self) -> int:
        """Records dropped after the last published slot (the ring was full at the end)."""
        return self.ring.dropped - self.reported_dropped

    @property
    def unreported_first_tick(self) -> int:
        """The first of those, once the producer is done (-1: unknown or none)."""
        return self.ring.words[_TAIL_FIRST] if self.ring.state == DONE else -1

    def producer_gone(self) -> bool:
        """Whether the producer process has ended (finished or died)."""
        if self._producer is None or self._producer.pid != self.ring.producer_pid:
            if self._producer is not None:
                self._producer.close()
            self._producer = _ProcessWatch(self.ring.producer_pid)
        return self._producer.gone()

    def close(self) -> None:
        if self._producer is not None:
            self._producer.close()
        self._records = None
