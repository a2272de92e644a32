"""A scene of virtual objects through the whole of hapticd: the config section, every
protocol, the controller's batch form, the ΔP-PC keeping a scene passive under the
sim driver's hand, replay, the sweep (compiled and not) and the bundled scenes."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hapticd.config import ConfigError, bundled_configs, config_from_dict, load_config
from hapticd.control.controller import WallHitController, make_controller
from hapticd.control.flags import CONTACT
from hapticd.control.scene import Scene
from hapticd.control.wall import VirtualWall
from hapticd.logs.reader import read_log
from hapticd.logs.replay import replay
from hapticd.runs.offline import run_wall_hit

T = 1e-4
# a wall, a texture and detents: stiff enough that Levant's estimate (the paper's gains)
# makes the rendering active in an interactive session
ACTIVE = ["scene.1.kind=wall", "scene.1.stiffness=20000", "scene.2.kind=texture",
          "scene.2.wavelength=0.0005", "scene.2.amplitude=0.5", "scene.3.kind=detents",
          "scene.3.stiffness=2000", "scene.3.spacing=0.002", "scene.3.position=-0.008"]
HAND = ["protocol.kind=interactive", "protocol.duration=1.4", "protocol.ramp_in=0.05",
        "protocol.ramp_out=0.05", "protocol.start_distance=0.008",
        "driver.hand_stiffness=300", "driver.hand_damping=3", "driver.hand_mass=0.3",
        "driver.hand_target=0.012", "driver.hand_at=0.05", "driver.hand_hold=0.3"]
FIVE = [*ACTIVE, "scene.4.kind=damper", "scene.4.damping=1", "scene.5.kind=mass",
        "scene.5.mass=0.1", "scene.5.stiffness=300", "scene.5.damping=1"]


def bits(values) -> bytes:
    return b"".join(struct.pack("<d", float(v)) for v in values)


# -- the config ------------------------------------------------------------------------
def test_a_scene_reads_from_yaml_and_round_trips_through_set():
    raw = {"scene": [{"kind": "wall", "stiffness": 5000, "damping": 2},
                     {"kind": "texture", "wavelength": "1e-3", "amplitude": 0.2},
                     {"kind": "wall", "side": "behind", "position": -0.01}]}
    cfg = config_from_dict(raw, "s.yaml")
    assert [cfg.scene.kind(i) for i in range(3)] == ["wall", "texture", "wall"]
    assert (cfg.wall.stiffness, cfg.wall.damping) == (5000.0, 2.0)  # the first wall ahead
    assert "wall" not in cfg.to_dict() and "wall.stiffness" not in cfg.flat()
    flat = cfg.flat()
    assert flat["scene.2.wavelength"] == "0.001" and flat["scene.3.side"] == "behind"
    again = config_from_dict({}, "log", [f"{k}={v}" for k, v in flat.items()])
    assert again.scene == cfg.scene and again.wall == cfg.wall
    # wall.* on a scene sets its first wall ahead; scene.N.key one object
    more = config_from_dict(raw, "s.yaml", ["wall.stiffness=7000", "scene.2.amplitude=0.5"])
    assert more.scene.objects[0].stiffness == 7000.0 and more.scene.objects[1].amplitude == 0.5


@pytest.mark.parametrize("raw, sets, message", [
    ({"scene": [{"kind": "spring", "stifness": 3}]}, [], "scene.1.stifness: unknown key"),
    ({"scene": [{"kind": "knob"}]}, [], "scene.1.kind: must be one of 'wall'"),
    ({"scene": [{"kind": "texture", "wavelength": 0}]}, ["protocol.kind=interactive"],
     "scene.1.wavelength: must be a number > 0 and <= 1 (m), got 0"),
    ({"scene": {"kind": "wall"}}, [], "scene: must be a list of objects"),
    ({"scene": [{"kind": "damper"}] * 9}, [], "at most 8 objects"),
    ({"scene": [{"kind": "damper"}]}, [], "pushes the handle into the scene's first wall"),
    ({"scene": [{"kind": "wall"}], "wall": {"stiffness": 3}}, [], "wall: a config with a scene"),
    ({}, ["scene.2.kind=wall"], "the scene has 0 objects: scene.1.kind adds one"),
    ({}, ["scene.0.kind=wall"], "objects are numbered 1 to 8"),
    ({}, ["scene.1=3"], "scene keys are scene.N.key"),
    ({"scene": [{"kind": "profile", "forces": [1]}]}, ["protocol.kind=interactive"],
     "s.yaml: scene.1.forces: must be a list of 2 to 64 numbers, each >= -1000 and <= 1000 "
     "(N), e.g. [0, 0.5, 0, -0.5], got 1 item"),
    ({"scene": [{"kind": "profile", "forces": [0, 0.5, "x"]}]}, ["protocol.kind=interactive"],
     "s.yaml: scene.1.forces: item 3: must be a number >= -1000 and <= 1000 (N), got 'x'"),
    ({"scene": [{"kind": "profile", "forces": [0, 2000]}]}, ["protocol.kind=interactive"],
     "scene.1.forces: item 2: must be a number >= -1000 and <= 1000 (N), got 2000"),
    ({"scene": [{"kind": "profile", "forces": {"a": 1}}]}, ["protocol.kind=interactive"],
     "scene.1.forces: must be a list of 2 to 64 numbers"),
    ({}, ["protocol.kind=interactive", "scene.1.kind=profile", "scene.1.forces=[0, nan]"],
     "--set scene.1.forces=[0, nan]: scene.1.forces: item 2: must be a number"),
])
def test_a_bad_scene_is_one_clear_line(raw, sets, message):
    with pytest.raises(ConfigError) as info:
        config_from_dict(raw, "s.yaml", sets)
    assert message in str(info.value) and len(str(info.value).splitlines()) == 1


def test_a_one_wall_scene_is_the_wall_bit_for_bit(tmp_path):
    wall = run_wall_hit(load_config(None), True, tmp_path, stamp="a")
    scene = run_wall_hit(load_config(None, ["scene.1.kind=wall"]), True, tmp_path, stamp="b")
    a, b = read_log(wall.log_path), read_log(scene.log_path)
    for name in ("x", "v_m", "f_e", "E", "flags"):
        assert np.array_equal(np.asarray(a[name]), np.asarray(b[name])), name


# -- every protocol ---------------------------------------------------------------------
def test_the_wall_hit_goes_into_the_first_wall_ahead(tmp_path):
    cfg = load_config(None, ["scene.1.kind=wall", "scene.1.side=behind",
                             "scene.1.position=-0.01", "scene.2.kind=damper",
                             "scene.3.kind=wall", "scene.3.position=0.004",
                             "scene.4.kind=spring", "scene.4.position=0.005"])
    c = WallHitController(cfg)
    objs = c.wall.objects()
    assert isinstance(c.wall, Scene) and c._x_wall == 0.002 == objs[2].position
    assert objs[0].position == pytest.approx(-0.012) and objs[3].position == pytest.approx(0.003)
    c.step(2100, 0.0)
    assert c.flags & CONTACT
    report = run_wall_hit(cfg, True, tmp_path, stamp="t")
    assert report.metrics.first_contact is not None


def test_in_contact_starts_preloaded_on_the_first_wall():
    cfg = load_config(None, ["protocol.kind=in_contact", "scene.1.kind=texture",
                             "scene.2.kind=wall", "scene.2.stiffness=4000",
                             "scene.2.position=0.003"])
    c = WallHitController(cfg)
    assert c._x_wall == pytest.approx(-2.0 / 4000.0)  # f_h / K of the scene's wall
    assert c.wall.objects()[0].position == pytest.approx(-0.0005 - 0.003)
    with pytest.raises(ConfigError, match="first wall"):
        load_config(None, ["protocol.kind=in_contact", "scene.1.kind=spring"])


@pytest.mark.parametrize("pc", [True, False], ids=["pc-on", "pc-off"])
@settings(max_examples=20, deadline=None)
@given(steps=st.lists(st.integers(-40, 40), min_size=1, max_size=200), data=st.data())
def test_the_controller_batch_with_a_scene_is_n_steps(pc, steps, data):
    cfg = load_config(None, FIVE[:-7] + ["scene.3.position=0", "scene.4.kind=mass"])
    counts = (1900 + np.cumsum(steps)).astype(np.int64)
    ts = np.arange(len(counts)) * T
    one, blocks = WallHitController(cfg, pc), WallHitController(cfg, pc)
    expect = {n: [] for n in ("v_m", "f_e", "E", "current")}
    for k, tk in zip(counts.tolist(), ts.tolist()):
        one.step(k, tk)
        for n, v in zip(expect, (one.v_m, one.f_e, one.pc.E, one.current)):
            expect[n].append(v)
    cut = data.draw(st.integers(0, len(counts)))
    parts = [blocks.batch(counts[:cut], ts[:cut]), blocks.batch(counts[cut:], ts[cut:])]
    for n in expect:
        assert bits(np.concatenate([p[n] for p in parts])) == bits(expect[n]), n
    mass_one, mass_blocks = one.wall.objects()[3], blocks.wall.objects()[3]
    assert (mass_one.y, mass_one.w) == (mass_blocks.y, mass_blocks.w)


def test_a_chirp_renders_no_scene():
    cfg = load_config(None, ["protocol.kind=chirp", "scene.1.kind=texture"])
    c = WallHitController(cfg)
    assert type(c.wall) is VirtualWall and c.wall.position == math.inf


# -- the ΔP-PC keeps an active scene passive ------------------------------------------
E_BOUND = 2e-4  # J: what the PC on lets the observer's E go below 0 (PC off: > 1 mJ)


def test_the_pc_keeps_an_active_scene_passive_under_the_hand(tmp_path):
    """A wall + a texture + detents, Levant at the paper's gains (α 12, λ 5), the sim
    driver's hand pressing in and letting go: with the PC off the observer's E drains
    (the rendering is active); with the PC on (variant ve: the paper's eq. 10 has a
    period-two mode that loses more than it saves here, as on a stiff wall alone) E
    stays above -E_BOUND."""
    cfg = load_config(None, [*HAND, *ACTIVE, "passivity.variant=ve"])
    assert (cfg.estimator.kind, cfg.estimator.alpha, cfg.estimator.lam) == ("levant", 12.0, 5.0)
    E = {}
    for pc in (False, True):
        report = run_wall_hit(cfg, pc, tmp_path, stamp=str(pc))
        assert report.fault is None and report.metrics.contacts >= 1
        log = read_log(report.log_path)
        E[pc] = np.asarray(log["E"])
        x = np.asarray(log["x"])
        assert x.max() > 0.0085  # pressed into the wall, over the texture and detents
    assert E[False][-1] < -1e-3 and E[False].min() < -5 * E_BOUND  # active
    assert E[True].min() >= -E_BOUND  # passive, to the stated bound


# -- replay and the sweep --------------------------------------------------------------
def test_a_scene_log_replays_bit_for_bit_and_with_another_scene(tmp_path):
    cfg = load_config(None, ["protocol.duration=0.2", *FIVE])
    log = run_wall_hit(cfg, True, tmp_path, stamp="t").log_path
    rep = replay(log)
    assert all(d.identical for d in rep.differences())
    other = replay(log, ["scene.2.amplitude=0.1"])
    assert not all(d.identical for d in other.differences())


def test_a_sweep_reaches_into_the_scene_compiled_as_not():
    from hapticd.sweep.engine import run_point
    from hapticd.sweep.grid import Grid, parse_axis

    base = load_config(None, ["protocol.duration=0.05", *FIVE])
    grid = Grid(base, None, (), [parse_axis("scene.2.amplitude=0.1,0.9"),
                                 parse_axis("wall.damping=2,20")])
    cfgs = [grid.config(values)[0] for _, values in grid.points()]
    assert [(c.scene.objects[1].amplitude, c.scene.objects[0].damping) for c in cfgs] == \
        [(0.1, 2.0), (0.1, 20.0), (0.9, 2.0), (0.9, 20.0)]
    assert "--set scene.2.amplitude=0.9" in grid.set_line((0.9, 2.0))
    behind = load_config(None, ["protocol.duration=0.05", "scene.1.kind=wall",
                                "scene.2.kind=wall", "scene.2.side=behind",
                                "scene.2.position=-0.001", "scene.2.stiffness=100",
                                "scene.3.kind=profile", "scene.3.forces=[0, 0.4, -0.3]"])
    from hapticd.sweep.engine import Engine

    engine = Engine(True)
    for cfg in [*cfgs[::3], behind]:  # the handle starts inside the wall behind; a profile
        compiled = engine._run(cfg, True, True)  # the compiled loop only, no fallback
        plain = run_point(cfg, True, compiled=False)
        assert compiled.fault is None and repr(compiled.metrics) == repr(plain.metrics)


def test_the_bundled_scenes_load_and_run():
    scenes = [n for n in bundled_configs() if n.startswith(("hapkit-", "detent"))]
    assert len(scenes) >= 7
    for name in scenes:
        cfg = load_config(bundled_configs()[name], ["protocol.duration=0.05"])
        assert cfg.scene.objects, name
        c = make_controller(cfg)
        for k in range(200):
            c.step(k * 20, k * T)  # swept over 4 mm: every object acts
        assert math.isfinite(c.f_e), name


# -- the log: each object's force -------------------------------------------------------
def test_the_log_carries_each_objects_force_decoded_as_foxglove_would(tmp_path):
    import re
    from importlib import resources

    from google.protobuf import descriptor_pb2
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from hapticd.logs.scene_topic import SCENE_SCHEMA_DATA, SCENE_TOPIC, read_scene
    from hapticd.logs.state import read_states

    cfg = load_config(None, ["protocol.duration=0.3", *FIVE])
    path = run_wall_hit(cfg, True, tmp_path, stamp="t").log_path
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [m for _, _, _, m in reader.iter_decoded_messages(topics=[SCENE_TOPIC])]
    cols, state = read_scene(str(path)), read_states(str(path))
    assert len(msgs) == len(cols["t"]) == len(state["t"]) == 300  # at log.state_rate
    assert [m.tick for m in msgs] == cols["tick"].tolist() == state["tick"].tolist()
    assert [m.f_5 for m in msgs] == cols["f_5"].tolist() and not cols["f_6"].any()
    # the forces the loop added up, in its order, to the f_e it rendered
    total = cols["f_1"]
    for n in range(2, 6):
        total = total + cols[f"f_{n}"]
    assert np.array_equal(total, state["f_e"]) and cols["f_2"].any() and cols["f_5"].any()
    # the shipped .proto says what the encoder writes
    text = (resources.files("hapticd.logs") / "proto" / "hapticd" / "scene.proto").read_text()
    declared = re.findall(r"^\s+(\w+) (\w+) = (\d+);", text, re.M)
    fd = descriptor_pb2.FileDescriptorSet.FromString(SCENE_SCHEMA_DATA).file[0]
    types = {1: "double", 16: "sfixed64"}
    assert [(t, n, int(k)) for t, n, k in declared] == [
        (types[f.type], f.name, f.number) for f in fd.message_type[0].field]


def test_a_log_without_a_scene_has_no_scene_channel_and_plot_says_so(tmp_path, cli):
    plain = run_wall_hit(load_config(None, ["protocol.duration=0.05"]), True, tmp_path,
                         stamp="a").log_path
    assert "/hapticd/scene" not in read_log(plain).channels
    p = cli("plot", str(plain), "--signals", "scene", "-o", str(tmp_path / "a.png"))
    assert p.returncode == 2 and "needs a run with a scene" in p.stderr
    scene = run_wall_hit(load_config(None, ["protocol.duration=0.05", *FIVE]), True,
                         tmp_path, stamp="b").log_path
    p = cli("plot", str(scene), "--signals", "x,scene", "-o", str(tmp_path / "b.png"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "b.png").stat().st_size > 10_000


@pytest.mark.parametrize("scene", [
    [{"kind": [1, 2]}], [{"kind": {"a": 1}}], [None], [[]], [{"kind": "wall", 5: 3}],
    [{"kind": "wall", "stiffness": "1e400"}], [{"kind": "wall", "side": ["ahead"]}],
    [{"kind": "mass", "mass": 0}], "wall", 3, [{"kind": "wall"}] * 100,
])
def test_a_hostile_scene_is_refused_in_words(scene):
    with pytest.raises(ConfigError) as info:
        config_from_dict({"scene": scene}, "s.yaml", ["protocol.kind=interactive"])
    assert all(line.startswith("s.yaml: scene") for line in str(info.value).splitlines())


@pytest.mark.parametrize("sets", [["scene.1.kind=[1, 2]"], ["scene.1.kind={a: 1}"],
                                  ["scene.99999999999999999999.kind=wall"],
                                  ["scene.1.kind=wall", "scene.1.x.y=3"], ["scene..kind=wall"]])
def test_a_hostile_scene_override_is_refused_in_words(sets):
    with pytest.raises(ConfigError) as info:
        config_from_dict({}, "s.yaml", sets)
    assert str(info.value).startswith("--set scene") or "scene" in str(info.value)


def test_a_sweep_refuses_a_kind_axis_and_names_a_missing_kind():
    from hapticd.sweep.grid import Grid, parse_axis

    base = load_config(None, FIVE)
    with pytest.raises(ConfigError, match="sweep an object's keys, not its kind"):
        Grid(base, None, (), [parse_axis("scene.2.kind=texture,spring")])
    with pytest.raises(ConfigError, match=r"scene.6: no kind \(scene.6.kind: one of"):
        Grid(base, None, (), [parse_axis("scene.6.amplitude=1,2")])


def test_a_profile_reads_from_yaml_and_round_trips_through_set():
    raw = {"scene": [{"kind": "profile", "wavelength": 0.003, "forces": [0, "1e-1", -0.25, 1]}]}
    cfg = config_from_dict(raw, "s.yaml", ["protocol.kind=interactive"])
    assert cfg.scene.objects[0].forces == (0.0, 0.1, -0.25, 1.0)
    flat = cfg.flat()
    assert flat["scene.1.forces"] == "[0.0, 0.1, -0.25, 1.0]"
    again = config_from_dict({}, "log", [f"{k}={v}" for k, v in flat.items()])
    assert again.scene == cfg.scene
    c = make_controller(cfg)
    assert c.wall.force(c.wall.position + 0.00075, 0.0) == pytest.approx(0.1)
