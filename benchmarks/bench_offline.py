"""Offline speed: per-tick pipeline cost and simulated seconds per wall second.

    python benchmarks/bench_offline.py [--seconds 10] [--repeat 5] [--config NAME] [--set K=V]

Runs the bundled paper config (or ``--config``, e.g. paper-hardware-sim: the sim driver's
device model on) at 10 kHz through the same code as ``hapticd run`` (full-rate
MCAP logging included), PC off and on, and prints:

* the per-tick pipeline cost (driver read + controller + safety + driver write), median
  and p99, from the ``compute_ns`` the loop logs for every tick;
* the whole tick, logging included: wall time / ticks;
* speed: simulated seconds per wall second (the bar: >= 40x at 10 kHz on 2 cores);
* for scale, a bare loop of the same math in one Python function.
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
    args = ap.parse_args()
    path = bundled_configs().get(args.config, args.config) if args.config else None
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


if __name__ == "__main__":
    main()
