"""What the loop's heartbeat costs the tick: the ring sink's per-tick path, and the
heartbeat's share of it, measured in the same run.

    python benchmarks/bench_ring_commit.py [--ticks 2000000] [--repeat 5]

Times, per tick, the sink path of the real-time loop (``RECORD.pack_into`` into the
ring's slot, ``RingSink.commit`` every ``realtime.ring_batch`` = 10 records, a consumer
keeping up: the ring never fills), and, alone, what ``commit`` added for the heartbeat
(one int add and one 8-byte store into the ring's header through the same memoryview),
spread over the batch. Prints the medians of ``--repeat`` runs in ns/tick and their
ratio: the heartbeat's share of the sink's cost.
"""

from __future__ import annotations

import argparse
import statistics
import time

from hapticd.control.record import RECORD
from hapticd.realtime.ring import Ring, RingReader, RingSink
from hapticd.realtime.ring_file import _BEAT


def sink_path(n: int) -> float:
    """ns per tick: pack every tick, commit every batch, the reader draining as it goes."""
    with Ring.create(10, 2000) as ring:
        reader = RingReader(ring)
        sink = RingSink(ring)
        pack, size, batch = RECORD.pack_into, RECORD.size, sink.batch
        buf, base = sink.begin()
        j = 0
        values = (0.0,) * 10
        t0 = time.perf_counter_ns()
        for k in range(n):
            pack(buf, base + j * size, k, k, 0, *values, 0, 0, 0)
            j += 1
            if j == batch:
                buf, base = sink.commit(j)
                j = 0
                if k % 10000 == 9:
                    reader.read()  # keep up (1 in 1000 commits; in both figures alike)
        dt = time.perf_counter_ns() - t0
        reader.close()
    return dt / n


def heartbeat(n: int) -> float:
    """ns per tick: the heartbeat alone (what commit does for it), once per batch of 10."""
    with Ring.create(10, 2) as ring:
        words = ring.words
        beat = 0
        t0 = time.perf_counter_ns()
        for _ in range(n // 10):
            beat += 10
            words[_BEAT] = beat
        dt = time.perf_counter_ns() - t0
        t0 = time.perf_counter_ns()
        for _ in range(n // 10):  # the loop alone, to take out
            pass
        dt -= time.perf_counter_ns() - t0
    return max(dt, 0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    sinks, beats = [], []
    for _ in range(args.repeat):  # interleaved: the host's speed changes alike for both
        sinks.append(sink_path(args.ticks))
        beats.append(heartbeat(args.ticks))
    s, b = statistics.median(sinks), statistics.median(beats)
    print(f"sink path (pack + commit/10, heartbeat included): {s:7.1f} ns/tick")
    print(f"heartbeat alone (add + store per batch of 10):   {b:7.1f} ns/tick")
    print(f"heartbeat / sink path: {b / s:.3f}")


if __name__ == "__main__":
    main()
