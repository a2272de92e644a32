"""What is inside a log, for ``hapticd info``: the run, its settings, its samples, timing,
faults and events, from the log alone (no config validation, so a log from a driver
that is not installed here is described too)."""

from __future__ import annotations

import numpy as np

from hapticd.logs.reader import Log
from hapticd.control.record import CONTACT, CURRENT_SATURATED, FAULT, LATE, VC_SATURATED
from hapticd.units import growth_text, si, si_amplitude

__all__ = ["log_info", "log_facts"]


def _size(n: int) -> str:
    for unit, f in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= f:
            return f"{n / f:.3g} {unit}"
    return f"{n} B"


def _f(text: str | None, unit: str = "", scale: float = 1.0) -> str:
    """A metadata number with its unit (SI-prefixed for s, m, J, W, N)."""
    if text is None or text == "":
        return "?"
    try:
        value = float(text) * scale
    except ValueError:
        return text
    if unit in ("s", "m", "J", "W", "N"):
        return si(value, unit)
    return f"{value:g} {unit}".rstrip()


def _amplitude(text: str | None, cfg: dict) -> str:
    """A metadata amplitude (m), below one count of the log's encoder as such."""
    try:
        value, count = float(text), 1.0 / float(cfg.get("device.counts_per_m"))
    except (TypeError, ValueError, ZeroDivisionError):  # none, or no encoder figure
        return _f(text, "m")
    return si_amplitude(value, count)


def _growth(summ: dict, cfg: dict) -> str:
    """The summary's envelope growth (:func:`~hapticd.units.growth_text`)."""
    def number(key: str) -> float | None:
        try:
            return float(summ.get(key))
        except (TypeError, ValueError):  # not measured
            return None
    try:
        count = 1.0 / float(cfg.get("device.counts_per_m"))
    except (TypeError, ValueError, ZeroDivisionError):
        count = None
    return growth_text(number("envelope_growth"), number("amplitude_first"),
                       number("amplitude_last"), number("duration"), count)


def _ns(values: np.ndarray) -> str:
    p50, p99 = np.percentile(values, [50, 99])
    return (f"median {si(p50 * 1e-9, 's')}, p99 {si(p99 * 1e-9, 's')}, "
            f"max {si(float(values.max()) * 1e-9, 's')}")


def log_info(log: Log) -> str:
    """A readable description of ``log``, one item per line."""
    run, cfg = log.run, log.metadata.get("hapticd.config", {})
    rows: list[tuple[str, str]] = []

    def row(label: str, text: str) -> None:
        rows.append((label, text))

    state = "finished" if log.finished else "NOT finished (the writer did not close it)"
    row("file", f"{log.path} ({_size(log.file_size)}, {log.chunks} chunks, {state})")
    who = f"hapticd {run.get('version', '?')} (log format {run.get('log_format', '1')})"
    if run.get("host"):
        who += f" on {run['host']}"
    if run.get("python"):
        who += f", Python {run['python']}"
    row("written by", who)
    row("session", log.session_id or "— (not from a daemon session)")
    if run.get("start_utc"):
        row("started", run["start_utc"])
    if run.get("command"):
        row("command", run["command"])
    row("device", f"{run.get('device', cfg.get('device.name', '?'))}: "
                  f"{_f(cfg.get('device.counts_per_m'), 'counts/m')}, "
                  f"{_f(cfg.get('device.force_per_amp'), 'N/A')}, current limit "
                  f"{_f(cfg.get('device.current_limit'), 'A')}")
    driver = {k[7:]: v for k, v in cfg.items() if k.startswith("driver.") and k != "driver.kind"}
    row("driver", f"{run.get('driver', cfg.get('driver.kind', '?'))}" +
        (f" ({', '.join(f'{k} {v}' for k, v in driver.items())})" if driver else ""))
    row("loop", f"{_f(run.get('rate_hz') or cfg.get('loop.rate_hz'), 'Hz')}"
                f"{', ' + run['mode'] if run.get('mode') else ''}"
                f"{', clock ' + run['clock'] if run.get('clock') else ''}")
    kind = cfg.get("estimator.kind", "?")
    gains = {"fdm_lowpass": f"cut-off {_f(cfg.get('estimator.cutoff_hz'), 'Hz')}",
             "hgo": f"ε {_f(cfg.get('estimator.epsilon'), 's')}"}.get(kind)
    if kind in ("levant", "implicit"):
        gains = (f"α {_f(cfg.get('estimator.alpha'), 'm/s²')}, λ "
                 f"{_f(cfg.get('estimator.lambda'))}, output {cfg.get('estimator.output', '?')}")
    row("estimator", f"{kind}: {gains}" if gains else kind)
    if "scene.1.kind" in cfg:  # scene.N.key: one line per object
        for n in range(1, 1 + sum(k.endswith(".kind") for k in cfg if k.startswith("scene."))):
            keys = {k.split(".", 2)[2]: v for k, v in cfg.items() if k.startswith(f"scene.{n}.")}
            row("scene" if n == 1 else "", f"{n} {keys.pop('kind', '?')}: " +
                ", ".join(f"{k} {v}" for k, v in keys.items()))
    else:
        row("wall", f"K_e {_f(cfg.get('wall.stiffness'), 'N/m')}, B_e "
                    f"{_f(cfg.get('wall.damping'), 'N·s/m')}")
    pc = run.get("pc") or ("on" if cfg.get("passivity.enabled") == "true" else "off")
    row("passivity", f"PC {pc}, δv {_f(cfg.get('passivity.dv'), 'm/s')}, variant "
                     f"{cfg.get('passivity.variant', 'paper')}")
    row("protocol", f"{cfg.get('protocol.kind', run.get('protocol', '?'))}: f_h "
                    f"{_f(cfg.get('protocol.force'), 'N')}, ramp "
                    f"{_f(cfg.get('protocol.ramp'), 's')}, start distance "
                    f"{_f(cfg.get('protocol.start_distance'), 'm')}, duration "
                    f"{_f(cfg.get('protocol.duration'), 's')}")
    rep = log.metadata.get("hapticd.logs.replay")
    if rep:
        row("replay", f"of {rep.get('source', '?')} on {rep.get('topic', '?')}: PC "
                      f"{rep.get('pc', '?')}, changed {rep.get('changed') or 'nothing'}")
    row("channels", ", ".join(f"{t} ({s})" for t, s in sorted(log.channels.items())))
    s = log.signals
    n = len(log)
    if n:
        tick, t_ns = s.get("tick"), s.get("t_ns")
        text = f"{n} ticks"
        if tick is not None:
            text += f", {int(tick[0])} … {int(tick[-1])}"
            missing = int(tick[-1] - tick[0] + 1 - n)
            text += ", none missing" if missing == 0 else \
                f", {missing} missing (skipped deadlines or lost records)"
        if t_ns is not None:
            rate = log.rate_hz
            span = (t_ns[-1] - t_ns[0]) * 1e-9 + (1.0 / rate if rate else 0.0)
            text += f"; {si(span, 's')} of loop time"
        row("samples", text)
        if "lateness_ns" in s:
            late = int(np.count_nonzero(s["flags"] & LATE)) if "flags" in s else 0
            row("lateness", f"{_ns(s['lateness_ns'])}; {late} late ticks")
        if "compute_ns" in s:
            row("compute", _ns(s["compute_ns"]))
        if "flags" in s:
            f = s["flags"]
            row("flags", f"in contact {int(np.count_nonzero(f & CONTACT))} ticks, v_c "
                         f"saturated {int(np.count_nonzero(f & VC_SATURATED))}, current "
                         f"saturated {int(np.count_nonzero(f & CURRENT_SATURATED))}")
            faults = np.flatnonzero(f & FAULT)
            fault_events = [e for e in log.events if e.get("kind") == "fault"]
            if len(faults) or fault_events:
                where = (f"{len(faults)} tick(s) with the FAULT flag, first at tick "
                         f"{int(tick[faults[0]]) if tick is not None else faults[0]}"
                         if len(faults) else "no FAULT flag")
                msgs = "; ".join(e.get("message", "") for e in fault_events)
                row("faults", where + (f": {msgs}" if msgs else ""))
            else:
                row("faults", "none")
        if "E" in s:
            row("energy", f"E final {si(float(s['E'][-1]), 'J')}, E min "
                          f"{si(min(float(s['E'].min()), 0.0), 'J')}")
    else:
        row("samples", "none")
    kinds: dict[str, int] = {}
    for e in log.events:
        kinds[e.get("kind", "?")] = kinds.get(e.get("kind", "?"), 0) + 1
    row("events", f"{len(log.events)}" + (f" ({', '.join(f'{k} ×{v}' if v > 1 else k for k, v in kinds.items())})" if kinds else ""))
    summ = log.summary
    if summ:
        row("figures", ", ".join(
            f"{label} {_f(summ.get(key), unit)}" for label, key, unit in (
                ("first contact", "first_contact", "s"), ("bounces", "contact_exits", ""),
                ("settling", "settling_time", "s"), ("E final", "E_final", "J"),
                ("peak f_e", "peak_wall_force", "N")) if summ.get(key)))
        if summ.get("amplitude_first") or summ.get("amplitude_last"):
            hz, growth = summ.get("oscillation_hz"), summ.get("envelope_growth")
            row("in contact", f"oscillation {si(float(hz), 'Hz') if hz else 'none'}, envelope "
                               f"growth {_growth(summ, cfg)}, "
                               f"A1 {_amplitude(summ.get('amplitude_first'), cfg)}, "
                               f"A2 {_amplitude(summ.get('amplitude_last'), cfg)}")
        if summ.get("sustained_hz"):
            row("sustained", f"oscillation {si(float(summ['sustained_hz']), 'Hz')}, "
                             f"±{float(summ['sustained_counts']):.3g} counts "
                             f"({_amplitude(summ.get('sustained_amplitude'), cfg)}), "
                             f"{100 * float(summ['sustained_share']):.0f} % of contact")
        elif "sustained_hz" in summ and summ.get("first_contact"):
            row("sustained", "no oscillation sustained in contact (down to one count)")
        if summ.get("vm_alt_rms"):
            row("PC", f"v_m alternating {si(float(summ['vm_alt_rms']), 'm/s')} RMS, "
                      f"energy the PC injected {_f(summ.get('pc_injected'), 'J')}")
    for problem in log.problems:
        row("problem", problem)
    width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label:<{width}}  {text}" for label, text in rows)


def log_facts(log: Log) -> dict:
    """What ``hapticd info --json`` prints: the same facts as :func:`log_info`, as data
    (numbers as numbers, the metadata as stored)."""
    s, n = log.signals, len(log)
    samples: dict = {"count": n}
    if n and "tick" in s:
        samples.update(first_tick=int(s["tick"][0]), last_tick=int(s["tick"][-1]),
                       missing=int(s["tick"][-1] - s["tick"][0] + 1 - n))
    if n and "t_ns" in s:
        samples["loop_time_s"] = float((s["t_ns"][-1] - s["t_ns"][0]) * 1e-9) + \
            (1.0 / log.rate_hz if log.rate_hz else 0.0)
    for name in ("lateness_ns", "compute_ns"):
        if n and name in s:
            p50, p99 = np.percentile(s[name], [50, 99])
            samples[name] = {"p50": float(p50), "p99": float(p99), "max": int(s[name].max())}
    if n and "flags" in s:
        f = s["flags"]
        samples["flags"] = {name: int(np.count_nonzero(f & bit)) for name, bit in (
            ("contact", CONTACT), ("vc_saturated", VC_SATURATED),
            ("current_saturated", CURRENT_SATURATED), ("late", LATE), ("fault", FAULT))}
    if n and "E" in s:
        samples["E_final"] = float(s["E"][-1])
    return {"path": str(log.path), "file_size": log.file_size, "finished": log.finished,
            "chunks": log.chunks, "library": log.library, "session": log.session_id,
            "rate_hz": log.rate_hz, "pc": log.pc, "channels": log.channels,
            "samples": samples, "events": log.events, "metadata": log.metadata,
            "problems": log.problems}
