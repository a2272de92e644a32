"""Each scene object's force law against its formula on a known trajectory, its batch
form bit for bit with its per-sample form (hypothesis), and the virtual mass's step
against the exact solution."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hapticd.control.objects import (Bump, Damper, Detents, Friction, Profile, Spring,
                                     Texture, VirtualMass, expm)
from hapticd.control.scene import SCENES, Scene, make_object
from hapticd.control.scene_params import (BumpObject, DamperObject, DetentObject,
                                          FrictionObject, MassObject, ProfileObject,
                                          SpringObject, TextureObject, WallObject)
from hapticd.control.wall import VirtualWall, WallBehind

T = 1e-4
# a known trajectory: 0.2 s of a sweep over ±6 mm around 1 mm, and its velocity
t = np.arange(2000) * T
X = 1e-3 + 6e-3 * np.sin(2 * np.pi * 3.0 * t)
V = 6e-3 * 2 * np.pi * 3.0 * np.cos(2 * np.pi * 3.0 * t)
ORIGIN = 0.5e-3  # the protocol's shift of the scene


def bits(values) -> bytes:
    return b"".join(struct.pack("<d", float(v)) for v in values)


def state(obj) -> dict:
    """An object's attributes, floats by their bytes."""
    return {k: bits(v if isinstance(v, tuple) else [v]) for k, v in vars(obj).items()}


def per_sample(obj, x=X, v=V) -> np.ndarray:
    return np.array([obj.force(a, b) for a, b in zip(x.tolist(), v.tolist())])


def test_a_wall_ahead_and_a_wall_behind():
    ahead = make_object(WallObject(position=1e-3, stiffness=5e3, damping=4.0), ORIGIN, T)
    behind = make_object(WallObject(position=-2e-3, stiffness=3e3, damping=2.0,
                                    side="behind"), ORIGIN, T)
    assert type(ahead) is VirtualWall and type(behind) is WallBehind
    d = X - 1.5e-3
    assert np.allclose(per_sample(ahead), np.where(d > 0, 5e3 * d + 4.0 * V, 0.0), rtol=1e-12)
    d = X + 1.5e-3
    f = per_sample(behind)
    assert np.allclose(f, np.where(d < 0, 3e3 * d + 2.0 * V, 0.0), rtol=1e-12)
    assert (f <= 2.0 * np.abs(V)).all() and (f < 0).any()  # it pushes towards +x


def test_a_spring_pulls_to_its_set_point():
    s = make_object(SpringObject(position=2e-3, stiffness=300.0), ORIGIN, T)
    assert type(s) is Spring
    assert np.allclose(per_sample(s), 300.0 * (X - 2.5e-3), rtol=1e-12, atol=1e-15)


def test_a_damper_is_b_times_v():
    d = make_object(DamperObject(damping=7.0), ORIGIN, T)
    assert type(d) is Damper and np.array_equal(per_sample(d), 7.0 * V)


def test_friction_is_coulomb_within_a_band_plus_viscous():
    f = make_object(FrictionObject(coulomb=0.8, viscous=2.0, band=0.01), ORIGIN, T)
    assert type(f) is Friction
    expect = 0.8 * np.clip(V / 0.01, -1, 1) + 2.0 * V
    got = per_sample(f)
    assert np.allclose(got, expect, rtol=1e-12, atol=1e-15)
    fast = np.abs(V) > 0.01
    assert np.allclose(got[fast], 0.8 * np.sign(V[fast]) + 2.0 * V[fast])  # against the motion


def test_detents_spring_to_the_nearest_notch():
    det = make_object(DetentObject(position=0.3e-3, spacing=2e-3, stiffness=1500.0), ORIGIN, T)
    assert type(det) is Detents
    d = X - 0.8e-3
    nearest = 2e-3 * np.round(d / 2e-3)
    got = per_sample(det)
    assert np.allclose(got, 1500.0 * (d - nearest), rtol=1e-9, atol=1e-9)
    assert np.abs(got).max() <= 1500.0 * 1e-3 * (1 + 1e-12)  # K s / 2 at most
    # zero at every notch, pushing back towards it on both sides
    for n in (-2, 0, 3):
        notch = 0.8e-3 + n * 2e-3
        assert abs(det.force(notch, 0.0)) < 1e-12
        assert det.force(notch + 1e-4, 0.0) > 0 > det.force(notch - 1e-4, 0.0)


def test_a_bump_and_a_valley_are_gaussian_slopes():
    hill = make_object(BumpObject(position=1e-3, width=1e-3, force=2.0), ORIGIN, T)
    assert type(hill) is Bump
    u = (X - 1.5e-3) / 1e-3
    expect = -2.0 * math.sqrt(math.e) * u * np.exp(-u * u / 2)
    assert np.allclose(per_sample(hill), expect, rtol=1e-12, atol=1e-15)
    assert hill.force(0.5e-3, 0.0) == pytest.approx(2.0)  # |F| at one width before the top
    assert hill.force(2.5e-3, 0.0) == pytest.approx(-2.0)
    valley = make_object(BumpObject(position=1e-3, width=1e-3, force=-2.0), ORIGIN, T)
    assert valley.force(0.5e-3, 0.0) == pytest.approx(-2.0)  # pulls down into it


def test_a_texture_is_a_spatial_sinusoid():
    tex = make_object(TextureObject(position=0.0, wavelength=1e-3, amplitude=0.4), ORIGIN, T)
    assert type(tex) is Texture
    expect = 0.4 * np.sin(2 * np.pi * (X - ORIGIN) / 1e-3)
    assert np.allclose(per_sample(tex), expect, rtol=1e-9, atol=1e-12)


def test_a_profile_texture_interpolates_its_points_over_each_period():
    forces = (0.0, 0.6, -0.2, 0.3, -0.5)
    prof = make_object(ProfileObject(position=-1e-3, wavelength=2e-3, forces=forces),
                       ORIGIN, T)
    assert type(prof) is Profile
    # the formula: F at n evenly spaced points of each period, linear between, repeating
    period = np.append(forces, forces[0])
    grid = np.linspace(0.0, 2e-3, len(forces) + 1)
    expect = np.interp((X - (ORIGIN - 1e-3)) % 2e-3, grid, period)
    assert np.allclose(per_sample(prof), expect, rtol=1e-9, atol=1e-12)
    # at the points themselves, each period: F_i (to the last bits of the remainder)
    for k in (-3, 0, 2):
        for i, f in enumerate(forces):
            x = ORIGIN - 1e-3 + k * 2e-3 + i * 2e-3 / len(forces)
            assert prof.force(x, 0.0) == pytest.approx(f, abs=1e-9)
    # just below a period's end rounds to n: F_n = F_0, no index past the table
    assert prof.force(np.nextafter(ORIGIN - 1e-3, -1.0), 0.0) == pytest.approx(forces[0])
    with pytest.raises(ValueError):
        prof.batch(np.array([np.inf]), np.zeros(1))


def test_the_virtual_mass_steps_exactly():
    p = MassObject(position=0.0, mass=0.2, stiffness=500.0, damping=0.0, friction=0.0)
    m = make_object(p, ORIGIN, T)
    assert type(m) is VirtualMass and (m.y, m.w) == (ORIGIN, 0.0)
    # the handle held 1 mm from the mass: it oscillates about the handle, undamped
    x = ORIGIN + 1e-3
    w0 = math.sqrt(500.0 / 0.2)
    for k in range(1, 3001):
        f = m.force(x, 0.0)
        assert f == pytest.approx(500.0 * 1e-3 * math.cos(w0 * (k - 1) * T), abs=1e-9)
    # the handle at constant speed: with damping, the mass trails it by the steady lag
    p = MassObject(position=0.0, mass=0.2, stiffness=500.0, damping=3.0, friction=1.0)
    m = make_object(p, 0.0, T)
    v = 0.05
    for k in range(50000):  # 5 s: the transient is gone (time constant ~0.1 s)
        f = m.force(v * k * T, v)
    # steady state: ÿ = 0, ẏ = v, so the coupling force balances the ground damper b v
    assert f == pytest.approx(1.0 * v, rel=1e-6) and m.w == pytest.approx(v, rel=1e-9)


def test_expm_is_the_exponential():
    a = np.array([[0.0, 1.0], [-4.0, -0.4]])
    e = expm(a * 0.3)
    w, vecs = np.linalg.eig(a * 0.3)
    assert np.allclose(e, (vecs @ np.diag(np.exp(w)) @ np.linalg.inv(vecs)).real, rtol=1e-13)
    assert np.allclose(expm(a * 0.6), e @ e, rtol=1e-13)  # the semigroup


# -- batch forms, bit for bit -------------------------------------------------------------
position = st.one_of(st.floats(-8e-3, 8e-3), st.sampled_from([0.0, -0.0, 1e-3, 0.5e-3]))
velocity = st.one_of(st.floats(-1.0, 1.0), st.sampled_from([0.0, -0.0, 0.005, -0.005]))
OBJECTS = {
    "wall": st.builds(WallObject, position=st.floats(-3e-3, 3e-3), stiffness=st.floats(0, 2e4),
                      damping=st.floats(0, 50), side=st.sampled_from(["ahead", "behind"])),
    "spring": st.builds(SpringObject, position=st.floats(-3e-3, 3e-3),
                        stiffness=st.floats(0, 2e4)),
    "damper": st.builds(DamperObject, damping=st.floats(0, 50)),
    "friction": st.builds(FrictionObject, coulomb=st.floats(0, 5), viscous=st.floats(0, 10),
                          band=st.floats(1e-4, 0.1)),
    "detents": st.builds(DetentObject, position=st.floats(-3e-3, 3e-3),
                         spacing=st.floats(1e-4, 5e-3), stiffness=st.floats(0, 1e4)),
    "bump": st.builds(BumpObject, position=st.floats(-3e-3, 3e-3), width=st.floats(1e-4, 5e-3),
                      force=st.floats(-5, 5)),
    "texture": st.builds(TextureObject, position=st.floats(-3e-3, 3e-3),
                         wavelength=st.floats(1e-4, 5e-3), amplitude=st.floats(0, 5)),
    "profile": st.builds(ProfileObject, position=st.floats(-3e-3, 3e-3),
                         wavelength=st.floats(1e-4, 5e-3),
                         forces=st.lists(st.floats(-5, 5), min_size=2, max_size=64).map(tuple)),
    "mass": st.builds(MassObject, position=st.floats(-3e-3, 3e-3), mass=st.floats(0.01, 2),
                      stiffness=st.floats(0, 2e4), damping=st.floats(0, 50),
                      friction=st.floats(0, 10)),
}


@pytest.mark.parametrize("kind", list(OBJECTS))
@settings(max_examples=40, deadline=None)
@given(data=st.data(), ticks=st.lists(st.tuples(position, velocity), max_size=120))
def test_each_batch_form_is_its_per_sample_form_bit_for_bit(kind, data, ticks):
    params = data.draw(OBJECTS[kind])
    one, blocks = make_object(params, ORIGIN, T), make_object(params, ORIGIN, T)
    x = np.array([a for a, _ in ticks], np.float64)
    v = np.array([b for _, b in ticks], np.float64)
    expect = [one.force(a, b) for a, b in ticks]
    cut = data.draw(st.integers(0, len(ticks)))  # two blocks: a state carries over
    got = np.concatenate([blocks.batch(x[:cut], v[:cut]), blocks.batch(x[cut:], v[cut:])])
    assert bits(got) == bits(expect)
    assert state(blocks) == state(one)


@settings(max_examples=40, deadline=None)
@given(data=st.data(), ticks=st.lists(st.tuples(position, velocity), max_size=80))
def test_a_scene_adds_its_objects_left_to_right_in_both_forms(data, ticks):
    n = data.draw(st.integers(2, 8))
    params = [data.draw(st.one_of(*OBJECTS.values())) for _ in range(n)]
    one = SCENES[n]([make_object(p, ORIGIN, T) for p in params])
    blocks = SCENES[n]([make_object(p, ORIGIN, T) for p in params])
    each = [make_object(p, ORIGIN, T) for p in params]
    x = np.array([a for a, _ in ticks], np.float64)
    v = np.array([b for _, b in ticks], np.float64)
    expect = []
    for a, b in ticks:
        expect.append(one.force(a, b))
        total = each[0].force(a, b)
        for obj in each[1:]:
            total += obj.force(a, b)
        assert bits([total]) == bits([expect[-1]])
    assert bits(blocks.batch(x, v)) == bits(expect)
    one.reset()
    blocks.reset()
    cols = blocks.forces(x, v)
    assert len(cols) == n and bits(sum(cols[1:], cols[0]) if ticks else []) == bits(expect)


def test_a_scene_of_the_wrong_count_is_refused():
    with pytest.raises(ValueError, match="holds 3 objects"):
        SCENES[3]([Damper(DamperObject())])
    assert issubclass(SCENES[5], Scene)


def test_every_law_has_a_record_layout_of_its_own():
    """The sweep's compiled engine maps a numba record type, which is its fields, back
    to the class whose methods it runs: two laws with the same attributes would run
    one's force for both."""
    from hapticd.control.scene_params import OBJECT_KINDS

    layouts = {}
    for kind, cls in OBJECT_KINDS.items():
        for params in (cls(), WallObject(side="behind")) if kind == "wall" else (cls(),):
            obj = make_object(params, 0.0, T)
            layout = tuple((k, type(v)) for k, v in vars(obj).items())
            assert layouts.setdefault(layout, type(obj)) is type(obj), kind
    assert len(layouts) == 10


@settings(max_examples=60, deadline=None)
@given(data=st.data(), ticks=st.lists(st.tuples(position, velocity), max_size=80))
def test_the_inlined_scene_is_the_scene_bit_for_bit(data, ticks):
    """The scene the controller gets (its objects' methods inlined, their constants
    literals; the class's form unpacks them from one tuple) against the written-out
    calls: every force, every state."""
    from hapticd.control.scene_inline import inlined

    n = data.draw(st.integers(2, 8))
    params = [data.draw(st.one_of(*OBJECTS.values())) for _ in range(n)]
    plain = SCENES[n]([make_object(p, ORIGIN, T) for p in params])
    fast = inlined(SCENES[n]([make_object(p, ORIGIN, T) for p in params]))
    if not any(type(p) is ProfileObject for p in params):  # a profile's table: not inlined
        assert type(fast) is not SCENES[n] and isinstance(fast, SCENES[n])
    expect = bits([plain.force(a, b) for a, b in ticks])
    assert bits([fast.force(a, b) for a, b in ticks]) == expect  # the literal form
    assert [state(o) for o in fast.objects()] == [state(o) for o in plain.objects()]
    # the class's form (constants from self._c: what the sweep's engine compiles)
    other = inlined(SCENES[n]([make_object(p, ORIGIN, T) for p in params]))
    assert bits([type(other).force(other, a, b) for a, b in ticks]) == expect
    assert [state(o) for o in other.objects()] == [state(o) for o in plain.objects()]
    fresh = SCENES[n]([make_object(p, ORIGIN, T) for p in params])
    fast.reset()  # the batch form of the inlined scene: its objects', from their state
    x = np.array([a for a, _ in ticks], np.float64)
    v = np.array([b for _, b in ticks], np.float64)
    assert bits(fast.batch(x, v)) == bits([fresh.force(a, b) for a, b in ticks])

def test_the_controller_gets_the_inlined_scene():
    from hapticd.config import load_config
    from hapticd.control.controller import make_controller

    env = make_controller(load_config(None, ["scene.1.kind=wall", "scene.2.kind=mass",
                                             "scene.3.kind=texture"])).wall
    assert type(env).__name__ == "Scene3Inlined" and len(env._c) == 3 + 8 + 3
    assert env.force.__compiled_as__ is type(env).force  # the sweep compiles the class's
