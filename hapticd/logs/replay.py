"""Replay of logs: what the estimator and the ΔP-PC would have done.

:func:`replay` runs the estimator, the ΔP-PC and the wall **open loop** on a log's
recorded encoder counts (and its recorded f_h): v_e, v_m, f_e, E, … as they would have
been with other gains. With the log's own settings it reproduces the logged v_e, v_m and
E bit for bit. (:mod:`hapticd.runs.resim` runs the wall hit again, closed loop.)

The replay core, :func:`replay_signals`, is exact *and* fast. Only what is truly
sequential runs tick by tick, in plain Python with the very float operations of
:meth:`WallHitController.step` in the same order: Levant's differentiator (nonlinear
and recursive), and, with the PC on, the loop ``v_m → f_e → ΔE → v_c → v_m`` (the
correction of each tick depends on the wall force of the last). Everything that is a
function of those sequences — x, the wall force, ΔE, E (a sequential
``np.add.accumulate``), v_c, the saturation flags, the current — is then computed with
numpy, element by element with the same IEEE operations, so the result is the same bit
for bit. :func:`replay_reference` steps the real controller instead; the tests hold the
two to each other and to real logs.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np

from hapticd.config import Config, ConfigError, config_from_dict, parse_override
from hapticd.control.controller import WallHitController
from hapticd.control.record import (CONTACT, CURRENT_SATURATED, FAULT, PC_ON, RECORD_DTYPE,
                                    UNITS, VC_SATURATED)
from hapticd.control.safety import Safety
from hapticd.logs.reader import Log, LogError, read_log
from hapticd.logs.recover import write_log_copy
from hapticd.units import si

__all__ = ["REPLAY_TOPIC", "Replay", "SignalDifference", "replay", "replay_signals",
           "replay_reference", "replay_config", "write_replay", "signal_differences",
           "config_changes", "logged_flat", "config_from_log_flat", "without_driver"]

REPLAY_TOPIC = "/hapticd/replay"
#: The signals a replay computes (the others are copied from the recording).
REPLAYED = ("x", "v_e", "v_c", "v_m", "f_e", "f_c", "f_h", "current", "E", "dE", "flags")
#: Flag bits the controller and the safety layer set (FAULT and LATE come from the loop).
CONTROL_FLAGS = PC_ON | VC_SATURATED | CONTACT | CURRENT_SATURATED
#: What a replay may change: it runs on the recorded counts, so nothing that would have
#: moved the handle differently.
REPLAY_SECTIONS = ("estimator", "passivity", "wall")
REPLAY_KEYS = ("device.force_per_amp", "device.current_limit")
_BLOCK = 1 << 16  # ticks per block of the sequential loops (progress granularity)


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
    if estimator is not None:
        overrides.append(f"estimator.kind={estimator}")
    if pc is not None:
        overrides.append(f"passivity.enabled={'true' if pc else 'false'}")
    elif log.pc is not None and not any(o.startswith("passivity.enabled=") for o in overrides):
        overrides.insert(0, f"passivity.enabled={'true' if log.pc else 'false'}")
    # The driver plays no part in a replay; drop its section so that a log from a
    # driver that is not installed here replays too.
    config = config_from_log_flat(log, without_driver(logged_flat(log)), overrides)
    return config, config.passivity.enabled


# -- the sequential loops -------------------------------------------------------------
# Each mirrors Levant.update / DeltaPPC.velocity / VirtualWall.force operation for
# operation (same operands, same order); only the state lives in locals. They take and
# return their state so that long logs run in blocks (for the progress bar).
def _levant_loop(xs: list, state: tuple, period: float, du1: float, lam: float,
                 use_u: bool) -> tuple[array, tuple]:
    z, u1 = state
    out = array("d")
    put = out.append
    sqrt = math.sqrt
    for x in xs:
        if z != z:  # first sample: start on the measurement
            z = x
        e = z - x
        if e > 0.0:
            u = u1 - lam * sqrt(e)  # eq. 4
            u1n = u1 - du1  # eq. 5
        elif e < 0.0:
            u = u1 + lam * sqrt(-e)
            u1n = u1 + du1
        else:
            u = u1n = u1
        z = z + period * u  # eq. 3
        put(u if use_u else u1)
        u1 = u1n
    return out, (z, u1)


def _levant_pc_loop(xs: list, lev: tuple, pcs: tuple, period: float, du1: float,
                    lam: float, use_u: bool, dv: float, k_e: float, b_e: float,
                    x_w: float) -> tuple[array, array, tuple, tuple]:
    z, u1 = lev
    x_prev, f_prev, v_m = pcs  # f_prev: f_e = f_c of the last tick
    out_e, out_m = array("d"), array("d")
    put_e, put_m = out_e.append, out_m.append
    sqrt = math.sqrt
    for x in xs:
        if z != z:
            z = x
        e = z - x
        if e > 0.0:
            u = u1 - lam * sqrt(e)
            u1n = u1 - du1
        elif e < 0.0:
            u = u1 + lam * sqrt(-e)
            u1n = u1 + du1
        else:
            u = u1n = u1
        z = z + period * u
        v_e = u if use_u else u1
        u1 = u1n
        if f_prev != 0.0:
            pf = period * f_prev
            v_c = ((x - x_prev) * f_prev - pf * v_m) / pf  # eq. 8, 10
            if v_c > dv:  # eq. 13
                v_c = dv
            elif v_c < -dv:
                v_c = -dv
        else:
            v_c = 0.0
        v_m = v_e + v_c  # eq. 12
        x_prev = x
        d = x - x_w
        f_prev = k_e * d + b_e * v_m if d > 0.0 else 0.0  # the wall
        put_e(v_e)
        put_m(v_m)
    return out_e, out_m, (z, u1), (x_prev, f_prev, v_m)


def _pc_loop(xs: list, ves: list, pcs: tuple, period: float, dv: float, k_e: float,
             b_e: float, x_w: float) -> tuple[array, tuple]:
    x_prev, f_prev, v_m = pcs
    out = array("d")
    put = out.append
    for x, v_e in zip(xs, ves):
        if f_prev != 0.0:
            pf = period * f_prev
            v_c = ((x - x_prev) * f_prev - pf * v_m) / pf
            if v_c > dv:
                v_c = dv
            elif v_c < -dv:
                v_c = -dv
        else:
            v_c = 0.0
        v_m = v_e + v_c
        x_prev = x
        d = x - x_w
        f_prev = k_e * d + b_e * v_m if d > 0.0 else 0.0
        put(v_m)
    return out, (x_prev, f_prev, v_m)


def _where3(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``hi if v > hi else (lo if v < lo else v)``, as the Python code clips (NaN and
    signed zeros included; np.clip does not promise that)."""
    return np.where(v > hi, hi, np.where(v < lo, lo, v))


def _shifted(a: np.ndarray, before: float) -> np.ndarray:
    """``a`` one tick later: ``before`` (the last tick of the previous block, or the
    controller's reset value 0.0), then ``a[:-1]``."""
    out = np.empty_like(a)
    out[0] = before
    out[1:] = a[:-1]
    return out


def replay_signals(counts: np.ndarray, t_ns: np.ndarray, config: Config,
                   pc: bool | None = None, f_h: np.ndarray | None = None,
                   progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """The controller's signals for recorded ``counts`` (one per tick, in order).

    ``pc`` overrides ``config.passivity.enabled``. ``f_h``: the recorded protocol force,
    used for the current (default: the config's protocol at ``t_ns``). Returns the
    :data:`REPLAYED` signals, exactly as :class:`WallHitController` followed by
    :class:`Safety` would have produced them. ``progress(n)`` after each block of ticks.

    The work goes in blocks of ticks, the state carried from one to the next, so that
    the numpy temporaries stay small (and in cache) whatever the length of the log.
    """
    n = len(counts)
    enabled = config.passivity.enabled if pc is None else bool(pc)
    period = config.period  # the very floats the controller is built from
    est = config.estimator
    if est.kind not in ("levant", "fdm"):
        raise ValueError(f"unknown estimator {est.kind!r}; allowed: 'levant', 'fdm'")
    levant = est.kind == "levant"
    du1 = period * float(est.alpha)
    lam, use_u = float(est.lam), est.output == "u"
    dv = float(config.passivity.dv)
    k_e, b_e = float(config.wall.stiffness), float(config.wall.damping)
    x_w = float(config.protocol.start_distance)
    limit = float(config.device.current_limit)
    amp_per_newton = 1.0 / config.device.force_per_amp
    proto = config.protocol
    force, ramp = float(proto.force), float(proto.ramp)
    counts = np.asarray(counts, np.int64)
    t_ns = np.asarray(t_ns, np.int64)
    out = {name: np.empty(n, RECORD_DTYPE[name]) for name in REPLAYED}
    # as the controller: x = counts * (1/cpm), int converted to double first
    x_all = np.multiply(counts, 1.0 / config.device.counts_per_m, out=out["x"])
    lev, pcs = (math.nan, 0.0), (0.0, 0.0, 0.0)  # loop states: (z, u1), (x, f_e, v_m)
    last_x = last_f = last_vm = last_E = 0.0  # the previous tick's, for the numpy part
    for i in range(0, n, _BLOCK):
        j = min(i + _BLOCK, n)
        x = x_all[i:j]
        # -- sequential: the estimator, and with the PC on the v_m <-> f_e loop -------
        if levant:
            if enabled:
                ve, vm, lev, pcs = _levant_pc_loop(x.tolist(), lev, pcs, period, du1, lam,
                                                   use_u, dv, k_e, b_e, x_w)
                v_m = np.frombuffer(vm, np.float64)
            else:
                ve, lev = _levant_loop(x.tolist(), lev, period, du1, lam, use_u)
            v_e = np.frombuffer(ve, np.float64)
        else:
            v_e = (x - _shifted(x, last_x)) / period  # backward difference
            if i == 0:
                v_e[0] = 0.0  # the first sample has no predecessor
            if enabled:
                vm, pcs = _pc_loop(x.tolist(), v_e.tolist(), pcs, period, dv, k_e, b_e,
                                   x_w)
                v_m = np.frombuffer(vm, np.float64)
        if not enabled:
            v_m = v_e + 0.0  # v_c = 0.0 with the PC off (eq. 12)
        # -- element-wise, given x and v_m: the same operations, in numpy ------------
        d = x - x_w
        f_e = np.where(d > 0.0, k_e * d + b_e * v_m, 0.0)  # the wall
        f_prev = _shifted(f_e, last_f)
        p_f = period * f_prev
        dE = (x - _shifted(x, last_x)) * f_prev - p_f * _shifted(v_m, last_vm)  # eq. 8
        E = np.add.accumulate(np.concatenate(([last_E], dE)))[1:]  # eq. 9, in order
        flags = np.full(j - i, PC_ON if enabled else 0, np.uint32)
        if enabled:
            active = f_prev != 0.0
            with np.errstate(divide="ignore", invalid="ignore"):
                raw = np.where(active, dE / np.where(active, p_f, 1.0), 0.0)  # eq. 10
            flags[active & ((raw > dv) | (raw < -dv))] |= VC_SATURATED
            out["v_c"][i:j] = np.where(active, _where3(raw, -dv, dv), 0.0)  # eq. 13
        else:
            out["v_c"][i:j] = 0.0
        if f_h is None:
            t = t_ns[i:j] * 1e-9
            fh = np.where(t < ramp, force * t / ramp, force) if ramp > 0.0 else \
                np.full(j - i, force)
        else:
            fh = np.asarray(f_h[i:j], np.float64)
        wanted = (fh - f_e) * amp_per_newton
        out["current"][i:j] = _where3(wanted, -limit, limit)  # the safety layer
        flags[x > x_w] |= CONTACT
        flags[(wanted > limit) | (wanted < -limit)] |= CURRENT_SATURATED
        out["v_e"][i:j] = v_e
        out["v_m"][i:j] = v_m
        out["f_e"][i:j] = f_e
        out["f_c"][i:j] = f_e
        out["f_h"][i:j] = fh
        out["E"][i:j] = E
        out["dE"][i:j] = dE
        out["flags"][i:j] = flags
        last_x, last_f, last_vm, last_E = float(x[-1]), float(f_e[-1]), float(v_m[-1]), \
            float(E[-1])
        if progress is not None:
            progress(j - i)
    return out


def replay_reference(counts: np.ndarray, t_ns: np.ndarray, config: Config,
                     pc: bool | None = None) -> dict[str, np.ndarray]:
    """The same as :func:`replay_signals`, by stepping the real controller and safety
    layer tick by tick (slow; the yardstick of the fast path)."""
    c = WallHitController(config, pc)
    safety = Safety.for_config(config)
    out = {name: [] for name in REPLAYED}
    for k, t in zip(np.asarray(counts).tolist(), np.asarray(t_ns).tolist()):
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

    >>> r = replay("hapticd-logs/sim-...-pc-off.mcap", ["estimator.alpha=20"])
    >>> r.signals["E"][-1], r.recorded["E"][-1]
    """
    if not isinstance(log, Log):
        log = read_log(log)
    need(log, ("counts", "t_ns"), "a replay")
    overrides = list(overrides)
    config, on = replay_config(log, overrides, estimator, pc)
    f_h = log.signals.get("f_h")
    signals = replay_signals(log["counts"], log["t_ns"], config, on, f_h, progress)
    return Replay(log=log, config=config, pc=on, signals=signals, overrides=overrides)


def write_replay(rep: Replay, out: str | Path,
                 progress: Callable[[int], None] | None = None) -> Path:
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
    return write_log_copy(log, out, metadata, {REPLAY_TOPIC: replayed}, progress)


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
