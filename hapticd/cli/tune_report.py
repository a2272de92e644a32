"""``hapticd tune``'s calls and printing (:mod:`hapticd.cli.tune` parses): the planes from
the options, the search with its progress on stderr, the ranking, the files."""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from hapticd.cli.common import emit_json, fail, plain

__all__ = ["run_search", "report"]


def run_search(base, protocols, stiffness, damping, coarse, spec, refine, top, require_k,
               max_rms, workers, scheduler, as_json, hit_duration=2.0):
    """The search as the options ask (the K_e axis probed when not given); ``max_rms``:
    (m/s or None, times finite differences' or None), as :func:`rms_option` reads it."""
    from hapticd.sweep.search import SearchOptions, default_planes, search

    say = lambda text: click.echo(f"hapticd: {text}", err=True)  # noqa: E731
    t0 = time.perf_counter()
    run = {"workers": workers, "scheduler": scheduler}
    try:
        rough, fine, line = default_planes(base, protocols, stiffness, damping, coarse, **run)
        if stiffness is None:
            say(f"K_e axis: {fine.ks[0]:.4g} to {fine.ks[-1]:.4g} N/m (twice the stiffest "
                f"wall the config's own gains render stably)")
        options = SearchOptions(coarse=rough, fine=fine, k_line=line, protocols=protocols,
                                lattice=spec, refine=refine, top=top, require_k=require_k,
                                max_rms=max_rms[0], max_rms_fd=max_rms[1],
                                hit_duration=hit_duration, **run)
        result = search(base, options, say)
    except ValueError as exc:
        fail(f"{exc}\nnothing was run")
    except RuntimeError as exc:  # a Dask cluster out of reach
        fail(str(exc), code=1)
    result.seconds["total"] = time.perf_counter() - t0
    return result


def report(base, result, out: Path, no_figure: bool, as_json: bool) -> None:
    from hapticd.sweep.tune_output import ranking_data, ranking_table, tune_figure, \
        write_overlay

    try:
        out.mkdir(parents=True, exist_ok=True)
        overlay = out / "tuned.yaml"
        words = write_overlay(result, base, overlay)
        data = ranking_data(result)
        figure = None if no_figure else tune_figure(result, base, out / "tune.png")
        data.update(overlay=str(overlay), figure=figure and str(figure))
        (out / "ranking.json").write_text(json.dumps(plain(data), indent=2) + "\n",
                                          encoding="utf-8")
    except OSError as exc:
        fail(f"{out}: cannot write: {exc.strerror or exc}", code=1)
    if as_json:
        emit_json(data)
        return
    click.echo(ranking_table(result))
    points = sum(result.points.values())
    click.echo(f"{points} points ({', '.join(f'{k} {v}' for k, v in result.points.items())}) "
               f"in {result.seconds.get('total', 0.0):.1f} s")
    click.echo(f"winner: {result.winner.candidate.label}")
    click.echo(f"overlay: {overlay}\nranking: {out / 'ranking.json'}"
               + (f"\nfigure:  {figure}" if figure else ""))
    click.echo("use it: hapticd run CONFIG --set " + str(overlay) + "   (or --set "
               + " --set ".join(words) + ")")
