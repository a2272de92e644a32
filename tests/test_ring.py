"""The shared-memory ring: order across wrap-around, overflow counted and reported, never
blocking the producer, and attach refusing what is not a ring."""

import os
import subprocess
import sys

import numpy as np
import pytest

from hapticd.control.record import RECORD, RECORD_DTYPE
from hapticd.realtime.ring import DONE, RUNNING, Ring, RingError, RingReader, RingSink, ring_geometry


def values(tick):
    """A record's fields for a tick: tick, t_ns, counts, x, 9 more floats, flags, lateness,
    compute."""
    return (tick, tick * 100, tick, float(tick), *([0.0] * 9), 0, tick % 7, 1)


def produce(sink, place, first_tick, n):
    """Write ticks first_tick.. in batches as run_loop does; return the next place."""
    buf, base = place
    j = 0
    for tick in range(first_tick, first_tick + n):
        RECORD.pack_into(buf, base + j * RECORD.size, *values(tick))
        j += 1
        if j == sink.batch:
            buf, base = sink.commit(j)
            j = 0
    assert j == 0, "produce whole batches"
    return buf, base


@pytest.fixture
def ring(tmp_path):
    with Ring.create(batch=4, slots=5, directory=tmp_path) as r:
        yield r


def test_geometry_holds_the_asked_seconds():
    assert ring_geometry(10000, 2.0, 10) == (10, 2000)
    assert ring_geometry(1000, 0.0001, 10) == (10, 2)  # at least two slots


def test_records_come_out_in_order_across_many_wrap_arounds(ring):
    sink, reader = RingSink(ring), RingReader(ring)
    place = sink.begin()
    got = []
    tick = 0
    for n_batches in [1, 3, 5, 2, 4, 5, 1, 1, 3] * 5:  # 5 slots: wraps over and over
        place = produce(sink, place, tick, n_batches * 4)
        tick += n_batches * 4
        chunk = reader.read()
        assert chunk.gaps == []
        got.append(chunk.records.copy())
    rec = np.concatenate(got)
    np.testing.assert_array_equal(rec["tick"], np.arange(tick))
    np.testing.assert_array_equal(rec["x"], np.arange(tick, dtype=float))
    assert ring.write_seq == tick // 4 > 3 * ring.slots
    assert ring.dropped == 0 and reader.received == tick
    assert ring.high_water == ring.capacity  # it was full (5 slots in use) but never over
    assert reader.read() is None


def test_a_full_ring_drops_counts_and_reports_the_gap_without_blocking(ring):
    sink, reader = RingSink(ring), RingReader(ring)
    place = sink.begin()
    place = produce(sink, place, 0, 20)  # fills all 5 slots
    place = produce(sink, place, 20, 12)  # 3 batches with nowhere to go
    assert ring.dropped == 12 and ring.write_seq == 5
    assert isinstance(place[0], bytearray)  # still writing to the scratch buffer
    chunk = reader.read()
    np.testing.assert_array_equal(chunk.records["tick"], np.arange(20))
    assert chunk.gaps == []
    place = produce(sink, place, 32, 8)  # room again: both batches land
    chunk = reader.read()
    np.testing.assert_array_equal(chunk.records["tick"], np.arange(32, 40))
    # the first published slot after the overflow carries the gap: 12 ticks from tick 20
    assert chunk.gaps == [(0, 20, 12)]
    assert ring.dropped == 12 and reader.reported_dropped == 12
    assert reader.unreported_dropped == 0


def test_drops_at_the_very_end_are_accounted_for(ring):
    sink, reader = RingSink(ring), RingReader(ring)
    place = produce(sink, sink.begin(), 0, 28)  # 5 slots full, 2 batches dropped
    buf, base = place
    RECORD.pack_into(buf, base, *values(28))
    sink.commit(1)  # the final partial batch, dropped too
    sink.close()
    assert ring.state == DONE
    chunk = reader.read()
    assert len(chunk.records) == 20 and chunk.gaps == []
    assert reader.unreported_dropped == 9 == ring.dropped
    assert reader.unreported_first_tick == 20


def test_a_partial_last_batch_is_published(ring):
    sink, reader = RingSink(ring), RingReader(ring)
    buf, base = produce(sink, sink.begin(), 0, 8)
    assert ring.state == RUNNING
    for j, tick in enumerate((8, 9)):
        RECORD.pack_into(buf, base + j * RECORD.size, *values(tick))
    sink.commit(2)
    sink.close()
    np.testing.assert_array_equal(reader.read().records["tick"], np.arange(10))


def test_the_consumer_sees_what_another_process_wrote(ring):
    """A real second process attaches by path, writes 3 slots, and exits."""
    code = f"""
import sys
from hapticd.realtime.ring import Ring, RingSink
from hapticd.control.record import RECORD
ring = Ring.attach({str(ring.path)!r})
sink = RingSink(ring)
buf, base = sink.begin()
for tick in range(12):
    RECORD.pack_into(buf, base + (tick % 4) * RECORD.size, tick, 0, 0, *([0.0] * 10), 0, 0, 0)
    if tick % 4 == 3:
        buf, base = sink.commit(4)
sink.close()
"""
    reader = RingReader(ring)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    chunk = reader.read()
    np.testing.assert_array_equal(chunk.records["tick"], np.arange(12))
    assert ring.state == DONE and ring.producer_pid not in (0, os.getpid())
    assert reader.producer_gone()


def test_the_producer_notices_when_the_consumer_process_is_gone(ring):
    child = subprocess.Popen([sys.executable, "-c", f"""
from hapticd.realtime.ring import Ring, RingReader
RingReader(Ring.attach({str(ring.path)!r}))
"""])
    child.wait(timeout=60)
    assert ring.consumer_pid == child.pid
    calls = []
    sink = RingSink(ring, on_consumer_gone=lambda: calls.append(1), check_every=2)
    place = produce(sink, sink.begin(), 0, 4)
    assert calls == []  # checked every 2nd commit only
    produce(sink, place, 4, 12)
    assert calls == [1]  # once


def test_attach_refuses_what_is_not_a_ring(tmp_path):
    junk = tmp_path / "junk"
    junk.write_bytes(b"\0" * 8192)
    with pytest.raises(RingError, match="not a hapticd ring"):
        Ring.attach(junk)
    with pytest.raises(RingError, match="cannot open the ring"):
        Ring.attach(tmp_path / "missing")


def test_the_creator_removes_the_file(tmp_path):
    ring = Ring.create(2, 2, tmp_path)
    other = Ring.attach(ring.path)
    ring.unlink()
    assert not ring.path.exists()
    other.words[20] = 5  # the mapping outlives the file
    assert ring.words[20] == 5
    other.close()
    ring.close()
    assert list(tmp_path.iterdir()) == []
    assert RECORD_DTYPE.itemsize == RECORD.size
