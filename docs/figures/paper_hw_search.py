"""The paper's Figs. 6-7 at the device model's nearest point, and what makes its oscillation.

    python docs/figures/paper_hw_search.py --out build/figures    # from the repository root

Runs configs/paper-hardware-sim.yaml's wall hit at the search's nearest point (``NEAREST``:
δv 5 m/s, from docs/method/paper-hardware.md) with the PC off and on, and draws them as
the paper's figures are drawn: the handle's position against time with a call-out in
contact (paper-hw-fig6.png) and the energy E in the ΔP-PC block against time
(paper-hw-fig7.png). It prints each run's figures and the paper criterion's verdict
(hapticd/sweep/classify.py), then the mechanism checks of docs/method/paper-hardware.md:
the PC-off oscillation with the wall stiffer and softer, without the wall's damper, with
the FDM estimator, Levant's chatter on the still handle, and E's drift against the wall
damper's B_e·<v_m²> on that chatter. Writes only into --out (the docs' copies are the
ones committed).
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hapticd.config import load_config  # noqa: E402
from hapticd.logs.reader import read_log  # noqa: E402
from hapticd.runs.offline import run_wall_hit  # noqa: E402
from hapticd.sweep.classify import paper_figure  # noqa: E402

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent.parent / "configs" / "paper-hardware-sim.yaml"
NEAREST = ["passivity.dv=5"]  # the search's nearest point (PC off is the config's own)
CALLOUT = (0.600, 0.612)  # s: 12 ms in contact, the call-out
CONTACT = (0.4, 1.0)  # s: in contact, well after the hit


def run(tmp: str, pc: bool, sets: list[str], stamp: str):
    cfg = load_config(CONFIG, NEAREST + sets)
    report = run_wall_hit(cfg, pc, tmp, stamp=stamp)
    return cfg, report, read_log(report.log_path)


def describe(report, pc: bool) -> str:
    m = report.metrics
    ok, why = paper_figure(m, report.fault, pc)
    osc = "none" if m.sustained_hz is None else (
        f"{m.sustained_hz:.0f} Hz, ±{m.sustained_counts:.2g} counts, "
        f"{100 * m.sustained_share:.0f} % of contact")
    drift = "—" if m.E_drift is None else f"{m.E_drift:.3g} W"
    return (f"PC {'on ' if pc else 'off'}: sustained oscillation {osc}; bounces "
            f"{m.contact_exits}; E final {m.E_final:.3g} J, drift {drift}; paper: "
            f"{'yes' if ok else 'no'} ({why})")


def fig6(logs, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    inset = ax.inset_axes([0.45, 0.12, 0.5, 0.45])
    for log, colour in zip(logs, ("tab:blue", "tab:orange")):
        t, x = np.asarray(log["t"]), np.asarray(log["x"]) * 1e3
        label = "ΔP-PC on" if log.pc else "ΔP-PC off"
        ax.plot(t, x, color=colour, label=label, lw=1)
        m = (t >= CALLOUT[0]) & (t < CALLOUT[1])
        inset.step((t[m] - CALLOUT[0]) * 1e3, x[m] * 1e3, where="post", color=colour, lw=1)
    inset.set_xlabel("ms from 0.6 s", fontsize=8)
    inset.set_ylabel("x (µm)", fontsize=8)
    inset.tick_params(labelsize=7)
    inset.set_title("call-out: 12 ms in contact", fontsize=8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("handle position x (mm)")
    ax.set_title("paper-hardware-sim, δv 5 m/s: handle position, ΔP-PC off and on "
                 "(cf. Fig. 6)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig7(logs, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 4))
    for log, colour in zip(logs, ("tab:blue", "tab:orange")):
        ax.plot(np.asarray(log["t"]), np.asarray(log["E"]), color=colour, lw=1,
                label="ΔP-PC on" if log.pc else "ΔP-PC off")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("energy E in the ΔP-PC block (J)")
    ax.set_title("paper-hardware-sim, δv 5 m/s: E, ΔP-PC off and on (cf. Fig. 7)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def mechanism(tmp: str) -> None:
    """What the PC-off oscillation is: checks printed one per line."""
    cfg, base, log = run(tmp, False, [], "m0")
    k_e, b_e = cfg.wall.stiffness, cfg.wall.damping
    print("mechanism, PC off:")
    for label, sets in ((f"K_e {k_e / 2:g} N/m (half)", [f"wall.stiffness={k_e / 2}"]),
                        (f"K_e {k_e * 2:g} N/m (double)", [f"wall.stiffness={k_e * 2}"]),
                        ("B_e 0 (no wall damper)", ["wall.damping=0"]),
                        ("FDM estimator", ["estimator.kind=fdm"])):
        m = run(tmp, False, sets, f"m{len(label)}")[1].metrics
        osc = "none" if m.sustained_hz is None else f"{m.sustained_hz:.0f} Hz"
        print(f"  {label}: sustained oscillation {osc}")
    t = np.asarray(log["t"])
    c = (t >= CONTACT[0]) & (t < CONTACT[1])
    v_e, v_m = np.asarray(log["v_e"])[c], np.asarray(log["v_m"])[c]
    alpha_T = cfg.estimator.alpha * cfg.period
    print(f"  Levant's v_e in contact: {np.std(v_e):.3g} m/s rms, peak {np.max(np.abs(v_e)):.3g}"
          f" m/s (α·T = {alpha_T:.3g} m/s) while x moves by ±1 count")
    print(f"  wall-mode frequency sqrt(K_e/M)/2π = "
          f"{np.sqrt(k_e / cfg.driver.params.mass) / (2 * np.pi):.0f} Hz")
    for pc in (False, True):
        _, rep, lg = run(tmp, pc, [], f"e{pc}")
        vm = np.asarray(lg["v_m"])[c]
        print(f"  PC {'on ' if pc else 'off'}: E drift {rep.metrics.E_drift:.3g} W; "
              f"-B_e·<v_m²> = {-b_e * float(np.mean(vm ** 2)):.3g} W")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="directory for the figures")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for pc in (False, True):
            _, report, log = run(tmp, pc, [], "fig")
            print(describe(report, pc))
            logs.append(log)
        fig6(logs, args.out / "paper-hw-fig6.png")
        fig7(logs, args.out / "paper-hw-fig7.png")
        mechanism(tmp)
    print(f"wrote paper-hw-fig6.png, paper-hw-fig7.png in {args.out}")


if __name__ == "__main__":
    main()
