"""The sweep engine on the sim driver's device model: a map of a model with any effect on
(friction, amplifier bandwidth, delay, noise, a hand) runs compiled, with no point falling
back to Python, and each point's figures are ``hapticd run``'s bit for bit."""

from __future__ import annotations

import csv
import random

import pytest

from hapticd.config import load_config
from hapticd.sweep.engine import Engine, numba_available, uncompilable
from hapticd.sweep.grid import Grid, parse_axis
from hapticd.sweep import runner

from conftest import run_cli
from sweep_checks import check_row_is_its_run

needs_numba = pytest.mark.skipif(not numba_available(), reason="needs hapticd[fast] (numba)")

EFFECTS = {
    "friction": ("driver.coulomb=0.04", "driver.stiction=0.07", "driver.stiction_band=2e-3"),
    "amplifier": ("driver.amp_bandwidth=400",),
    "delay": ("driver.delay=2",),
    "noise": ("driver.noise=1.5e-6", "driver.noise_seed=9"),
    "hand": ("driver.hand_mass=0.2", "driver.hand_damping=3", "driver.hand_stiffness=300",
             "protocol.duration=0.3", "driver.hand_at=0.05", "driver.hand_hold=0.1"),
    "all": ("driver.coulomb=0.02", "driver.amp_bandwidth=2000", "driver.delay=1",
            "driver.noise=1e-6", "driver.max_current=5"),
}
AXES = ("wall.stiffness=2000:60000:30", "wall.damping=0:20:21",
        "estimator.kind=levant,fdm,implicit,fdm_lowpass,hgo", "passivity.variant=paper,ve",
        "passivity.enabled=false,true", "protocol.kind=wall_hit,in_contact",
        "device.counts_per_m=1e5,1e6")


@needs_numba
@pytest.mark.parametrize("effect", list(EFFECTS))
def test_a_model_with_an_effect_on_runs_compiled_with_hapticd_runs_figures(effect, tmp_path):
    sets = ["protocol.duration=0.3", *EFFECTS[effect]]
    base = load_config(None, sets)
    assert base.driver.params and uncompilable(base) is None
    grid = Grid(base, None, tuple(sets), [parse_axis(a) for a in AXES], max_points=None)
    points = random.Random(effect).sample(list(grid.points()), 8)
    engine = runner._ENGINE = Engine(True)  # the engine run_chunk uses, to count fallbacks
    rows = runner.run_chunk(base, grid.keys, points, compiled=True)
    assert engine.compiled and engine.fallbacks == 0  # every point ran compiled
    for (index, values), row in zip(points, rows):
        check_row_is_its_run(base, grid, values, row, tmp_path)


@needs_numba
def test_zwidth_of_a_model_runs_compiled_without_a_note(tmp_path):
    args = ["zwidth", "--no-figure", "--duration", "0.05", "--set", "driver.coulomb=0.05",
            "--set", "driver.delay=1", "--axis=wall.stiffness=5000,20000"]
    for engine in ("auto", "numba"):
        p = run_cli(*args, "--engine", engine, "--out", str(tmp_path / engine))
        assert p.returncode == 0, p.stderr
        assert "note:" not in p.stderr and "uncompiled" not in p.stderr, p.stderr
        assert len(list(csv.DictReader(open(tmp_path / engine / "points.csv")))) == 2


@needs_numba
def test_a_method_replaced_by_something_else_still_runs_uncompiled():
    """A replacement that is not one of the object's own class's methods cannot be
    followed by the compiled loop: it is named, and the point runs on the objects."""
    from hapticd.sweep.engine import build
    from hapticd.sweep.jit import swapped_methods

    driver, controller, safety = build(load_config(), True)
    assert swapped_methods(driver) == []
    driver.read = lambda t_ns: 0  # not a SimDriver method
    assert swapped_methods(driver) == ["SimDriver.read"]
    driver.close()
