"""`hapticd tune`'s default search: wall time on this machine, against a plain Z-width sweep
of the same kind of points measured in the same run.

    python benchmarks/bench_tune.py [--skip-model] [--baseline-points 2000]

Prints, all measured in this run, each command a fresh process (start-up included):

* a warm-up: a tiny `hapticd tune` that runs every estimator kind and PC variant once, so
  that numba's cache holds each loop (the first search after an install compiles them);
* the baseline: `hapticd zwidth` of ``--baseline-points`` in_contact points of the same
  config (levant, PC on): points/s on all cores;
* the default `hapticd tune sim` (bundled config, in_contact, the compiled engine): wall
  time (bar: <= 60 s on a 2-core machine with a warm cache), points, points/s, and the
  ratio of its time to the baseline's time for as many points (the search's own cost
  over a sweep of its points: ~1 means the search adds nothing);
* unless ``--skip-model``: the default search on a fitted model (`hapticd bringup
  new-device`, then `tune` on its MODEL.yaml: friction, amplifier lag and delay on,
  compiled): wall time and points/s, twice: the first run compiles the loop for the
  model's shape unless numba's cache has it already, the second finds it cached; no bar.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HAPTICD = Path(sys.executable).with_name("hapticd")
WARM = ["--coarse", "2,2", "--alphas", "100", "--ratios", "1", "--cutoffs", "200",
        "--epsilons", "5e-4", "--dvs", "0.1", "--top", "1", "--refine", "0",
        "--stiffness", "1000:2000:2", "--damping", "0:1:2", "--no-figure"]


def hapticd(*args: str, cwd: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    p = subprocess.run([str(HAPTICD), *args], cwd=cwd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"hapticd {' '.join(args)} failed ({p.returncode}):\n{p.stderr}")
    return seconds, p.stdout


def tune(config: str, out: Path, cwd: Path, *extra: str) -> tuple[float, int]:
    seconds, _ = hapticd("tune", config, "--out", str(out), *extra, cwd=cwd)
    data = json.loads((out / "ranking.json").read_text())
    return seconds, sum(data["points"].values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skip-model", action="store_true")
    ap.add_argument("--baseline-points", type=int, default=2000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cwd = Path(tmp)
        seconds, _ = hapticd("tune", "sim", "--out", "warm", *WARM, cwd=cwd)
        for variant in ("paper", "ve"):
            hapticd("tune", "sim", "--out", "warm", *WARM, "--variants", variant, cwd=cwd)
        print(f"warm-up (every kind and variant once): {seconds:.1f} s")
        nk = max(2, int(math.sqrt(args.baseline_points / 2)))
        nb = max(2, args.baseline_points // nk)
        base_s, _ = hapticd("zwidth", "sim", "--protocol", "in_contact", "--axis",
                            f"wall.stiffness=30000:640000:{nk}", "--axis",
                            f"wall.damping=0:22:{nb}", "--axis", "estimator.kind=levant",
                            "--out", "base", "--no-figure", cwd=cwd)
        base_rate = nk * nb / base_s
        print(f"baseline: zwidth of {nk * nb} in_contact points (sim, levant, PC on): "
              f"{base_s:.1f} s, {base_rate:.0f} points/s")
        t, points = tune("sim", cwd / "default", cwd)
        ratio = t / (points / base_rate)
        print(f"tune sim, default search: {t:.1f} s for {points} points "
              f"({points / t:.0f} points/s); {ratio:.2f}x the baseline's time for as many "
              f"points; bar <= 60 s: {'PASS' if t <= 60.0 else 'FAIL'}")
        if not args.skip_model:
            hapticd("bringup", "new-device", "--out", "logs", "-o", "model.yaml", cwd=cwd)
            for run in ("first run", "second run"):
                t, points = tune("model.yaml", cwd / "model", cwd)
                print(f"tune on the fitted new-device model (friction, amplifier, delay; "
                      f"2 kHz, 0.4 s points), {run}: {t:.1f} s for {points} points "
                      f"({points / t:.0f} points/s)")


if __name__ == "__main__":
    main()
