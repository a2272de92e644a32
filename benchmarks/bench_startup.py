"""Start-up time of the light commands against `python -c 'import click'` (issue 9).

The commands that only talk to a daemon (or print help) must not import numpy or
matplotlib, and must start within 2x of bare click. Each command runs REPEAT times as a
fresh process; the median wall time is compared with the median of the baseline,
measured in the same run, interleaved so that a noisy moment hits both alike.

    python benchmarks/bench_startup.py [--repeat REPEAT]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

NO_SOCKET = "/nonexistent/hapticd-bench.sock"
COMMANDS = {
    "hapticd --help": ["--help"],
    "hapticd status": ["status", "--socket", NO_SOCKET],
    "hapticd session stop": ["session", "stop", "--socket", NO_SOCKET],
    "hapticd estop": ["estop", "--socket", NO_SOCKET],
    "hapticd fault clear": ["fault", "clear", "--socket", NO_SOCKET],
    "hapticd shutdown": ["shutdown", "--socket", NO_SOCKET],
}
BASELINE = [sys.executable, "-c", "import click"]


def wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def heavy_imports(args: list[str]) -> list[str]:
    """Heavy modules the command imports, from python -X importtime."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "hapticd.cli.main", *args],
                       capture_output=True, text=True)
    names = {line.rsplit("|", 1)[-1].strip() for line in p.stderr.splitlines()
             if line.startswith("import time:")}
    return sorted(n for n in names if n in ("numpy", "matplotlib", "mcap", "can", "yaml"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("repeat_pos", nargs="?", type=int, metavar="REPEAT",
                        help="the same as --repeat")
    parser.add_argument("--repeat", type=int, default=15,
                        help="fresh processes per command (default 15)")
    args = parser.parse_args()
    repeat = args.repeat_pos or args.repeat
    base: list[float] = []
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for _ in range(repeat):
        base.append(wall(BASELINE))
        for name, args in COMMANDS.items():
            times[name].append(wall([sys.executable, "-m", "hapticd.cli.main", *args]))
    b = statistics.median(base)
    print(f"start-up, median of {repeat} fresh processes (bar: within 2x of bare click)")
    label = "python -c 'import click'"
    print(f"  {label:<24} {b * 1e3:7.1f} ms   (baseline)")
    worst = 0.0
    for name, ts in times.items():
        m = statistics.median(ts)
        worst = max(worst, m / b)
        heavy = heavy_imports(COMMANDS[name])
        print(f"  {name:<24} {m * 1e3:7.1f} ms   {m / b:4.2f}x   heavy imports: "
              f"{', '.join(heavy) or 'none'}")
    print(f"worst ratio {worst:.2f}x: {'meets' if worst <= 2.0 else 'MISSES'} the 2x bar")


if __name__ == "__main__":
    main()
