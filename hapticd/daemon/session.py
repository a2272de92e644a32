"""A daemon session and the daemon's latched fault, as ``hapticd status`` shows them.

A :class:`Session` is one :class:`hapticd.realtime.supervisor.RealtimeRun` on the daemon's
device process, with who started it and when; :func:`session_config` turns a
``session.start`` request into the session's config (the daemon's, with the changes a
session may make); :class:`Latched` is the daemon's latched
:class:`~hapticd.control.fault.Fault` with when (and in which session) it was latched.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hapticd.config import Config, ConfigError, config_from_dict, parse_override
from hapticd.control.fault import Fault
from hapticd.daemon.wire import ControlError
from hapticd.options import with_options
from hapticd.plan import config_wall_ahead
from hapticd.realtime.supervisor import RealtimeOutcome, RealtimeRun
from hapticd.units import utc_iso

__all__ = ["Session", "Latched", "SESSION_SECTIONS", "session_config", "timing_brief"]

# What a session may change with --set; the rest belongs to the device and the daemon.
SESSION_SECTIONS = ("estimator", "wall", "scene", "passivity", "protocol")


@dataclass
class Session:
    id: str
    user: str
    run: RealtimeRun
    started: float = field(default_factory=time.time)
    stop_asked: float | None = None
    beat_seen: int = 0  # the loop's heartbeat (Ring.beat) when the watchdog last saw it move
    beat_time: float = field(default_factory=time.monotonic)
    estop: Fault | None = None  # latched when an e-stop was asked for, until the loop's own

    @property
    def config(self) -> Config:
        return self.run.config

    @property
    def log_path(self) -> Path:
        return self.run.log_path

    def end(self) -> str:
        """How it ended, in a word or the fault's line."""
        return session_end(self.run.outcome(), self.stopped_early())

    def stopped_early(self) -> bool:
        """A stop was asked for and the loop ended before its planned ticks: the stop
        did it. A stop that came as the loop ran its last tick changed nothing: the
        session completed, and the log, ``status`` and ``session stop`` all say so."""
        if self.stop_asked is None:
            return False
        report = self.run.outcome().rt_report or {}
        return int(report.get("ticks", 0)) < self.run.n_ticks

    def summary(self) -> dict[str, Any]:
        """The running session, as ``status`` shows it: ``live`` is the live view's URL
        (None: not asked for, or it failed, and then ``live_error`` says why)."""
        return {"id": self.id, "pc": "on" if self.run.pc else "off", "log": str(self.log_path),
                "user": self.user, "started_utc": utc_iso(int(self.started * 1e9)),
                "elapsed_s": round(time.time() - self.started, 3),
                "duration_s": self.config.protocol.duration,
                "ticks_planned": self.run.n_ticks, "progress": dict(self.run.progress),
                **self.live()}

    def live(self) -> dict[str, str | None]:
        """``live``: the live view's URL (None: not asked for, or it failed, and then
        ``live_error`` says why). Known once the session has started."""
        live = self.run.live or ""
        out = {"live": live if live.startswith("ws://") else None}
        if live.startswith("failed: "):
            out["live_error"] = live[len("failed: "):]
        return out

    def ended(self) -> dict[str, Any]:
        """The ``last_session`` record once it is over."""
        run = self.run
        out = run.outcome()
        ended = {k: v for k, v in self.summary().items() if not k.startswith("live")}
        ended["end"] = session_end(out, self.stopped_early())  # its live view is gone
        result = out.logger
        if result is not None:
            ended["samples"] = result.samples
            ended["timing"] = timing_brief(result.timing)
            if result.metrics is not None:
                ended["metrics"] = {k: v for k, v in result.metrics.as_strings().items()}
                ended["wall_ahead"] = config_wall_ahead(self.config)  # else no contact
        if out.failure:
            ended["failure"] = out.failure
        # the driver as the loop left it: "open" is safe (zero current, amplifier off)
        ended["driver_state"] = (out.rt_report or {}).get("driver_state")
        return ended


def session_end(out: RealtimeOutcome, stop_asked: bool) -> str:
    """How a session ended, for ``status``: ``completed``, ``stopped``, ``killed (SIG…):
    …`` when a process of the session was killed by a signal, ``failed: …`` when one died
    otherwise, or the line of the fault that ended the loop. A log that is gone from its
    directory by the end is never ``completed``."""
    if out.killed_by is not None:
        return f"killed ({out.killed_by}): {out.failure}"
    if out.cause is not None:
        return str(out.cause)
    if out.failure:
        return f"failed: {out.failure}"
    if out.logger is not None and not out.log_path.exists():  # removed after its last flush
        return f"failed: the log cannot be written: {out.log_path}: ENOENT (the log file is gone)"
    return "stopped" if stop_asked else "completed"


@dataclass(frozen=True)
class Latched:
    """The daemon's latched fault: the Fault as found, when, and in which session."""

    fault: Fault
    time_utc: str
    session: str | None = None

    @property
    def message(self) -> str:
        return self.fault.message

    def as_dict(self) -> dict[str, Any]:
        out = {**self.fault.as_dict(), "time_utc": self.time_utc}
        if self.session is not None:
            out["session"] = self.session
        return out


def session_config(daemon_config: Config, args: dict) -> Config:
    """The daemon's config with the session's changes, validated like the YAML."""
    overrides = list(args.get("set") or [])
    if not all(isinstance(o, str) for o in overrides):
        raise ControlError("bad_request", "'set' must be a list of SECTION.KEY=VALUE")
    for text in overrides:
        try:
            path, _ = parse_override(text)
        except ConfigError as exc:
            raise ControlError("invalid_config", str(exc)) from None
        if path[0] not in SESSION_SECTIONS:
            raise ControlError("invalid_config", (
                f"--set {text}: a session may change {', '.join(SESSION_SECTIONS)}; "
                f"'{path[0]}' is the device's and the daemon's (restart `hapticd serve` "
                f"with a changed config to change it)"))
    if args.get("pc") not in (None, "on", "off"):
        raise ControlError("bad_request", f"pc must be 'on' or 'off', got {args['pc']!r}")
    pc, duration, kind = args.get("pc"), args.get("duration"), args.get("protocol")
    try:  # an argument and a --set of the same key: refused if they disagree
        overrides = list(with_options(overrides, [
            (f"--pc {pc}", "passivity.enabled", {"on": "true", "off": "false"}.get(pc)),
            (f"--duration {duration!r}", "protocol.duration",
             None if duration is None else repr(duration)),
            (f"--protocol {kind}", "protocol.kind",
             None if kind is None else str(kind).replace("-", "_"))]))
    except ConfigError as exc:
        raise ControlError("invalid_config", str(exc).replace(
            " (nothing was run)", "")) from None
    try:
        return config_from_dict(daemon_config.to_dict(),
                                f"session (on {daemon_config.source})", overrides)
    except ConfigError as exc:
        raise ControlError("invalid_config", str(exc)) from None


def timing_brief(t: Any) -> dict[str, Any]:
    if t is None:
        return {}
    return {"ticks_run": t.ticks_run, "late": t.late_ticks, "missed": t.missed_periods,
            "dropped": t.dropped, "lateness_p50_ns": t.lateness_p50,
            "lateness_p99_ns": t.lateness_p99, "lateness_p999_ns": t.lateness_p999,
            "lateness_max_ns": t.lateness_max, "compute_p50_ns": t.compute_p50}
