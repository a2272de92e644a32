"""hapticd zwidth: the sweep's figures are hapticd run's, bit for bit; the in-contact map
agrees with the exact eigenvalue boundary; Dask gives the local map; long maps survive
Ctrl-C and reruns."""

from __future__ import annotations

import csv
import json
import math
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hapticd.config import load_config
from hapticd.drivers.sim import zoh_coefficients
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit
from hapticd.sweep.engine import numba_available
from hapticd.sweep.grid import Grid, parse_axis
from hapticd.sweep.runner import run_chunk, run_points

from conftest import HAPTICD, run_cli
from sweep_checks import check_row_is_its_run, same

needs_numba = pytest.mark.skipif(not numba_available(), reason="needs hapticd[fast] (numba)")

# Every kind of axis the issue names, a few values each.
# (Every estimator kind and PC variant too: they plug into the compiled loop as they are.)
WIDE = ("wall.stiffness=2000:60000:30", "wall.damping=0:20:21",
        "estimator.kind=levant,fdm,implicit,fdm_lowpass,hgo", "passivity.variant=paper,ve",
        "passivity.enabled=false,true", "passivity.dv=0.02,0.1,0.5",
        "protocol.kind=wall_hit,in_contact", "loop.rate_hz=5000,10000",
        "device.counts_per_m=1e5,1e6", "protocol.force=1,2", "estimator.alpha=8,12",
        "estimator.lambda=3,5")


def _grid(axes, sets=()):
    base = load_config(None, list(sets))
    return base, Grid(base, None, tuple(sets), [parse_axis(a) for a in axes],
                      max_points=None)  # sampled, not run whole


# No spring: the push drives the handle through the wall into the velocity limit.
RUNAWAY = ("wall.stiffness=0", "wall.damping=0,1", "estimator.kind=levant,fdm",
           "protocol.duration=0.6")


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=needs_numba), False])
def test_sweep_figures_are_hapticd_runs_bit_for_bit(compiled, tmp_path):
    faults = stable = total = 0
    for axes, n in ((WIDE, 30 if compiled else 5), (RUNAWAY, 4 if compiled else 1)):
        f, s, t = _check_random_points(axes, n, compiled, tmp_path)
        faults, stable, total = faults + f, stable + s, total + t
    if compiled:  # the sample covers both ends of the map, and faults
        assert faults and stable and stable < total


def _check_random_points(axes, n, compiled, tmp_path):
    base, grid = _grid(axes, ["protocol.duration=0.3"])
    points = random.Random(11).sample(list(grid.points()), n)
    rows = run_chunk(base, grid.keys, points, compiled=compiled)
    faults = stable = 0
    for (index, values), row in zip(points, rows):
        report, ok = check_row_is_its_run(base, grid, values, row, tmp_path)
        if report.fault:
            assert report.fault.startswith("SafetyFault: ")
        faults += bool(report.fault)
        stable += ok
    return faults, stable, len(points)


@needs_numba
def test_printed_line_reruns_the_point_with_the_same_figures(tmp_path):
    axes = ("wall.stiffness=5000:30000:6", "wall.damping=0.5:4:3", "estimator.kind=levant,fdm",
            "passivity.enabled=false,true")
    out = tmp_path / "map"
    p = run_cli("zwidth", "--out", str(out), "--no-figure", "--duration", "0.2",
                *[f"--axis={a}" for a in axes])
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader(open(out / "points.csv")))
    assert len(rows) == 6 * 3 * 2 * 2
    for pick in (7, 50):
        line = run_cli("zwidth", "--out", str(out), "--duration", "0.2",
                       *[f"--axis={a}" for a in axes], "--rerun", str(pick)).stdout.split()
        assert line[:2] == ["hapticd", "run"]
        p = run_cli(*line[1:], "--out", str(tmp_path / f"run{pick}"))
        assert p.returncode in (0, 1), p.stderr
        log = read_log(next((tmp_path / f"run{pick}").glob("*.mcap")))
        summary = log.metadata["hapticd.summary"]
        row = next(r for r in rows if int(r["point"]) == pick)
        for name in ("E_final", "E_min", "E_drift", "peak_wall_force", "contact_exits",
                     "settling_time", "first_contact", "envelope_growth"):
            assert row[name] == summary[name], (line, name)


@needs_numba
@pytest.mark.parametrize("inject", ["read_error", "encoder_jump"])
def test_a_point_stopped_off_the_compiled_path_is_run_on_the_python_objects(inject, tmp_path):
    """A driver fault (the sim's injected read error) is a path numba does not compile:
    the point is run again uncompiled, so its fault and figures are still hapticd run's;
    a safety limit (an injected encoder jump) is explained from the compiled run."""
    from hapticd.sweep.engine import run_point

    cfg = load_config(None, [f"driver.inject={inject}", "driver.inject_at=0.05",
                             "protocol.duration=0.1"])
    got = run_point(cfg, True, compiled=True)
    report = run_wall_hit(cfg, True, tmp_path)
    assert report.fault and got.fault == report.fault, (got.fault, report.fault)
    assert got.ticks == report.ticks and got.metrics == report.metrics
    if inject == "read_error":
        assert got.fault_reason == "driver" and got.fault.startswith("DriverFault: ")
    else:  # the jump trips a safety limit (the velocity check, first)
        assert got.fault.startswith("SafetyFault: ") and got.fault_reason != "driver"


# A device model's effects run compiled: tests/test_zwidth_model.py.


def _exact_boundary(b_e: float, mass: float, damping: float, period: float) -> float:
    """Largest K_e with every eigenvalue of the sampled in-contact loop inside the unit
    circle: ZOH of M ẍ + B ẋ = F, F(k) = -K_e e(k) - B_e (e(k) - e(k-1))/T, state
    (e(k), v(k), e(k-1)); bisection on K_e."""
    a_vv, c_xv, c_xF, c_vF = zoh_coefficients(mass, damping, period)

    def stable(k: float) -> bool:
        g = k + b_e / period
        a = np.array([[1 - c_xF * g, c_xv, c_xF * b_e / period],
                      [-c_vF * g, a_vv, c_vF * b_e / period],
                      [1.0, 0.0, 0.0]])
        return max(abs(np.linalg.eigvals(a))) < 1.0

    lo, hi = 1.0, 1e7
    assert stable(lo) and not stable(hi)
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


@needs_numba
def test_a_record_puts_back_what_the_compiled_run_changed():
    """from_record is to_record's inverse, nested boxes and float tuples included: the
    meter's state after a compiled run comes back to the Python meter for its figures."""
    from hapticd.plan import meter_for
    from hapticd.sweep.engine import build
    from hapticd.sweep.jit import from_record, to_record

    def bump(rec):  # every number changed, in the record alone
        for name in rec.dtype.names:
            if rec.dtype[name].names is not None:
                bump(rec[name])
            else:
                rec[name] = (not rec[name]) if rec.dtype[name] == np.bool_ else rec[name] + 3

    cfg = load_config()
    objs = [*build(cfg, True), meter_for(cfg)]
    for obj in objs:
        rec = to_record(obj)[0]
        before = {k: (type(v), v) for k, v in vars(obj).items() if not callable(v)}
        bump(rec)
        from_record(obj, rec)
        for k, (kind, v) in before.items():
            now = getattr(obj, k)
            assert type(now) is kind, k
            if kind in (int, float):
                assert now == v + 3, k
            elif kind is bool:
                assert now is (not v), k
            elif kind is tuple and v and type(v[0]) is float:
                assert now == tuple(e + 3 for e in v), k
    assert objs[1].pc.E == 3.0  # a nested box (the controller's PC)


def test_exact_boundary_at_zero_damping_is_2B_over_T():
    m, b, t = 0.1, 0.5, 1e-4
    k = _exact_boundary(0.0, m, b, t)
    assert k == pytest.approx(2 * b / t, rel=2e-3)


@needs_numba
def test_in_contact_map_agrees_with_the_eigenvalue_boundary():
    """FDM, PC off, no quantisation (1e12 counts/m): the loop in contact is linear, and
    the map's stable/unstable split must sit within one grid step of the exact one."""
    sets = ["estimator.kind=fdm", "passivity.enabled=false", "protocol.kind=in_contact",
            "device.counts_per_m=1e12", "protocol.duration=1"]
    k_axis, b_axis = "wall.stiffness=2000:80000:40", "wall.damping=0:3:7"
    base, grid = _grid((k_axis, b_axis), sets)
    ks = grid.axes[0].values
    dk = ks[1] - ks[0]
    rows = run_chunk(base, grid.keys, list(grid.points()))
    p = base.driver.params
    boundaries = {}
    for row in rows:
        k, b = row["wall.stiffness"], row["wall.damping"]
        if b not in boundaries:
            boundaries[b] = _exact_boundary(b, p.mass, p.damping, base.period)
        exact = boundaries[b]
        if abs(k - exact) > dk:
            assert row["stable"] == (k < exact), (k, b, exact, row["why"], row["envelope_growth"])
    # the boundary is inside the grid for every B_e, so the test tests something
    assert all(ks[0] < k < ks[-1] for k in boundaries.values()), boundaries


@needs_numba
def test_dask_local_cluster_gives_the_local_map():
    distributed = pytest.importorskip("dask.distributed")
    base, grid = _grid(("wall.stiffness=5000:40000:5", "wall.damping=0:10:3",
                        "estimator.kind=levant,fdm", "passivity.enabled=false,true"),
                       ["protocol.duration=0.2"])
    points = list(grid.points())
    local = sorted((r for rows in run_points(base, grid.keys, points, workers=1)
                    for r in rows), key=lambda r: r["point"])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        remote = sorted((r for rows in run_points(base, grid.keys, points, scheduler=client,
                                                 chunk=7) for r in rows),
                        key=lambda r: r["point"])
    assert len(remote) == len(local) == len(points)
    for a, b in zip(local, remote):
        assert a.keys() == b.keys()
        assert all(same(a[k], b[k]) for k in a), (a, b)


def _rows(path):
    return list(csv.DictReader(open(path)))


def test_ctrl_c_keeps_results_and_a_rerun_finishes_the_map(tmp_path):
    out = tmp_path / "map"
    # Points long enough (uncompiled, ~0.1 s each) that the signal lands mid-sweep even
    # when this test is slow to notice the third row on a loaded machine.
    args = ["zwidth", "--out", str(out), "--no-figure", "--engine", "python",
            "--workers", "1", "--chunk", "1", "--duration", "1",
            "--axis=wall.stiffness=5000:40000:8", "--axis=wall.damping=0:10:5"]
    proc = subprocess.Popen([str(HAPTICD), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if (out / "points.csv").exists() and len(_rows(out / "points.csv")) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "run the same command again to continue" in err
    kept = _rows(out / "points.csv")
    assert 3 <= len(kept) < 40
    assert json.loads((out / "sweep.json").read_text())["complete"] is False
    p = run_cli(*args)
    assert p.returncode == 0, p.stderr
    assert f"{len(kept)} already in" in p.stdout
    rows = _rows(out / "points.csv")
    assert sorted(int(r["point"]) for r in rows) == list(range(40))
    assert rows[:len(kept)] == kept  # the kept rows stay as they were
    p = run_cli(*args)  # nothing left to do
    assert "40 already in" in p.stdout and "this run: 0 in" in p.stdout
    assert len(_rows(out / "points.csv")) == 40
    data = json.loads((out / "sweep.json").read_text())
    assert data["complete"] is True and data["points"] == 40
    assert "in_contact" not in data["criteria"] and "wall_hit" in data["criteria"]


def test_a_different_sweep_into_the_same_directory_is_refused(tmp_path):
    out = tmp_path / "map"
    base = ["zwidth", "--out", str(out), "--no-figure", "--engine", "python", "--duration",
            "0.01", "--axis=wall.stiffness=5000:10000:2"]
    assert run_cli(*base).returncode == 0
    p = run_cli(*base, "--set", "wall.damping=3")
    assert p.returncode == 2 and "holds a different sweep" in p.stderr


@pytest.mark.parametrize("args, words", [
    (["--axis=wall.stiffnes=0:1:2"], "unknown key"),
    (["--axis=wall.stiffness=-5:10:3"], "wall.stiffness"),
    (["--axis=wall.stiffness"], "expected KEY=START:STOP:N"),
    (["--axis=estimator.kind=levant,kalman"], "estimator.kind"),
    (["--axis=driver.mass=0.1,0.2"], "the plant is the sweep's fixed part"),
    (["--protocol", "in_contact", "--axis=wall.stiffness=0:1000:3"], "in_contact"),
    (["--axis=protocol.kind=wall_hit,chirp"], "runs the wall_hit or in_contact protocol"),
])
def test_bad_axes_are_clear_errors_and_nothing_is_written(args, words, tmp_path):
    p = run_cli("zwidth", "--out", str(tmp_path / "map"), *args)
    assert p.returncode == 2
    assert words in p.stderr and "nothing was run" in p.stderr
    assert not (tmp_path / "map").exists()


@needs_numba
def test_map_figure_summary_and_json(tmp_path):
    out = tmp_path / "map"
    p = run_cli("zwidth", "--out", str(out), "--duration", "0.3",
                "--axis=wall.stiffness=2000:40000:5", "--axis=wall.damping=0:8:3",
                "--axis=estimator.kind=fdm", "--axis=passivity.enabled=false,true",
                "--axis=passivity.dv=0.05,0.2")
    assert p.returncode == 0, p.stderr
    assert "Z-width area" in p.stdout and "PC on, dv 0.05" in p.stdout
    assert (out / "zwidth.png").stat().st_size > 10_000
    data = json.loads((out / "sweep.json").read_text())
    assert data["hapticd"] and data["axes"] if "axes" in data else data["identity"]["axes"]
    assert len(data["summary"]) == 4
    assert sum(s["points"] for s in data["summary"]) == 5 * 3 * 2 * 2
    header = next(csv.reader(open(out / "points.csv")))
    assert header[:6] == ["point", "wall.stiffness", "wall.damping", "estimator.kind",
                          "passivity.enabled", "passivity.dv"]
    assert {"stable", "settling_time", "E_final", "E_drift", "oscillation_hz",
            "envelope_growth", "contact_exits"} <= set(header)


_CACHE_CHECK = """
import sys
from hapticd.config import load_config
from hapticd.runs.offline import run_wall_hit
from hapticd.sweep.engine import Engine
shapes = {"a": [], "b": ["protocol.kind=in_contact"], "c": ["estimator.kind=fdm"]}
engine = Engine(True)
for key in sys.argv[1]:
    cfg = load_config(None, ["protocol.duration=0.1"] + shapes[key])
    assert engine.run(cfg, False).metrics == run_wall_hit(cfg, False, sys.argv[2]).metrics, key
"""


@needs_numba
def test_loops_from_numbas_disk_cache_run_their_own_code(tmp_path):
    """Each shape of point (estimator, protocol) is its own compiled loop; loading some
    from numba's disk cache and compiling others in one process must not mix them up."""
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    for order in ("b", "ab", "cba"):
        # cwd: under -c the working directory comes first on sys.path, and a clone's
        # hapticd/ (no drivers/) would shadow the installed package
        p = subprocess.run([sys.executable, "-c", _CACHE_CHECK, order, str(tmp_path)],
                           capture_output=True, text=True, env={**__import__("os").environ,
                                                                **env}, timeout=300,
                           cwd=tmp_path)
        assert p.returncode == 0, (order, p.stderr[-2000:])


def test_in_contact_runs_alone_and_needs_a_spring(tmp_path):
    p = run_cli("run", "--pc", "off", "--out", str(tmp_path), "--set", "protocol.kind=in_contact")
    assert p.returncode == 0, p.stderr
    assert "in-contact test" in p.stdout and "envelope growth" in p.stdout
    assert "contact exits (bounces)      0" in p.stdout
    p = run_cli("run", "--out", str(tmp_path / "no"), "--set", "protocol.kind=in_contact",
                "--set", "wall.stiffness=0")
    assert p.returncode == 2 and "needs wall.stiffness > 0" in p.stderr
    assert not (tmp_path / "no").exists()


def test_in_contact_batch_is_n_push_calls():
    from hapticd.control.protocol import InContact

    proto = InContact(2.0, 1e4, 1e-3, 1e-3)
    ts = np.arange(40) * 5e-5
    assert proto.batch(ts).tolist() == [proto.push(t, 0.0, 0.0) for t in ts]
    assert proto.wall_position == -2.0 / 1e4 and proto.push(0.0, 0, 0) == 3.0
