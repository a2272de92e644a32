"""The paper's hardware figures (Figs. 6-7) on the device model: run, plot, measure.

    python docs/figures/paper_hardware.py                    # into build/figures/
    python docs/figures/paper_hardware.py --out docs/figures # refresh the docs' figures

Runs configs/paper-hardware-sim.yaml's wall hit with the PC off and on, draws the whole
run with `hapticd plot` (paper-hw-wall-hit.png) and a 20 ms close-up in contact
(paper-hw-closeup.png), and prints the figures the README quotes: the frequency and
amplitude of the oscillation in contact, how saturated the current is, and E's drift and
chatter. The same for two other readings of what the paper does not give (``VARIANTS``).
The figures go to ``--out`` (default ``build/figures``, untracked), so running it never
rewrites the tracked copies in docs/figures unless asked to.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hapticd.config import load_config  # noqa: E402
from hapticd.control.flags import CURRENT_SATURATED  # noqa: E402
from hapticd.logs.plot import plot_logs  # noqa: E402
from hapticd.logs.reader import read_log  # noqa: E402
from hapticd.runs.offline import run_wall_hit  # noqa: E402

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent.parent / "configs" / "paper-hardware-sim.yaml"
VARIANTS = {
    "paper-hardware-sim.yaml": [],
    "30 Hz read as a force-path lag (amp_bandwidth 30 Hz, B 1 N·s/m)":
        ["driver.amp_bandwidth=30", "driver.damping=1.0"],
    "gains read as mm units (α 13 m/s², λ 1.58 m^½/s)":
        ["estimator.alpha=13", "estimator.lambda=1.58"],
}
WINDOW = (0.4, 1.0)  # s: in contact, well after the first hit
ZOOM = (0.500, 0.520)


def measure(log) -> dict[str, float]:
    """Oscillation in contact (x about its mean: frequency from its crossings of the mean,
    with half a count of hysteresis), saturation, E's drift and chatter about it."""
    t = np.asarray(log["t"])
    m = (t >= WINDOW[0]) & (t < WINDOW[1])
    x, E = np.asarray(log["x"])[m], np.asarray(log["E"])[m]
    flags, tt = np.asarray(log["flags"])[m], t[m]
    osc = x - x.mean()
    half_count = 0.5 / float(log.metadata["hapticd.config"]["device.counts_per_m"])
    hi, lo = osc > half_count, osc < -half_count
    state = hi[hi | lo]
    rising = int(np.count_nonzero(state[1:] & ~state[:-1]))
    slope, icpt = np.polyfit(tt, E, 1)
    return {"f_osc_Hz": rising / (WINDOW[1] - WINDOW[0]),
            "osc_rms_um": float(np.std(osc) * 1e6),
            "x_p2p_um": float(np.ptp(x) * 1e6),
            "saturated": float(np.mean(flags & CURRENT_SATURATED != 0)),
            "E_drift_W": float(slope),
            "E_chatter_mJ": float(np.std(E - (slope * tt + icpt)) * 1e3)}


def closeup(logs, path: Path) -> None:
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for log, colour in zip(logs, ("tab:blue", "tab:orange")):
        t = np.asarray(log["t"])
        m = (t >= ZOOM[0]) & (t < ZOOM[1])
        label = "PC on" if log.pc else "PC off"
        x = np.asarray(log["x"])[m]
        ax[0].step(t[m] * 1e3, (x - x.mean()) * 1e6, where="post", color=colour, label=label)
        ax[1].plot(t[m] * 1e3, np.asarray(log["E"])[m] * 1e3, color=colour, label=label)
        ax[2].step(t[m] * 1e3, np.asarray(log["current"])[m], where="post", color=colour,
                   label=label, lw=0.8)
    ax[0].set_ylabel("x − mean (µm)")
    ax[1].set_ylabel("ΔP-PC energy E (mJ)")
    ax[2].set_ylabel("current (A)")
    ax[2].set_xlabel("time (ms)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    ax[0].set_title("paper-hardware-sim: 20 ms in contact (cf. the call-out of the paper's "
                    "Fig. 6)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("build/figures"), metavar="DIR",
                        help="directory for the PNGs (default: build/figures, untracked; "
                             "docs/figures to refresh the documentation's copies)")
    out = parser.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, sets) in enumerate(VARIANTS.items()):
            cfg = load_config(CONFIG, sets)
            logs = [read_log(run_wall_hit(cfg, pc, tmp, stamp=f"v{k}").log_path)
                    for pc in (False, True)]
            print(f"{name}:")
            for log in logs:
                f = measure(log)
                print(f"  PC {'on ' if log.pc else 'off'}: oscillation {f['f_osc_Hz']:.0f} Hz, "
                      f"{f['osc_rms_um']:.2f} µm rms, x span {f['x_p2p_um']:.0f} µm; current "
                      f"saturated {f['saturated'] * 100:.0f} % of ticks; E drifts "
                      f"{f['E_drift_W']:.3g} W, chatters {f['E_chatter_mJ']:.3g} mJ rms")
            if not sets:
                plot_logs(logs, out / "paper-hw-wall-hit.png",
                          "paper-hardware-sim: wall hit, PC off and on (cf. Figs. 6-7)")
                closeup(logs, out / "paper-hw-closeup.png")
            elif "driver.amp_bandwidth=30" in sets:
                plot_logs(logs, out / "paper-hw-lag30-wall-hit.png",
                          "paper-hardware-sim, 30 Hz as a force-path lag: PC off and on")
    print(f"wrote figures in {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
