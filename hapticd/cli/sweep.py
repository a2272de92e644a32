"""``hapticd zwidth``: Z-width maps, the stable K_e–B_e region of each estimator/PC
combination, from thousands of runs of the configured loop on all cores or a cluster."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import click

from hapticd import __version__
from hapticd.cli.common import CONFIG_ARG, JSON_OPT, SET_OPT, emit_json, fail, load, with_options
from hapticd.extras import install_hint
from hapticd.output import OutputError

__all__ = ["SWEEP_COMMANDS"]

DEFAULT_AXES = ("wall.stiffness=0:40000:41", "wall.damping=0:22:23",
                "estimator.kind=levant,fdm", "passivity.enabled=false,true")


@click.command("zwidth")
@CONFIG_ARG
@click.option("--axis", "axes", multiple=True, metavar="KEY=START:STOP:N|KEY=V1,V2",
              help="A config key to sweep (repeatable): N evenly spaced values from START "
                   "to STOP, or a list. Default: " + " ".join(DEFAULT_AXES) + ".")
@click.option("--protocol", type=click.Choice(["wall_hit", "in_contact"]),
              help="Sets protocol.kind: the paper's wall hit, or the linear in-contact test.")
@click.option("--duration", type=float, metavar="SECONDS",
              help="Length of each run (sets protocol.duration).")
@SET_OPT
@click.option("--out", type=click.Path(file_okay=False), default="zwidth", show_default=True,
              metavar="DIR", help="Directory for points.csv, sweep.json and zwidth.png; a "
                                  "rerun into it skips the points already there.")
@click.option("--workers", type=click.IntRange(min=1), metavar="N",
              help="Local worker processes (default: all cores).")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on a Dask cluster (tcp://host:8786); needs dask.distributed.")
@click.option("--chunk", type=click.IntRange(min=1), metavar="N",
              help="Points per task (default: a few tasks per worker).")
@click.option("--engine", type=click.Choice(["auto", "numba", "python"]), default="auto",
              show_default=True, help="numba: the compiled loop (needs numba); python: "
                                      "the same loop uncompiled, ~100x slower.")
@click.option("--rerun", type=click.IntRange(min=0), metavar="POINT",
              help="Print the `hapticd run` command of point POINT of this sweep, and stop.")
@click.option("--no-figure", is_flag=True, help="Skip zwidth.png.")
@JSON_OPT
def zwidth(config: str | None, axes: tuple[str, ...], protocol: str | None,
           duration: float | None, overrides: tuple[str, ...], out: str,
           workers: int | None, scheduler: str | None, chunk: int | None, engine: str,
           rerun: int | None, no_figure: bool, as_json: bool) -> None:
    """Map the Z-width: which (K_e, B_e) walls the configured loop renders stably.

    Each point is the configured run (same plant, encoder, protocol and duration) at the
    axes' values, classified stable or not (docs/tutorials/zwidth.md). Writes
    OUT/points.csv as results come (Ctrl-C keeps them; a rerun continues), OUT/sweep.json
    and OUT/zwidth.png, and prints the Z-width area of each combination. Exit status: 0
    when every point ran, 130 when interrupted, 2 for bad input.
    """
    from hapticd.config import ConfigError
    from hapticd.sweep.classify import CRITERIA, FIGURES
    from hapticd.sweep.grid import Grid, parse_axis
    from hapticd.sweep.store import Store, SweepMismatch

    sets = with_options(overrides, [
        (f"--protocol {protocol}", "protocol.kind", protocol),
        (f"--duration {duration!r}", "protocol.duration",
         None if duration is None else repr(duration))])
    base = load(config, sets)
    try:
        parsed = [parse_axis(a) for a in (axes or DEFAULT_AXES)]
        grid = Grid(base, config, sets, parsed, progress=_validation_progress())
    except ValueError as exc:  # ConfigError is one
        fail((str(exc) if not isinstance(exc, ConfigError) else str(exc)) + "\nnothing was run")
    why = _unsweepable(base)
    if why is None and not set(_kinds(base, grid)) <= {"wall_hit", "in_contact"}:
        why = ("protocol.kind: a Z-width map runs the wall_hit or in_contact protocol, got "
               + ", ".join(k for k in _kinds(base, grid)))
    if why:
        fail(f"{base.source}: {why}\nnothing was run")
    points = list(grid.points())
    if rerun is not None:
        if rerun >= len(points):
            fail(f"--rerun {rerun}: this sweep has points 0 to {len(points) - 1}")
        line = grid.set_line(points[rerun][1])
        if as_json:
            emit_json({"point": rerun, "command": line})
        else:
            click.echo(line)
        return
    from hapticd.sweep.engine import numba_available

    compiled = {"auto": None, "numba": True, "python": False}[engine]
    if compiled is not False and numba_available():
        from hapticd.sweep.engine import uncompilable

        why = uncompilable(base)
        if why and compiled:
            fail(f"{base.source}: --engine numba: {why}; the compiled loop runs the "
                 f"class's own methods only: use --engine python\nnothing was run")
        if why:
            click.echo(f"hapticd: note: {why}: running uncompiled (--engine python)",
                       err=True)
            compiled = False
    if compiled and not numba_available():
        fail(f"--engine numba: numba is not installed: {install_hint('fast')}")
    if compiled is None and not numba_available():
        click.echo("hapticd: note: numba is not installed, so the points run uncompiled "
                   f"(~100x slower); {install_hint('fast')}", err=True)
    header = ["point", *grid.keys, "stable", "why", "fault", "paper", "paper_why", *FIGURES]
    identity = {"base": base.to_dict(),
                "axes": {a.key: a.texts for a in grid.axes}, "columns": header}
    store = Store(out, header, identity)
    description = {"hapticd": __version__, "config": base.source, "set": list(sets),
                   "protocol": base.protocol.kind, "points": len(points),
                   "criteria": {k: CRITERIA[k] for k in ("fault", *_kinds(base, grid),
                                                         "paper") if k in CRITERIA},
                   "columns": header, "complete": False}
    try:
        done = store.open(description)
    except (SweepMismatch, OutputError) as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{out}: cannot write: {exc.strerror or exc}")
    todo = [p for p in points if p[0] not in done]
    click.echo(f"hapticd {__version__}: Z-width sweep, {len(points)} points "
               f"({' × '.join(str(len(a.values)) for a in grid.axes)}: "
               f"{', '.join(grid.keys)}), {base.protocol.kind}, "
               f"{base.protocol.duration:g} s at {base.loop.rate_hz:g} Hz each"
               + (f"; {len(done)} already in {store.csv_path}" if done else ""), err=as_json)
    t0 = time.perf_counter()
    interrupted = _run(base, grid, todo, store, workers, scheduler, chunk, compiled)
    elapsed = time.perf_counter() - t0
    rows = _read_rows(store, grid)
    if interrupted:
        store.finish({"complete": False})
        click.echo(f"interrupted: {len(rows)} of {len(points)} points kept in "
                   f"{store.csv_path}; run the same command again to continue", err=True)
        sys.exit(130)
    _report(base, grid, rows, store, elapsed, len(todo), no_figure, as_json)


def _validation_progress():
    """Progress of validating axis values one by one (names, bools: numbers go at once),
    on stderr, from the first 0.2 s on: a long list never sits silent."""
    def show(done: int, total: int) -> None:
        click.echo(f"hapticd: validating axis values: {done}/{total}", err=True)
    return show


def _kinds(base, grid) -> tuple:
    """The protocols the grid runs."""
    return next((a.values for a in grid.axes if a.key == "protocol.kind"),
                (base.protocol.kind,))


def _unsweepable(base) -> str | None:
    """Why this config cannot be swept (the sweep simulates the ideal plant), or None."""
    if base.driver.kind != "sim":
        return (f"driver.kind: the sweep simulates the plant; it needs the 'sim' driver, "
                f"got {base.driver.kind!r}")
    p = base.driver.params
    if getattr(p, "inject", "none") != "none":
        return "driver.inject: a sweep runs without injected faults"
    return None


def _run(base, grid, todo, store, workers, scheduler, chunk, compiled) -> bool:
    """Run the points not done yet, writing rows as they come; True if interrupted."""
    from hapticd.sweep.runner import run_points

    if not todo:
        return False
    import signal

    show = sys.stderr.isatty()
    results = None
    note = _compile_note(compiled is not False and scheduler is None)
    try:
        results = run_points(base, grid.keys, todo, workers=workers, scheduler=scheduler,
                             chunk=chunk, compiled=compiled)
        with click.progressbar(length=len(todo), label="points", show_eta=True,
                               show_pos=True, file=sys.stderr, hidden=not show) as bar:
            for rows in results:
                note.cancel()
                store.add(rows)
                bar.update(len(rows))
    except KeyboardInterrupt:
        # One Ctrl-C ends the sweep; a second one while the workers wind down must not
        # cut the clean-up short (the rows so far are already on disk).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if results is not None:
            try:
                results.close()
            except (KeyboardInterrupt, Exception):  # a pool torn down mid-shutdown
                pass
        return True
    except RuntimeError as exc:
        fail(str(exc), code=1)
    except OSError as exc:  # points.csv could not take the rows (ENOSPC, EIO ...)
        if results is not None:
            results.close()
        fail(f"{store.csv_path}: cannot write: {exc.strerror or exc}")
    finally:
        note.cancel()
    return False


def _compile_note(compiled: bool) -> threading.Timer:
    """A note, if the first points take long (numba compiling the loop: the first map
    after an install or an update, ~5-20 s), that the wait is once, not every map."""
    timer = threading.Timer(2.0, click.echo, ("hapticd: compiling the sweep loop for this "
                                              "kind of point (once: later maps load it from "
                                              "the cache) ...",), {"err": True})
    timer.daemon = True
    if compiled:
        timer.start()
    return timer


def _read_rows(store, grid) -> list[dict]:
    """The rows in points.csv, with the axes' values as the config's types."""
    import csv

    from hapticd.sweep.store import _cell

    values = {a.key: {_cell(v): v for v in a.values} for a in grid.axes}
    rows = []
    with open(store.csv_path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            out = dict(row)
            for key, lookup in values.items():
                out[key] = lookup[row[key]]
            out["point"] = int(row["point"])
            out["stable"] = row["stable"] == "true"
            rows.append(out)
    return rows


def _report(base, grid, rows, store, elapsed, ran, no_figure, as_json=False) -> None:
    from hapticd.sweep.zmap import (K_KEY, B_KEY, paper_sets, plot_map, summary_rows,
                                    summary_table)

    axes = {a.key: a.values for a in grid.axes}
    summary = summary_rows(rows, axes)
    extra = {"complete": True, "summary": summary, "elapsed_s": elapsed, "ran": ran}
    if set(axes.get("passivity.enabled", ())) == {False, True}:
        extra["paper_both_halves"] = [r["point"] for r in paper_sets(rows, list(axes))]
    figure = None
    if not no_figure and K_KEY in axes and B_KEY in axes and len(axes[K_KEY]) > 1 \
            and len(axes[B_KEY]) > 1:
        period = None if "loop.rate_hz" in axes else base.period
        damping = getattr(base.driver.params, "damping", None)
        try:
            figure = plot_map(rows, axes, Path(store.dir) / "zwidth.png",
                              title=f"Z-width, {base.protocol.kind}, "
                                    f"{base.protocol.duration:g} s at {base.loop.rate_hz:g} "
                                    f"Hz (hapticd {__version__})",
                              plant_damping=damping, period=period)
        except OutputError as exc:
            fail(f"{exc} (the points are in {store.csv_path})")
        extra["figure"] = str(figure)
    try:
        store.finish(extra)
    except OutputError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{store.json_path}: cannot write: {exc.strerror or exc}")
    ticks = sum(int(r["ticks"]) for r in rows)
    if as_json:  # what sweep.json says, and where the files are
        emit_json({"points": len(rows), "ticks": ticks, "ran": ran, "elapsed_s": elapsed,
                   "summary": summary, "points_csv": store.csv_path,
                   "sweep_json": store.json_path, "figure": figure})
        return
    click.echo(summary_table(summary))
    if set(axes.get("passivity.enabled", ())) == {False, True}:
        both = paper_sets(rows, list(axes))
        extra_line = (f"; e.g. {grid.set_line(tuple(both[0][k] for k in grid.keys))}"
                      if both else "")
        click.echo(f"the paper's Figs. 6-7, both halves (PC off and PC on points match): "
                   f"{len(both)} of {len(rows) // len(axes['passivity.enabled'])} "
                   f"parameter sets{extra_line}")
    rate = f", {ran / elapsed:.3g} points/s" if ran and elapsed > 0 else ""
    click.echo(f"{len(rows)} points ({ticks} ticks); this run: {ran} in {elapsed:.2f} s{rate}")
    click.echo(f"points: {store.csv_path}\nsweep:  {store.json_path}"
               + (f"\nfigure: {figure}" if figure else ""))
    if rows:
        example = min(rows, key=lambda r: r["point"])
        click.echo(f"rerun a point alone, e.g. point {example['point']}: "
                   f"{grid.set_line(tuple(example[k] for k in grid.keys))}")


SWEEP_COMMANDS = (zwidth,)
