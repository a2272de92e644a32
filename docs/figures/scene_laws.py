"""The scene pages' figures: each object family's force against position (and speed).

    python docs/figures/scene_laws.py [walls springs fields mass pc]   # from the repository root

Writes, next to this script (committed, so that `mkdocs build` needs nothing run first):

* scene-walls.png: a wall ahead, a wall behind, the Hapkit walls either side;
* scene-springs.png: a spring against position, a damper and friction against speed;
* scene-fields.png: detents, a bump and a valley, a texture, a profile against position;
* scene-mass.png: a virtual mass, the force as the handle moves to and fro (a loop:
  the mass lags), and against time;
* scene-pc.png: the observer's E in the docs' active scene under the sim driver's hand,
  PC off and on (variants paper and ve), and v_c tick by tick in the wall (the tests in
  tests/test_scene.py and tests/test_scene_pc.py).

Every curve is the objects' own per-sample ``force`` (hapticd.control.objects), built
from the scene's parameters as the controller builds them.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hapticd.config import load_config  # noqa: E402
from hapticd.control.scene import make_object  # noqa: E402
from hapticd.control.scene_params import (BumpObject, DamperObject, DetentObject,  # noqa: E402
                                          FrictionObject, MassObject, ProfileObject,
                                          SpringObject, TextureObject, WallObject)
from hapticd.logs.reader import read_log  # noqa: E402
from hapticd.runs.offline import run_wall_hit  # noqa: E402

HERE = Path(__file__).resolve().parent
T = 1e-4
X = np.linspace(-0.012, 0.012, 2401)  # m


def curve(params, x=X, v=0.0):
    obj = make_object(params, 0.0, T)
    return np.array([obj.force(float(a), v) for a in x])


def axes(n, title):
    fig, ax = plt.subplots(1, n, figsize=(4.2 * n, 3.2), layout="constrained", squeeze=False)
    fig.suptitle(title, fontsize="medium")
    for a in ax[0]:
        a.grid(True, alpha=0.3)
        a.axhline(0.0, color="0.6", lw=0.8)
    return fig, ax[0]


def save(fig, name):
    fig.savefig(HERE / name, dpi=110)
    plt.close(fig)
    print(f"wrote {HERE / name}")


def walls():
    fig, (a, b) = axes(2, "Walls: f_e against x (v = 0; f_e > 0 pushes towards −x)")
    a.plot(X * 1e3, curve(WallObject(position=0.004, stiffness=2000, damping=0)),
           label="ahead at 4 mm, K 2000 N/m")
    a.plot(X * 1e3, curve(WallObject(position=-0.004, stiffness=1000, damping=0,
                                     side="behind")), label="behind at −4 mm, K 1000 N/m")
    a.set_xlabel("x (mm)")
    a.set_ylabel("f_e (N)")
    a.legend(fontsize="small")
    x = np.linspace(0.0038, 0.0046, 200)
    for v in (-0.02, 0.0, 0.02):
        b.plot(x * 1e3, curve(WallObject(position=0.004, stiffness=2000, damping=20), x, v),
               label=f"B 20 N·s/m, v = {v * 1e3:g} mm/s")
    b.set_xlabel("x (mm), near the wall ahead")
    b.legend(fontsize="small")
    save(fig, "scene-walls.png")


def springs():
    fig, (a, b) = axes(2, "Springs, dampers, friction")
    a.plot(X * 1e3, curve(SpringObject(position=0.002, stiffness=200)),
           label="spring to 2 mm, K 200 N/m")
    a.set_xlabel("x (mm)")
    a.set_ylabel("f_e (N)")
    a.legend(fontsize="small")
    v = np.linspace(-0.05, 0.05, 1001)
    for params, label in ((DamperObject(damping=5), "damper B 5 N·s/m"),
                          (FrictionObject(coulomb=0.2, viscous=0, band=0.005),
                           "Coulomb 0.2 N, band 5 mm/s"),
                          (FrictionObject(coulomb=0.2, viscous=2, band=0.005),
                           "Coulomb 0.2 N + viscous 2 N·s/m")):
        obj = make_object(params, 0.0, T)
        b.plot(v * 1e3, [obj.force(0.0, float(s)) for s in v], label=label)
    b.set_xlabel("v (mm/s)")
    b.legend(fontsize="small")
    save(fig, "scene-springs.png")


def fields():
    fig, (a, b, c, d) = axes(4, "Force fields of position: f_e against x")
    a.plot(X * 1e3, curve(DetentObject(position=0.0, spacing=0.003, stiffness=600)))
    a.set_title("detents: every 3 mm, K 600 N/m", fontsize="small")
    b.plot(X * 1e3, curve(BumpObject(position=-0.004, width=0.0015, force=1.0)),
           label="bump at −4 mm")
    b.plot(X * 1e3, curve(BumpObject(position=0.004, width=0.0015, force=-1.0)),
           label="valley at 4 mm")
    b.set_title("bump and valley: w 1.5 mm, |F| 1 N", fontsize="small")
    b.legend(fontsize="small")
    c.plot(X * 1e3, curve(TextureObject(position=0.0, wavelength=0.002, amplitude=0.5)))
    c.set_title("texture: λ 2 mm, A 0.5 N", fontsize="small")
    forces = (0.0, 0.6, 0.6, 0.0, -0.6, -0.6)
    d.plot(X * 1e3, curve(ProfileObject(position=0.0, wavelength=0.004, forces=forces)))
    d.plot(np.arange(-3 * len(forces), 3 * len(forces)) * 4.0 / len(forces),
           [forces[k % len(forces)] for k in range(-3 * len(forces), 3 * len(forces))], "o", ms=3,
           label="the profile's points F_i")
    d.set_xlim(X[0] * 1e3, X[-1] * 1e3)
    d.set_title("profile: λ 4 mm, F [0, 0.6, 0.6, 0, −0.6, −0.6] N", fontsize="small")
    d.legend(fontsize="small")
    for ax in (a, b, c, d):
        ax.set_xlabel("x (mm)")
    a.set_ylabel("f_e (N)")
    save(fig, "scene-fields.png")


def mass():
    fig, (a, b) = axes(2, "A virtual mass: 0.2 kg, coupled by 500 N/m and 2 N·s/m, starting at rest")
    t = np.arange(12000) * T
    x = 0.004 * np.sin(2 * np.pi * 2.0 * t)
    v = 0.004 * 2 * np.pi * 2.0 * np.cos(2 * np.pi * 2.0 * t)
    for friction in (0.0, 5.0):
        obj = make_object(MassObject(mass=0.2, stiffness=500, damping=2, friction=friction),
                          0.0, T)
        f = np.array([obj.force(float(p), float(s)) for p, s in zip(x, v)])
        a.plot(x[4000:] * 1e3, f[4000:], label=f"ground damping b {friction:g} N·s/m")
        b.plot(t, f, label=f"b {friction:g} N·s/m")
    a.set_xlabel("handle x (mm), moved at 2 Hz, ±4 mm")
    a.set_ylabel("f_e (N)")
    a.legend(fontsize="small")
    b.set_xlabel("t (s)")
    save(fig, "scene-mass.png")


def pc():
    import sys

    sys.path.insert(0, str(HERE.parent.parent / "tests"))
    from test_scene import ACTIVE, HAND

    fig, (a, b) = axes(2, "wall + texture + detents, Levant at the paper's gains, the sim hand")
    runs = [("PC off", False, []), ("PC on, paper (eq. 10), δv 0.1 m/s", True, []),
            ("PC on, paper, δv 0.01 m/s", True, ["passivity.dv=0.01"]),
            ("PC on, variant ve", True, ["passivity.variant=ve"])]
    with tempfile.TemporaryDirectory() as out:
        for i, (label, on, sets) in enumerate(runs):
            cfg = load_config(None, [*HAND, *ACTIVE, "passivity.variant=paper", *sets])
            log = read_log(run_wall_hit(cfg, on, out, stamp=str(i)).log_path)
            t, v_m, v_e = (np.asarray(log[n]) for n in ("t", "v_m", "v_e"))
            a.plot(t, np.asarray(log["E"]) * 1e3, color=f"C{i}", label=label)
            if on and not sets or "ve" in label:  # in the wall, 8 ms of v_m - v_e
                k = np.searchsorted(t, 0.9)
                b.plot((t[k:k + 80] - t[k]) * 1e3, (v_m - v_e)[k:k + 80] * 1e3,
                       ".-", ms=3, color=f"C{i}", label=label)
    a.set_xlabel("t (s)")
    a.set_ylabel("observer's E (mJ)")
    a.legend(fontsize="small")
    b.set_title("in the wall at t = 0.9 s: v_c = v_m − v_e, tick by tick", fontsize="small")
    b.set_xlabel("t − 0.9 s (ms)")
    b.set_ylabel("v_c (mm/s)")
    b.legend(fontsize="small")
    save(fig, "scene-pc.png")


if __name__ == "__main__":
    import sys

    for name in sys.argv[1:] or ["walls", "springs", "fields", "mass", "pc"]:
        globals()[name]()
