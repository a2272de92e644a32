"""Re-simulation of a log: its wall hit run again, closed loop, on the simulated plant,
from the config stored in the log with overrides: what the wall hit would have looked
like. (:mod:`hapticd.logs.replay` is the open-loop replay on the recorded counts.)"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from hapticd.config import Config
from hapticd.control.metrics import wall_hit_metrics
from hapticd.logs.reader import Log, read_log
from hapticd.logs.recover import check_output
from hapticd.logs.replay import config_from_log_flat, logged_flat, need, without_driver
from hapticd.plan import config_settle_position
from hapticd.runs.offline import run_wall_hit
from hapticd.units import si

__all__ = ["ResimResult", "resim", "resim_config", "resim_table"]


def resim_config(log: Log, overrides: Iterable[str] = (),
                 pc: bool | None = None) -> tuple[Config, bool, list[str]]:
    """The config to run ``log``'s wall hit again with: ``(config, pc_on, notes)``.

    The log's own config with ``overrides`` on top; a log from another driver runs on the
    sim plant (its default mass and damping unless overridden), as ``notes`` say.
    """
    overrides = list(overrides)
    flat = logged_flat(log)
    notes = []
    kind = flat.get("driver.kind", "sim")
    if kind != "sim":
        flat = without_driver(flat)
        notes.append(f"the log's driver is {kind!r}; the re-simulation runs on the sim "
                     f"plant (set driver.mass, driver.damping to match the device)")
    if pc is not None:
        overrides.append(f"passivity.enabled={'true' if pc else 'false'}")
    elif log.pc is not None and not any(o.startswith("passivity.enabled=") for o in overrides):
        overrides.insert(0, f"passivity.enabled={'true' if log.pc else 'false'}")
    config = config_from_log_flat(log, flat, overrides)
    return config, config.passivity.enabled, notes


@dataclass
class ResimResult:
    log: Log  # the original
    config: Config
    pc: bool
    report: object  # hapticd.runs.offline.RunReport of the new run
    recorded_metrics: object  # WallHitMetrics of the original, measured the same way
    notes: list[str]


def resim(log: Log | str | Path, overrides: Iterable[str] = (), pc: bool | None = None,
          out: str | Path | None = None,
          progress: Callable[[int], None] | None = None) -> ResimResult:
    """Run the log's wall hit again on the sim plant (closed loop) with ``overrides``;
    log it to ``out`` (default: ``<log>-resim.mcap`` beside it)."""
    if not isinstance(log, Log):
        log = read_log(log)
    config, on, notes = resim_config(log, overrides, pc)
    out = Path(out) if out is not None else log.path.with_name(log.path.stem + "-resim.mcap")
    out = check_output(out, [log.path])
    with tempfile.TemporaryDirectory(prefix=".hapticd-resim-", dir=out.parent) as tmp:
        report = run_wall_hit(config, on, tmp, progress=progress)
        os.replace(report.log_path, out)
    report.log_path = out
    need(log, ("t_ns", "flags", "x", "E", "f_e", "tick"), "comparing with the run")
    original = log.config() if log.metadata.get("hapticd.config", {}).get(
        "driver.kind", "sim") == "sim" else config
    measured = wall_hit_metrics(log.signals, original.period, config_settle_position(original),
                                original.protocol.settle_band)
    return ResimResult(log=log, config=config, pc=on, report=report,
                       recorded_metrics=measured, notes=notes)



def resim_table(res: ResimResult) -> str:
    """The original run's figures beside the re-simulation's."""
    a, b = res.recorded_metrics, res.report.metrics

    def fig(m, name, unit):
        v = getattr(m, name)
        if name == "settling_time" and v is None:
            return "not settled" if m.first_contact is not None else "—"
        if name == "first_contact" and v is None:
            return "no contact"
        return str(v) if unit is None else si(v, unit)

    rows = [("", "logged run", "re-simulated")]
    for label, name, unit in (("first contact", "first_contact", "s"),
                              ("contact exits (bounces)", "contact_exits", None),
                              ("settling time after contact", "settling_time", "s"),
                              ("E final", "E_final", "J"), ("E min", "E_min", "J"),
                              ("E drift, last quarter", "E_drift", "W"),
                              ("peak wall force", "peak_wall_force", "N"),
                              ("v_m alternating, RMS", "vm_alt_rms", "m/s"),
                              ("energy the PC injected", "pc_injected", "J"),
                              ("ticks", "ticks", None)):
        rows.append((label, fig(a, name, unit), fig(b, name, unit)))
    rows.append(("fault", "", res.report.fault or "none"))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows) + 2
    return "\n".join(f"{r[0]:<{w0}}  {r[1]:<{w1}}{r[2]}".rstrip() for r in rows)
