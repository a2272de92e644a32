"""Z-width sweep speed: point-ticks per second per core, against a C loop of the same math
and against looping the per-run API, and the full grid's wall time through the CLI.

    python benchmarks/bench_zwidth.py [--points 400] [--skip-grid] [--skip-compile]

Prints, all measured in this run:

* the compiled engine on one core (one process; CPU time and wall time): point-ticks/s
  over ``--points`` points of the default grid (41 × 23 K_e–B_e, levant/fdm, PC off/on;
  1 s wall hits at 10 kHz), set-up and figures of each point included;
* the C loop (benchmarks/zwidth_loop.c, compiled here with ``cc -O2``) over the whole
  grid, one core: ticks/s, and the engine's ratio to it, set-up included (bar: within
  1.5×, and >= 20 M point-ticks/s per core);
* the compiled tick alone (10 s points, Levant/FDM × PC off/on, the fixed cost taken
  out) against C's tick, and a point's fixed cost (the grid's points as one-tick points
  through ``run_chunk``, in the chunks ``run_points`` makes for this host's cores, each
  worker an engine of its own: rows composed, the compiled call, figures, the row; bar:
  <= 20 µs), and the same for a random sample as one chunk (the worst case: every
  point's axis values differ);
* compiling the loop for Levant and FDM points in a fresh process with numba's cache
  empty (the first map after an install, and every CI run), and loading it warm;
* validating an axis value (``Grid`` of ``wall.stiffness=0:40000:2001`` ×
  ``wall.damping=0:22:23``, per value; bar: <= 0.1 ms), and a value validated alone
  (a hex number: a config of its own, as ``--set``) for scale;
* looping the per-run API (run_wall_hit, as `hapticd run` does, MCAP log included) over a
  few points: ticks/s, and the engine's speed-up over it;
* the 41 × 23 × 2 × 2 grid (3772 points, 37.7 M ticks) through `hapticd zwidth` as a
  fresh process on all cores, start-up included (bar: <= 5 s of wall time), twice; then
  once more with numba's cache empty, as the first map after an install runs (the loop
  compiled first: no bar, printed so that nobody is surprised by it).
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from hapticd.config import load_config  # noqa: E402
from hapticd.runs.offline import run_wall_hit  # noqa: E402
from hapticd.sweep.grid import Grid, parse_axis, point_config  # noqa: E402
from hapticd.sweep import runner  # noqa: E402
from hapticd.sweep.runner import _chunk_size, chunked, local_workers, run_chunk  # noqa: E402

HERE = Path(__file__).resolve().parent
FIXED_BAR_C_TICKS = round(20e-6 / 18e-9)  # a point's fixed cost, in C ticks (issue 20)
AXES = ("wall.stiffness=0:40000:41", "wall.damping=0:22:23", "estimator.kind=levant,fdm",
        "passivity.enabled=false,true")


def c_loop(out: Path) -> tuple[float, int] | None:
    """(ticks/s of one core, ticks) of the C loop over the grid; None without a compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        print("C loop: no cc on PATH, skipped")
        return None
    exe = out / "zwidth_loop"
    subprocess.run([cc, "-O2", "-o", str(exe), str(HERE / "zwidth_loop.c"), "-lm"], check=True)
    best = None
    for _ in range(3):
        points, ticks, seconds, _ = subprocess.run(
            [str(exe), "10000", "41", "23"], check=True, capture_output=True,
            text=True).stdout.split()
        rate = int(ticks) / float(seconds)
        best = rate if best is None else max(best, rate)
    return best, int(ticks)


def cpu_best(fn, repeat: int = 3) -> float:
    """The least CPU time (s) of ``repeat`` calls of ``fn``."""
    best = None
    for _ in range(repeat):
        c0 = time.process_time()
        fn()
        cpu = time.process_time() - c0
        best = cpu if best is None else min(best, cpu)
    return best


def fixed_cost(keys: list[str], points: list, workers: int) -> tuple[float, float]:
    """s of CPU per point of one tick, everything but the ticks: (a map's, its points
    in the chunks run_points makes for ``workers`` workers, each worker an engine of its
    own; a random sample's, as one chunk)."""
    one = load_config(None, ["protocol.duration=0.0001"])
    run_chunk(one, keys, points[:4])
    size = _chunk_size(one, len(points), workers, True)
    chunks = chunked(points, size)

    def whole_map():
        for w in range(workers):
            runner._ENGINE = None  # a worker's engine: the points it built are its own
            for c in chunks[w::workers]:
                run_chunk(one, keys, c, None, points[0][1])

    sample = random.Random(2).sample(points, min(400, len(points)))

    def one_chunk():
        runner._ENGINE = None
        run_chunk(one, keys, sample)

    return (cpu_best(whole_map) / len(points), cpu_best(one_chunk) / len(sample))


def compile_times() -> tuple[float, float]:
    """s of wall time to compile the loop for Levant and FDM points in a fresh process,
    numba's cache empty (the first map after an install, and every CI run), and again
    with that cache (a warm start: loaded, not compiled)."""
    code = ("import time; t = time.perf_counter()\n"
            "from hapticd.config import load_config\n"
            "from hapticd.sweep.engine import Engine\n"
            "e = Engine(True)\n"
            "for kind in ('levant', 'fdm'):\n"
            "    e.run(load_config(None, ['protocol.duration=0.0001',\n"
            "                             'estimator.kind=' + kind]), True)\n"
            "print(time.perf_counter() - t)\n")
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, XDG_CACHE_HOME=tmp)
        out = []
        for _ in range(2):
            proc = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                  capture_output=True, text=True)
            out.append(float(proc.stdout.split()[-1]))
    return out[0], out[1]


def tick_cost(keys: list[str], points: list) -> float:
    """s of CPU per compiled tick, over long points (the same chunk of one-tick points
    taken out: its fixed cost)."""
    long = load_config(None, ["protocol.duration=10"])
    one = load_config(None, ["protocol.duration=0.0001"])
    picked = [p for p in points if p[1][:2] == (20000.0, 5.0)]  # stable: every tick runs
    ticks = sum(r["ticks"] - 1 for r in run_chunk(long, keys, picked))
    run_chunk(one, keys, picked)
    return (cpu_best(lambda: run_chunk(long, keys, picked))
            - cpu_best(lambda: run_chunk(one, keys, picked))) / ticks


def validation_cost(base) -> tuple[float, float]:
    """s per axis value: a number axis (2001 × 23 values), and values one by one."""
    axes = [parse_axis("wall.stiffness=0:40000:2001"), parse_axis("wall.damping=0:22:23")]
    numbers = cpu_best(lambda: Grid(base, None, (), axes)) / (2001 + 23)
    hexes = [parse_axis("wall.stiffness=" + ",".join(hex(k) for k in range(1000, 1100)))]
    alone = cpu_best(lambda: Grid(base, None, (), hexes), 1) / 100
    return numbers, alone


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=400, help="points for the one-core figure")
    ap.add_argument("--skip-grid", action="store_true", help="skip the full-grid CLI run")
    ap.add_argument("--skip-compile", action="store_true",
                    help="skip compiling from an empty cache")
    args = ap.parse_args()
    base = load_config(None, [])
    grid = Grid(base, None, (), [parse_axis(a) for a in AXES])
    points = list(grid.points())
    sample = random.Random(1).sample(points, min(args.points, len(points)))
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"hapticd Z-width benchmark: {len(points)}-point grid ({' × '.join(str(len(a.values)) for a in grid.axes)}), "
          f"1 s wall hits at {base.loop.rate_hz:g} Hz; {local_workers()} cores")
    run_chunk(base, grid.keys, [p for p in points if p[1][2:] in
                                {("levant", False), ("fdm", False)}][:1])  # compile/load
    for kind in ("levant", "fdm"):
        run_chunk(base, grid.keys, [next(p for p in points if p[1][2] == kind)])
    rates = []
    for _ in range(3):
        c0, w0 = time.process_time(), time.perf_counter()
        rows = run_chunk(base, grid.keys, sample)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        ticks = sum(r["ticks"] for r in rows)
        rates.append((ticks / cpu, ticks / wall))
    cpu_rate = max(r[0] for r in rates)
    wall_rate = max(r[1] for r in rates)
    print(f"engine, one core: {cpu_rate / 1e6:.1f} M point-ticks/s of CPU time "
          f"({wall_rate / 1e6:.1f} M per wall second), {len(sample)} points, "
          f"set-up and figures included  (bar: >= 20 M)")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        c = c_loop(out)
        if c is not None:
            c_rate, _ = c
            print(f"C loop, one core: {c_rate / 1e6:.1f} M ticks/s; engine / C = "
                  f"{cpu_rate / c_rate:.2f} (C is {c_rate / cpu_rate:.2f}x faster, "
                  f"set-up included; bar: <= 1.5x)")
        fixed, fixed_sample = fixed_cost(grid.keys, points, local_workers())
        tick = tick_cost(grid.keys, points)
        c_tick = f"; C's tick {1e9 / c[0]:.1f} ns: compiled / C = {tick * c[0]:.2f}" \
            if c is not None else ""
        print(f"compiled tick {tick * 1e9:.1f} ns (10 s points, Levant/FDM × PC off/on)"
              f"{c_tick}")
        # the bar as a ratio: 20 µs was ~1100 of C's ticks on the host the issue measured
        # (C's tick ~18 ns); this host's speed changes by 2x from hour to hour
        in_c = f" = {fixed * c[0]:.0f} of C's ticks (bar: <= {FIXED_BAR_C_TICKS})" \
            if c is not None else ""
        print(f"fixed cost per point {fixed * 1e6:.1f} µs over the map{in_c} (one-tick "
              f"points in run_points' chunks, {local_workers()} worker(s): rows composed, the "
              f"compiled call, figures from the records, the row; bar: <= 20 µs on the "
              f"issue's host); a random {min(400, len(points))} points as one chunk: "
              f"{fixed_sample * 1e6:.1f} µs")
        if not args.skip_compile:
            cold, warm = compile_times()
            print(f"compile, Levant and FDM points, fresh process: {cold:.1f} s with "
                  f"numba's cache empty (the first map after an install; CI), {warm:.1f} s "
                  f"with it (loaded)")
        numbers, alone = validation_cost(base)
        print(f"axis validation: {numbers * 1e6:.1f} µs per value of a number axis "
              f"(2001 × 23; bar: <= 100 µs); a value validated alone (a config of its "
              f"own): {alone * 1e3:.2f} ms")
        api = []
        for _, values in sample[:6]:
            cfg, pc = point_config(base, grid.keys, values)
            t0 = time.perf_counter()
            r = run_wall_hit(cfg, pc, out / "logs")
            api.append((r.ticks, time.perf_counter() - t0))
        api_rate = sum(t for t, _ in api) / sum(s for _, s in api)
        print(f"per-run API (run_wall_hit, MCAP log included), one core: "
              f"{api_rate / 1e6:.2f} M ticks/s; engine is {wall_rate / api_rate:.0f}x faster")
        if args.skip_grid:
            return
        exe = str(Path(sys.executable).with_name("hapticd"))  # this venv's
        if not Path(exe).exists():
            exe = shutil.which("hapticd") or "hapticd"
        attempts = ("fresh output dir", "again, fresh output dir",
                    "first run after an install: numba's cache empty, the loop compiled")
        for n, attempt in enumerate(attempts):
            sweep_out = out / f"grid-{n}"
            env = dict(os.environ)
            if n == 2:  # a cache of its own, empty: what the first map after install costs
                env["XDG_CACHE_HOME"] = str(out / "empty-cache")
            t0 = time.perf_counter()
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            proc = subprocess.run([exe, "zwidth", "--out", str(sweep_out), "--no-figure"],
                                  capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            if proc.returncode:
                sys.exit(f"hapticd zwidth failed:\n{proc.stderr}")
            bar = "  (bar: <= 5 s)" if n < 2 else " (once per install and code version)"
            print(f"full grid via `hapticd zwidth` ({attempt}): {wall:.2f} s wall, start-up "
                  f"included, {37.7e6 / wall / 1e6:.1f} M point-ticks/s on "
                  f"{local_workers()} cores{bar}; CPU time of all its "
                  f"processes {cpu:.2f} s; load average before "
                  f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
