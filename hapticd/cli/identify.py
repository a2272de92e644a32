"""``hapticd identify``: the device model fitted to a log (:mod:`hapticd.logs.identify`).

Thin, like :mod:`hapticd.cli.logs`: parses, calls the module, prints. Exit status 0 when
done, 1 when the fit is poor (its delay at the end of the scan, R² low, or its residual
not white: nothing is written unless ``--force``), 2 for bad input (not a readable
hapticd log, too short, saturated throughout, an ``--out`` that would overwrite the
input, a ``--smooth`` or ``--min-speed`` no fit can use); nothing is written then.
"""

from __future__ import annotations

import math
from pathlib import Path

import click

from hapticd.cli.common import fail
from hapticd.cli.logs import LOG_ARG, check_target, default_out, input_errors, read

__all__ = ["identify", "IDENTIFY_COMMANDS"]


@click.command()
@LOG_ARG
@click.option("-o", "--out", type=click.Path(dir_okay=False), metavar="MODEL.yaml",
              help="The config fragment to write (default: LOG-model.yaml beside LOG).")
@click.option("--smooth", type=float, default=2.0,
              show_default=True, metavar="MS",
              help="Width (std) of the zero-phase Gaussian the derivatives are taken "
                   "through, in ms: well above the sample period, well below the "
                   "fastest excitation's period (at least one sample; its ±7 std "
                   "filter well inside the log).")
@click.option("--max-delay", type=click.IntRange(min=0, max=1000), default=20,
              show_default=True, metavar="SAMPLES",
              help="Longest transport delay to try, in samples.")
@click.option("--min-speed", type=float, default=2.0,
              show_default=True, metavar="MM/S",
              help="Leave out what is within the filter's reach of a slower handle, where "
                   "static friction, not F_c, holds it (0: keep everything).")
@click.option("--no-coulomb", is_flag=True, help="Fit M and B only (no Coulomb term).")
@click.option("--force", is_flag=True,
              help="Write the model even when the fit is poor (the problems are printed "
                   "and written into it as comments).")
def identify(log: str, out: str | None, smooth: float, max_delay: int, min_speed: float,
             no_coulomb: bool, force: bool) -> None:
    """Fit the device's mass M, viscous friction B, Coulomb friction F_c and transport
    delay to LOG by least squares; print them with their standard errors and write a
    config of the sim plant with these figures (run it as it is, or copy its driver:
    section into a config).

    Record LOG with the identification protocol, e.g.
    hapticd run CONFIG --pc off --set protocol.kind=chirp --set protocol.duration=20

    A poor fit (delay at the end of the scan, R² below 0.95, residual not white) is said
    and not written, exit status 1, unless --force.
    """
    from hapticd.logs import identify as idf
    from hapticd.output import write_output

    for name, value, unit in (("--smooth", smooth, "ms"), ("--min-speed", min_speed, "mm/s")):
        if not math.isfinite(value):  # before the log is read
            fail(f"{name} {value:g} {unit}: must be a finite number")

    target = check_target(Path(out) if out else default_out(log, "-model.yaml"), [log])
    recorded = read(log, signals=["x", "current", "flags"])
    with input_errors():
        kind = recorded.metadata.get("hapticd.config", {}).get("protocol.kind", "?")
        if kind != "chirp":
            click.echo(f"hapticd: warning: {log} was recorded with protocol {kind!r}, not "
                       f"the identification chirp; the fit may be poorly excited", err=True)
        result = idf.identify(recorded, smooth * 1e-3, max_delay, not no_coulomb,
                              min_speed * 1e-3)
    click.echo(result.summary())
    if result.problems and not force:
        fail(f"{log}: the fit is poor, so {target} was not written (--force writes it "
             f"anyway):\n" + "\n".join(result.problems), code=1)
    text = result.fragment()
    with input_errors():
        write_output(target, lambda name: Path(name).write_text(text, encoding="utf-8"),
                     [log])
    click.echo(f"wrote {target}")


IDENTIFY_COMMANDS = [identify]
