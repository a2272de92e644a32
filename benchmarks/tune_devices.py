"""From bring-up to tuned gains on three sim devices, measured on the true device: the full
check behind tests/test_tune.py's small one (the same devices, the default search).

    python benchmarks/tune_devices.py [--devices light,heavy,laggy] [--lattice small|medium|full]

For each device of ``tests/sim_devices.py`` (mass, friction, encoder resolution, delay,
amplifier bandwidth and rate all differ), in this run:

1. ``bringup`` with the sim's hand model for step 1, which lets go after it;
2. the default ``tune`` search (coarse 8 × 5, refine 2, top 4, fine 21 × 12, a 40-point
   K_e line) on the fitted model, with the wall and protocol of
   ``tests/sim_devices.py``'s ``CONTROL``, over the lattice ``--lattice``: ``full`` (the
   default one, 331 candidates; the default here), ``medium`` (every kind, fewer gains:
   77) or ``small`` (the tests');
3. on the *true* device (the config that produced the log, the hand gone): the fine-plane
   area and K_max of the tuned gains, of the paper's gains (the config's own: levant
   α 12, λ 5, δv 0.1), and of every candidate of the lattice (the exhaustive sweep); the
   best is taken over the candidates tune's default RMS bound lets in on the true device
   (10× finite differences' error: the same candidate set), the best of all printed too.

Prints, per device: the fitted M, B, F_c, delay; the winner; areas on the true device
(tuned, paper, exhaustive best and which candidate); tuned/best; K_max predicted and true
and their difference in K_e-line steps; the points and seconds of each part. The bars of
the issue: tuned >= paper, tuned >= 90 % of best, |ΔK_max| <= 2 steps.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from sim_devices import CONTROL, DEVICES, held_device, true_device  # noqa: E402

from hapticd.config import config_from_dict, load_config  # noqa: E402
from hapticd.runs.bringup import BringupOptions, run_bringup  # noqa: E402
from hapticd.sweep.candidates import lattice, own_candidate  # noqa: E402
from hapticd.sweep.search import (SearchOptions, allowed, default_planes, measure,  # noqa: E402
                                  search)

LATTICES = {
    "small": {"kinds": ("levant", "hgo"), "alphas": (30.0, 300.0, 3000.0), "ratios": (0.8,),
              "dvs": (0.1,)},
    "medium": {"alphas": (10.0, 100.0, 1000.0), "ratios": (0.4, 1.6),
               "cutoffs": (100.0, 400.0, 1600.0), "epsilons": (2e-4, 1e-3, 5e-3),
               "dvs": (0.03, 0.3)},
    "full": None,
}


def check(name: str, out: Path, small: str) -> bool:
    raw = true_device(name)
    t0 = time.perf_counter()
    r = run_bringup(config_from_dict(held_device(name)), BringupOptions(), out,
                    model_path=out / f"{name}-model.yaml")
    t_bringup = time.perf_counter() - t0
    if not r.ok:
        print(f"{name}: bring-up refused: {[f.text() for f in r.findings]}")
        return False
    fit = r.identification
    model = load_config(r.model_path, CONTROL)
    truth = config_from_dict(raw, f"true {name}", CONTROL)
    protocols = ("in_contact",)
    coarse = (4, 3) if small == "small" else (8, 5)
    rough, fine, line = default_planes(model, protocols, None, None, coarse)
    spec = LATTICES[small]
    options = SearchOptions(coarse=rough, fine=fine, k_line=line, lattice=spec)
    t0 = time.perf_counter()
    tuned = search(model, options)
    t_tune = time.perf_counter() - t0
    winner = tuned.winner
    cands = lattice(truth, spec)
    t0 = time.perf_counter()
    on_truth = {s.candidate: s for s in measure(truth, list(dict.fromkeys(
        cands + [winner.candidate])), options)}
    t_truth = time.perf_counter() - t0
    # the same candidate set as tune's: those its RMS bound lets in (on the true device)
    searched = allowed(truth, cands, options)
    best = max((on_truth[c] for c in searched), key=lambda s: s.area)
    best_any = max((on_truth[c] for c in cands), key=lambda s: s.area)
    paper = on_truth[own_candidate(truth)]
    got = on_truth[winner.candidate]
    step = line[1] - line[0]
    dk = None if winner.k_max is None or got.k_max is None else \
        (winner.k_max - got.k_max) / step
    ok = got.area >= paper.area and got.area >= 0.9 * best.area and dk is not None \
        and abs(dk) <= 2.0
    print(f"{name}: fitted M {fit.mass:.4g} kg, B {fit.damping:.4g} N·s/m, F_c "
          f"{fit.coulomb:.3g} N, lag {fit.lag:.3g} samples (delay, amplifier Hz: "
          f"{fit.plant_lag()[0]}, {fit.plant_lag()[1]:.4g}); true: {raw['driver']}")
    print(f"  winner on the model: {winner.candidate.label} (area {winner.area:.4g}, K_max "
          f"{winner.k_max})")
    print(f"  on the true device: tuned {got.area:.4g}, paper's {paper.area:.4g}, "
          f"exhaustive best {best.area:.4g} ({best.candidate.label}) over the {len(searched)} "
          f"of {len(cands)} candidates the RMS bound lets in: tuned/best "
          f"{got.area / best.area:.3f}; over all {len(cands)}: {best_any.area:.4g} "
          f"({best_any.candidate.label})")
    print(f"  K_max predicted {winner.k_max}, true {got.k_max} N/m: "
          f"{'—' if dk is None else f'{dk:+.1f}'} steps of {step:g} N/m")
    print(f"  points: tune {sum(tuned.points.values())} ({tuned.points}), true device "
          f"{len(on_truth) * (len(fine) + len(line) + 1)}; seconds: bring-up "
          f"{t_bringup:.1f}, tune {t_tune:.1f}, true-device sweep {t_truth:.1f}")
    print(f"  bars (tuned >= paper, >= 90 % of best, |ΔK_max| <= 2 steps): "
          f"{'PASS' if ok else 'FAIL'}")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devices", default=",".join(DEVICES))
    ap.add_argument("--lattice", choices=tuple(LATTICES), default="full")
    args = ap.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # each device's lines as it ends, in a log
    with tempfile.TemporaryDirectory() as tmp:
        results = [check(n, Path(tmp), args.lattice) for n in args.devices.split(",")]
    print(f"{sum(results)} of {len(results)} devices pass")


if __name__ == "__main__":
    main()
