"""Offline speed: per-tick pipeline cost and simulated seconds per wall second.

    python benchmarks/bench_offline.py [--seconds 10] [--repeat 5] [--config NAME] [--set K=V]

Runs the bundled paper config (or ``--config``, e.g. paper-hardware-sim: the sim driver's
device model on) at 10 kHz through the same code as ``hapticd run`` (full-rate
MCAP logging included), PC off and on, and prints:

* the per-tick pipeline cost (driver read + controller + safety + driver write), median
  and p99, from the ``compute_ns`` the loop logs for every tick;
* the whole tick, logging included: wall time / ticks;
* speed: simulated seconds per wall second (the bar: >= 40x at 10 kHz on 2 cores);
* for scale, a bare loop of the same math in one Python function;
* with ``--state-cost``, only what the per-sample ``/hapticd/state`` topic costs: PC-on
  runs with ``log.state_rate`` as configured (1 kHz) and with it all but off (one
  message per run), interleaved, and the difference of their median tick+log times.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from hapticd.config import bundled_configs, load_config  # noqa: E402
from hapticd.logs.reader import read_log  # noqa: E402
from hapticd.runs.offline import run_wall_hit  # noqa: E402


def bare_loop(n: int) -> float:
    """The same arithmetic as one tick (plant, encoder, Levant, ΔP-PC, wall), inlined."""
    T, cpm, alpha, lam, K, Be, dv, fh, xw = 1e-4, 1e6, 12.0, 5.0, 1e4, 10.0, 0.1, 2.0, 2e-3
    a = 5.0
    ea, c1 = math.exp(-a * T), -math.expm1(-a * T) / a
    x = v = z = u1 = xprev = fc = fe = vm = E = 0.0
    floor, sqrt = math.floor, math.sqrt
    t0 = time.perf_counter()
    for _ in range(n):
        xm = floor(x * cpm + 0.5) / cpm
        e = z - xm
        if e > 0:
            u = u1 - lam * sqrt(e)
            u1n = u1 - T * alpha
        elif e < 0:
            u = u1 + lam * sqrt(-e)
            u1n = u1 + T * alpha
        else:
            u, u1n = u1, u1
        ve, u1 = u1, u1n
        z += T * u
        dE = (xm - xprev) * fc - T * fe * vm
        E += dE
        vc = max(-dv, min(dv, dE / (T * fe))) if fe != 0.0 else 0.0
        vm = ve + vc
        fe = K * (xm - xw) + Be * vm if xm > xw else 0.0
        fc = fe
        xprev = xm
        F = fh - fc
        vinf = F / 0.5
        x, v = x + vinf * T + (v - vinf) * c1, vinf + (v - vinf) * ea
    return (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated s per run")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--config", help="a bundled config's name or a path (default: sim)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="SECTION.KEY=VALUE")
    ap.add_argument("--state-cost", action="store_true",
                    help="measure only the cost of the /hapticd/state topic")
    args = ap.parse_args()
    path = bundled_configs().get(args.config, args.config) if args.config else None
    if args.state_cost:
        state_cost(args, path)
        return
    config = load_config(path, [f"protocol.duration={args.seconds}", *args.overrides])
    n = round(args.seconds * config.loop.rate_hz)
    print(f"hapticd offline benchmark: {config.source}, {config.loop.rate_hz:g} Hz, "
          f"{args.seconds:g} s per run, {args.repeat} repeats, full-rate MCAP logging")
    print(f"{'run':<8}{'pipeline p50':>14}{'p99':>10}{'tick+log':>11}{'speed':>10}"
          f"{'B/sample':>10}")
    speeds: dict[bool, list[float]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.repeat):
            for pc in (False, True):
                r = run_wall_hit(config, pc, out)
                comp = read_log(r.log_path)["compute_ns"]
                size = os.path.getsize(r.log_path) / r.ticks
                os.remove(r.log_path)
                speeds[pc].append(r.speed)
                print(f"{'PC ' + ('on' if pc else 'off'):<8}"
                      f"{np.median(comp) / 1e3:>11.2f} µs{np.percentile(comp, 99) / 1e3:>7.2f} µs"
                      f"{r.wall_time / n * 1e6:>8.2f} µs{r.speed:>9.1f}x{size:>10.1f}")
    every = speeds[False] + speeds[True]
    print(f"speed (simulated s per wall s): median {statistics.median(every):.1f}x, "
          f"min {min(every):.1f}x, max {max(every):.1f}x  (bar: >= 40x)")
    bare = min(bare_loop(200_000) for _ in range(3))
    print(f"for scale: the same math as one bare Python loop: {bare * 1e6:.2f} µs/tick")


def state_cost(args, path) -> None:
    with_state = load_config(path, [f"protocol.duration={args.seconds}", *args.overrides])
    without = load_config(path, [f"protocol.duration={args.seconds}", *args.overrides,
                                 f"log.state_rate={1 / (2 * args.seconds)}"])
    n = round(args.seconds * with_state.loop.rate_hz)
    print(f"/hapticd/state cost: {args.seconds:g} s at {with_state.loop.rate_hz:g} Hz, PC "
          f"on, {args.repeat} interleaved pairs; log.state_rate "
          f"{with_state.log.state_rate:g} Hz vs ~0")
    per_tick: dict[str, list[float]] = {"state 1 kHz": [], "no state": []}
    sizes: dict[str, list[float]] = {"state 1 kHz": [], "no state": []}
    reads: dict[str, list[float]] = {"state 1 kHz": [], "no state": []}
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.repeat):
            for label, config in (("state 1 kHz", with_state), ("no state", without)):
                r = run_wall_hit(config, True, out)
                per_tick[label].append(r.wall_time / n * 1e6)
                sizes[label].append(os.path.getsize(r.log_path) / r.ticks)
                t0 = time.perf_counter()
                read_log(r.log_path)
                reads[label].append(r.ticks / (time.perf_counter() - t0) / 1e6)
                os.remove(r.log_path)
                print(f"  {label:<12} {per_tick[label][-1]:6.2f} µs/tick  "
                      f"{r.speed:5.1f}x  {sizes[label][-1]:5.1f} B/sample  read_log "
                      f"{reads[label][-1]:5.2f} M samples/s")
    a, b = (statistics.median(per_tick[k]) for k in ("state 1 kHz", "no state"))
    print(f"median tick+log: {a:.2f} µs with, {b:.2f} µs without: +{a - b:.2f} µs/tick "
          f"(+{100 * (a - b) / b:.0f} %); file +"
          f"{statistics.median(sizes['state 1 kHz']) - statistics.median(sizes['no state']):.1f}"
          f" B/sample; read_log {statistics.median(reads['state 1 kHz']):.2f} vs "
          f"{statistics.median(reads['no state']):.2f} M samples/s")


if __name__ == "__main__":
    main()
