"""Replay of logs: what the estimator and the ΔP-PC would have done.

:func:`replay` runs the estimator, the ΔP-PC and the wall **open loop** on a log's
recorded encoder counts (and its recorded f_h): v_e, v_m, f_e, E, … as they would have
been with other gains. With the log's own settings it reproduces the logged v_e, v_m and
E bit for bit. (:mod:`hapticd.runs.resim` runs the wall hit again, closed loop.)

The replay core, :func:`replay_signals`, is exact *and* fast: it runs the batch forms of
the control package (:meth:`WallHitController.batch`, :meth:`Safety.clip`), which repeat
the per-sample forms' IEEE operations in the same order; no equation is coded here.
:func:`replay_reference` steps the real controller tick by tick instead; the tests hold
the two to each other and to real logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np

from hapticd.config import Config, ConfigError, config_from_dict, parse_override
from hapticd.control.controller import WallHitController, make_controller
from hapticd.control.record import (CONTACT, CURRENT_SATURATED, FAULT, FORCE_LIMITED, PC_ON,
                                    RECORD_DTYPE, STOPPING, UNITS, VC_SATURATED)
from hapticd.control.safety import Safety
from hapticd.logs.reader import Log, LogError, read_log
from hapticd.options import with_options
from hapticd.logs.recover import write_log_copy
from hapticd.units import si

__all__ = ["REPLAY_TOPIC", "Replay", "SignalDifference", "replay", "replay_signals",
           "replay_reference", "replay_config", "write_replay", "signal_differences",
           "config_changes", "logged_flat", "config_from_log_flat", "without_driver"]

REPLAY_TOPIC = "/hapticd/replay"
#: The signals a replay computes (the others are copied from the recording).
REPLAYED = WallHitController.SIGNALS
#: Flag bits the controller and the safety layer set (FAULT and LATE come from the loop).
CONTROL_FLAGS = PC_ON | VC_SATURATED | CONTACT | CURRENT_SATURATED | FORCE_LIMITED | STOPPING
#: What a replay may change: it runs on the recorded counts, so nothing that would have
#: moved the handle differently.
REPLAY_SECTIONS = ("estimator", "passivity", "wall", "scene")
REPLAY_KEYS = ("device.force_per_amp", "device.current_limit")
_BLOCK = 1 << 16  # ticks per block of the batch forms (progress granularity)


# -- config ---------------------------------------------------------------------------
def logged_flat(log: Log) -> dict[str, str]:
    flat = dict(log.metadata.get("hapticd.config", {}))
    if not flat:
        raise LogError(f"{log.path}: the log holds no 'hapticd.config' metadata, so the "
                       f"settings of its run are unknown")
    return flat


def without_driver(flat: dict[str, str]) -> dict[str, str]:
    out = {k: v for k, v in flat.items() if not k.startswith("driver.")}
    out["driver.kind"] = "sim"
    return out


def config_from_log_flat(log: Log, flat: dict[str, str], overrides: list[str]) -> Config:
    return config_from_dict({}, f"{log.path} (metadata hapticd.config)",
                            [f"{k}={v}" for k, v in flat.items()] + overrides)


def replay_config(log: Log, overrides: Iterable[str] = (), estimator: str | None = None,
                  pc: bool | None = None) -> tuple[Config, bool]:
    """The config and PC state to replay ``log`` with: the run's own, then the changes.

    Returns ``(config, pc_on)``. Only estimator, passivity and wall keys (and the device's
    force constant and current limit) may change: the counts are what they were.
    """
    overrides = list(overrides)
    problems = []
    for text in overrides:
        path, _ = parse_override(text)
        key = ".".join(path)
        if path[0] not in REPLAY_SECTIONS and key not in REPLAY_KEYS:
            problems.append(
                f"--set {text}: a replay runs open loop on the recorded encoder counts, so "
                f"it can change {', '.join(s + '.*' for s in REPLAY_SECTIONS)}, "
                f"{' and '.join(REPLAY_KEYS)}; {key} would have moved the handle "
                f"differently: `hapticd resim` runs the wall hit again with it")
    if problems:
        raise ConfigError(problems)
    overrides = list(with_options(overrides, [  # --set of the same key: refused if unlike
        (f"--estimator {estimator}", "estimator.kind", estimator),
        (f"--pc {'on' if pc else 'off'}", "passivity.enabled",
         None if pc is None else ("true" if pc else "false"))]))
    if pc is None and log.pc is not None and not any(o.startswith("passivity.enabled=") for o in overrides):
        overrides.insert(0, f"passivity.enabled={'true' if log.pc else 'false'}")
    # The driver plays no part in a replay; drop its section so that a log from a
    # driver that is not installed here replays too.
    config = config_from_log_flat(log, without_driver(logged_flat(log)), overrides)
    return config, config.passivity.enabled


# -- the replay core -----------------------------------------------------------------
def replay_signals(counts: np.ndarray, t_ns: np.ndarray, config: Config,
                   pc: bool | None = None, f_h: np.ndarray | None = None,
                   progress: Callable[[int], None] | None = None,
                   stop_ns: int | None = None) -> dict[str, np.ndarray]:
    """The controller's signals for recorded ``counts`` (one per tick, in order).

    ``pc`` overrides ``config.passivity.enabled``. ``f_h``: the recorded protocol force,
    used for the current (default: the config's protocol at ``t_ns``). Returns the
    :data:`REPLAYED` signals, exactly as :class:`WallHitController` followed by
    :class:`Safety` would have produced them: their batch forms, block after block of
    ticks, the state carried from one to the next (so that the numpy temporaries stay
    small whatever the length of the log). ``progress(n)`` after each block.

    An interactive session's ramp depends on when it was stopped: ``stop_ns``, the
    ``t_ns`` of its first STOPPING tick (:func:`stop_time`).
    """
    n = len(counts)
    controller = _controller(config, pc, stop_ns)
    safety = Safety.for_config(config)
    counts = np.asarray(counts, np.int64)
    t_ns = np.asarray(t_ns, np.int64)
    out = {name: np.empty(n, RECORD_DTYPE[name]) for name in REPLAYED}
    for i in range(0, n, _BLOCK):
        j = min(i + _BLOCK, n)
        block = controller.batch(counts[i:j], t_ns[i:j] * 1e-9,
                                 None if f_h is None else f_h[i:j])
        current, flags = safety.clip(block["current"])  # open loop: no fault checks
        block["current"] = current
        np.bitwise_or(block["flags"], flags, out=block["flags"])
        for name in REPLAYED:
            out[name][i:j] = block[name]
        if progress is not None:
            progress(j - i)
    return out


def _controller(config: Config, pc: bool | None, stop_ns: int | None) -> WallHitController:
    """The run's controller, told when the session was stopped (if it was)."""
    controller = make_controller(config, pc)
    if stop_ns is not None:
        controller.stop(stop_ns * 1e-9)
    return controller


def stop_time(flags: np.ndarray, t_ns: np.ndarray) -> int | None:
    """When an interactive session was stopped: the t_ns of its first STOPPING tick."""
    at = np.flatnonzero(np.asarray(flags) & STOPPING)
    return int(np.asarray(t_ns)[at[0]]) if len(at) else None


def replay_reference(counts: np.ndarray, t_ns: np.ndarray, config: Config,
                     pc: bool | None = None, stop_ns: int | None = None
                     ) -> dict[str, np.ndarray]:
    """The same as :func:`replay_signals`, by stepping the real controller and safety
    layer tick by tick (slow; the yardstick of the fast path)."""
    c = make_controller(config, pc)
    safety = Safety.for_config(config)
    out = {name: [] for name in REPLAYED}
    for k, t in zip(np.asarray(counts).tolist(), np.asarray(t_ns).tolist()):
        if t == stop_ns:  # as the loop does: the stop before the tick
            c.stop(t * 1e-9)
        current = safety.limit(k, c.step(k, t * 1e-9), t)
        for name, value in (("x", c.x), ("v_e", c.v_e), ("v_c", c.pc.v_c), ("v_m", c.v_m),
                            ("f_e", c.f_e), ("f_c", c.f_c), ("f_h", c.f_h),
                            ("current", current), ("E", c.pc.E), ("dE", c.pc.dE),
                            ("flags", c.flags | safety.flags)):
            out[name].append(value)
    return {name: np.array(values, RECORD_DTYPE[name]) for name, values in out.items()}


# -- comparing ------------------------------------------------------------------------
@dataclass(frozen=True)
class SignalDifference:
    """How a replayed signal differs from the recorded one, over the compared ticks."""

    name: str
    unit: str
    ticks: int  # ticks compared
    differing: int  # ticks whose value differs in any bit
    max_abs: float  # largest |replayed - recorded|
    rms: float
    first_tick: int | None  # tick index of the first difference

    @property
    def identical(self) -> bool:
        return self.differing == 0


def signal_differences(recorded: Mapping[str, np.ndarray],
                       replayed: Mapping[str, np.ndarray],
                       names: Iterable[str] = REPLAYED) -> list[SignalDifference]:
    """Bit-level comparison, signal by signal. Ticks with the FAULT flag (the loop's own
    record of a tick that went safe) and flags other than the controller's are left out."""
    keep = np.ones(len(recorded["tick"]), bool) if "tick" in recorded else None
    if "flags" in recorded:
        keep = (recorded["flags"] & FAULT) == 0
    ticks = recorded.get("tick")
    out = []
    for name in names:
        if name not in recorded or name not in replayed:
            continue
        a, b = recorded[name], replayed[name]
        if name == "flags":
            a, b = a & CONTROL_FLAGS, b & CONTROL_FLAGS
        if keep is not None:
            a, b = a[keep], b[keep]
            tk = ticks[keep] if ticks is not None else None
        else:
            tk = ticks
        same = a.view(np.uint8).reshape(len(a), -1) == b.view(np.uint8).reshape(len(b), -1)
        diff_at = np.flatnonzero(~same.all(axis=1)) if len(a) else np.zeros(0, int)
        if len(diff_at):
            delta = np.abs(b.astype(np.float64) - a.astype(np.float64))
            finite = delta[np.isfinite(delta)]
            max_abs = float(finite.max()) if len(finite) else math.nan
            rms = float(np.sqrt(np.mean(np.square(finite)))) if len(finite) else math.nan
            first = int(tk[diff_at[0]]) if tk is not None else int(diff_at[0])
        else:
            max_abs = rms = 0.0
            first = None
        out.append(SignalDifference(name, UNITS.get(name, ""), len(a), len(diff_at),
                                    max_abs, rms, first))
    return out


# -- replay of a log ------------------------------------------------------------------
@dataclass
class Replay:
    """A log replayed: the recording, the replayed signals, and the settings used."""

    log: Log
    config: Config
    pc: bool
    signals: dict[str, np.ndarray]
    overrides: list[str] = field(default_factory=list)

    @property
    def recorded(self) -> dict[str, np.ndarray]:
        return self.log.signals

    def differences(self) -> list[SignalDifference]:
        """Signal by signal, how the replay differs from the recording: ticks that
        differ, the largest difference, the first tick that differs."""
        return signal_differences(self.log.signals, self.signals)

    def records(self) -> np.ndarray:
        """The replayed ticks as records: the recording with the replayed signals."""
        rec = self.log.records()
        for name, values in self.signals.items():
            rec[name] = values
        rec["lateness_ns"] = 0
        rec["compute_ns"] = 0
        return rec


def need(log: Log, names: Iterable[str], what: str) -> None:
    missing = [n for n in names if n not in log.signals]
    if missing:
        raise LogError(f"{log.path}: {what} needs the recorded signal(s) "
                       f"{', '.join(missing)}, which this log lacks (it has: "
                       f"{', '.join(log.signals) or 'no samples'})")


def replay(log: Log | str | Path, overrides: Iterable[str] = (),
           estimator: str | None = None, pc: bool | None = None,
           progress: Callable[[int], None] | None = None) -> Replay:
    """Replay a log (or a path to one) open loop, with the run's settings changed by
    ``overrides`` (``section.key=value``), ``estimator`` (``levant``/``fdm``) and ``pc``.
    For example:

        >>> r = replay("hapticd-logs/sim-...-pc-off.mcap", ["estimator.alpha=20"])
        >>> r.signals["E"][-1], r.recorded["E"][-1]
    """
    if not isinstance(log, Log):
        log = read_log(log)
    need(log, ("counts", "t_ns"), "a replay")
    overrides = list(overrides)
    config, on = replay_config(log, overrides, estimator, pc)
    f_h = log.signals.get("f_h")
    stop_ns = stop_time(log["flags"], log["t_ns"]) if "flags" in log.signals else None
    signals = replay_signals(log["counts"], log["t_ns"], config, on, f_h, progress, stop_ns)
    return Replay(log=log, config=config, pc=on, signals=signals, overrides=overrides)


def write_replay(rep: Replay, out: str | Path,
                 progress: Callable[[int], None] | None = None,
                 make_parent: bool = False) -> Path:
    """An MCAP file with the recording on ``/hapticd/samples`` and the replay on
    ``/hapticd/replay`` (same schema, same ticks), the events and the metadata, plus
    ``hapticd.logs.replay`` (what changed) and ``hapticd.logs.replay.config``. Written to a temporary
    file and renamed, so ``out`` is either complete or untouched; never the input."""
    log = rep.log
    metadata = {name: dict(data) for name, data in log.metadata.items()}
    metadata["hapticd.logs.replay"] = {
        "source": str(log.path), "overrides": " ".join(rep.overrides),
        "estimator": rep.config.estimator.kind, "pc": "on" if rep.pc else "off",
        "topic": REPLAY_TOPIC,
        "changed": " ".join(f"{k}={v}" for k, v in config_changes(log, rep.config, rep.pc)),
    }
    metadata["hapticd.logs.replay.config"] = rep.config.flat()
    # the recording's tick, t_ns, counts with the replayed signals; timing 0 (not measured)
    replayed = {k: v for k, v in {**log.signals, **rep.signals}.items()
                if k not in ("lateness_ns", "compute_ns")}
    return write_log_copy(log, out, metadata, {REPLAY_TOPIC: replayed}, progress,
                          make_parent=make_parent)


def config_changes(log: Log, config: Config, pc: bool,
                   driver: bool = False) -> list[tuple[str, str]]:
    """Config keys whose value in ``config`` differs from the run's (driver keys only if
    ``driver``), and the PC state as ``("pc", "on"|"off")`` if it changed."""
    before = log.metadata.get("hapticd.config", {})
    after = config.flat()
    out = [(k, v) for k, v in after.items()
           if (driver or not k.startswith("driver.")) and before.get(k, v) != v
           and k != "passivity.enabled"]
    if log.pc is not None and pc != log.pc:
        out.append(("pc", "on" if pc else "off"))
    return out


# -- what the commands print ----------------------------------------------------------
def _num(value: float, unit: str) -> str:
    return si(value, unit) if unit else f"{value:.4g}"


def settings_line(config: Config, pc: bool) -> str:
    est = config.estimator
    gains = (f"α {est.alpha:g} m/s², λ {est.lam:g}, output {est.output}"
             if est.kind == "levant" else "finite differences")
    return (f"estimator {est.kind} ({gains}); PC {'on' if pc else 'off'} "
            f"(δv {config.passivity.dv:g} m/s); wall K_e {config.wall.stiffness:g} N/m, "
            f"B_e {config.wall.damping:g} N·s/m")


def difference_table(diffs: list[SignalDifference]) -> str:
    """One row per signal: how many ticks differ, by how much, from which tick on."""
    rows = [("signal", "unit", "ticks differing", "max |Δ|", "rms Δ", "first at tick")]
    for d in diffs:
        if d.identical:
            rows.append((d.name, d.unit, "none (bit for bit)", "", "", ""))
        else:
            size = d.name != "flags"  # a bit set has no size of difference
            rows.append((d.name, d.unit, f"{d.differing} of {d.ticks}",
                         _num(d.max_abs, d.unit) if size else "",
                         _num(d.rms, d.unit) if size else "", str(d.first_tick)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()
                     for r in rows)


def replay_summary(rep: Replay) -> str:
    """What a replay changed and what came of it, for the terminal."""
    log = rep.log
    rate = log.rate_hz or rep.config.loop.rate_hz
    lines = [f"replay of {log.path}: {len(log)} ticks ({len(log) / rate:g} s at "
             f"{rate:g} Hz), open loop on the recorded encoder counts",
             f"settings: {settings_line(rep.config, rep.pc)}"]
    changes = config_changes(log, rep.config, rep.pc)
    before = log.metadata.get("hapticd.config", {})
    lines.append("changed: " + (", ".join(
        f"{k} {before.get(k, '?')} → {v}" if k != "pc" else f"PC → {v}"
        for k, v in changes) if changes else "nothing (the run's own settings)"))
    lines.append(difference_table(rep.differences()))
    rec, new = log.signals, rep.signals
    if len(log):
        lines.append(f"E final: recorded {_num(float(rec['E'][-1]), 'J')}, replayed "
                     f"{_num(float(new['E'][-1]), 'J')}; E min: recorded "
                     f"{_num(min(float(rec['E'].min()), 0.0), 'J')}, replayed "
                     f"{_num(min(float(new['E'].min()), 0.0), 'J')}; v_c saturated in "
                     f"{int(np.count_nonzero(rec['flags'] & VC_SATURATED))} → "
                     f"{int(np.count_nonzero(new['flags'] & VC_SATURATED))} ticks")
    faults = int(np.count_nonzero(rec["flags"] & FAULT)) if "flags" in rec else 0
    if faults:
        lines.append(f"({faults} tick(s) with the FAULT flag left out of the comparison: "
                     f"the loop recorded them after going safe)")
    return "\n".join(lines)
