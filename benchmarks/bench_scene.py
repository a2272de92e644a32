"""Cost per tick of a five-object scene against the one-wall tick, side by side.

    python benchmarks/bench_scene.py [--ticks 10000] [--repeat 15]

Both configs are the paper's wall hit
(10 kHz, Levant, ΔP-PC on), differing only in the environment. Two costs are measured,
interleaved (one-wall, scene, one-wall, scene ...) so that the host's speed drifts
alike for both; their medians and their fastest runs over ``--repeat`` pairs are
printed with the ratios (on a loaded host the fastest runs are the ones least
disturbed):

* **tick**: the per-tick pipeline of the loop, driver read + controller step + safety
  limit + driver write (what ``compute_ns`` times in a log), on the sim driver; again
  for an interactive session (the ramp and the force limit in the step; no hand: the
  trajectory is the ideal plant's);
* **step**: the controller's step alone (estimator, PC, environment, protocol);
* **run**: a whole offline run, ``hapticd run``'s tick: the loop, the record and the MCAP
  log at full rate, wall time over ticks. Offline the log writer is in the same process,
  so this includes ``/hapticd/scene``: each object's force recomputed by its batch form
  (a virtual mass tick by tick, for its state); in real time that is the logger
  process's work, not the loop's.

First, the environment's force alone: the wall's, the heaviest scene's, and its five
laws written out by hand in one function for scale (what calling five objects costs
over their arithmetic). Two five-object scenes: the heaviest objects (a wall, a texture, detents, a damper and
a virtual mass) and a Hapkit-like one (walls either side, a damper, friction, a
texture). The bar (issue 25): a scene's tick <= 1.3 × the one-wall tick.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import tempfile
import time

from hapticd.config import load_config
from hapticd.control.controller import make_controller
from hapticd.control.safety import Safety
from hapticd.drivers.sim import SimDriver
from hapticd.runs.offline import run_wall_hit

# the heaviest objects (sin, a float remainder, the mass's exact step) and a Hapkit-like scene
SCENES = {
    "wall+texture+detents+damper+mass": [
        "scene.1.kind=wall", "scene.2.kind=texture", "scene.2.amplitude=0.3",
        "scene.3.kind=detents", "scene.3.stiffness=500", "scene.4.kind=damper",
        "scene.4.damping=1", "scene.5.kind=mass", "scene.5.mass=0.1",
        "scene.5.stiffness=300", "scene.5.damping=1"],
    "two walls+damper+friction+texture": [
        "scene.1.kind=wall", "scene.2.kind=wall", "scene.2.side=behind",
        "scene.2.position=-0.01", "scene.3.kind=damper", "scene.3.damping=1",
        "scene.4.kind=friction", "scene.4.coulomb=0.2", "scene.5.kind=texture",
        "scene.5.amplitude=0.3"],
}
SCENE = SCENES["wall+texture+detents+damper+mass"]


def tick_cost(cfg, n: int) -> float:
    """Seconds per tick of read -> step -> limit -> write (the loop's pipeline)."""
    driver = SimDriver(cfg.device, cfg.driver.params, cfg.loop.rate_hz)
    driver.open()
    driver.enable()
    controller, safety = make_controller(cfg), Safety.for_config(cfg)
    read, step, limit, write = driver.read, controller.step, safety.limit, driver.write
    p_ns = round(1e9 / cfg.loop.rate_hz)
    t0 = time.perf_counter()
    for k in range(n):
        t_ns = k * p_ns
        c = read(t_ns)
        write(limit(c, step(c, t_ns * 1e-9), t_ns))
    dt = time.perf_counter() - t0
    driver.safe()
    driver.close()
    return dt / n


def step_cost(cfg, n: int) -> float:
    """Seconds per controller step over a recorded-like trajectory into the wall."""
    controller = make_controller(cfg)
    step = controller.step
    counts = [2000 + (k % 400) for k in range(n)]  # in and out of the wall at 2 mm
    t0 = time.perf_counter()
    for k, c in enumerate(counts):
        step(c, k * 1e-4)
    return (time.perf_counter() - t0) / n


def run_cost(cfg, n: int) -> float:
    """Seconds per tick of a whole offline run (``hapticd run``: run_loop, the record,
    the MCAP log at full rate), wall time over ticks."""
    with tempfile.TemporaryDirectory() as out:
        cfg = cfg.replace(protocol=dataclasses.replace(cfg.protocol, duration=n * 1e-4))
        t0 = time.perf_counter()
        report = run_wall_hit(cfg, True, out, stamp="b")
        return (time.perf_counter() - t0) / report.metrics.ticks


def environment_costs(n: int, repeat: int) -> tuple[float, float, float]:
    """Seconds per call, fastest of ``repeat``: the one wall's force, the heaviest
    scene's force, and (for scale: what calling five objects costs over their
    arithmetic) the five laws written out by hand in one function."""
    from math import sin

    wall = make_controller(load_config(None)).wall
    scene = make_controller(load_config(None, SCENE)).wall
    w, t, d, b, m = scene.objects()

    def inlined(x, v, w=w, t=t, d=d, b=b, m=m):
        r = x - w.position
        f = w.stiffness * r + w.damping * v if r > 0.0 else 0.0
        f = f + t.amplitude * sin(t.wavenumber * (x - t.position))
        s = d.spacing
        r = (x - d.position) % s
        if r > d.half:
            r -= s
        f = f + d.stiffness * r
        f = f + b.damping * v
        y, u = m.y, m.w
        r = x - y
        c_yr, c_yw, c_yv, c_ww, c_wr, c_wv = m._phi
        m.y = y + c_yr * r + c_yw * u + c_yv * v
        m.w = c_ww * u + c_wr * r + c_wv * v
        return f + (m.stiffness * r + m.damping * (v - u))

    xs = [0.002 + 1e-6 * (k % 400) for k in range(n)]
    best = {}
    for _ in range(repeat):
        for name, fn in (("wall", wall.force), ("scene", scene.force), ("inlined", inlined)):
            t0 = time.perf_counter()
            for x in xs:
                fn(x, 0.01)
            best[name] = min(best.get(name, 1.0), (time.perf_counter() - t0) / n)
    return best["wall"], best["scene"], best["inlined"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000, help="ticks per timed run")
    ap.add_argument("--repeat", type=int, default=30, help="pairs of runs per figure")
    args = ap.parse_args()
    interactive = ["protocol.kind=interactive", "protocol.ramp_in=0", "protocol.ramp_out=0"]
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores shared: timings drift; the "
          f"ratios of interleaved runs are the figures)")
    wall, scene, inlined = environment_costs(args.ticks, args.repeat)
    print(f"environment alone (fastest of {args.repeat}): one wall {wall * 1e9:.0f} ns, "
          f"heaviest scene {scene * 1e9:.0f} ns, its five laws written out by hand in one "
          f"function {inlined * 1e9:.0f} ns")
    for label, sets in SCENES.items():
        print(f"5-object scene: {label}")
        for name, cost, more in (("tick", tick_cost, []), ("tick, interactive", tick_cost,
                                                            interactive),
                                 ("step", step_cost, []), ("run", run_cost, [])):
            wall, scene = load_config(None, more), load_config(None, [*more, *sets])
            assert len(scene.scene.objects) == 5
            cost(wall, 2000), cost(scene, 2000)  # warm up
            a, b = [], []
            n = args.ticks if name != "run" else 4 * args.ticks  # a run's start-up amortized
            for _ in range(args.repeat if name != "run" else max(3, args.repeat // 5)):
                a.append(cost(wall, n))
                b.append(cost(scene, n))
            ma, mb = statistics.median(a), statistics.median(b)
            ratios = sorted(y / x for x, y in zip(a, b))
            print(f"  {name}: one wall {ma * 1e6:.3f} µs, scene {mb * 1e6:.3f} µs (medians), "
                  f"ratio {mb / ma:.3f}; fastest {min(a) * 1e6:.3f} and {min(b) * 1e6:.3f} "
                  f"µs, ratio {min(b) / min(a):.3f}; median pairwise ratio "
                  f"{statistics.median(ratios):.3f} ({len(a)} pairs of {n} ticks)")


if __name__ == "__main__":
    main()
