"""The rows of a chunk, composed from a few built points (hapticd.sweep.batch), are the
rows each point builds, byte for byte: for the sweep's own objects over every kind of
axis, and for fields that depend on two axes together (found, and built point by point)."""

from __future__ import annotations

import random

import numpy as np
import pytest

from hapticd.config import load_config
from hapticd.sweep.batch import compose_rows
from hapticd.sweep.engine import Engine, numba_available
from hapticd.sweep.grid import Grid, parse_axis, point_config

needs_numba = pytest.mark.skipif(not numba_available(), reason="needs hapticd[fast] (numba)")

ROW = np.dtype([("k", np.float64), ("b", np.float64), ("kb", np.float64),
                ("on", np.bool_)], align=True)
WIDER = np.dtype([*((n, ROW.fields[n][0]) for n in ROW.names), ("extra", np.int64)],
                 align=True)


def _counted(fn):
    calls = []

    def build(values):
        calls.append(values)
        return fn(values)

    return build, calls


def _synthetic(joint):
    def build(values):
        k, b, on = values
        row = np.zeros(1, ROW)
        row["k"], row["b"], row["on"] = k, b * 2.0, on
        row["kb"] = k * b if joint else 1.0 / (1.0 + k)
        return row

    return build


def _check(build, points, origin=None):
    parts = compose_rows(build, points, origin)
    seen = sorted(i for indices, _ in parts for i in indices)
    assert seen == list(range(len(points)))
    for indices, rows in parts:
        for j, i in enumerate(indices):
            assert rows[j].tobytes() == build(points[i]).tobytes(), points[i]
    return parts


POINTS = [(k, b, on) for k in (1.0, 2.0, 3.0) for b in (0.0, 0.5, 1.5, 2.0)
          for on in (False, True)]


def test_rows_composed_from_one_build_per_axis_value():
    build, calls = _counted(_synthetic(joint=False))
    _check(build, POINTS)
    built = len(calls) - len(POINTS)  # (_check builds each point once more)
    assert built <= 1 + 2 + 3 + 1 + 1  # base, the other values of each axis, one check


def test_a_field_of_two_axes_together_is_found_even_if_flat_at_the_base():
    """kb = k·b is 0 all along the base's b = 0: the probes of k alone do not see it
    move; the check point (k and b both away from the base) does."""
    _check(_synthetic(joint=True), POINTS)
    _check(_synthetic(joint=True), POINTS, origin=(2.0, 0.5, True))  # overlap, merged


def test_an_axis_that_changes_the_layout_splits_the_chunk():
    def build(values):
        row = _synthetic(False)(values)
        if values[2]:  # 'on' points have another layout
            wide = np.zeros(1, WIDER)
            for name in ROW.names:
                wide[name] = row[name]
            wide["extra"] = 7
            return wide
        return row

    parts = _check(build, POINTS)
    assert sorted(rows.dtype.itemsize for _, rows in parts) == [ROW.itemsize,
                                                              WIDER.itemsize]


AXES = ("wall.stiffness=1000:40000:9", "wall.damping=0:22:5",
        "estimator.kind=levant,fdm,implicit,fdm_lowpass,hgo", "passivity.variant=paper,ve",
        "passivity.enabled=false,true", "passivity.dv=0.02,0.5",
        "protocol.kind=wall_hit,in_contact", "loop.rate_hz=5000,10000",
        "protocol.force=1,2")


@needs_numba
@pytest.mark.parametrize("axes", [AXES[:3] + AXES[4:5], AXES[:2] + AXES[5:]])
def test_the_sweeps_rows_composed_are_the_rows_each_point_builds(axes):
    base = load_config(None, ["protocol.duration=0.05", "driver.coulomb=0.02"])
    grid = Grid(base, None, (), [parse_axis(a) for a in axes], max_points=None)
    engine = Engine(compiled=True)

    def build(values):
        return engine._row(*point_config(base, grid.keys, values))[0]

    points = [v for _, v in grid.points()]
    chunk = random.Random(3).sample(points, 60)
    _check(build, chunk)
    _check(build, chunk, origin=points[0])
