"""``hapticd identify``: the device model fitted to a log (:mod:`hapticd.logs.identify`).

Thin, like :mod:`hapticd.cli.logs`: parses, calls the module, prints. Exit status 0 when
done, 2 for bad input (not a readable hapticd log, too short, saturated throughout, an
``--out`` that would overwrite the input); nothing is written then.
"""

from __future__ import annotations

from pathlib import Path

import click

from hapticd.cli.logs import LOG_ARG, check_target, default_out, input_errors, read

__all__ = ["identify", "IDENTIFY_COMMANDS"]


@click.command()
@LOG_ARG
@click.option("-o", "--out", type=click.Path(dir_okay=False), metavar="MODEL.yaml",
              help="The config fragment to write (default: LOG-model.yaml beside LOG).")
@click.option("--smooth", type=click.FloatRange(min=0.0, min_open=True), default=2.0,
              show_default=True, metavar="MS",
              help="Width (std) of the zero-phase Gaussian the derivatives are taken "
                   "through, in ms: well above the sample period, well below the "
                   "fastest excitation's period.")
@click.option("--max-delay", type=click.IntRange(min=0, max=1000), default=20,
              show_default=True, metavar="SAMPLES",
              help="Longest transport delay to try, in samples.")
@click.option("--min-speed", type=click.FloatRange(min=0.0), default=2.0,
              show_default=True, metavar="MM/S",
              help="Leave out what is within the filter's reach of a slower handle, where "
                   "static friction, not F_c, holds it (0: keep everything).")
@click.option("--no-coulomb", is_flag=True, help="Fit M and B only (no Coulomb term).")
def identify(log: str, out: str | None, smooth: float, max_delay: int, min_speed: float,
             no_coulomb: bool) -> None:
    """Fit the device's mass M, viscous friction B, Coulomb friction F_c and transport
    delay to LOG by least squares; print them with their standard errors and write a
    config of the sim plant with these figures (run it as it is, or copy its driver:
    section into a config).

    Record LOG with the identification protocol, e.g.
    hapticd run CONFIG --pc off --set protocol.kind=chirp --set protocol.duration=20
    """
    from hapticd.logs import identify as idf
    from hapticd.output import write_output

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
    text = result.fragment()
    with input_errors():
        write_output(target, lambda name: Path(name).write_text(text, encoding="utf-8"),
                     [log])
    click.echo(f"wrote {target}")


IDENTIFY_COMMANDS = [identify]
