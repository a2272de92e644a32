"""``hapticd tune``: the search over candidates on a device model, its overlay, its
constraints, and, for three sim devices no other test uses, the way from bring-up to
tuned gains measured on the true device (small grids here; benchmarks/bench_tune.py has
the default search's figures)."""

from __future__ import annotations

import json

import pytest
import yaml
from sim_devices import CONTROL, DEVICES, held_device, true_device

from hapticd.config import bundled_config, config_from_dict, load_config
from hapticd.runs.bringup import BringupOptions, run_bringup
from hapticd.sweep.candidates import Candidate, lattice, neighbours, own_candidate
from hapticd.sweep.search import FDM, HIT_DURATION, MAX_RMS_FD, Evaluator, Plane, \
    SearchOptions, allowed, bench_rms, \
    default_planes, hit_config, measure, search

SMALL = {"kinds": ("levant", "hgo", "fdm_lowpass"), "alphas": (30.0, 300.0, 3000.0),
         "ratios": (0.8,), "epsilons": (5e-4, 2e-3), "cutoffs": (100.0, 400.0),
         "dvs": (0.1,), "variants": ("paper", "ve")}


def test_the_lattice_holds_the_configs_own_gains_first_and_each_candidate_once():
    cfg = load_config()
    cands = lattice(cfg, SMALL)
    assert cands[0] == own_candidate(cfg) == Candidate("levant", (("alpha", 12.0),
                                                                  ("lambda", 5.0)), 0.1,
                                                       "paper")
    assert len(cands) == len(set(cands)) == 1 + (3 + 2 + 2) * 2
    with pytest.raises(ValueError, match="epsilon"):
        lattice(cfg, {**SMALL, "epsilons": (5.0,)})  # ε is at most 1 s
    hgo = next(c for c in cands if c.kind == "hgo")
    near = neighbours(hgo)  # ε and δv, each times and over √2
    assert len(near) == 4 and all(n.kind == "hgo" and n.variant == hgo.variant for n in near)


def _options(cfg, **kw):
    rough, fine, line = default_planes(cfg, ("in_contact",), (500.0, 12000.0, 8),
                                       (0.0, 6.0, 4), (4, 3), line=12)
    kw = {"lattice": SMALL, "refine": 1, "top": 2, **kw}
    return SearchOptions(coarse=rough, fine=fine, k_line=line, **kw)


DEVICE_A = {"device": {"name": "tune-a", "counts_per_m": 1.0e5},
            "driver": {"kind": "sim", "mass": 0.15, "damping": 1.0, "coulomb": 0.02,
                       "delay": 1},
            "loop": {"rate_hz": 2000.0}, "wall": {"stiffness": 3000.0, "damping": 3.0},
            "protocol": {"kind": "in_contact", "duration": 0.4}}


def test_the_winner_is_at_least_the_configs_own_and_ranks_first():
    cfg = config_from_dict(DEVICE_A)
    r = search(cfg, _options(cfg))
    assert r.own in r.ranking and r.winner.area >= r.own.area
    assert [s.key for s in r.ranking] == sorted(s.key for s in r.ranking)
    assert r.points["coarse"] == len(lattice(cfg, SMALL)) * 12
    assert r.winner.k_max is not None
    # the ranking's wall hit at the config's wall (3 kN/m, 3 N·s/m): a light handle
    # bounces for ~0.5 s, longer than the in-contact test's 0.4 s runs; it runs 2 s
    assert r.options.hit_duration == HIT_DURATION == 2.0
    for s in r.ranking:
        assert s.settling is not None and 0.0 < s.settling < 2.0, (s.candidate, s.settle_why)
        assert s.settle_why == "settled"


def test_the_rankings_wall_hit_settles_a_handle_that_friction_holds_off_x_eq():
    # 0.12 N of stiction holds the heavy handle up to 40 µm off x_eq at 3 kN/m, beyond
    # the 20 µm band: the wall hit's band is widened by F_s/K_e, so it settles
    cfg = config_from_dict(true_device("heavy"), "heavy", CONTROL)
    hit = hit_config(cfg)
    assert hit.protocol.duration == 2.0 and hit.protocol.kind == cfg.protocol.kind
    assert hit.protocol.settle_band == pytest.approx(2e-5 + 0.12 / 3000.0)
    own, = measure(cfg, [own_candidate(cfg)], _options(cfg))
    assert own.settling is not None and 0.0 < own.settling < 2.0, own.settle_why


def test_candidates_run_with_the_pc_on_as_their_overlay_says_even_if_the_config_has_it_off():
    off = config_from_dict({**DEVICE_A, "passivity": {"enabled": False}})
    ks, bs = (3000.0,), (3.0,)
    ev = Evaluator(off, SearchOptions(Plane(ks, bs), Plane(ks, bs), ks))
    row, = ev.rows([own_candidate(off)], ("wall_hit",), ks, bs)[0].values()
    assert row["passivity.enabled"] is True
    assert own_candidate(off).overlay()["passivity"]["enabled"] is True


def test_constraints_rule_candidates_out():
    cfg = config_from_dict(DEVICE_A)
    r = search(cfg, _options(cfg, require_k=1.0e6, max_rms=1e-9))
    assert all(s.excluded for s in r.ranking)  # nothing renders 1e6 N/m here
    assert "RMS velocity error" in r.ranking[0].excluded or "not stable" in r.ranking[0].excluded


CHATTER = {"kinds": ("levant", "fdm"), "alphas": (10000.0,), "ratios": (1.6,),
           "dvs": (0.1,), "variants": ("ve",)}


def test_by_default_an_estimator_that_chatters_is_left_out_but_the_configs_own_is_not():
    """Levant with α 10⁴ at 2 kHz on 10 µm counts errs by metres per second (its output
    chatters at α·T): the in-contact map does not see it, the default bound (10× finite
    differences' error on the bench's signals) does. The config's own gains stay in, even
    when a bound would rule them out; with no bound, nothing is left out."""
    cfg = config_from_dict({**DEVICE_A, "estimator": {"kind": "levant", "alpha": 3000.0,
                                                      "lambda": 87.6}})
    r = search(cfg, _options(cfg, lattice=CHATTER, refine=0, top=3))
    assert SearchOptions(Plane((1.0,), (0.0,)), Plane((1.0,), (0.0,)), (1.0,)).max_rms_fd \
        == MAX_RMS_FD == 10.0
    fd = bench_rms(cfg, [FDM])[("fdm", ())]
    by = {s.candidate.label: s for s in r.ranking}
    chatter = next(s for label, s in by.items() if "α 1e+04" in label)
    assert chatter.rms > 100 * fd and "finite differences'" in chatter.excluded
    assert r.own.rms > 10 * fd and not r.own.excluded  # exempt: the config's own
    assert not by[next(k for k in by if k.startswith("fdm"))].excluded
    assert allowed(cfg, lattice(cfg, CHATTER), r.options) == \
        [c for c in lattice(cfg, CHATTER) if c != chatter.candidate]
    free = search(cfg, _options(cfg, lattice=CHATTER, refine=0, top=3, max_rms_fd=None))
    assert not any(s.excluded for s in free.ranking)


@pytest.mark.parametrize("bad", ["0", "-1", "0x", "abc", "nanx", "inf"])
def test_a_bad_rms_bound_is_one_line_and_nothing_runs(cli, tmp_path, bad):
    p = cli("tune", "--max-rms-error", bad, "--out", str(tmp_path / "t"), cwd=tmp_path)
    assert p.returncode == 2 and f"--max-rms-error {bad}: expected" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "t").exists()


def test_the_cli_writes_an_overlay_that_set_takes(cli, tmp_path):
    model = tmp_path / "model.yaml"
    model.write_text(yaml.safe_dump(DEVICE_A), encoding="utf-8")
    p = cli("tune", str(model), "--kinds", "levant,hgo", "--alphas", "30,3000", "--ratios",
            "0.8", "--epsilons", "5e-4", "--dvs", "0.1", "--variants", "paper",
            "--stiffness", "500:12000:6", "--damping", "0:6:3", "--coarse", "3,2",
            "--top", "2", "--refine", "1", "--out", str(tmp_path / "t"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "Z-width area" in p.stdout and "K_max at B_e" in p.stdout
    assert "the config's own" in p.stdout
    assert " ms " in p.stdout  # the wall hit's settling time, not "—"
    ranking = json.loads((tmp_path / "t" / "ranking.json").read_text())
    winner = ranking["ranking"][0]["overlay"]
    assert all((r["settling_time"] is None) == (r["wall_hit"] != "settled")
               for r in ranking["ranking"])
    assert (tmp_path / "t" / "tune.png").stat().st_size > 1000
    tuned = cli("config", str(model), "--set", str(tmp_path / "t" / "tuned.yaml"),
                cwd=tmp_path)
    assert tuned.returncode == 0, tuned.stderr
    shown = yaml.safe_load(tuned.stdout)
    assert shown["estimator"]["kind"] == winner["estimator"]["kind"]
    assert shown["passivity"]["dv"] == winner["passivity"]["dv"]


def test_tune_refuses_what_it_cannot_search(cli, tmp_path):
    p = cli("tune", "can-sim", cwd=tmp_path)
    assert p.returncode == 2 and "driver.kind" in p.stderr
    p = cli("tune", "--epsilons", "5", "--kinds", "hgo", "--stiffness", "1000:2000:2",
            "--damping", "0:1:2", cwd=tmp_path)
    assert p.returncode == 2 and "epsilon" in p.stderr and "nothing was run" in p.stderr


@pytest.mark.parametrize("name", sorted(DEVICES))
def test_from_bringup_to_tuned_gains_on_the_true_device(name, tmp_path):
    r = run_bringup(config_from_dict(held_device(name)),
                    BringupOptions(encoder_time=2.5, chirp_time=5.0), tmp_path,
                    model_path=tmp_path / "model.yaml")
    assert r.ok, [f.text() for f in r.findings]
    model = load_config(tmp_path / "model.yaml", CONTROL)
    truth = config_from_dict(true_device(name), f"true {name}", CONTROL)
    options = _options(model)
    tuned = search(model, options)
    winner = tuned.winner
    cands = lattice(truth, SMALL)  # the same candidate set, every one on the true device
    on_truth = {s.candidate: s for s in measure(truth, cands + [winner.candidate], options)}
    best = max(s.area for c, s in on_truth.items() if c in cands)
    paper = on_truth[own_candidate(truth)].area
    got = on_truth[winner.candidate]
    assert got.area >= paper, (winner.candidate.label, got.area, paper)
    assert got.area >= 0.9 * best, (winner.candidate.label, got.area, best)
    step = options.k_line[1] - options.k_line[0]
    assert winner.k_max is not None and got.k_max is not None
    assert abs(winner.k_max - got.k_max) <= 2 * step + 1e-9


def test_on_a_dask_cluster_the_search_ranks_as_it_does_locally():
    distributed = pytest.importorskip("dask.distributed")
    cfg = config_from_dict(DEVICE_A)
    small = {**SMALL, "kinds": ("levant",), "alphas": (30.0,), "variants": ("paper",)}
    local = search(cfg, _options(cfg, workers=1, lattice=small))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = search(cfg, _options(cfg, scheduler=client, lattice=small))
    assert [(s.candidate, s.area, s.k_max) for s in remote.ranking] == \
        [(s.candidate, s.area, s.k_max) for s in local.ranking]


def test_new_device_s_kick_is_what_moves_its_handle_in_the_in_contact_test(tmp_path):
    """configs/new-device.yaml's protocol.kick (10 mN·s) is not the default's for a
    reason: the default 1 mN·s kick leaves its heavy, rubbing handle within a count of
    x_eq, and the in-contact test (tune's) then measures nothing."""
    from hapticd.runs.offline import run_wall_hit

    cfg = load_config(bundled_config("new-device"), ["protocol.kind=in_contact"])
    count = 1.0 / cfg.device.counts_per_m
    assert cfg.protocol.kick == 0.01
    kicked = run_wall_hit(cfg, True, tmp_path, stamp="kick").metrics
    assert kicked.amplitude_first > 10 * count  # the handle moved through its friction
    default = load_config(bundled_config("new-device"), ["protocol.kind=in_contact", "protocol.kick=0.001"])
    assert run_wall_hit(default, True, tmp_path, stamp="default").metrics.amplitude_first \
        < count
