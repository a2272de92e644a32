"""Log size per tick, measured, beside the pre-flight estimate (hapticd.logs.storage).

    python benchmarks/bench_log_size.py [--seconds 2]

Runs the bundled sim config offline for each ``log.compression``, with the encoder
noiseless and noisy (``driver.noise``: compression has more to do), PC off and on, at the
default ``log.state_rate`` (1 kHz) and at every tick, and prints the log's bytes per tick,
the estimate's bytes per tick and their ratio (the estimate must stay above 1.0).
Not a timing benchmark: sizes do not depend on the host's speed.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from hapticd.config import load_config
from hapticd.logs.storage import estimate_log_bytes
from hapticd.runs.offline import run_wall_hit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()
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
