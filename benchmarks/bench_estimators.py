"""Per-sample cost of every velocity estimator (and ΔP-PC variant), against Levant's.

    python benchmarks/bench_estimators.py [--seconds 5] [--repeat 9]

Each estimator's ``update(x)`` is called once per sample, plain Python floats in and out,
on the encoder positions of a simulated 10 kHz wall hit (1 µm encoder, made once by
``hapticd.runs.estimators.wall_hit_trace``). The estimators are timed in turn, the order
rotated each round, so a slower or busier machine weighs on all alike; the figure is
each one's median time per sample over the rounds and its ratio to Levant's (explicit,
``u1``) measured in the same rounds. The bar: every ratio <= 2.

The ΔP-PC variants are timed the same way (``velocity`` + ``force`` per tick, the wall's
force law between them) against the paper's eq. 8-13. Then each batch form's samples
per second, for scale.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from hapticd.config import load_config  # noqa: E402
from hapticd.control.controller import make_estimator  # noqa: E402
from hapticd.control.passivity_variants import PC_VARIANTS  # noqa: E402
from hapticd.control.wall import VirtualWall  # noqa: E402
from hapticd.runs.estimators import wall_hit_trace  # noqa: E402

ESTIMATORS = {
    "levant (u1)": {"kind": "levant", "output": "u1"},
    "levant (u)": {"kind": "levant", "output": "u"},
    "fdm": {"kind": "fdm"},
    "implicit (u1, Seeber)": {"kind": "implicit", "output": "u1"},
    "implicit (u, Euler)": {"kind": "implicit", "output": "u"},
    "fdm_lowpass": {"kind": "fdm_lowpass"},
    "hgo": {"kind": "hgo"},
}
BASE = "levant (u1)"


def time_update(est, xs: list) -> float:
    est.reset()
    update = est.update
    t0 = time.perf_counter()
    for x in xs:
        update(x)
    return (time.perf_counter() - t0) / len(xs)


def time_pc(pc, wall, xs: list, ves: list) -> float:
    pc.reset()
    velocity, force, wall_force = pc.velocity, pc.force, wall.force
    t0 = time.perf_counter()
    for x, v_e in zip(xs, ves):
        force(wall_force(x, velocity(x, v_e)))
    return (time.perf_counter() - t0) / len(xs)


def rounds(timers: dict, repeat: int) -> dict[str, float]:
    """Median per-sample time of each timer over ``repeat`` rounds, order rotated."""
    names = list(timers)
    got = {n: [] for n in names}
    for r in range(repeat):
        for n in names[r % len(names):] + names[:r % len(names)]:
            got[n].append(timers[n]())
    return {n: statistics.median(v) for n, v in got.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="wall hit length (s)")
    ap.add_argument("--repeat", type=int, default=9, help="rounds")
    args = ap.parse_args()
    cfg = load_config(None, [f"protocol.duration={args.seconds!r}"])
    trace = wall_hit_trace(cfg, 10000.0, 1e-6)
    xs = trace.x.tolist()
    period = 1e-4
    ests = {n: make_estimator(dataclasses.replace(cfg.estimator, **k), period)
            for n, k in ESTIMATORS.items()}
    print(f"{len(xs)} samples of a 10 kHz wall hit, 1 µm encoder; {args.repeat} rounds, "
          f"median per sample")
    t = rounds({n: (lambda e=e: time_update(e, xs)) for n, e in ests.items()}, args.repeat)
    print(f"{'estimator update()':<24}{'ns/sample':>10}{'vs ' + BASE:>18}")
    worst = 0.0
    for n, v in t.items():
        ratio = v / t[BASE]
        worst = max(worst, ratio)
        print(f"{n:<24}{v * 1e9:>10.1f}{ratio:>17.2f}x")
    print(f"worst ratio {worst:.2f}x: {'met' if worst <= 2.0 else 'NOT met'} (bar: <= 2x)")

    wall = VirtualWall(cfg.wall.stiffness, cfg.wall.damping, cfg.protocol.start_distance)
    ves = ests[BASE].batch(trace.x).tolist()
    pcs = {name: cls(period, cfg.passivity.dv) for name, cls in PC_VARIANTS.items()}
    t = rounds({n: (lambda p=p: time_pc(p, wall, xs, ves)) for n, p in pcs.items()},
               args.repeat)
    print(f"\n{'ΔP-PC + wall per tick':<24}{'ns/tick':>10}{'vs paper':>18}")
    for n, v in t.items():
        print(f"{n:<24}{v * 1e9:>10.1f}{v / t['paper']:>17.2f}x")

    print(f"\n{'batch form':<24}{'M samples/s':>12}")
    for n, e in ests.items():
        e.reset()
        t0 = time.perf_counter()
        e.batch(trace.x)
        print(f"{n:<24}{len(xs) / (time.perf_counter() - t0) / 1e6:>12.2f}")


if __name__ == "__main__":
    main()
