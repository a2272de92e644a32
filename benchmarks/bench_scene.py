"""Cost per tick of a five-object scene against the one-wall tick, side by side.

    python benchmarks/bench_scene.py [--ticks 10000] [--repeat 15]
    python benchmarks/bench_scene.py --instructions    # valgrind: instructions per tick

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

First, the environment's force alone: the wall's, and the heaviest scene's in three
forms: as the tick calls it (the objects' methods inlined, constants literals), the
inlined class's (constants unpacked from one tuple: what the sweep compiles) and its
five objects called one by one (the written-out Scene5). Two five-object scenes: the heaviest objects (a wall, a texture, detents, a damper and
a virtual mass) and a Hapkit-like one (walls either side, a damper, friction, a
texture). The bar (issue 25): a scene's tick <= 1.3 × the one-wall tick.

``--instructions`` counts instead of timing: the pipeline's instructions per tick under
valgrind's callgrind, for the one wall and each scene with its force in three forms
(as the tick calls it; the inlined class's; its objects called one by one). A count
does not drift with the host's load (this host is shared), though it weighs every
instruction alike: a ratio of counts is a proxy for the ratio of times, not the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shutil
import statistics
import subprocess
import sys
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


def environment_costs(n: int, repeat: int) -> dict[str, float]:
    """Seconds per call, fastest of ``repeat``, of the environment's force alone: the one
    wall's; the heaviest scene's as the tick calls it (its objects' methods inlined,
    constants literals: scene_inline); the inlined class's form (constants unpacked from
    a tuple: what the sweep compiles); and the written-out calls of its five objects
    (the plain Scene5, what the tick called before)."""
    from hapticd.control.scene import SCENES as SCENE_CLASSES

    wall = make_controller(load_config(None)).wall
    scene = make_controller(load_config(None, SCENE)).wall
    other = make_controller(load_config(None, SCENE)).wall
    plain = SCENE_CLASSES[5](make_controller(load_config(None, SCENE)).wall.objects(),
                             scene.position)
    forms = {"wall": wall.force, "literal": scene.force,
             "class": type(other).force.__get__(other), "calls": plain.force}
    xs = [0.002 + 1e-6 * (k % 400) for k in range(n)]
    best: dict[str, float] = {}
    for _ in range(repeat):
        for name, fn in forms.items():
            t0 = time.perf_counter()
            for x in xs:
                fn(x, 0.01)
            best[name] = min(best.get(name, 1.0), (time.perf_counter() - t0) / n)
    return best


# --instructions: (label, scene, form); form: the scene's force as the tick calls it
# ("tick"), the inlined class's ("class"), its objects called one by one ("calls")
COUNTED = [("one wall", None, "tick"),
           *((label, label, form) for label in SCENES for form in ("tick", "class", "calls"))]


def _counted_pipeline(scene: str | None, form: str):
    """The loop's pipeline (read, step, limit, write) of :func:`tick_cost`, its scene's
    force in ``form``; returns run(k0, k1)."""
    from hapticd.control.scene import SCENES as SCENE_CLASSES

    cfg = load_config(None, SCENES[scene] if scene else [])
    driver = SimDriver(cfg.device, cfg.driver.params, cfg.loop.rate_hz)
    driver.open()
    driver.enable()
    controller, safety = make_controller(cfg), Safety.for_config(cfg)
    if form == "class":
        del controller.wall.force  # the class's force, constants from its tuple
    elif form == "calls":
        env = controller.wall
        controller.wall = SCENE_CLASSES[len(env.objects())](env.objects(), env.position)
    read, step, limit, write = driver.read, controller.step, safety.limit, driver.write

    def run(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            t_ns = k * 100_000
            c = read(t_ns)
            write(limit(c, step(c, t_ns * 1e-9), t_ns))
    return run


def _inner(scene: str, form: str, n: int) -> None:
    """Under callgrind: warm up (CPython specializes), then n ticks inside eval(), the
    one stretch callgrind counts (--toggle-collect=builtin_eval)."""
    run = _counted_pipeline(scene if scene != "-" else None, form)
    run(0, 2000)
    eval("run(2000, 2000 + n)", {"run": run, "n": n})


def instructions(ticks: int) -> None:
    """Instructions per tick (valgrind's callgrind), the difference of n and n + ticks
    ticks so that start-up cancels: the same on a loaded host as on a quiet one."""
    if shutil.which("valgrind") is None:
        raise SystemExit("--instructions needs valgrind (apt-get install -y valgrind)")

    def count(scene, form, n):
        p = subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no",
                            "--toggle-collect=builtin_eval", "--callgrind-out-file=/dev/null",
                            sys.executable, __file__, "--inner", scene or "-", form, str(n)],
                           capture_output=True, text=True, check=True)
        return int(re.search(r"Collected : (\d+)", p.stderr).group(1))

    base = None
    print(f"instructions per tick of the loop's pipeline (callgrind, {ticks} ticks):")
    for label, scene, form in COUNTED:
        per_tick = (count(scene, form, 1000 + ticks) - count(scene, form, 1000)) / ticks
        base = base or per_tick
        print(f"  {label}, {form}: {per_tick:.0f} per tick, {per_tick / base:.3f} x the "
              f"one wall's", flush=True)


def main() -> None:
    if sys.argv[1:2] == ["--inner"]:
        return _inner(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000, help="ticks per timed run")
    ap.add_argument("--repeat", type=int, default=30, help="pairs of runs per figure")
    ap.add_argument("--instructions", action="store_true",
                    help="count instructions per tick under valgrind instead of timing")
    args = ap.parse_args()
    if args.instructions:
        return instructions(args.ticks)
    interactive = ["protocol.kind=interactive", "protocol.ramp_in=0", "protocol.ramp_out=0"]
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores shared: timings drift; the "
          f"ratios of interleaved runs are the figures)")
    env = environment_costs(args.ticks, args.repeat)
    print(f"environment alone (fastest of {args.repeat}): one wall {env['wall'] * 1e9:.0f} "
          f"ns; heaviest scene as the tick calls it {env['literal'] * 1e9:.0f} ns, the "
          f"inlined class's form {env['class'] * 1e9:.0f} ns, its five objects called "
          f"{env['calls'] * 1e9:.0f} ns")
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
