"""The parameters of the control boxes and of the device, as config sections.

Each section is a frozen dataclass whose fields are declared with :func:`spec`: default,
unit, one-line doc and allowed values. :mod:`hapticd.config` reads them from YAML and
validates them; the control classes take them as they are. Drivers declare their own
``Params`` with :func:`spec` too.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

# estimator.kind and passivity.variant: the names (the classes are in controller.ESTIMATORS
# and passivity_variants.PC_VARIANTS; a test holds the two lists equal)
from hapticd.control.kinds import ESTIMATOR_KINDS, PC_VARIANTS  # noqa: F401

__all__ = ["ESTIMATOR_KINDS", "PC_VARIANTS", "spec", "Device", "LoopSection", "EstimatorSection", "WallSection",
           "PassivitySection", "ProtocolSection", "SafetySection", "ControlSettings"]


def spec(default: Any, *, unit: str = "", doc: str = "", gt: float | None = None,
         ge: float | None = None, le: float | None = None,
         choices: tuple | None = None, pattern: tuple[str, str] | None = None,
         length: tuple[int, int] | None = None) -> Any:
    """Declare a config key: its default, unit, one-line doc and allowed values.

    ``gt``/``ge``/``le`` bound numbers (every number has a finite range: a lower bound and
    ``le``), ``choices`` lists the allowed values, ``pattern`` is (regex, what it allows
    in words) for a string, ``length`` (fewest, most) the items of a list of numbers
    (each item then bound by ``gt``/``ge``/``le``). Used for the fields of a driver's ``Params`` and of every
    section of the hapticd config.
    """
    meta = {"unit": unit, "doc": doc, "gt": gt, "ge": ge, "le": le, "choices": choices,
            "pattern": pattern, "length": length}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default),
                                 metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


# A name that becomes part of a file name (logs, the control socket): never a path.
NAME_PATTERN = (r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}",
                "1-64 letters, digits, '_', '.' or '-', starting with a letter or digit")


@dataclasses.dataclass(frozen=True)
class Device:
    """The scales between SI units and what the driver speaks (the ``device:`` section)."""

    name: str = spec("sim", doc="device name, used in log file names and the socket path",
                     pattern=NAME_PATTERN)
    counts_per_m: float = spec(1.0e6, unit="counts/m", gt=0.0, le=1.0e12,
                               doc="encoder counts per metre of handle travel")
    force_per_amp: float = spec(1.0, unit="N/A", gt=0.0, le=1000.0,
                                doc="handle force per ampere of motor current")
    current_limit: float = spec(20.0, unit="A", gt=0.0, le=1000.0,
                                doc="largest current command ever sent")


@dataclasses.dataclass(frozen=True)
class LoopSection:
    rate_hz: float = spec(10000.0, unit="Hz", ge=1.0, le=100000.0, doc="control loop rate")


@dataclasses.dataclass(frozen=True)
class EstimatorSection:
    kind: str = spec("levant", choices=ESTIMATOR_KINDS,
                     doc="velocity estimator: Levant's differentiator (explicit), finite "
                         "differences, Levant's implicit (Seeber), FDM + low-pass, "
                         "high-gain observer")
    alpha: float = spec(12.0, unit="m/s²", gt=0.0, le=1.0e6, doc="Levant gain α (eq. 5)")
    lam: float = spec(5.0, unit="m^½/s", gt=0.0, le=1.0e4,
                      doc="Levant gain λ (eq. 4); key 'lambda'")
    output: str = spec("u1", choices=("u1", "u"),
                       doc="which Levant signal is v_e: u1 (eq. 5 state) or u (eq. 4)")
    cutoff_hz: float = spec(200.0, unit="Hz", gt=0.0, le=1.0e6,
                            doc="fdm_lowpass: cut-off of the first-order low-pass")
    epsilon: float = spec(5.0e-4, unit="s", gt=0.0, le=1.0,
                          doc="hgo: Khalil's ε; both observer poles at -1/ε")


@dataclasses.dataclass(frozen=True)
class SafetySection:
    """The ``safety:`` config section: the device's limits.

    The ranges are wide enough to open the limits for a simulation (bench_realtime.py) yet
    finite: ±1000 m × 1e10 counts/m stays far inside the int64 encoder counts."""

    workspace_min: float = spec(-0.05, unit="m", ge=-1000.0, le=1000.0, doc="lowest position allowed, from the "
                                                     "start position (x = 0)")
    workspace_max: float = spec(0.10, unit="m", ge=-1000.0, le=1000.0, doc="highest position allowed")
    velocity_limit: float = spec(2.0, unit="m/s", gt=0.0, le=1.0e6,
                                 doc="fastest handle motion allowed (from encoder counts)")
    max_jump: float = spec(0.002, unit="m", gt=0.0, le=1000.0,
                           doc="an encoder change larger than this in one tick is a fault")
    interactive_force_limit: float = spec(5.0, unit="N", gt=0.0, le=1000.0,
                                          doc="interactive sessions: largest force rendered "
                                              "(the device's own limit applies if lower)")

    def problems(self) -> list[tuple[str, str]]:
        """(key, why) for limits that contradict each other."""
        out = []
        if not self.workspace_min < 0.0 < self.workspace_max:
            out.append(("workspace_min", f"the workspace [{self.workspace_min:g}, "
                        f"{self.workspace_max:g}] m must contain the start position 0"))
        return out


@dataclasses.dataclass(frozen=True)
class WallSection:
    stiffness: float = spec(10000.0, unit="N/m", ge=0.0, le=1.0e7, doc="virtual wall stiffness K_e")
    damping: float = spec(10.0, unit="N·s/m", ge=0.0, le=1.0e5, doc="virtual wall damping B_e")


@dataclasses.dataclass(frozen=True)
class PassivitySection:
    enabled: bool = spec(True, doc="ΔP-PC on; the observer E runs either way")
    dv: float = spec(0.1, unit="m/s", ge=0.0, le=100.0,
                     doc="bound δv on the velocity correction (eq. 13)")
    variant: str = spec("paper", choices=PC_VARIANTS,
                        doc="correction from: paper = ΔE of v_m (eq. 10); ve = ΔE of v_e "
                            "(no period-two mode)")


@dataclasses.dataclass(frozen=True)
class ProtocolSection:
    kind: str = spec("wall_hit", choices=("wall_hit", "in_contact", "chirp", "interactive"),
                     doc="experiment: wall_hit (the paper's), in_contact (the linear "
                         "Z-width test: starts preloaded in the wall, kicked), chirp "
                         "(identify the device) or interactive (a person at the handle "
                         "feels the wall)")
    force: float = spec(2.0, unit="N", gt=0.0, le=1000.0,
                        doc="constant push f_h towards the wall (chirp: its amplitude)")
    ramp: float = spec(0.0, unit="s", ge=0.0, le=3600.0, doc="time to ramp f_h up from 0 (0 = step)")
    start_distance: float = spec(0.002, unit="m", ge=0.0, le=1.0,
                                 doc="gap between the handle at rest and the wall")
    duration: float = spec(1.0, unit="s", ge=0.0, le=604800.0,
                           doc="length of a run (at most 7 days, and 1e9 ticks at "
                               "loop.rate_hz); interactive: 0 = until `hapticd session stop`")
    settle_band: float = spec(2.0e-5, unit="m", gt=0.0, le=1.0,
                              doc="settled: in contact and within this of f_h/K_e deep")
    kick: float = spec(1.0e-3, unit="N·s", ge=0.0, le=100.0,
                       doc="in_contact: impulse of the kick (velocity kick ≈ kick / M)")
    kick_time: float = spec(1.0e-3, unit="s", gt=0.0, le=10.0,
                            doc="in_contact: time the kick's impulse is spread over")
    chirp_f0: float = spec(1.0, unit="Hz", gt=0.0, le=10000.0, doc="chirp: start frequency")
    chirp_f1: float = spec(40.0, unit="Hz", gt=0.0, le=10000.0, doc="chirp: end frequency")
    centring_stiffness: float = spec(200.0, unit="N/m", ge=0.0, le=1.0e7,
                                     doc="chirp: spring that keeps the handle near x = 0")
    centring_damping: float = spec(0.0, unit="N·s/m", ge=0.0, le=1.0e5,
                                   doc="chirp: damper on v_e beside the centring spring")
    ramp_in: float = spec(0.5, unit="s", ge=0.0, le=5.0,
                          doc="interactive: the rendered force ramps in from 0 over this")
    ramp_out: float = spec(0.5, unit="s", ge=0.0, le=5.0,
                           doc="interactive: and out to 0 over this at the stop or the end "
                               "(a stopping loop has 10 s before it is killed)")


class ControlSettings(Protocol):
    """What the controller reads of a config (:class:`hapticd.config.Config` has it)."""

    device: Device
    loop: LoopSection
    estimator: EstimatorSection
    wall: WallSection
    passivity: PassivitySection
    protocol: ProtocolSection

    @property
    def period(self) -> float: ...
