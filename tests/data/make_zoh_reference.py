"""Writes zoh_reference.npz: what the ideal sim plant gave before the device-model effects
existed (main at 667773a), for test_sim_model's bit-for-bit check. Run from the worktree
root with that code installed: python tests/data/make_zoh_reference.py

* ``wall_off`` / ``wall_on``: counts and current of 0.2 s of sim.yaml's wall hit, PC off/on;
* ``hw_off``: the same with quanser-q4.yaml's device scales and gains on the sim driver;
* ``driven``: counts of the bare driver under a fixed current sequence with late, skipped
  and repeated reads (the non-nominal ZOH path).
"""

import math
import tempfile
from pathlib import Path

import numpy as np

from hapticd.config import load_config
from hapticd.drivers.sim import SimDriver
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit

OUT = Path(__file__).with_name("zoh_reference.npz")


def wall(cfg, pc):
    with tempfile.TemporaryDirectory() as d:
        r = run_wall_hit(cfg, pc, d, stamp="ref")
        log = read_log(r.log_path)
        return np.asarray(log["counts"]), np.asarray(log["current"])


def driven():
    cfg = load_config(None)
    d = SimDriver(cfg.device, cfg.driver.params, 10000.0)
    d.open()
    d.enable()
    out, t = [], 0
    for k in range(3000):
        t += (100_000, 100_000, 250_000, 0, 100_000, 37_000)[k % 6]
        out.append(d.read(t))
        d.write(3.0 * math.sin(k * 0.01) + (5.0 if k % 500 < 20 else 0.0))
    d.close()
    return np.asarray(out, dtype=np.int64)


def main():
    sim = load_config(None, ["protocol.duration=0.2"])
    hw = load_config(None, ["protocol.duration=0.2", "device.force_per_amp=4.0",
                            "device.current_limit=1.0", "estimator.alpha=13000",
                            "estimator.lambda=50", "driver.mass=0.3", "driver.damping=1.5"])
    arrays = {}
    for name, cfg, pc in (("wall_off", sim, False), ("wall_on", sim, True),
                          ("hw_off", hw, False)):
        arrays[name + "_counts"], arrays[name + "_current"] = wall(cfg, pc)
    arrays["driven_counts"] = driven()
    np.savez_compressed(OUT, **arrays)
    print(f"wrote {OUT}: " + ", ".join(f"{k} {v.shape}" for k, v in arrays.items()))


if __name__ == "__main__":
    main()
