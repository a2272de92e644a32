"""Re-simulation of a log: its wall hit run again, closed loop, on the simulated plant,
from the config stored in the log with overrides: what the wall hit would have looked
like. (:mod:`hapticd.logs.replay` is the open-loop replay on the recorded counts.)"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from hapticd.config import Config
from hapticd.control.metrics import wall_hit_metrics
from hapticd.logs.reader import Log, read_log
from hapticd.logs.replay import config_from_log_flat, logged_flat, need, without_driver
from hapticd.options import with_options
from hapticd.output import OutputError, derived_path, output_dir, write_output
from hapticd.plan import config_settle_position
from hapticd.runs.offline import run_wall_hit
from hapticd.runs.report import format_table, wall_hit_rows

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
    overrides = list(with_options(overrides, [  # --set of the same key: refused if unlike
        (f"--pc {'on' if pc else 'off'}", "passivity.enabled",
         None if pc is None else ("true" if pc else "false"))]))
    if pc is None and log.pc is not None and not any(o.startswith("passivity.enabled=") for o in overrides):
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
    log it to ``out`` (default: ``derived/<log>-resim.mcap`` beside it)."""
    if not isinstance(log, Log):
        log = read_log(log)
    config, on, notes = resim_config(log, overrides, pc)
    default = out is None
    out = derived_path(log.path, "-resim.mcap") if default else Path(out)
    with output_dir(out, [log.path], make_parent=default) as tmp:  # gone on SIGTERM too
        try:
            report = run_wall_hit(config, on, tmp, progress=progress)
        except OSError as exc:  # the new log could not be written (ENOSPC, EIO ...)
            raise OutputError(f"{out}: cannot write: {exc.strerror or exc}") from None
        write_output(out, lambda name: os.replace(report.log_path, name), [log.path])
    report.log_path = out
    need(log, ("t_ns", "flags", "x", "E", "f_e", "tick"), "comparing with the run")
    original = log.config() if log.metadata.get("hapticd.config", {}).get(
        "driver.kind", "sim") == "sim" else config
    measured = wall_hit_metrics(log.signals, original.period, config_settle_position(original),
                                original.protocol.settle_band,
                                1.0 / original.device.counts_per_m)
    return ResimResult(log=log, config=config, pc=on, report=report,
                       recorded_metrics=measured, notes=notes)


def resim_table(res: ResimResult) -> str:
    """The original run's figures beside the re-simulation's, as ``hapticd run`` prints
    them (:func:`hapticd.runs.report.wall_hit_rows`)."""
    a, b = res.recorded_metrics, res.report.metrics
    rows = [("", ["logged run", "re-simulated"])]
    per_m = res.log.metadata.get("hapticd.config", {}).get("device.counts_per_m")
    logged = 1.0 / float(per_m) if per_m else None  # one encoder count (m), the log's
    rows += [(label, [x, y]) for (label, x), (_, y) in zip(
        wall_hit_rows(a, logged), wall_hit_rows(b, res.report.count))]
    rows.append(("ticks", [str(a.ticks), str(b.ticks)]))
    rows.append(("fault", ["", res.report.fault or "none"]))
    return format_table(rows)
