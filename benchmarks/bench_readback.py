"""Read-back and replay speed on a long log: the bars of issue 6.

    python benchmarks/bench_readback.py [--minutes 10] [--repeat 3] [--keep DIR] [--baseline]

1. Makes a 10-minute 10 kHz wall hit (6 M samples, PC on) with the same code as
   ``hapticd run`` (about 15 s on 2 cores), and writes the same samples a second time in
   the layout a real-time session produces: a chunk flushed every 0.1 s of loop time
   (1000 samples), where the offline run flushes every 0.1 s of *wall* time (~45 000).
   ``--keep DIR`` keeps both files there and reuses them on the next run.
2. Read-back: ``hapticd.logs.reader.read_log`` of every signal into numpy arrays, both layouts.
   Bar: >= 1 M samples/s, i.e. the 6 M samples in under 10 s.
   ``--baseline`` also times the reader this replaces (mcap's ``iter_messages`` and a
   protobuf walk per message), on the offline layout.
3. Replay: ``hapticd.logs.replay.replay_signals`` (estimator + ΔP-PC + wall, bit for bit with
   the controller) for Levant and FDM, PC off and on; then ``hapticd replay`` end to end
   (read + replay) as a function. Bar: >= 1 M samples/s.

Each figure is given for the first of ``--repeat`` runs ("cold": the arrays land in
memory the process has never touched, which on this project's VM costs up to ~3 s per GB
of page faults) and for the best run (memory reused: the least disturbed figure). The
load average is printed before and after, so a busy machine shows.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from hapticd.config import load_config  # noqa: E402
from hapticd.logs.format import decode_batch  # noqa: E402
from hapticd.logs.reader import read_log  # noqa: E402
from hapticd.logs.writer import LogWriter  # noqa: E402
from hapticd.logs.replay import replay, replay_config, replay_signals  # noqa: E402
from hapticd.runs.offline import run_wall_hit  # noqa: E402


def make_logs(minutes: float, where: Path) -> tuple[Path, Path]:
    offline = where / f"bench-{minutes:g}min-offline.mcap"
    realtime = where / f"bench-{minutes:g}min-realtime-layout.mcap"
    if offline.exists() and realtime.exists():
        print(f"reusing {offline} and {realtime}")
        return offline, realtime
    config = load_config(None, [f"protocol.duration={minutes * 60:g}"])
    t0 = time.perf_counter()
    report = run_wall_hit(config, True, where, stamp="bench")
    os.replace(report.log_path, offline)
    print(f"made {offline}: {report.ticks} ticks in {time.perf_counter() - t0:.1f} s "
          f"({report.speed:.0f}x real time)")
    log = read_log(offline)
    records = log.records()
    chunk = round(0.1 * config.loop.rate_hz)  # a real-time logger flushes every 0.1 s
    with LogWriter(realtime, batch=config.log.batch, flush_interval=0.0) as w:
        w.start(log.metadata, int(log.run.get("start_ns", 0)))
        for i in range(0, len(records), chunk):
            w.add_batch(records[i:i + chunk])
    print(f"made {realtime}: the same samples, a chunk every {chunk} samples")
    return offline, realtime


def timed(fn, repeat: int) -> tuple[float, float, float, object]:
    """(first, best) wall time of ``repeat`` calls, the best CPU time of this process
    (which a busy machine disturbs less), and the last result."""
    times, cpu, result = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if _ < repeat - 1:
            del result
            result = None
    return times[0], min(times), min(cpu), result


def mcap_iter_messages(path: Path) -> int:
    from mcap.reader import make_reader
    cols: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=["/hapticd/samples"]):
            for name, col in decode_batch(m.data).items():
                cols.setdefault(name, []).append(col)
    return len(np.concatenate(cols["tick"]))


def rate(n: int, seconds: float) -> str:
    return f"{n / seconds / 1e6:6.2f} M samples/s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the log")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", metavar="DIR", help="keep (and reuse) the logs in DIR")
    ap.add_argument("--baseline", action="store_true",
                    help="also time mcap's iter_messages (the old reader)")
    args = ap.parse_args()
    print(f"hapticd read-back and replay benchmark: Python {platform.python_version()}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} "
          f"(1 min) before")
    tmp = None
    if args.keep:
        where = Path(args.keep)
        where.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory()
        where = Path(tmp.name)
    offline, realtime = make_logs(args.minutes, where)

    print(f"\nread-back (read_log, every signal; bar >= 1 M samples/s), {args.repeat} runs:")
    for label, path in (("real-time layout", realtime), ("offline layout", offline)):
        first, best, _, log = timed(lambda: read_log(path), args.repeat)
        n = len(log)
        print(f"  {label:<17} {path.stat().st_size / 1e6:6.1f} MB, {log.chunks:5d} chunks, "
              f"{n} samples: cold {first:5.2f} s = {rate(n, first)}; best {best:5.2f} s = "
              f"{rate(n, best)}")
        del log
    if args.baseline:
        first, _, _, n = timed(lambda: mcap_iter_messages(offline), 1)
        print(f"  old reader (mcap iter_messages + decode_batch), offline layout: "
              f"{first:5.2f} s = {rate(n, first)}")

    log = read_log(offline)
    n = len(log)
    print(f"\nreplay_signals ({n} samples, read excluded; bar >= 1 M samples/s), "
          f"{args.repeat} runs:")
    for est in ("levant", "fdm"):
        for pc in (False, True):
            config, on = replay_config(log, [], est, pc)
            first, best, cpu, out = timed(lambda: replay_signals(
                log["counts"], log["t_ns"], config, on, log["f_h"]), args.repeat)
            exact = ""
            if est == "levant" and pc:
                same = all(out[s].tobytes() == log[s].tobytes() for s in ("v_e", "v_m", "E"))
                exact = "  (v_e, v_m, E bit for bit with the log)" if same else \
                    "  (NOT bit for bit with the log!)"
            print(f"  {est:<6} PC {'on ' if pc else 'off'}  cold {first:5.2f} s = "
                  f"{rate(n, first)}; best {best:5.2f} s = {rate(n, best)}; CPU "
                  f"{cpu:5.2f} s = {rate(n, cpu)}{exact}")
            del out
    del log
    first, best, cpu, rep = timed(lambda: replay(offline), args.repeat)
    print(f"  replay(path): read + Levant + PC, end to end: cold {first:5.2f} s = "
          f"{rate(n, first)}; best {best:5.2f} s = {rate(n, best)}; CPU {cpu:5.2f} s")
    print(f"\nload average {os.getloadavg()[0]:.2f} (1 min) after")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
