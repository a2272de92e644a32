"""Log size per tick, measured, beside the pre-flight estimate (hapticd.logs.storage).

    python benchmarks/bench_log_size.py [--seconds 2] [--time] [--repeat 5]

Runs the bundled sim config offline for each ``log.compression``, with the encoder
noiseless and noisy (``driver.noise``: compression has more to do), PC off and on, at the
default ``log.state_rate`` (1 kHz) and at every tick, and prints the log's bytes per tick,
the estimate's bytes per tick and their ratio (the estimate must stay above 1.0).
Sizes do not depend on the host's speed.

``--time``: what flushing a chunk every ``log.flush_interval`` of log time costs the
offline writer: the records of one 10 s PC-on run written by ``LogWriter.add_batch`` in
the offline loop's hand-offs (4000 ticks), with the log-time flushes (as now) and with
wall-time flushes only (as before: about one chunk per 0.1 s of wall time), interleaved
``--repeat`` times; prints µs per tick, bytes per tick and the ratios.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from hapticd.config import load_config
from hapticd.logs.reader import read_log
from hapticd.logs.storage import estimate_log_bytes
from hapticd.logs.writer import LogWriter
from hapticd.runs.offline import SINK_BATCH, run_wall_hit


def writer_cost(repeat: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(None, ["protocol.duration=10"])
        records = read_log(run_wall_hit(cfg, True, Path(tmp) / "src").log_path).records()
        times: dict[str, list[float]] = {"log time": [], "wall time only": []}
        sizes: dict[str, int] = {}
        for _ in range(repeat):
            for mode in times:
                path = Path(tmp) / f"{mode}.mcap"
                w = LogWriter(path, flush_interval=0.1)
                if mode == "wall time only":
                    w._flush_ns = 1 << 62  # the writer before log-time flushes
                w.start({"hapticd": {}}, 0)
                t0 = time.perf_counter_ns()
                for i in range(0, len(records), SINK_BATCH):
                    w.add_batch(records[i:i + SINK_BATCH])
                w.finish()
                times[mode].append((time.perf_counter_ns() - t0) / len(records) / 1e3)
                sizes[mode] = path.stat().st_size
        for mode, t in times.items():
            print(f"{mode:<15} {statistics.median(t):6.3f} µs/tick  "
                  f"{sizes[mode] / len(records):5.1f} B/tick")
        a, b = (statistics.median(times[m]) for m in times)
        print(f"log-time flushes / wall-time only: time {a / b:.2f}, "
              f"size {sizes['log time'] / sizes['wall time only']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--time", action="store_true", help="the writer's cost, see above")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    if args.time:
        writer_cost(args.repeat)
        return
    print(f"{'compression':<12}{'noise':>7}{'state Hz':>10}{'PC':>4}{'B/tick':>9}"
          f"{'estimate':>10}{'ratio':>7}")
    worst = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        for comp in ("zstd", "lz4", "none"):
            for noise in (0.0, 2e-6):
                for state in (1000.0, 10000.0):
                    for pc in (False, True):
                        cfg = load_config(None, [f"protocol.duration={args.seconds}",
                                                 f"log.compression={comp}",
                                                 f"driver.noise={noise}",
                                                 f"log.state_rate={state}"])
                        out = Path(tmp) / f"{comp}-{noise}-{state}-{pc}"
                        r = run_wall_hit(cfg, pc, out)
                        size = r.log_path.stat().st_size
                        est = estimate_log_bytes(r.ticks, cfg.loop.rate_hz, comp, state)
                        worst = min(worst, est / size)
                        print(f"{comp:<12}{noise:>7.0e}{state:>10g}{'on' if pc else 'off':>4}"
                              f"{size / r.ticks:>9.1f}{est / r.ticks:>10.1f}"
                              f"{est / size:>7.2f}")
    print(f"smallest estimate / size: {worst:.2f}")


if __name__ == "__main__":
    main()
