"""The batch forms of the estimators and the ΔP-PC variant beside Levant's and eq. 8-13,
against their per-sample forms, bit for bit, on random inputs (NaN and infinities
included), in chained blocks, state included — as tests/test_batch_forms.py does for
the paper's classes (every NaN counted as one: see bits)."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hapticd.control.implicit import ImplicitLevant
from hapticd.control.linear import HighGainObserver, LowPassFDM
from hapticd.control.passivity_variants import PC_VARIANTS
from hapticd.control.wall import VirtualWall

from test_batch_forms import (SETTINGS, T, cuts, finite_position, pc_by_hand,
                              position, velocity)


def bits(values) -> bytes:
    """The exact bytes of the floats, signed zeros included, every NaN as one NaN: once a
    NaN is in a recursive state, an operation on two NaNs keeps one operand's sign, and
    which one CPython's generic and specialised float paths keep may differ."""
    return b"".join(struct.pack("<d", math.nan if v != v else float(v)) for v in values)


ESTIMATORS = {
    "implicit-u1": lambda g: ImplicitLevant(g[0], g[1], T, "u1"),
    "implicit-u": lambda g: ImplicitLevant(g[0], g[1], T, "u"),
    "fdm_lowpass": lambda g: LowPassFDM(g[0] * 20.0, T),
    "hgo": lambda g: HighGainObserver(g[1] * 1e-4, T),
}


def state(est) -> bytes:
    return bits(v for k, v in sorted(vars(est).items())
                if k.startswith("_") and isinstance(v, float))


@pytest.mark.parametrize("name", list(ESTIMATORS))
@SETTINGS
@given(xs=st.lists(position, max_size=200), data=st.data(),
       gains=st.tuples(st.floats(0.5, 5e4), st.floats(0.5, 50.0)))
def test_estimator_batch_is_n_updates(name, xs, data, gains):
    one = ESTIMATORS[name](gains)
    expect = [one.update(x) for x in xs]
    blocks = ESTIMATORS[name](gains)
    got = np.concatenate([blocks.batch(np.array(xs[i:j], np.float64))
                          for i, j in cuts(len(xs), data)] + [np.empty(0)])
    assert bits(got) == bits(expect)
    assert state(blocks) == state(one)


@pytest.mark.parametrize("variant", list(PC_VARIANTS))
@pytest.mark.parametrize("enabled", [True, False], ids=["pc-on", "pc-off"])
@SETTINGS
@given(ticks=st.lists(st.tuples(finite_position, velocity), max_size=150), data=st.data(),
       dv=st.one_of(st.just(0.0), st.floats(1e-4, 0.5)), k=st.floats(0.0, 2e4),
       b=st.floats(0.0, 50.0))
def test_pc_variant_batch_is_n_ticks(variant, enabled, ticks, data, dv, k, b):
    wall = VirtualWall(k, b, 2e-3)
    xs, ves = [t[0] for t in ticks], [t[1] for t in ticks]
    cls = PC_VARIANTS[variant]
    one = cls(T, dv, enabled)
    rows = pc_by_hand(one, wall, xs, ves)
    blocks = cls(T, dv, enabled)
    x, v_e = np.array(xs, np.float64), np.array(ves, np.float64)
    parts = [blocks.batch(x[i:j], v_e[i:j], wall) for i, j in cuts(len(xs), data)]
    for f, name in enumerate(("v_c", "v_m", "f_e", "dE", "E")):
        got = np.concatenate([getattr(p, name) for p in parts] + [np.empty(0)])
        assert bits(got) == bits(r[f] for r in rows), name
    sat = np.concatenate([p.saturated for p in parts] + [np.empty(0, bool)])
    assert sat.tolist() == [r[5] for r in rows]
    assert state(blocks) == state(one) and blocks.saturated == one.saturated


def test_ve_batch_really_corrects_and_clips():
    t = np.arange(3000) * T
    x = 2e-3 + 1e-4 * np.sin(300 * t)
    v_e = np.gradient(x, T) * 1.3
    wall = VirtualWall(1e4, 10.0, 2e-3)
    one, blk = PC_VARIANTS["ve"](T, 0.002), PC_VARIANTS["ve"](T, 0.002)
    rows = pc_by_hand(one, wall, x.tolist(), v_e.tolist())
    out = blk.batch(x, v_e, wall)
    assert out.saturated.any() and (out.v_c[~out.saturated] != 0.0).any()
    assert bits(out.v_m) == bits(r[1] for r in rows) and bits(out.E) == bits(r[4] for r in rows)
