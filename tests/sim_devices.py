"""Three sim devices no other test uses, for ``hapticd bringup`` and ``hapticd tune``:
tests/test_tune.py (small grids) and benchmarks/tune_devices.py (the default search) both
take them from here. Mass, viscous and Coulomb friction (and stiction), encoder
resolution, delay, amplifier bandwidth and loop rate all differ; the hand model moves
each for bring-up's step 1 and lets go."""

from __future__ import annotations

__all__ = ["HAND", "DEVICES", "SAFETY", "CONTROL", "true_device", "held_device"]

HAND = {"hand_mass": 0.2, "hand_damping": 4.0, "hand_stiffness": 400.0,
        "hand_target": 0.03, "hand_speed": 0.06, "hand_at": 0.6, "hand_hold": 0.3}
# name -> (device section, sim driver section, loop rate Hz)
DEVICES = {
    "light": ({"counts_per_m": 1.0e5, "force_per_amp": 1.0, "current_limit": 10.0},
              {"mass": 0.15, "damping": 1.0, "coulomb": 0.02, "delay": 1,
               "amp_bandwidth": 1000.0}, 2000.0),
    "heavy": ({"counts_per_m": 5.0e5, "force_per_amp": 4.0, "current_limit": 3.0},
              {"mass": 0.5, "damping": 4.0, "coulomb": 0.1, "stiction": 0.12, "delay": 0,
               "amp_bandwidth": 500.0}, 2500.0),
    "laggy": ({"counts_per_m": 2.0e5, "force_per_amp": 2.0, "current_limit": 5.0},
              {"mass": 0.25, "damping": 2.0, "coulomb": 0.05, "delay": 2,
               "amp_bandwidth": 3000.0}, 2000.0),
}
SAFETY = {"workspace_min": -0.1, "workspace_max": 0.1, "velocity_limit": 5.0,
          "max_jump": 0.01}
# The wall and protocol tune searches with, on the model and on the true device alike.
CONTROL = ["wall.stiffness=3000", "wall.damping=3", "protocol.kind=in_contact",
           "protocol.duration=0.4"]


def true_device(name: str) -> dict:
    """The config (as a dict) of device ``name``, the hand gone."""
    dev, driver, rate = DEVICES[name]
    return {"device": {"name": f"tune-{name}", **dev}, "driver": {"kind": "sim", **driver},
            "safety": SAFETY, "loop": {"rate_hz": rate}}


def held_device(name: str) -> dict:
    """The same with the hand model at the handle (bring-up's step 1)."""
    raw = true_device(name)
    raw["driver"] = {**raw["driver"], **HAND}
    return raw
