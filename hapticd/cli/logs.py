"""The ``hapticd`` commands that work on logs: replay, resim, plot, info, export, recover.

Thin, like :mod:`hapticd.cli.main`: each parses, calls its module, prints. Exit status: 0 when
done (a damaged log that could be read in part gives warnings, not an error), 1 when a
re-simulated run ended in a fault, 2 for bad input (a file that is not a readable hapticd
log, a bad ``--set``, an ``--out`` that would overwrite an input); nothing is written then.
"""

from __future__ import annotations

import os
import sys
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import click

from hapticd.cli.common import JSON_OPT, complete_set, emit_json, fail
from hapticd.control.kinds import ESTIMATOR_KINDS

# Paths are checked by check_log_path, so that a directory gets hapticd's error line.
LOG_ARG = click.argument("log", metavar="LOG.mcap")
SET_OPT = click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                       shell_complete=complete_set,
                       help="Change a setting of the logged run (repeatable), e.g. "
                            "--set estimator.alpha=20.")
# Bars only where someone watches and the work takes a while.
_BAR_BYTES = 20 << 20
_BAR_TICKS = 1_000_000


@contextmanager
def bar(length: int, label: str, threshold: int) -> Iterator:
    show = sys.stderr.isatty() and length >= threshold
    with click.progressbar(length=length, label=label, file=sys.stderr,
                           hidden=not show) as b:
        yield b.update


@contextmanager
def input_errors() -> Iterator[None]:
    """LogError, ConfigError, OutputError (an output that may not or could not be
    written) and StorageError (a log copy or a re-simulated run's log that the disk does
    not take) become 'hapticd: error: ...' and exit status 2."""
    from hapticd.config import ConfigError
    from hapticd.logs.reader import LogError
    from hapticd.logs.storage import StorageError
    from hapticd.output import OutputError

    try:
        yield
    except (LogError, ConfigError, OutputError, StorageError) as exc:
        fail(str(exc))


def check_target(target: Path, inputs, stream: bool = False, make_parent: bool = False
                 ) -> Path:
    """An output refused before any work (:func:`hapticd.output.check_target`): one
    line, exit status 2."""
    from hapticd.output import check_target as check

    with input_errors():
        return check(target, inputs, stream=stream, make_parent=make_parent)


def check_log_path(path: str) -> None:
    """A LOG argument that is a directory is an error line, exit 2 (a missing or
    unreadable file is read_log's LogError)."""
    p = Path(path)
    try:
        is_dir = p.is_dir()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        fail(f"{path[:200]}: cannot read: {getattr(exc, 'strerror', None) or exc}")
    if is_dir:
        fail(f"{path}: is a directory; LOG is an MCAP log file, e.g. "
             f"hapticd-logs/sim-...-pc-on.mcap")


def read(path: str, need_samples: bool = True, **kwargs):
    """read_log with a bar, damage warnings on stderr and errors as exit status 2;
    ``need_samples``: a log with no sample that could be read is an error too."""
    from hapticd.logs.reader import LogDamagedWarning, read_log
    check_log_path(path)
    try:
        size = os.path.getsize(path)
    except OSError:
        size = 0
    with input_errors(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogDamagedWarning)
        with bar(size, f"reading {Path(path).name}", _BAR_BYTES) as update:
            log = read_log(path, progress=update, **kwargs)
    for w in caught:
        click.echo(f"hapticd: warning: {w.message}", err=True)
    if need_samples and not len(log):
        fail(f"{path}: no sample could be read" + (
            f" ({len(log.problems)} problem(s) above)" if log.problems else
            " (the log holds none)") + "; nothing was written")
    return log


def default_out(log_path: str | Path, suffix: str) -> Path:
    p = Path(log_path)
    return p.with_name(p.stem + suffix)


def derived_out(log_path: str | Path, suffix: str) -> Path:
    """A log derived from LOG (replay, resim): in ``derived/`` beside it, where a glob of
    the run logs (``hapticd-logs/*.mcap``) does not pick it up."""
    from hapticd.output import derived_path

    return derived_path(log_path, suffix)


@click.command()
@LOG_ARG
@click.option("--estimator", type=click.Choice(ESTIMATOR_KINDS),
              help="Replay with this estimator (sets estimator.kind).")
@click.option("--pc", type=click.Choice(["on", "off"]),
              help="Replay with the passivity controller on or off (default: as logged).")
@SET_OPT
@click.option("--out", type=click.Path(dir_okay=False), metavar="NEW.mcap",
              help="Where to write the recording and the replay side by side "
                   "(default: derived/LOG-replay.mcap beside LOG).")
@JSON_OPT
def replay(log: str, estimator: str | None, pc: str | None, overrides: tuple[str, ...],
           out: str | None, as_json: bool) -> None:
    """Run the estimator and ΔP-PC again, open loop, on LOG's recorded encoder counts.

    Prints how v_e, v_m, f_e, E, ... differ from the recording (with LOG's own settings:
    not at all, bit for bit) and writes both, side by side, to a new MCAP file:
    the recording on /hapticd/samples, the replay on /hapticd/replay. Settings that may
    change: estimator.*, passivity.*, wall.*, device.force_per_amp, device.current_limit.
    """
    from hapticd.logs import replay as rp

    target = check_target(Path(out) if out else derived_out(log, "-replay.mcap"), [log],
                          make_parent=not out)
    recorded = read(log)
    kind = recorded.metadata.get("hapticd.config", {}).get("protocol.kind", "wall_hit")
    if kind not in ("wall_hit", "interactive"):  # replay recomputes f_h and the wall
        fail(f"{log}: recorded with protocol {kind!r}; replay knows the wall hit and "
             f"interactive sessions only")
    with input_errors():
        with bar(len(recorded), "replaying", _BAR_TICKS) as update:
            result = rp.replay(recorded, overrides, estimator,
                               None if pc is None else pc == "on", progress=update)
        with bar(len(recorded), "writing", _BAR_TICKS) as update:
            path = rp.write_replay(result, target, progress=update, make_parent=not out)
    if as_json:
        emit_json({"log": recorded.path, "out": path, "topic": rp.REPLAY_TOPIC,
                   "pc": result.pc, "overrides": result.overrides,
                   "identical": all(d.identical for d in result.differences()),
                   "differences": result.differences()})
        return
    click.echo(rp.replay_summary(result))
    click.echo(f"wrote {path}: recording on /hapticd/samples, replay on {rp.REPLAY_TOPIC}")


@click.command()
@LOG_ARG
@click.option("--pc", type=click.Choice(["on", "off"]),
              help="Run with the passivity controller on or off (default: as logged).")
@SET_OPT
@click.option("--out", type=click.Path(dir_okay=False), metavar="NEW.mcap",
              help="Log of the new run (default: derived/LOG-resim.mcap beside LOG).")
def resim(log: str, pc: str | None, overrides: tuple[str, ...], out: str | None) -> None:
    """Run LOG's wall hit again, closed loop on the simulated plant, from the config
    stored in LOG with any --set changes; print its figures beside the logged run's.

    Exit status 1 when the new run ended in a fault.
    """
    from hapticd.drivers.base import DriverError
    from hapticd.plan import tick_count
    from hapticd.logs import replay as rp
    from hapticd.runs import resim as rs

    target = check_target(Path(out) if out else derived_out(log, "-resim.mcap"), [log],
                          make_parent=not out)
    recorded = read(log)
    with input_errors():
        config, on, notes = rs.resim_config(recorded, overrides,
                                            None if pc is None else pc == "on")
        n = tick_count(config)
        try:
            with bar(n, "re-simulating", _BAR_TICKS // 5) as update:
                result = rs.resim(recorded, overrides, None if pc is None else pc == "on",
                                  target if out else None, progress=update)
        except DriverError as exc:
            fail(str(exc), code=1)
    for note in notes:
        click.echo(f"note: {note}")
    click.echo(f"re-simulation of {recorded.path} on the sim plant: "
               f"{rp.settings_line(result.config, result.pc)}")
    changes = rp.config_changes(recorded, result.config, result.pc, driver=not notes)
    before = recorded.metadata.get("hapticd.config", {})
    click.echo("changed: " + (", ".join(
        f"PC → {v}" if k == "pc" else f"{k} {before.get(k, '?')} → {v}" for k, v in changes)
        if changes else "nothing (the run's own config)"))
    click.echo(rs.resim_table(result))
    click.echo(f"log: {result.report.log_path}")
    if result.report.fault:
        sys.exit(1)


@click.command()
@click.argument("logs", metavar="LOG.mcap [MORE.mcap ...]", nargs=-1, required=True)
@JSON_OPT
def info(logs: tuple[str, ...], as_json: bool) -> None:
    """What is inside each LOG: device, driver, gains, rate, duration, samples, timing,
    faults, events, session id, and what could not be read if the file is damaged. Several
    logs (a glob of a run's two): each under its path; with --json, a list."""
    from hapticd.logs.info import log_facts, log_info

    recorded = [read(log, need_samples=False) for log in logs]  # all read before any output
    if as_json:
        facts = [log_facts(r) for r in recorded]
        emit_json(facts[0] if len(logs) == 1 else facts)
        return
    if len(logs) == 1:
        click.echo(log_info(recorded[0]))
        return
    click.echo("\n\n".join(f"== {log}\n{log_info(r)}" for log, r in zip(logs, recorded)))


@click.command()
@LOG_ARG
@click.option("--format", "fmt", type=click.Choice(["csv", "npz", "mat", "parquet"]),
              required=True,
              help="csv: a header of signal names, one line per tick (lossless text); "
                   "npz: one numpy array per signal; mat: MATLAB, one column vector per "
                   "signal (needs scipy); parquet: Apache Parquet, one column "
                   "per signal (needs pyarrow).")
@click.option("-o", "--out", type=click.Path(dir_okay=False), metavar="PATH",
              help="Output file (default: LOG with .csv or .npz beside it); csv and npz "
                   "also stream into a FIFO or to standard output (-).")
@click.option("--signals", metavar="NAME,NAME,...",
              help="Only these signals, in this order (default: all).")
def export(log: str, fmt: str, out: str | None, signals: str | None) -> None:
    """Write LOG's signals as columns: CSV for spreadsheets, npz for numpy, .mat for
    MATLAB, Parquet for pandas, polars, R and DuckDB."""
    from hapticd.logs import export as ex

    target = check_target(Path(out) if out else Path(log).with_suffix("." + fmt), [log],
                          stream=fmt in ("csv", "npz"))
    names = [n.strip() for n in signals.split(",") if n.strip()] if signals else None
    recorded = read(log)
    with input_errors():
        if fmt == "csv":
            with bar(len(recorded), "writing CSV", _BAR_TICKS // 10) as update:
                path = ex.export_csv(recorded, target, names, progress=update)
        else:
            path = {"npz": ex.export_npz, "mat": ex.export_mat,
                    "parquet": ex.export_parquet}[fmt](recorded, target, names)
    click.echo(f"wrote {'standard output' if str(path) == '-' else path}: "
               f"{len(recorded)} rows × {len(names) if names else len(recorded.signals)} "
               f"signals", err=str(path) == "-")


@click.command()
@click.argument("logs", metavar="LOG.mcap [MORE.mcap ...]", nargs=-1, required=True)
@click.option("-o", "--out", type=click.Path(dir_okay=False), metavar="FIGURE",
              help="Figure file: .png, .svg or .pdf (default: the first LOG with .png).")
@click.option("--title", help="Figure title (default: the device and what is shown).")
@click.option("--signals", metavar="NAME,NAME,...",
              help="Panels, top to bottom (default: x,E,contact): any of x, E, dE, v_e, "
                   "v_m, v_c, f_e, f_c, f_h, current, counts, lateness_ns, compute_ns, "
                   "contact, scene (each scene object's force).")
@click.option("--time", "time_range", metavar="START:END",
              help="Time range in s, e.g. 0.01:0.2 or 0.5: (default: the whole run).")
@click.option("--size", metavar="WxH", help="Figure size in inches, e.g. 3.5x2.8 for one "
                                             "IEEE column (default: 9 wide).")
def plot(logs: tuple[str, ...], out: str | None, title: str | None, signals: str | None,
         time_range: str | None, size: str | None) -> None:
    """The paper's figures from logs: handle position and ΔP-PC energy vs time, the runs
    overlaid (e.g. PC off and on), contact and faults marked, the gains under the title.
    PDFs embed TrueType fonts."""
    from hapticd.logs.plot import DEFAULT_PANELS, PANELS, panel_signals, plot_logs

    panels = [p.strip() for p in signals.split(",") if p.strip()] if signals else \
        list(DEFAULT_PANELS)
    unknown = [p for p in panels if p not in PANELS]
    if unknown or not panels:
        fail(f"--signals {signals}: no panel {', '.join(unknown) or '(none given)'}; "
             f"panels: {', '.join(PANELS)}")
    window = _pair(time_range, ":", "--time", "START:END, e.g. 0.01:0.2", optional=True)
    figsize = _pair(size, "x", "--size", "WxH in inches, e.g. 3.5x2.8", optional=False)
    if window and None not in window and window[1] <= window[0]:
        fail(f"--time {time_range}: the end must come after the start")
    if figsize and min(figsize) <= 0:
        fail(f"--size {size}: width and height must be positive")

    target = check_target(Path(out) if out else Path(logs[0]).with_suffix(".png"), logs)
    read_logs = [read(path, signals=panel_signals(panels)) for path in logs]
    with input_errors():
        path = plot_logs(read_logs, target, title, signals=panels, size=figsize,
                         time_range=window)
    click.echo(f"wrote {path}")


def _pair(text: str | None, sep: str, option: str, expected: str, optional: bool):
    """'A<sep>B' as two floats (either may be empty when ``optional``), or None."""
    if text is None:
        return None
    a, found, b = text.partition(sep)
    try:
        values = tuple(None if (optional and not v.strip()) else float(v) for v in (a, b))
    except ValueError:
        values = ()
    if not found or len(values) != 2 or values == (None, None):
        fail(f"{option} {text}: expected {expected}")
    return values


@click.command()
@LOG_ARG
@click.option("-o", "--out", type=click.Path(dir_okay=False), metavar="OUT.mcap",
              help="The finished copy (default: derived/LOG-recovered.mcap beside LOG).")
def recover(log: str, out: str | None) -> None:
    """Write a finished copy of a log whose writer was killed or crashed: every complete
    chunk (samples, events, metadata), with a summary section and footer, so that every
    MCAP tool (Foxglove included) opens it. LOG itself is left as it is."""
    from hapticd.logs import recover as rc

    check_log_path(log)
    with input_errors():
        read_log, path = rc.recover(log, out)
    for problem in read_log.problems:
        click.echo(f"hapticd: warning: {problem}", err=True)
    if path is None:
        click.echo(f"{log}: complete and finished; nothing to recover")
        return
    t = read_log.signals.get("t")
    span = f" (t = {t[0]:.6g} … {t[-1]:.6g} s)" if t is not None and len(t) else ""
    click.echo(f"wrote {path}: {len(read_log)} samples{span}, {len(read_log.events)} "
               f"events, from the first {read_log.bytes_read} of {read_log.file_size} bytes "
               f"of {log}")


LOG_COMMANDS = [replay, resim, info, export, plot, recover]
