"""Why the paper's ΔP-PC (eq. 8-13, ``passivity.variant: paper``) does not keep the active
scene passive under the sim driver's hand, where the ``ve`` variant does
(tests/test_scene.py): not a bug in what reaches the PC, not tiny forces, not δv's clip,
but the PC's own period-two mode (docs/tutorials/scenes/index.md, *Passivity*)."""

import numpy as np

from hapticd.config import load_config
from hapticd.control.flags import VC_SATURATED
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit
from test_scene import ACTIVE, E_BOUND, HAND

T = 1e-4


def _session(tmp_path, sets, pc=True):
    report = run_wall_hit(load_config(None, [*HAND, *sets]), pc, tmp_path,
                          stamp=str(abs(hash((tuple(sets), pc)))))
    assert report.fault is None
    log = read_log(report.log_path)
    return {n: np.asarray(log[n]) for n in ("x", "v_e", "v_m", "f_e", "E", "flags")}


def _alternating(v: np.ndarray) -> float:
    """RMS (m/s) of the half-sample-rate component: the period-two mode's size."""
    return float(np.sqrt(np.mean((np.diff(v) / 2.0) ** 2)))


def test_the_papers_pc_loses_energy_to_its_own_period_two_mode(tmp_path):
    paper = _session(tmp_path, [*ACTIVE, "passivity.variant=paper"])
    off = _session(tmp_path, [*ACTIVE, "passivity.variant=paper"], pc=False)
    ve = _session(tmp_path, [*ACTIVE, "passivity.variant=ve"])
    # PC on, the paper's eq. 10: E ends far below the PC-off session's (-24 against -3 mJ)
    assert paper["E"].min() < 3 * off["E"].min() < -3e-3
    assert ve["E"].min() >= -E_BOUND
    # no bug in what reaches the PC: the logged E is eq. 8-9 on the logged x, f_e, v_m
    # (f_c = f_e, eq. 11), summed in order as the observer does, bit for bit
    x, f, v_m = paper["x"].tolist(), paper["f_e"].tolist(), paper["v_m"].tolist()
    E, x_prev, f_prev, vm_prev, again = 0.0, 0.0, 0.0, 0.0, []
    for xk, fk, vk in zip(x, f, v_m):
        E += (xk - x_prev) * f_prev - T * f_prev * vm_prev  # eq. 8, 9
        again.append(E)
        x_prev, f_prev, vm_prev = xk, fk, vk
    assert np.array_equal(np.array(again), paper["E"])
    dE = np.diff(paper["E"], prepend=0.0)  # dE(k): the sample held at f_e(k-1)
    f_before = np.concatenate(([0.0], paper["f_e"][:-1]))
    saturated = np.concatenate(([False], (paper["flags"][:-1] & VC_SATURATED) != 0))
    # not δv: most of the loss is on samples whose correction was not clipped
    assert dE[~saturated].sum() < 0.8 * dE.sum() < 0.0
    # not a tiny f_e (v_c = ΔP / f_e): the loss is where |f_e| >= 1 N, in the wall
    assert dE[np.abs(f_before) >= 1.0].sum() < 0.9 * dE.sum()
    # the mode: v_m alternates at half the sample rate, 20x what v_e (and ve's v_m) does
    assert _alternating(paper["v_m"]) > 0.03 > 10 * _alternating(ve["v_m"])
    assert _alternating(paper["v_e"]) < 0.005


def test_the_paper_pc_is_not_kept_passive_by_a_smaller_dv_nor_is_it_the_scene(tmp_path):
    """δv bounds the mode but clips the correction as much: E still drains, by about
    what the PC off lets go; and the scene's first wall alone (no texture, no detents)
    drains as well with the paper's PC, where with the PC off it is nearly passive."""
    small = _session(tmp_path, [*ACTIVE, "passivity.variant=paper", "passivity.dv=0.01"])
    assert small["E"].min() < -5 * E_BOUND
    wall = [*ACTIVE[:2]]  # scene.1: the 20000 N/m wall
    alone_on = _session(tmp_path, [*wall, "passivity.variant=paper"])
    alone_off = _session(tmp_path, [*wall, "passivity.variant=paper"], pc=False)
    assert alone_off["E"].min() > -E_BOUND and alone_on["E"].min() < -25 * E_BOUND
