"""The YAML config: schema, validation, ``--set`` overrides, the bundled configs.

Every key is optional and defaults to the paper's simulation; unknown keys, wrong types
and out-of-range values are refused with one :class:`ConfigError` naming the file, the key
path and what is allowed, before anything is opened
(``load_config("configs/sim.yaml", overrides=["estimator.alpha=13"])``). Each section is a
frozen dataclass of :func:`hapticd.control.params.spec` fields; ``driver:`` is validated
against the ``Params`` of the driver it names.
"""

from __future__ import annotations

import dataclasses
import grp
import pwd
from pathlib import Path
from typing import Any, Iterable

import yaml

from hapticd.control.params import (Device, EstimatorSection, LoopSection, PassivitySection,
                                    ProtocolSection, SafetySection, WallSection, spec)
from hapticd.control.protocol import protocol_problems
from hapticd.control.scene_params import SceneSection
from hapticd.drivers.base import DriverError, load_driver
from hapticd.scene_config import build_scene, copy_scene, scene_flat, scene_list, scene_override
from hapticd.schema import build_section, section_to_dict, yaml_scalar
from hapticd.yamlsafe import YamlRefused, load_yaml, read_config_text, show

__all__ = ["Config", "ConfigError", "DriverSection", "LiveSection", "RealtimeSection",
           "load_config", "bundled_config", "bundled_configs", "parse_override", "MAX_TICKS",
           "MAX_PROBLEMS"]

MAX_TICKS = 1_000_000_000  # ticks in one run: protocol.duration × loop.rate_hz (27.7 h at 10 kHz)
MAX_PROBLEMS = 20  # problems a ConfigError shows; the rest are counted
MAX_OVERRIDE = 4096  # characters in one --set
MAX_SOCKET_PATH = 107  # bytes in a Unix socket's path (sun_path, less its NUL)


class ConfigError(ValueError):
    """A config was refused. ``str()`` is the message: one problem per line, the first
    :data:`MAX_PROBLEMS`, then how many more; ``problems`` holds them all."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        shown = self.problems[:MAX_PROBLEMS]
        if len(self.problems) > MAX_PROBLEMS:
            shown.append(f"and {len(self.problems) - MAX_PROBLEMS} more")
        super().__init__("\n".join(shown))


# -- sections --------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LogSection:
    dir: str = spec("hapticd-logs", doc="directory for MCAP logs (relative to the cwd)")
    batch: int = spec(100, unit="samples", ge=1, le=100000,
                      doc="samples per MCAP message")
    compression: str = spec("zstd", choices=("zstd", "lz4", "none"),
                            doc="MCAP chunk compression")
    flush_interval: float = spec(0.1, unit="s", gt=0.0, le=60.0,
                                 doc="longest wall time between chunk flushes to disk")
    state_rate: float = spec(1000.0, unit="Hz", gt=0.0, le=1e6,
                             doc="samples per second on /hapticd/state, one message each "
                                 "with scalar fields (Foxglove's Plot, State Transitions); "
                                 "at or above loop.rate_hz: every tick")


@dataclasses.dataclass(frozen=True)
class RealtimeSection:
    """How ``--realtime`` paces the loop and sets up its process (:mod:`hapticd.realtime.setup`).
    Every set-up step can be turned off; one that fails is a warning, not an error."""

    priority: int = spec(50, ge=0, le=99,
                         doc="SCHED_FIFO priority of the real-time process; 0: leave the "
                             "scheduler alone")
    mlock: bool = spec(True, doc="lock the real-time process's memory (mlockall)")
    affinity: bool = spec(True, doc="pin the real-time process to `cpu` and the logger to "
                                    "the other CPUs")
    cpu: int = spec(-1, ge=-1, le=4095, doc="CPU for the real-time process; -1: the last one allowed")
    timer_slack: bool = spec(True, doc="timer slack of 1 ns (prctl PR_SET_TIMERSLACK)")
    dma_latency: bool = spec(True, doc="hold /dev/cpu_dma_latency open at 0 µs")
    gc_freeze: bool = spec(True, doc="gc.freeze() and gc.disable() once set up")
    wait: str = spec("hybrid", choices=("hybrid", "sleep", "spin"),
                     doc="sleep to guard_us before each deadline then spin (hybrid), "
                         "sleep only, or spin only (refused under SCHED_FIFO)")
    sleep: str = spec("clock_nanosleep", choices=("clock_nanosleep", "time_sleep"),
                      doc="the sleeping call: libc clock_nanosleep on an absolute "
                          "CLOCK_MONOTONIC deadline, or Python's time.sleep")
    guard_us: float = spec(50.0, unit="µs", ge=0.0, le=1.0e6, doc="spin this long before each deadline")
    late_periods: float = spec(1.0, unit="periods", gt=0.0, le=1.0e6,
                               doc="a tick is late when it starts this long after its deadline")
    overrun_lateness_ms: float = spec(50.0, unit="ms", ge=0.0, le=60000.0,
                                      doc="safe state and fault when a tick starts later "
                                          "than this; 0: off")
    overrun_late_ticks: int = spec(100, ge=0, le=1_000_000_000,
                                   doc="safe state and fault after this many ticks in a row "
                                       "late or after missed periods; 0: off")
    ring_seconds: float = spec(2.0, unit="s", gt=0.0, le=10.0,
                               doc="samples the shared-memory ring holds for the logger")
    ring_batch: int = spec(10, unit="samples", ge=1, le=10000,
                           doc="samples the loop hands to the ring at a time")
    logger_stall: float = spec(10.0, unit="s", gt=0.0, le=3600.0,
                               doc="safe state and fault when the logger takes nothing from "
                                   "the full ring this long (a shorter stall costs dropped "
                                   "samples and a gap event)")


@dataclasses.dataclass(frozen=True)
class DaemonSection:
    socket: str = spec("/run/hapticd/{device}.sock",
                       doc="control socket; {device} is replaced by device.name")
    allowed_users: tuple[str, ...] = spec((), doc="who may control the daemon besides "
                                                  "root and the daemon's own user")
    allowed_groups: tuple[str, ...] = spec((), doc="groups whose members may control it")
    socket_group: str = spec("", doc="group to own the socket file (empty: the daemon's)")
    watchdog: float = spec(0.5, unit="s", gt=0.0, le=60.0,
                           doc="the loop must report at least this often, or it is "
                               "declared stalled")

    def socket_path(self, device: str) -> str:
        return self.socket.replace("{device}", device)


@dataclasses.dataclass(frozen=True)
class LiveSection:
    """The live view: a Foxglove WebSocket server in the logger process (never in the
    real-time one) while a run or session logs. See :mod:`hapticd.realtime.live`."""

    enabled: bool = spec(True, doc="serve the live view during `hapticd serve` sessions "
                                   "(`hapticd run --realtime` serves it only with --live)")
    host: str = spec("127.0.0.1", doc="address to listen on: loopback by default; "
                                      "0.0.0.0 lets other machines watch (no authentication)")
    port: int = spec(8765, ge=0, le=65535, doc="TCP port (Foxglove's default); 0: any free one")
    rate: float = spec(200.0, unit="Hz", gt=0.0, le=1e6,
                       doc="state messages per second sent live (at most loop.rate_hz)")


@dataclasses.dataclass(frozen=True)
class DriverSection:
    """``driver.kind`` and the validated ``Params`` of that driver."""

    kind: str
    params: Any


@dataclasses.dataclass(frozen=True)
class Config:
    """A validated config: one frozen section per YAML section (the keys of each are in
    the configuration reference), and ``source``, where it came from."""

    device: Device
    driver: DriverSection
    safety: SafetySection
    loop: LoopSection
    estimator: EstimatorSection
    wall: WallSection
    passivity: PassivitySection
    protocol: ProtocolSection
    log: LogSection
    realtime: RealtimeSection = dataclasses.field(default_factory=RealtimeSection)
    daemon: DaemonSection = dataclasses.field(default_factory=DaemonSection)
    live: LiveSection = dataclasses.field(default_factory=LiveSection)
    scene: SceneSection = dataclasses.field(default_factory=SceneSection)  # empty: wall:
    source: str = "<defaults>"  # where it came from, for messages

    @property
    def period(self) -> float:
        """Sample period T_s (s)."""
        return 1.0 / self.loop.rate_hz

    def replace(self, **sections: Any) -> "Config":
        """A copy with whole sections replaced (``config.replace(wall=...)``)."""
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict[str, Any]:
        """The config as plain YAML-able data (keys as in the file); a scene: no wall:."""
        out: dict[str, Any] = {}
        for name, cls in _SECTIONS.items():
            if name == "wall" and self.scene.objects:
                out["scene"] = scene_list(self.scene)
            elif name == "driver":
                out[name] = {"kind": self.driver.kind, **section_to_dict(self.driver.params)}
            else:
                out[name] = section_to_dict(getattr(self, name))
        return out

    def to_yaml(self) -> str:
        """The resolved config as a YAML document that ``load_config`` reads back."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def flat(self) -> dict[str, str]:
        """``section.key`` -> value as YAML text; ``load_config(overrides=...)`` reads it back."""
        return {f"{s}.{k}": yaml_scalar(v) for s, keys in self.to_dict().items()
                if s != "scene" for k, v in keys.items()} | scene_flat(self.scene)


_SECTIONS: dict[str, Any] = {
    "device": Device,
    "driver": DriverSection,
    "safety": SafetySection,
    "loop": LoopSection,
    "estimator": EstimatorSection,
    "wall": WallSection,
    "passivity": PassivitySection,
    "protocol": ProtocolSection,
    "log": LogSection,
    "realtime": RealtimeSection,
    "daemon": DaemonSection,
    "live": LiveSection,
}

def section_class(name: str) -> Any:
    """The dataclass of config section ``name`` (not ``driver``: its keys are the
    driver's), or None."""
    return None if name == "driver" else _SECTIONS.get(name)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"section.key=value"`` -> (["section", "key"], value parsed as a YAML scalar)."""
    if len(text) > MAX_OVERRIDE:
        raise ConfigError([f"--set {text[:40]}…: longer than {MAX_OVERRIDE} characters"])
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or "." not in key or any(not p for p in key.split(".")):
        raise ConfigError([f"--set {text}: expected section.key=value, "
                           f"e.g. estimator.alpha=13"])
    try:
        parsed = load_yaml(value) if value.strip() else ""
    except YamlRefused as exc:
        if str(exc).startswith("not valid YAML"):
            parsed = value  # plain text, e.g. a path with ': ' in it
        else:
            raise ConfigError([f"--set {text[:80]}: {exc}"]) from None
    return key.split("."), parsed


def config_from_dict(raw: Any, source: str = "<dict>",
                     overrides: Iterable[str] = ()) -> Config:
    """Validate plain data (as loaded from YAML) plus ``--set`` overrides into a Config."""
    problems: list[str] = []
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError([f"{source}: the top level must be a mapping of sections, "
                           f"got {type(raw).__name__}"])
    raw = {k: (dict(v) if isinstance(v, dict) else copy_scene(v)) for k, v in raw.items()}
    origins = {"@file": source}
    file_wall = "wall" in raw and "scene" in raw  # --set scene.*: the scene replaces it
    for text in overrides:
        path, value = parse_override(text)
        origins[".".join(path)] = f"--set {text}"
        done, why = scene_override(raw, path, value)  # scene.N.key, and wall.* on a scene
        problems += [f"--set {text}: {why}"] if why else []
        if done:
            continue
        if len(path) != 2:
            problems.append(f"--set {text}: keys are section.key, two levels deep")
            continue
        section, key = path
        if section not in _SECTIONS:
            problems.append(f"--set {text}: unknown section {section!r} "
                            f"(sections: {', '.join(_SECTIONS)}, scene)")
            continue
        sub = raw.setdefault(section, {})
        if not isinstance(sub, dict):
            sub = raw[section] = {}
        sub[key] = value
    for section in raw:
        if section not in _SECTIONS and section != "scene":
            name = section if isinstance(section, str) and len(section) <= 64 else show(section, 40)
            problems.append(f"{source}: {name}: unknown section "
                            f"(sections: {', '.join(_SECTIONS)}, scene)")
    built: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        if name != "driver":
            built[name] = build_section(cls, raw.get(name), name, origins, problems)
    built["driver"] = _build_driver(raw.get("driver"), origins, problems)
    build_scene(built, raw.get("scene"), file_wall, origins, problems)  # and wall from it
    if built["safety"] is not None:
        for key, why in built["safety"].problems():
            problems.append(f"{origins.get('safety.' + key, source)}: safety.{key}: {why}")
    if not problems:  # an identification chirp must stay within the force and workspace
        for key, why in protocol_problems(built["protocol"], built["device"], built["safety"],
                                           built["wall"]):
            problems.append(f"{origins.get('protocol.' + key, source)}: protocol.{key}: {why}")
    if not problems and built["driver"] is not None:
        cls = load_driver(built["driver"].kind)
        why = cls.check_rate(built["driver"].params, built["loop"].rate_hz)
        if why:
            problems.append(f"{origins.get('loop.rate_hz', source)}: loop.rate_hz: {why}")
    if built["realtime"] is not None:
        _check_realtime(built["realtime"], origins, problems)
    if built["protocol"] is not None and built["loop"] is not None:
        _check_ticks(built["protocol"], built["loop"], origins, problems)
    if built["daemon"] is not None:
        _check_daemon(built["daemon"], built["device"], origins, problems)
    if problems:
        raise ConfigError(problems)
    return Config(source=source, **built)


def _check_realtime(rt: RealtimeSection, origins: dict[str, str], problems: list[str]) -> None:
    if rt.wait == "spin" and rt.priority > 0:
        where = origins.get("realtime.wait", origins.get("realtime.priority", origins["@file"]))
        problems.append(
            f"{where}: realtime.wait: 'spin' under SCHED_FIFO (realtime.priority "
            f"{rt.priority}) is refused: the kernel's RT throttling "
            f"(kernel.sched_rt_runtime_us) would freeze the loop for ~50 ms every second; "
            f"use wait: hybrid, or priority: 0 to spin at normal priority")


def _check_ticks(protocol: ProtocolSection, loop: LoopSection, origins: dict[str, str],
                 problems: list[str]) -> None:
    ticks = protocol.duration * loop.rate_hz
    if ticks > MAX_TICKS:
        where = origins.get("protocol.duration", origins.get("loop.rate_hz", origins["@file"]))
        problems.append(f"{where}: protocol.duration: {protocol.duration:g} s at "
                        f"loop.rate_hz {loop.rate_hz:g} Hz is {ticks:.4g} ticks; a run is at "
                        f"most {MAX_TICKS:.0e} ticks ({MAX_TICKS / loop.rate_hz:.6g} s at this "
                        f"rate)")


def _check_daemon(d: DaemonSection, device: Device | None, origins: dict[str, str],
                  problems: list[str]) -> None:
    """The users and groups named under ``daemon:`` exist here, and the socket path fits
    a Unix socket address (checked before anything opens)."""
    path = d.socket_path(device.name if device is not None else "")
    if len(path.encode()) > MAX_SOCKET_PATH:
        problems.append(f"{origins.get('daemon.socket', origins['@file'])}: daemon.socket: "
                        f"{len(path.encode())} bytes once {{device}} is filled in; a Unix "
                        f"socket path is at most {MAX_SOCKET_PATH} bytes")
    names = [("allowed_users", u, pwd.getpwnam, "user") for u in d.allowed_users]
    names += [("allowed_groups", g, grp.getgrnam, "group") for g in d.allowed_groups]
    if d.socket_group:
        names.append(("socket_group", d.socket_group, grp.getgrnam, "group"))
    for key, name, look_up, what in names:
        try:
            look_up(name)
        except KeyError:
            where = origins.get(f"daemon.{key}", origins["@file"])
            problems.append(f"{where}: daemon.{key}: no {what} {name!r} on this host "
                            f"(a {what} name from /etc/{'passwd' if what == 'user' else 'group'}"
                            f" or NSS)")


def _build_driver(raw: Any, origins: dict[str, str], problems: list[str]) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        problems.append(f"{origins['@file']}: driver: must be a mapping of keys, "
                        f"got {type(raw).__name__}")
        return None
    kind = raw.get("kind", "sim")
    where = origins.get("driver.kind", origins["@file"])
    if not isinstance(kind, str):
        problems.append(f"{where}: driver.kind: must be a driver name, got {kind!r}")
        return None
    try:
        cls = load_driver(kind)
    except DriverError as exc:
        problems.append(f"{where}: driver.kind: {exc}")
        return None
    params = build_section(cls.Params, raw, "driver", origins, problems, skip=("kind",))
    return DriverSection(kind=kind, params=params)


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """Load and validate a YAML config (the bundled ``sim.yaml`` when ``path`` is None)."""
    if path is None:
        path = bundled_config("sim")
    path = Path(path)
    try:
        raw = load_yaml(read_config_text(path))
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read config: {exc.strerror or exc}"]) from None
    except YamlRefused as exc:
        raise ConfigError([f"{path}: {exc}"]) from None
    return config_from_dict(raw, str(path), overrides)


def _bundled_dir() -> Path:
    here = Path(__file__).resolve().parent
    installed = here / "configs"  # an installed package carries them in hapticd/configs/
    return installed if installed.is_dir() else here.parent / "configs"  # a source tree


def bundled_configs() -> dict[str, Path]:
    """The configs shipped with hapticd: name -> path."""
    return {p.stem: p for p in sorted(_bundled_dir().glob("*.yaml"))}


def bundled_config(name: str) -> Path:
    """The path of a bundled config by name (e.g. ``"sim"``)."""
    configs = bundled_configs()
    if name not in configs:
        raise ConfigError([f"no bundled config {name!r}; bundled: {', '.join(configs)}"])
    return configs[name]
