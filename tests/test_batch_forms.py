"""The batch forms of the control classes against their per-sample forms, bit for bit.

For each class: ``batch`` over a block equals the same number of per-sample calls, every
output and the object's state after, whether the samples go in one block, in chained
blocks, or with per-sample calls in between (random inputs from hypothesis).
"""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hapticd.config import load_config
from hapticd.control.controller import WallHitController
from hapticd.control.estimators import FiniteDifference, Levant
from hapticd.control.params import Device
from hapticd.control.passivity import DeltaPPC
from hapticd.control.protocol import ConstantForce
from hapticd.control.safety import Safety, SafetyFault, SafetySection
from hapticd.control.wall import VirtualWall

T = 1e-4
SETTINGS = settings(max_examples=60, deadline=None)

# positions around a wall at 2 mm (so the wall and the PC really act), a few exact
# repeats (e = 0, sign 0), signed zeros, and now and then a NaN or an infinity
position = st.one_of(st.floats(-1e-3, 5e-3), st.sampled_from([0.0, -0.0, 2e-3, 2.5e-3]),
                     st.sampled_from([math.nan, math.inf, -math.inf]))
finite_position = st.one_of(st.floats(-1e-3, 5e-3), st.sampled_from([0.0, -0.0, 2e-3]))
velocity = st.one_of(st.floats(-1.0, 1.0), st.sampled_from([0.0, -0.0]))


def bits(values) -> bytes:
    """The exact bytes of a sequence of floats (NaN payloads and signed zeros count)."""
    return b"".join(struct.pack("<d", float(v)) for v in values)


def cuts(n: int, data) -> list[tuple[int, int]]:
    """Random block boundaries over n samples (empty blocks allowed)."""
    points = sorted(data.draw(st.lists(st.integers(0, n), max_size=4)))
    edges = [0] + points + [n]
    return list(zip(edges[:-1], edges[1:]))


# -- estimators -----------------------------------------------------------------------
@pytest.mark.parametrize("output", ["u1", "u"])
@SETTINGS
@given(xs=st.lists(position, max_size=200), data=st.data(),
       alpha=st.floats(0.5, 50.0), lam=st.floats(0.5, 20.0))
def test_levant_batch_is_n_updates(output, xs, data, alpha, lam):
    one = Levant(alpha, lam, T, output)
    expect = [one.update(x) for x in xs]
    blocks = Levant(alpha, lam, T, output)
    got = np.concatenate([blocks.batch(np.array(xs[i:j], np.float64))
                          for i, j in cuts(len(xs), data)] + [np.empty(0)])
    assert bits(got) == bits(expect)
    assert bits(blocks.state) == bits(one.state)
    # and it goes on from there as update() would
    assert bits([blocks.update(2.1e-3)]) == bits([one.update(2.1e-3)])


@SETTINGS
@given(xs=st.lists(position, max_size=200), data=st.data())
def test_fdm_batch_is_n_updates(xs, data):
    one = FiniteDifference(T)
    expect = [one.update(x) for x in xs]
    blocks = FiniteDifference(T)
    got = np.concatenate([blocks.batch(np.array(xs[i:j], np.float64))
                          for i, j in cuts(len(xs), data)] + [np.empty(0)])
    assert bits(got) == bits(expect)
    assert bits([blocks.update(1e-3)]) == bits([one.update(1e-3)])


def test_levant_batch_after_updates_continues_the_state():
    xs = np.linspace(0.0, 3e-3, 500) ** 1.5
    one = Levant(12.0, 5.0, T)
    expect = [one.update(float(x)) for x in xs]
    mixed = Levant(12.0, 5.0, T)
    got = [mixed.update(float(x)) for x in xs[:7]] + mixed.batch(xs[7:300]).tolist() + \
        [mixed.update(float(x)) for x in xs[300:301]] + mixed.batch(xs[301:]).tolist()
    assert bits(got) == bits(expect) and bits(mixed.state) == bits(one.state)
    mixed.reset()
    assert math.isnan(mixed.state[0]) and mixed.batch(xs[:1]).tolist() == [0.0]


# -- wall and protocol ----------------------------------------------------------------
@SETTINGS
@given(pairs=st.lists(st.tuples(position, velocity), max_size=100),
       k=st.floats(0.0, 1e5), b=st.floats(0.0, 100.0), x_w=st.floats(0.0, 3e-3))
def test_wall_batch_is_n_force_calls(pairs, k, b, x_w):
    wall = VirtualWall(k, b, x_w)
    x = np.array([p[0] for p in pairs], np.float64)
    v = np.array([p[1] for p in pairs], np.float64)
    assert bits(wall.batch(x, v)) == bits([wall.force(a, c) for a, c in pairs])


@SETTINGS
@given(ts=st.lists(st.floats(0.0, 2.0), max_size=100), force=st.floats(0.1, 10.0),
       ramp=st.one_of(st.just(0.0), st.floats(1e-3, 1.0)))
def test_constant_force_batch_is_n_force_at_calls(ts, force, ramp):
    proto = ConstantForce(force, 2e-3, ramp)
    assert bits(proto.batch(np.array(ts, np.float64))) == bits(proto.force_at(t) for t in ts)


# -- ΔP-PC ----------------------------------------------------------------------------
def pc_by_hand(pc: DeltaPPC, wall: VirtualWall, xs, ves):
    """The per-sample tick: velocity, wall, force; what the block returns, per tick."""
    rows = []
    for x, v_e in zip(xs, ves):
        v_m = pc.velocity(x, v_e)
        f_e = pc.force(wall.force(x, v_m))
        rows.append((pc.v_c, v_m, f_e, pc.dE, pc.E, pc.saturated))
    return rows


def pc_state(pc: DeltaPPC):
    return (bits([pc.E, pc.dE, pc.v_c, pc._x_prev, pc._f_c, pc._f_e, pc._v_m]),
            pc.saturated)


@pytest.mark.parametrize("enabled", [True, False], ids=["pc-on", "pc-off"])
@SETTINGS
@given(ticks=st.lists(st.tuples(finite_position, velocity), max_size=150), data=st.data(),
       dv=st.one_of(st.just(0.0), st.floats(1e-4, 0.5)), k=st.floats(0.0, 2e4),
       b=st.floats(0.0, 50.0))
def test_pc_batch_is_n_ticks_of_velocity_wall_force(enabled, ticks, data, dv, k, b):
    wall = VirtualWall(k, b, 2e-3)
    xs = [t[0] for t in ticks]
    ves = [t[1] for t in ticks]
    one = DeltaPPC(T, dv, enabled)
    rows = pc_by_hand(one, wall, xs, ves)
    blocks = DeltaPPC(T, dv, enabled)
    x, v_e = np.array(xs, np.float64), np.array(ves, np.float64)
    parts = [blocks.batch(x[i:j], v_e[i:j], wall) for i, j in cuts(len(xs), data)]
    for f, name in enumerate(("v_c", "v_m", "f_e", "dE", "E")):
        got = np.concatenate([getattr(p, name) for p in parts])
        assert bits(got) == bits(r[f] for r in rows), name
    sat = np.concatenate([p.saturated for p in parts])
    assert sat.tolist() == [r[5] for r in rows]
    assert pc_state(blocks) == pc_state(one)


def test_pc_batch_really_clips_and_corrects():
    """A wall hit's worth of motion, so the cases above are not all trivial."""
    t = np.arange(3000) * T
    x = 2e-3 + 1e-4 * np.sin(300 * t)
    v_e = np.gradient(x, T) * 1.3  # an estimator that overshoots: energy to take out
    wall = VirtualWall(1e4, 10.0, 2e-3)
    one, blk = DeltaPPC(T, 0.002), DeltaPPC(T, 0.002)
    rows = pc_by_hand(one, wall, x.tolist(), v_e.tolist())
    out = blk.batch(x, v_e, wall)
    assert out.saturated.any() and (out.v_c[~out.saturated] != 0.0).any()
    assert bits(out.v_m) == bits(r[1] for r in rows) and bits(out.E) == bits(r[4] for r in rows)


# -- the controller -------------------------------------------------------------------
CONTROLLER_CASES = [[], ["estimator.output=u"], ["estimator.kind=fdm"],
                    ["passivity.dv=0.005", "protocol.ramp=0.002"], ["wall.stiffness=0"]]


def step_signals(c: WallHitController, counts, ts):
    out = {name: [] for name in WallHitController.SIGNALS}
    for k, t in zip(counts, ts):
        c.step(k, t)
        for name, value in (("x", c.x), ("v_e", c.v_e), ("v_c", c.pc.v_c), ("v_m", c.v_m),
                            ("f_e", c.f_e), ("f_c", c.f_c), ("f_h", c.f_h),
                            ("current", c.current), ("E", c.pc.E), ("dE", c.pc.dE),
                            ("flags", c.flags)):
            out[name].append(value)
    return out


@pytest.mark.parametrize("overrides", CONTROLLER_CASES, ids=lambda o: " ".join(o) or "paper")
@pytest.mark.parametrize("pc", [True, False], ids=["pc-on", "pc-off"])
@settings(max_examples=25, deadline=None)
@given(steps=st.lists(st.integers(-40, 40), min_size=1, max_size=300), data=st.data())
def test_controller_batch_is_n_steps(overrides, pc, steps, data):
    cfg = load_config(None, overrides)
    counts = (1900 + np.cumsum(steps)).astype(np.int64)  # around the wall at 2000 counts
    ts = np.arange(len(counts)) * cfg.period
    one = WallHitController(cfg, pc)
    expect = step_signals(one, counts.tolist(), ts.tolist())
    blocks = WallHitController(cfg, pc)
    parts = [blocks.batch(counts[i:j], ts[i:j]) for i, j in cuts(len(counts), data)]
    for name in WallHitController.SIGNALS:
        got = np.concatenate([p[name] for p in parts])
        if name == "flags":
            assert got.tolist() == expect[name]
        else:
            assert bits(got) == bits(expect[name]), name
    for name in ("x", "v_e", "v_m", "f_e", "f_c", "f_h", "current"):
        assert bits([getattr(blocks, name)]) == bits([getattr(one, name)]), name
    assert blocks.flags == one.flags and pc_state(blocks.pc) == pc_state(one.pc)
    assert bits([blocks.estimator.update(2.0e-3)]) == bits([one.estimator.update(2.0e-3)])


def test_controller_batch_with_a_given_f_h_uses_it():
    cfg = load_config()
    c = WallHitController(cfg)
    out = c.batch(np.array([0, 10, 2100]), f_h=np.array([1.0, 2.0, 3.0]))
    assert out["f_h"].tolist() == [1.0, 2.0, 3.0]
    assert out["current"][0] == 1.0 / cfg.device.force_per_amp


# -- the safety layer -----------------------------------------------------------------
DEVICE = Device(counts_per_m=1e6, force_per_amp=1.0, current_limit=5.0)
LIMITS = SafetySection(workspace_min=-0.01, workspace_max=0.02, velocity_limit=1.0,
                       max_jump=0.001)


def safety():
    return Safety(DEVICE, LIMITS, rate_hz=10_000.0)


def limit_each(s: Safety, counts, currents, ts):
    """Per-sample calls until one raises: (outputs, flags, the fault or None)."""
    out, flags = [], []
    for k, c, t in zip(counts, currents, ts):
        try:
            out.append(s.limit(k, c, t))
        except SafetyFault as e:
            return out, flags, e.fault
        flags.append(s.flags)
    return out, flags, None


@settings(max_examples=80, deadline=None)
@given(ticks=st.lists(st.tuples(st.integers(-150, 150), st.floats(-8.0, 8.0),
                                st.sampled_from([1, 1, 1, 1, 3])), max_size=120),
       data=st.data())
def test_safety_batch_is_n_limit_calls_faults_included(ticks, data):
    counts = np.cumsum([t[0] for t in ticks]).astype(np.int64)
    currents = np.array([t[1] for t in ticks], np.float64)
    ts = (np.cumsum([t[2] for t in ticks]) * 100_000).astype(np.int64)  # skipped periods
    one = safety()
    expect, expect_flags, fault = limit_each(one, counts.tolist(), currents.tolist(),
                                             ts.tolist())
    blocks = safety()
    got, got_flags, raised = [], [], None
    for i, j in cuts(len(counts), data):
        try:
            out, flags = blocks.batch(counts[i:j], currents[i:j], ts[i:j])
        except SafetyFault as e:
            raised = e.fault
            break
        got += out.tolist()
        got_flags += flags.tolist()
    if fault is None:
        assert raised is None and bits(got) == bits(expect) and got_flags == expect_flags
    else:  # the same fault, at the same tick; the ticks before it all passed the same
        assert raised == fault
        assert bits(got) == bits(expect[:len(got)]) and got_flags == expect_flags[:len(got)]
    assert (blocks._prev, blocks._t_read, blocks._stop) == (one._prev, one._t_read, one._stop)
    if fault is None:
        assert blocks.flags == one.flags


@SETTINGS
@given(currents=st.lists(st.one_of(st.floats(-9.0, 9.0), st.sampled_from(
    [5.0, -5.0, 0.0, -0.0, math.nan])), max_size=100))
def test_safety_clip_is_the_clipping_of_limit(currents):
    one, blk = safety(), safety()
    expect, flags = [], []
    for c in currents:
        one._prev = 0  # no motion: the clipping alone
        expect.append(one.limit(0, c, 0))
        flags.append(one.flags)
    out, got_flags = blk.clip(np.array(currents, np.float64))
    assert bits(out) == bits(expect) and got_flags.tolist() == flags
    if currents:
        assert blk.flags == one.flags


def test_safety_batch_passes_a_reading_after_skipped_periods_and_trips_a_jump():
    s = safety()
    counts = np.array([0, 50, 250, 260])  # 200 counts over 3 periods: allowed
    t = np.array([100_000, 200_000, 500_000, 600_000])
    out, flags = s.batch(counts, np.array([1.0, 6.0, -7.0, 2.0]), t)
    assert out.tolist() == [1.0, 5.0, -5.0, 2.0] and flags.tolist() == [0, 16, 16, 0]
    assert (s._prev, s._t_read, s.flags) == (260, 600_000, 0)
    with pytest.raises(SafetyFault) as info:
        s.batch(np.array([270, 2000]), np.zeros(2), np.array([700_000, 800_000]))
    assert info.value.fault.reason == "encoder_jump" and s._prev == 2000
    with pytest.raises(SafetyFault):  # latched: the next batch is refused at once
        s.batch(np.array([2000]), np.zeros(1), np.array([900_000]))


def test_controller_batch_needs_t_or_f_h():
    with pytest.raises(ValueError, match="needs t"):
        WallHitController(load_config()).batch(np.array([0, 1]))


# -- the wall hit's meter -------------------------------------------------------------
X_EQ, BAND = 2.2e-3, 2e-5  # the meter's settle position and band
# a tick's signals: x near x_eq (inside the band, beyond the crossing resolution, far
# off), contact on or off, E, f_e, v_m, v_c (with a NaN now and then in the last four)
signal = st.one_of(st.floats(-5.0, 5.0), st.sampled_from([0.0, -0.0, 1.5]),
                   st.sampled_from([math.nan]))
meter_tick = st.tuples(
    st.one_of(st.floats(X_EQ - 4 * BAND, X_EQ + 4 * BAND),
              st.sampled_from([X_EQ, X_EQ + BAND / 4, X_EQ - BAND / 4, 0.0, 3e-3, math.nan]),
              # whole counts about x_eq, as an encoder reads them: the sustained
              # oscillation's turning points (hapticd.control.oscillation)
              st.integers(2197, 2203).map(lambda c: c * 1e-6)),
    st.sampled_from([0, 4, 4, 4, 5, 0x44]),  # flag sets, CONTACT = 4 most of the time
    signal, signal, signal, signal)


def meter_state(meter) -> dict:
    """The meter's state, floats by their bytes (the boxes it holds, likewise)."""
    return {k: bits([v]) if type(v) is float else
            meter_state(v) if hasattr(v, "__dict__") else v for k, v in vars(meter).items()}


@settings(max_examples=120, deadline=None)
@given(ticks=st.lists(meter_tick, max_size=150), data=st.data(),
       planned=st.integers(1, 200))
def test_wall_hit_meter_update_is_n_samples(ticks, data, planned):
    """The meter's batch form (update: offline runs, logs) and its per-sample form
    (sample: the sweep's compiled loop) reach the same state, so the same figures."""
    from hapticd.control.metrics import WallHitMeter

    n = len(ticks)
    cols = {"tick": np.arange(n, dtype=np.int64), "t_ns": np.arange(n, dtype=np.int64) * 100_000,
            "x": np.array([t[0] for t in ticks], np.float64),
            "flags": np.array([t[1] for t in ticks], np.uint32),
            "E": np.array([t[2] for t in ticks], np.float64),
            "f_e": np.array([t[3] for t in ticks], np.float64),
            "v_m": np.array([t[4] for t in ticks], np.float64),
            "v_c": np.array([t[5] for t in ticks], np.float64)}
    one = WallHitMeter(planned, T, X_EQ, BAND)
    for k, (x, flags, E, f_e, v_m, v_c) in enumerate(ticks):
        one.sample(k, k * 100_000, x, E, f_e, flags, v_m, v_c)
    blocks = WallHitMeter(planned, T, X_EQ, BAND)
    for i, j in cuts(n, data):
        blocks.update({name: col[i:j] for name, col in cols.items()})
    assert meter_state(blocks) == meter_state(one)
    assert repr(blocks.result()) == repr(one.result())



def scalar_figures(meter):
    """A WallHitMeter's figures as its result() computed them one run at a time, in
    Python floats, before the batch form (the oracle of the test below)."""
    from hapticd.control.metrics import WallHitMetrics
    from hapticd.control.oscillation import GAP, MIN_TURNS

    m, o = meter, meter._osc
    if not m.ticks:
        return WallHitMetrics(0, 0.0, None, 0, None, 0.0, 0.0, None, 0.0)
    osc = None
    if o._c_prev and o._turns >= MIN_TURNS and o._turn_t - o._train_t > 0.0:
        span = o._turn_t - o._train_t
        if not m._last_t - o._turn_t > GAP * (span / (o._turns - 1)):
            amplitude = 0.5 * o._swings / (o._turns - 1)
            osc = ((o._turns - 1) / (2.0 * span), amplitude,
                   amplitude / o.count if o.count > 0.0 else math.inf,
                   min((m._last_t + o.period - o._train_t) / (o._contact_ticks * o.period), 1.0))
    first_contact = m._first_contact if m._has_contact else None
    settling = None
    if first_contact is not None and m._last_ok and osc is None:
        since = m._last_bad_t + m.period if m._has_bad else m._first_t
        settling = max(since - first_contact, 0.0)
    drift = None
    if m._has_q:
        span = m._last_t - m._t_q
        drift = (m._E_final - m._E_q) / span if span > 0 else 0.0
    duration = m._last_t - m._first_t + m.period
    a1 = m._amp_first if m._seen_first and m._amp_first < math.inf else None
    a2 = m._amp_last if m._seen_last and m._amp_last < math.inf else None
    growth = None
    if a1 is not None and a2 is not None and a1 > 0.0:
        growth = float(np.log(a2 / a1)) / (duration / 2) if a2 > 0.0 else -math.inf
    hz = None
    if m._crossings >= 3 and m._t_cross_last > m._t_cross_first:
        hz = (m._crossings - 1) / (2.0 * (m._t_cross_last - m._t_cross_first))
    sustained = dict(zip(("sustained_hz", "sustained_amplitude", "sustained_counts",
                          "sustained_share"), osc or (None,) * 4))
    return WallHitMetrics(m.ticks, duration, first_contact, m._exits, settling, m._E_final,
                          m._E_min, drift, max(m._f_peak, 0.0), hz, growth, a1, a2,
                          float(np.sqrt(m._alt_sq / m.ticks)), m.period * m._pc_sum,
                          **sustained)


@settings(max_examples=80, deadline=None)
@given(runs=st.lists(st.lists(meter_tick, max_size=120), min_size=1, max_size=5),
       planned=st.integers(1, 150))
def test_wall_hit_figures_of_many_meters_are_each_meters_result(runs, planned):
    """The figures of many meters at once (wall_hit_figures over their states' columns,
    as the sweep takes its points' meter records) are each meter's own, as the scalar
    code computed them: every figure, None where unmeasured, NaN signals and runs of no
    tick included."""
    from hapticd.control.metrics import WallHitMeter
    from hapticd.control.wall_hit_figures import wall_hit_figures

    meters = []
    for ticks in runs:
        meter = WallHitMeter(planned, T, X_EQ, BAND)
        for k, (x, flags, E, f_e, v_m, v_c) in enumerate(ticks):
            meter.sample(k, k * 100_000, x, E, f_e, flags, v_m, v_c)
        meters.append(meter)
    states = [m.state() for m in meters]
    stacked = {k: np.concatenate([s[k] for s in states]) for k in states[0] if k != "_osc"}
    stacked["_osc"] = {k: np.concatenate([s["_osc"][k] for s in states])
                       for k in states[0]["_osc"]}
    figs = wall_hit_figures(stacked)
    for i, meter in enumerate(meters):
        assert repr(figs.metrics(i)) == repr(scalar_figures(meter)) == repr(meter.result())


def test_wall_hit_figures_columns_round_trip():
    """WallHitFigures.of / metrics / column / scatter / put keep every figure and None."""
    from hapticd.control.metrics import WallHitMeter
    from hapticd.control.wall_hit_figures import WallHitFigures

    meter = WallHitMeter(10, T, X_EQ, BAND)
    empty = meter.result()
    for k in range(6):
        meter.sample(k, k * 100_000, X_EQ, -0.5 * k, 1.0, 4, 0.1 * k, 0.0)
    ran = meter.result()
    figs = WallHitFigures.of([ran, empty])
    assert [figs.metrics(0), figs.metrics(1)] == [ran, empty]
    assert figs.column("first_contact") == [ran.first_contact, None]
    both = WallHitFigures.scatter([([2], WallHitFigures.of([ran])),
                                   ([0, 1], WallHitFigures.of([empty, empty]))], 3)
    assert [both.metrics(i) for i in range(3)] == [empty, empty, ran]
    both.put(0, ran)
    assert both.metrics(0) == ran and both.column("E_drift")[1] is None
