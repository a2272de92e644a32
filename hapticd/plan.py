"""One run plan, built once from a config: what ``hapticd run``, ``run --realtime`` and a
daemon session each need before the first tick, computed in one place.

:class:`RunPlan` holds the tick count, the period, the log's path, the log's metadata,
the start event and a fresh wall-hit meter. The three ways of running differ only in
``mode`` (``offline``, ``realtime``, ``daemon``) and the clock named in the metadata.
"""

from __future__ import annotations

import os
import platform
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hapticd import __version__
from hapticd.config import MAX_TICKS, Config
from hapticd.control.metrics import InteractiveMeter, WallHitMeter
from hapticd.control.protocol import make_protocol, settle_position
from hapticd.logs.storage import UNTIL_STOPPED_MIN_S, estimate_log_bytes
from hapticd.units import utc_iso

__all__ = ["RunPlan", "tick_count", "period_ns", "log_name", "config_settle_position",
           "config_wall_position", "config_wall_ahead", "meter_for", "record_start",
           "plan_log_bytes", "UNTIL_STOPPED"]

#: The ticks of a session without a duration (protocol.duration 0, interactive): the
#: most a run may have (27.7 h at 10 kHz); a stop ends it long before.
UNTIL_STOPPED = MAX_TICKS

_CLOCKS = {"offline": "virtual", "realtime": "CLOCK_MONOTONIC", "daemon": "CLOCK_MONOTONIC"}


def tick_count(config: Config) -> int:
    """Ticks in a run of ``protocol.duration`` at ``loop.rate_hz`` (at least one);
    :data:`UNTIL_STOPPED` for a duration of 0 (an interactive session until stopped)."""
    if config.protocol.duration == 0.0:
        return UNTIL_STOPPED
    return max(round(config.protocol.duration * config.loop.rate_hz), 1)


def period_ns(rate_hz: float) -> int:
    """The loop period in whole nanoseconds, as every clock and log uses it."""
    return round(1e9 / rate_hz)


def log_name(config: Config, pc: bool, stamp: str) -> str:
    return f"{config.device.name}-{stamp}-pc-{'on' if pc else 'off'}.mcap"


def config_settle_position(config: Config) -> float:
    """The static equilibrium for this config's protocol (m): x_w + f_h / K_e."""
    return settle_position(config.wall.stiffness, config_wall_position(config),
                           config.protocol.force)


def config_wall_position(config: Config) -> float:
    """Where this config's protocol puts the wall (m)."""
    if config.protocol.kind != "in_contact":  # the wall hit's is defined without a spring
        return config.protocol.start_distance
    return make_protocol(config.protocol, config.wall.stiffness).wall_position


def config_wall_ahead(config: Config) -> bool:
    """Whether this config renders a wall ahead, the one whose inside is CONTACT: the
    ``wall:`` section's, or a scene's first wall ahead. A scene without one (a texture, a
    spring) is never in contact: its contact figures measure nothing."""
    scene = getattr(config, "scene", None)
    return scene is None or not scene.objects or scene.first_wall() is not None


def meter_for(config: Config) -> WallHitMeter | InteractiveMeter:
    """A fresh meter of the figures of a run of ``config``: an interactive session's, or
    the wall hit's."""
    if config.protocol.kind == "interactive":
        return InteractiveMeter(config.period, config.protocol.start_distance)
    return WallHitMeter(tick_count(config), config.period, config_settle_position(config),
                        config.protocol.settle_band, 1.0 / config.device.counts_per_m)


@dataclass
class RunPlan:
    """Everything a run of ``config`` with the PC ``pc`` needs before tick 0."""

    config: Config
    pc: bool
    mode: str
    n_ticks: int
    period_ns: int
    log_path: Path
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    events: list[tuple[str, str, str]] = field(default_factory=list)

    @classmethod
    def build(cls, config: Config, pc: bool, out_dir: str | Path, mode: str = "offline",
              stamp: str | None = None, who: str | None = None) -> "RunPlan":
        """The plan of one run logged into ``out_dir``; ``stamp`` names the log (default:
        the local time), ``who`` is the user a daemon session runs for."""
        if mode not in _CLOCKS:
            raise ValueError(f"mode must be one of {', '.join(_CLOCKS)}, got {mode!r}")
        stamp = stamp or time.strftime("%Y%m%d-%H%M%S")
        n_ticks = tick_count(config)
        rate = config.loop.rate_hz
        plan = cls(config=config, pc=pc, mode=mode, n_ticks=n_ticks,
                   period_ns=period_ns(rate),
                   log_path=Path(out_dir) / log_name(config, pc, stamp))
        start_ns = time.time_ns()
        plan.metadata = {
            "hapticd": {
                "version": __version__,
                "python": platform.python_version(),
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "command": " ".join(sys.argv),
                "start_utc": utc_iso(start_ns),
                "start_ns": start_ns,
                "mode": mode,
                "clock": _CLOCKS[mode],
                "config_source": config.source,
                "device": config.device.name,
                "driver": config.driver.kind,
                "protocol": config.protocol.kind,
                "pc": "on" if pc else "off",
                "rate_hz": repr(rate),
                "duration_s": repr(config.protocol.duration),
                "ticks_planned": n_ticks,
            },
            "hapticd.config": config.flat(),
        }
        what = {"offline": "", "realtime": " in real time", "daemon": ""}[mode]
        by = f"session {stamp} by {who}: " if mode == "daemon" else ""
        plan.events = [("info", "start",
                        f"{by}{config.protocol.kind.replace('_', ' ')}, "
                        f"PC {'on' if pc else 'off'}, {n_ticks} ticks at "
                        f"{rate:g} Hz{what}, driver {config.driver.kind}")]
        return plan

    @property
    def rate_hz(self) -> float:
        return self.config.loop.rate_hz

    @property
    def log_bytes(self) -> int:
        """The room this run's log needs (:func:`hapticd.logs.storage.estimate_log_bytes`);
        a run until stopped: :data:`~hapticd.logs.storage.UNTIL_STOPPED_MIN_S` of it."""
        return plan_log_bytes(self.config, self.n_ticks)

    @property
    def wall_ahead(self) -> bool:
        return config_wall_ahead(self.config)

    @property
    def settle_position(self) -> float:
        return config_settle_position(self.config)

    def meter(self) -> WallHitMeter | InteractiveMeter:
        """A fresh meter of this run's figures."""
        return meter_for(self.config)

    def started(self, wall_start_ns: int) -> None:
        """Record in the metadata when tick 0 really was (epoch ns)."""
        record_start(self.metadata, wall_start_ns)


def plan_log_bytes(config: Config, n_ticks: int) -> int:
    """The room the log of ``n_ticks`` ticks of ``config`` needs; a session until stopped
    (:data:`UNTIL_STOPPED`): room for :data:`~hapticd.logs.storage.UNTIL_STOPPED_MIN_S`."""
    rate = config.loop.rate_hz
    if n_ticks >= UNTIL_STOPPED:
        n_ticks = round(UNTIL_STOPPED_MIN_S * rate)
    return estimate_log_bytes(n_ticks, rate, config.log.compression, config.log.state_rate)


def record_start(metadata: dict[str, dict[str, Any]], wall_start_ns: int) -> None:
    """Record in a run's metadata (its ``hapticd`` record, if it has one) when tick 0
    really was (epoch ns)."""
    if "hapticd" in metadata:
        metadata["hapticd"] = dict(metadata["hapticd"], start_ns=wall_start_ns,
                                   start_utc=utc_iso(wall_start_ns))
