"""``hapticd estimators``: every velocity estimator on the same simulated signals."""

from __future__ import annotations

import click

from hapticd.cli.common import CONFIG_ARG, SET_OPT, fail, load

__all__ = ["ESTIMATOR_COMMANDS"]


def _numbers(text: str, what: str, scale: float = 1.0) -> tuple[float, ...]:
    try:
        values = tuple(float(v) * scale for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values or any(not v > 0 for v in values):
        fail(f"--{what} {text}: expected positive numbers separated by commas")
    return values


def _check(cfg, what: str, text: str, sets: list[str]) -> None:
    """Refuse, in one line, a value the config would refuse as ``--set``."""
    from hapticd.config import ConfigError, config_from_dict

    raw = cfg.to_dict()
    for one in sets:
        try:
            config_from_dict(raw, cfg.source, [one])
        except ConfigError as exc:
            fail(f"--{what} {text}: {str(exc).splitlines()[0]}")


@click.command("estimators")
@CONFIG_ARG
@SET_OPT
@click.option("--rates", default="1000,2000,5000,10000", show_default=True,
              metavar="HZ,...", help="Loop rates to sample the signals at.")
@click.option("--encoders", default="1,10", show_default=True, metavar="UM,...",
              help="Encoder resolutions, in µm per count.")
@click.option("-o", "--out", "figure", type=click.Path(dir_okay=False),
              default="estimators.png", show_default=True,
              help="The figure (PNG, SVG or PDF by its suffix).")
@click.option("--no-figure", is_flag=True, help="Print the table only.")
def estimators(config: str | None, overrides: tuple[str, ...], rates: str, encoders: str,
               figure: str, no_figure: bool) -> None:
    """Bench every velocity estimator on the wall hit and on a chirp of the simulated
    handle, at each loop rate and encoder resolution: each estimate's error against the
    plant's true velocity (RMS, largest, lag, noise), printed and drawn.

    The gains are CONFIG's (with --set), plus eq. 7's for C = 200 m/s². Exit status 0,
    or 2 for bad input.
    """
    cfg = load(config, overrides)
    if not no_figure:
        from hapticd.output import OutputError, check_target

        try:
            check_target(figure)
        except OutputError as exc:
            fail(str(exc))
    rate_list = _numbers(rates, "rates")
    res_list = _numbers(encoders, "encoders", 1e-6)
    from hapticd.runs.estimators import (MAX_SAMPLES, bench_figure, bench_samples,
                                         bench_table, run_bench)

    # each rate and resolution as the config takes it (the loop's range, the driver's
    # rate), and the samples they make together, before anything is simulated
    _check(cfg, "rates", rates, [f"loop.rate_hz={r!r}" for r in rate_list])
    _check(cfg, "encoders", encoders, [f"device.counts_per_m={1.0 / r!r}" for r in res_list])
    n = bench_samples(cfg, rate_list, res_list)
    if n > MAX_SAMPLES:
        fail(f"--rates {rates} --encoders {encoders}: {n} samples to simulate "
             f"(protocol.duration {cfg.protocol.duration:g} s and a 1 s chirp at each rate, "
             f"per encoder); the bench takes at most {MAX_SAMPLES}")
    rows, traces = run_bench(cfg, rate_list, res_list)
    click.echo(bench_table(rows))
    if not no_figure:
        try:
            out = bench_figure(rows, traces, cfg, figure)
        except OutputError as exc:  # the shared writer's line names the path
            fail(str(exc))
        except (OSError, ValueError) as exc:
            fail(f"{figure}: cannot write the figure: {exc}")
        click.echo(f"figure: {out}")


ESTIMATOR_COMMANDS = (estimators,)
