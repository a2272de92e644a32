"""The interactive protocol (a person at the handle feels the wall), its safety, its
figures, and the sim driver's hand that stands in for the person in CI."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hapticd.config import ConfigError, load_config
from hapticd.control.controller import (InteractiveController, WallHitController,
                                        make_controller)
from hapticd.control.flags import CONTACT, FAULT, FORCE_LIMITED, STOPPING
from hapticd.control.params import Device
from hapticd.control.protocol import Interactive
from hapticd.control.safety import Safety
from hapticd.drivers.plant import amp_coefficients, hand_coefficients
from hapticd.drivers.sim import SimDriver
from hapticd.logs.reader import read_log
from hapticd.logs.replay import replay, replay_reference, replay_signals, stop_time
from hapticd.runs.offline import run_wall_hit

T = 1e-4
HAND = ["driver.hand_stiffness=300", "driver.hand_damping=3", "driver.hand_mass=0.3",
        "driver.hand_target=0.006", "driver.hand_at=0.05", "driver.hand_hold=0.3"]


def interactive(*more):
    return load_config(None, ["protocol.kind=interactive", "protocol.duration=0.8",
                              "protocol.ramp_in=0.1", "protocol.ramp_out=0.1", *HAND,
                              *more])


def bits(values) -> bytes:
    return b"".join(struct.pack("<d", float(v)) for v in values)


# -- the protocol's ramp ---------------------------------------------------------------
def test_the_gain_ramps_in_holds_and_ramps_out_before_a_duration_ends():
    p = Interactive(0.002, ramp_in=0.5, ramp_out=0.25, t_end=2.0)
    assert p.push(0.3, 0.01, 1.0) == 0.0 and p.wall_position == 0.002
    assert [p.gain(t) for t in (0.0, 0.25, 0.5, 1.0, 1.75, 1.875, 2.0, 3.0)] == \
        [0.0, 0.5, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0]


def test_a_stop_ramps_out_from_where_the_gain_is_and_ends_when_it_reaches_zero():
    p = Interactive(0.002, ramp_in=1.0, ramp_out=0.5)
    assert p.gain(100.0) == 1.0  # no duration: on until stopped
    assert p.stop(0.4) == pytest.approx(0.6)  # gain 0.4 down at 2/s: 0.2 s
    assert p.gain(0.4) == pytest.approx(0.4) and p.gain(0.5) == pytest.approx(0.2)
    assert p.gain(0.6) == pytest.approx(0.0, abs=1e-12) and p.gain(0.7) == 0.0
    assert p.stop(0.45) == pytest.approx(0.6)  # a second stop never makes it longer
    p.reset()
    assert p.gain(2.0) == 1.0
    step = Interactive(0.002, ramp_in=0.0, ramp_out=0.0)  # no ramps: steps, no 0/0
    assert step.gain(0.0) == 1.0 and step.stop(1.0) == 1.0 and step.gain(1.0) == 0.0


@settings(max_examples=40, deadline=None)
@given(ts=st.lists(st.floats(-0.1, 3.0), max_size=100), ramp_in=st.floats(0.0, 1.0),
       ramp_out=st.floats(0.0, 1.0), stop=st.floats(0.0, 3.0))
def test_batch_gain_is_gain_element_by_element(ts, ramp_in, ramp_out, stop):
    p = Interactive(0.002, ramp_in, ramp_out)
    p.stop(stop)
    assert bits(p.batch_gain(np.array(ts, np.float64))) == bits([p.gain(t) for t in ts])


def test_duration_zero_is_for_interactive_sessions_only():
    assert load_config(None, ["protocol.kind=interactive",
                              "protocol.duration=0"]).protocol.duration == 0.0
    with pytest.raises(ConfigError, match="protocol.duration.*interactive"):
        load_config(None, ["protocol.duration=0"])


def test_run_refuses_a_session_without_duration_and_starts_nothing(cli, tmp_path):
    p = cli("run", "--out", str(tmp_path), "--set", "protocol.kind=interactive",
            "--duration", "0")
    assert p.returncode == 2 and "protocol.duration" in p.stderr
    assert not list(tmp_path.iterdir())


# -- the controller: the ramp and the limit before the PC --------------------------
def test_the_rendered_wall_is_ramped_and_limited_before_the_pc():
    cfg = interactive("safety.interactive_force_limit=3")
    c = make_controller(cfg, True)
    assert isinstance(c, InteractiveController) and c.force_limit == 3.0
    wall = WallHitController(load_config(None), True).wall
    x = 0.0023  # 0.3 mm in the wall: 3 N of spring
    # at t = 0.05 s the gain is 0.5: the PC's f_e and f_c are the rendered half
    c.step(round(x * 1e6), 0.05)
    assert c.f_e == c.f_c == pytest.approx(0.5 * wall.force(x, c.v_m))
    assert c.f_h == 0.0 and c.current == (0.0 - c.f_c) / cfg.device.force_per_amp
    assert c.flags & CONTACT and not c.flags & FORCE_LIMITED
    deep = make_controller(cfg, True)
    deep.step(round(0.003 * 1e6), 0.5)  # 10 N asked for, 3 N allowed
    assert deep.f_c == 3.0 and deep.flags & FORCE_LIMITED and deep.current == -3.0


def test_the_interactive_force_limit_caps_the_safety_layers_current_too():
    cfg = interactive("safety.interactive_force_limit=3", "device.force_per_amp=2")
    assert Safety.for_config(cfg).current_limit == 1.5  # 3 N / 2 N/A, not 20 A
    assert make_controller(cfg).force_limit == 3.0
    low = interactive("device.current_limit=1")  # the device's own limit is lower
    assert Safety.for_config(low).current_limit == 1.0 and make_controller(low).force_limit == 1.0
    assert Safety.for_config(load_config(None)).current_limit == 20.0  # the wall hit: as ever


@settings(max_examples=30, deadline=None)
@given(counts=st.lists(st.integers(-500, 4500), max_size=300), data=st.data(),
       pc=st.booleans(), stop=st.one_of(st.none(), st.integers(0, 300)))
def test_the_batch_form_is_n_steps_bit_for_bit(counts, data, pc, stop):
    """As a replay does it: the loop stops before tick ``stop``; the batch is told the
    stop's time first."""
    cfg = interactive("safety.interactive_force_limit=4", "protocol.ramp_in=0.01",
                      "protocol.ramp_out=0.01")
    one, blocks = make_controller(cfg, pc), make_controller(cfg, pc)
    t = np.arange(len(counts)) * T
    if stop is not None:
        blocks.stop(stop * T)
    names = WallHitController.SIGNALS
    expect = {n: [] for n in names}
    for i, (k, tk) in enumerate(zip(counts, t.tolist())):
        if i == stop:
            one.stop(tk)
        one.step(k, tk)
        for n, v in zip(names, (one.x, one.v_e, one.pc.v_c, one.v_m, one.f_e, one.f_c,
                                one.f_h, one.current, one.pc.E, one.pc.dE, one.flags)):
            expect[n].append(v)
    points = sorted(data.draw(st.lists(st.integers(0, len(counts)), max_size=3)))
    edges = [0] + points + [len(counts)]
    got = {n: [] for n in names}
    for i, j in zip(edges[:-1], edges[1:]):
        out = blocks.batch(np.array(counts[i:j], np.int64), t[i:j])
        for n in names:
            got[n].extend(out[n].tolist())
    for n in names:
        assert bits(got[n]) == bits(expect[n]), n
    assert blocks.pc.E == one.pc.E and blocks.flags == one.flags


def test_the_batch_form_refuses_what_it_cannot_know():
    c = make_controller(interactive())
    with pytest.raises(ValueError, match="needs t"):
        c.batch(np.zeros(3, np.int64))
    with pytest.raises(ValueError, match="f_h = 0"):
        c.batch(np.zeros(3, np.int64), np.zeros(3), f_h=np.ones(3))


# -- the hand model ---------------------------------------------------------------------
def test_the_hand_is_off_by_default_and_documented():
    p = SimDriver.Params()
    assert not (p.hand_mass or p.hand_damping or p.hand_stiffness)
    d = SimDriver(Device(), p, 10_000.0)
    d.open()
    assert not d.hand_on and not d.model_on and "read" not in vars(d)  # the ideal path


def test_the_hand_step_is_exact():
    m, b, k, kf = 0.4, 3.5, 400.0, 2.0
    # no spring: the ZOH mass-damper with the hand's mass and damping added
    assert hand_coefficients(m, b, 0.0, kf, 500.0, T) == \
        amp_coefficients(m, b, kf, 500.0, T) + (0.0, 0.0)
    # free response from x - x_d = 1 mm, at rest: the underdamped closed form
    c = hand_coefficients(m, b, k, kf, 0.0, T)
    s, wd = -b / (2 * m), math.sqrt(k / m - (b / (2 * m)) ** 2)
    for n in (1, 7):
        dt = n * T
        c = hand_coefficients(m, b, k, kf, 0.0, dt)
        x = math.exp(s * dt) * (math.cos(wd * dt) - s / wd * math.sin(wd * dt))
        v = -math.exp(s * dt) * (k / m) / wd * math.sin(wd * dt)
        assert c[10] == pytest.approx(x - 1.0, rel=1e-9)  # c_xx
        assert c[11] == pytest.approx(v, rel=1e-9)  # c_vx
    # exact means two steps of T are one step of 2T (the semigroup), amplifier included
    for bw in (0.0, 800.0):
        one, two = hand_coefficients(m, b, k, kf, bw, T), hand_coefficients(m, b, k, kf, bw, 2 * T)
        a_vv, c_xv, c_xu, c_vu, c_xi, c_vi, a_ii, c_iu, c_xf, c_vf, c_xx, c_vx = one
        xt, v, i, u = 1e-3, 0.05, 0.3, 1.0
        for _ in range(2):
            xt, v, i = (xt + c_xv * v + c_xu * u + c_xi * i + c_xx * xt,
                        a_vv * v + c_vu * u + c_vi * i + c_vx * xt, a_ii * i + c_iu * u)
        a_vv, c_xv, c_xu, c_vu, c_xi, c_vi, a_ii, c_iu, c_xf, c_vf, c_xx, c_vx = two
        xt0, v0, i0 = 1e-3, 0.05, 0.3
        assert xt == pytest.approx(xt0 + c_xv * v0 + c_xu * u + c_xi * i0 + c_xx * xt0,
                                   rel=1e-12)
        assert v == pytest.approx(a_vv * v0 + c_vu * u + c_vi * i0 + c_vx * xt0, rel=1e-12)


def test_the_hand_follows_its_set_point_script():
    cfg = interactive()
    d = SimDriver(cfg.device, cfg.driver.params, 10_000.0)
    d.open()
    d.enable()
    p = cfg.driver.params  # at 0.05 s, 0.02 m/s to 6 mm (0.3 s), hold 0.3 s, back
    assert d.hand_setpoint(0.01) == (0.0, 0.0)
    assert d.hand_setpoint(0.2) == pytest.approx((0.003, 0.02))
    assert d.hand_setpoint(0.5) == (p.hand_target, 0.0)
    assert d.hand_setpoint(0.8) == pytest.approx((0.003, -0.02))
    assert d.hand_setpoint(2.0) == (0.0, 0.0)
    xs = []
    for k in range(12000):  # no current: the handle goes where the hand takes it
        d.read(k * 100_000)
        xs.append(d.x)
        d.write(0.0)
    # K_h 300 N/m on 0.4 kg with 3.5 N·s/m is lightly damped (ζ 0.16): some overshoot
    assert max(xs) == pytest.approx(p.hand_target, rel=0.15) and abs(xs[-1]) < 3e-4
    d.close()


def test_a_late_read_with_the_hand_steps_the_same_plant():
    cfg = interactive()
    a = SimDriver(cfg.device, cfg.driver.params, 10_000.0)
    b = SimDriver(cfg.device, cfg.driver.params, 10_000.0)
    for d in (a, b):
        d.open()
        d.enable()
        d.read(0)
        d.write(0.5)
    a.read(100_000), a.read(200_000)  # two periods, the same held current
    b.read(200_000)  # one late read over both
    assert b.x == pytest.approx(a.x, rel=1e-9) and b.v == pytest.approx(a.v, rel=1e-9)


# -- an interactive run, offline, with the hand ------------------------------------
def test_an_offline_session_with_the_hand_renders_a_passive_ramped_limited_wall(tmp_path):
    cfg = interactive("safety.interactive_force_limit=1.0")
    report = run_wall_hit(cfg, True, tmp_path, stamp="t")
    m = report.metrics
    assert report.fault is None and m.ticks == 8000
    assert m.contacts >= 1 and 0.1 < m.contact_time < 0.6
    assert m.peak_force <= 1.0 and m.force_limited > 0  # the hand pushes 1.2 N at rest
    log = read_log(report.log_path)
    f_c, f_h = np.asarray(log["f_c"]), np.asarray(log["f_h"])
    cur, t = np.asarray(log["current"]), np.asarray(log["t_ns"]) * 1e-9
    assert not f_h.any() and np.array_equal(f_c, np.asarray(log["f_e"]))
    assert np.abs(cur).max() <= 1.0  # 1 N at 1 N/A
    assert np.all(np.abs(f_c[t > 0.7 + 1e-9]) <= 1.0 * (0.8 - t[t > 0.7 + 1e-9]) / 0.1 + 1e-12)
    # the observer's E is the work of the force rendered: ΔE = Δx f_c - T f_c v_m (eq. 8)
    x, v_m, dE = np.asarray(log["x"]), np.asarray(log["v_m"]), np.asarray(log["dE"])
    expect = (x[1:] - x[:-1]) * f_c[:-1] - T * f_c[:-1] * v_m[:-1]
    assert np.array_equal(dE[1:], expect)
    summary = log.metadata["hapticd.summary"]
    assert float(summary["contact_time"]) == m.contact_time and "pc_active" in summary


def test_a_scene_without_a_wall_ahead_prints_no_contact_figures(cli, tmp_path):
    # a texture and a damper: never in contact, so "contacts 0", "contact time 0 s",
    # "E drift in contact 0 W" would read as measured; the summary says why they are not
    p = cli("run", "hapkit-texture", "--pc", "on", "--duration", "0.2", "--out",
            str(tmp_path))
    assert p.returncode == 0, p.stderr
    rows = {line.split("  ")[0]: line for line in p.stdout.splitlines()}
    assert "no wall ahead in this scene" in rows["contacts"]
    for wall_figure in ("contact time", "peak penetration", "E drift in contact",
                        "PC active in contact"):
        assert wall_figure not in rows, p.stdout
    for figure in ("peak force rendered", "E final", "E min", "force limited"):
        assert figure in rows, p.stdout
    # a wall in the scene: its contact figures, as ever
    p = cli("run", "--pc", "on", "--duration", "0.2", "--out", str(tmp_path), "--set",
            "protocol.kind=interactive")
    assert p.returncode == 0 and "no wall ahead" not in p.stdout
    assert "contact time" in p.stdout and "E drift in contact" in p.stdout


def test_a_session_without_a_hand_renders_nothing(tmp_path):
    cfg = load_config(None, ["protocol.kind=interactive", "protocol.duration=0.2"])
    report = run_wall_hit(cfg, True, tmp_path, stamp="t")
    assert report.metrics.contacts == 0 and report.metrics.peak_force == 0.0


def test_an_interactive_log_replays_bit_for_bit_and_with_other_gains(cli, tmp_path):
    cfg = interactive("safety.interactive_force_limit=1.0")
    log = run_wall_hit(cfg, True, tmp_path, stamp="t").log_path
    rep = replay(log)
    assert all(d.identical for d in rep.differences())
    ref = replay_reference(rep.log["counts"], rep.log["t_ns"], rep.config, True)
    for name in ("v_m", "f_c", "E", "flags"):
        assert bits(ref[name]) == bits(rep.signals[name]) if name != "flags" else \
            np.array_equal(ref[name], rep.signals[name])
    other = replay(log, ["wall.stiffness=5000"])
    assert not all(d.identical for d in other.differences())
    p = cli("replay", str(log), "--out", str(tmp_path / "r.mcap"))
    assert p.returncode == 0, p.stderr


def test_a_stopped_session_replays_from_its_stopping_flag():
    cfg = interactive("protocol.duration=0", "protocol.ramp_out=0.05")
    counts = np.full(3000, 2300, np.int64)  # held 0.3 mm in the wall
    t_ns = np.arange(3000, dtype=np.int64) * 100_000
    live = make_controller(cfg, True)
    flags, f_c = [], []
    for k, t in zip(counts.tolist(), t_ns.tolist()):
        if t == 200_000_000:  # the stop, 0.2 s in
            live.stop(t * 1e-9)
        live.step(k, t * 1e-9)
        flags.append(live.flags)
        f_c.append(live.f_c)
    stop_ns = stop_time(np.array(flags), t_ns)
    assert stop_ns == 200_000_000
    out = replay_signals(counts, t_ns, cfg, True, np.zeros(3000), stop_ns=stop_ns)
    assert bits(out["f_c"]) == bits(f_c) and list(out["flags"]) == flags
    assert out["f_c"][2500] == 0.0 and out["f_c"][2000] > 0.0  # ramped out by 0.25 s


# -- the loop: a stop runs on for the ramp-out; an e-stop does not --------------------
def stopped_run(cfg, stop_at, then=None, board=False, n=20_000):
    """An interactive session on the sim driver and a real-time clock (fake time), the
    control word set to STOP before tick ``stop_at`` and to ``then`` 100 ticks later."""
    from test_realtime_clock import FakeTime, clock

    from hapticd.realtime.clock import BoardClock, STOP
    from hapticd.realtime.loop import BatchSink, run_loop

    control = memoryview(bytearray(8)).cast("q")
    clk = BoardClock(10_000, control=control) if board else clock(FakeTime(), control=control)
    driver = SimDriver(cfg.device, cfg.driver.params, 10_000.0)
    driver.open()
    driver.enable()
    records = []
    ctrl = make_controller(cfg, True)
    real_step = ctrl.step

    def step(counts, t):  # the supervisor writes the word between ticks
        k = round(t * 1e4)
        if k == stop_at - 1:
            control[0] = STOP
        if then is not None and k == stop_at + 99:
            control[0] = then
        return real_step(counts, t)

    ctrl.step = step
    result = run_loop(driver, ctrl, Safety.for_config(cfg), clk,
                      BatchSink(1000, [lambda r: records.append(r.copy())]), n)
    driver.close()
    return result, np.concatenate(records)


def test_a_stop_runs_the_ramp_out_then_ends_cleanly():
    cfg = interactive("protocol.duration=0", "protocol.ramp_out=0.05", "driver.hand_hold=60")
    for board in (False, True):
        result, rec = stopped_run(cfg, 6000, board=board)
        assert result.cause is None and len(rec) == 6500  # 0.05 s of ramp at gain 1
        flags, f_c = rec["flags"], rec["f_c"]
        assert (flags[6000:] & STOPPING).all() and not (flags[:6000] & STOPPING).any()
        held = np.abs(f_c[5900:6000]).mean()  # the hand presses ~1.2 N into the wall
        assert held > 0.5 and abs(f_c[-1]) < 0.02 * held


def test_an_estop_during_the_ramp_out_ends_the_run_at_once():
    from hapticd.realtime.clock import ESTOP

    cfg = interactive("protocol.duration=0", "protocol.ramp_out=0.05", "driver.hand_hold=60")
    result, rec = stopped_run(cfg, 6000, then=ESTOP)
    assert result.cause.reason == "estop" and len(rec) == 6101
    assert rec["flags"][-1] & FAULT and rec["current"][-1] == 0.0
    assert np.abs(rec["f_c"][-50:-1]).mean() > 0.3  # cut while still rendering


def test_the_wall_hit_still_stops_after_the_current_tick():
    result, rec = stopped_run(load_config(None, ["protocol.duration=2"]), 3000)
    assert result.cause is None and len(rec) == 3000


def test_the_meter_counts_contacts_time_force_and_the_energy_in_contact():
    from hapticd.control.metrics import InteractiveMeter

    n = 10
    rec = {"t_ns": np.arange(n) * 100_000, "x": np.full(n, 0.0021),
           "flags": np.array([0, 4, 4, 0, 4, 4, 4, 0, 0, 4 | FORCE_LIMITED], np.uint32),
           "v_c": np.array([0, 0.1, 0, 0, 0.2, 0, 0, 0, 0, 0.1]),
           "dE": np.array([1.0, -1, -2, 5, -1, 0, 0, 7, 0, -1]) * 1e-6,
           "f_c": np.array([0, 1, 2, 0, -3, 1, 1, 0, 0, 4.0])}
    rec["E"] = np.cumsum(rec["dE"])
    whole, parts = InteractiveMeter(1e-4, 0.002), InteractiveMeter(1e-4, 0.002)
    whole.update(rec)
    for i, j in ((0, 2), (2, 2), (2, 5), (5, 10)):  # batches split anywhere, empty ones too
        parts.update({k: v[i:j] for k, v in rec.items()})
    for m in (whole.result(), parts.result()):
        assert m.ticks == 10 and m.contacts == 3 and m.contact_time == pytest.approx(6e-4)
        assert m.peak_force == 4.0 and m.peak_penetration == pytest.approx(1e-4)
        assert m.E_drift_contact == pytest.approx(-5e-6 / 6e-4)  # only the contact ticks
        assert m.pc_active == pytest.approx(3 / 6) and m.force_limited == 1
        assert m.E_final == pytest.approx(8e-6) and m.E_min == pytest.approx(-2e-6)


def test_the_keys_read_a_terminal_in_cbreak_mode_and_restore_it():
    import os
    import pty
    import termios

    from hapticd.cli.keys import SessionKeys

    master, slave = pty.openpty()
    try:
        with os.fdopen(os.dup(slave), "rb", buffering=0) as stream:
            before = termios.tcgetattr(slave)
            assert before[3] & termios.ICANON  # a line-buffered terminal
            with SessionKeys(stream) as keys:
                assert not termios.tcgetattr(slave)[3] & termios.ICANON  # keys at once
                assert keys.poll(0.05) is None
                for key, action in ((b"s", "stop"), (b" ", "estop"), (b"e", "estop"),
                                    (b"\r", "estop"), (b"x", None), (b"q", "quit")):
                    os.write(master, key)
                    assert keys.poll(1.0) == action, key
            assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_every_trip_still_applies_in_an_interactive_session(tmp_path):
    # the hand presses 0.1 mm into the wall: past a workspace limit set there, the same
    # workspace fault as ever, zero current at once
    cfg = interactive("safety.workspace_max=0.0021")
    report = run_wall_hit(cfg, True, tmp_path, stamp="t")
    assert report.fault is not None and "workspace" in report.fault
    log = read_log(report.log_path)
    assert np.asarray(log["flags"])[-1] & FAULT and np.asarray(log["current"])[-1] == 0.0
    assert np.asarray(log["x"])[-2] <= 0.0021 and len(log["t_ns"]) < 8000
