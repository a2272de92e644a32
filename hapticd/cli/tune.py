"""``hapticd bringup`` (a new device's guarded first run, :mod:`hapticd.runs.bringup`) and
``hapticd tune`` (gains for a device model, :mod:`hapticd.sweep.search`).

Thin: parses, calls the modules, prints. Exit status 0 when done, 1 when a bring-up step
refused (the device left safe), 2 for bad input (nothing run).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from hapticd.cli.common import CONFIG_ARG, JSON_OPT, SET_OPT, emit_json, fail, load

__all__ = ["TUNE_COMMANDS"]

STEP_NAMES = ("encoder", "signs", "identify", "result")
INTRO = {
    "encoder": "step 1, encoder: move the handle through its travel, towards the wall "
               "first, for {t:g} s (hold it still for a moment too)",
    "signs": "step 2, signs: let go of the handle; short current pulses each way",
    "identify": "step 3, identification: a chirp at low force for {c:g} s",
}


@click.command()
@CONFIG_ARG
@SET_OPT
@click.option("--step", "steps", multiple=True, type=click.Choice(STEP_NAMES),
              help="Run only this step (repeatable; default: all four in order). "
                   "result alone re-fits the chirp of a bring-up --log.")
@click.option("--log", "log", type=click.Path(dir_okay=False, exists=True),
              metavar="LOG.mcap", help="With --step result: the bring-up log to fit.")
@click.option("--out", type=click.Path(file_okay=False), metavar="DIR",
              help="Directory for the log (default: the config's log.dir).")
@click.option("-o", "--model", type=click.Path(dir_okay=False), metavar="MODEL.yaml",
              help="The fitted model to write (default: LOG-model.yaml beside the log).")
@click.option("--encoder-time", type=click.FloatRange(min=0.5, max=600.0), default=4.0,
              show_default=True, metavar="S", help="How long step 1 reads the encoder.")
@click.option("--min-travel", type=click.FloatRange(min=0.0, min_open=True), default=5.0,
              show_default=True, metavar="MM",
              help="Step 1 refuses if the handle moved less than this.")
@click.option("--pulse-share", type=click.FloatRange(min=0.0, max=0.1, min_open=True),
              default=0.1, show_default=True, metavar="SHARE",
              help="Step 2's pulse current, as a share of device.current_limit (≤ 0.1).")
@click.option("--pulse-ms", type=click.FloatRange(min=0.0, max=50.0, min_open=True),
              default=20.0, show_default=True, metavar="MS",
              help="Step 2's longest pulse (≤ 50 ms); it ends sooner once the handle "
                   "moved --travel.")
@click.option("--travel", type=click.FloatRange(min=0.0, min_open=True), default=1.0,
              show_default=True, metavar="MM", help="How far a pulse may move the handle.")
@click.option("--chirp-share", type=click.FloatRange(min=0.0, max=1.0, min_open=True),
              default=0.1, show_default=True, metavar="SHARE",
              help="Step 3's chirp amplitude, as a share of the device's force limit "
                   "(halved while the handle nears half the safety limits).")
@click.option("--chirp-time", type=click.FloatRange(min=1.0, max=600.0), default=8.0,
              show_default=True, metavar="S", help="Step 3's chirp length.")
@JSON_OPT
def bringup(config, overrides, steps, log, out, model, encoder_time, min_travel, pulse_share,
            pulse_ms, travel, chirp_share, chirp_time, as_json) -> None:
    """Bring up a new device: encoder, signs, identification, model; one MCAP log.

    \b
    1 encoder   reads while you move the handle (towards the wall first):
                counts seen, range, noise at rest; no motion: stops
    2 signs     a pulse each way (<= 10 % of device.current_limit, <= 50 ms,
                refused near a workspace limit): do current and encoder
                agree? If not, the key to change (encoder_sign, output_sign)
    3 identify  the identification chirp at low force, held down while the
                handle nears half the safety limits, and the fit of
                hapticd identify (M, B, F_c, delay)
    4 result    the fitted model, a sim config: tune gains on it with
                hapticd tune MODEL.yaml

    Each step prints what it found; a refusal stops the run there with the device safe
    (zero current, amplifier disabled) and names the fix. Exit status: 0 all steps
    passed, 1 a step refused, 2 bad input.
    """
    from hapticd.config import ConfigError
    from hapticd.runs.bringup import BringupOptions, fit_model, run_bringup

    cfg = load(config, overrides)
    chosen = tuple(steps) or STEP_NAMES
    if chosen == ("result",):
        _result_only(log, model, fit_model, as_json)
        return
    if log is not None:
        fail("--log: only with --step result alone (the other steps make their own log)")
    opts = BringupOptions(steps=chosen, encoder_time=encoder_time, min_travel=min_travel * 1e-3,
                          pulse_share=pulse_share, pulse_time=pulse_ms * 1e-3,
                          travel=travel * 1e-3, chirp_share=chirp_share, chirp_time=chirp_time)
    say = (lambda text: click.echo(text, err=True)) if as_json else click.echo
    for step in chosen:
        if step in INTRO:
            say(INTRO[step].format(t=encoder_time, c=chirp_time))

    def progress(finding) -> None:
        say(finding.text())

    try:
        result = run_bringup(cfg, opts, out or cfg.log.dir, model_path=model,
                             progress=progress)
    except ConfigError as exc:
        fail(str(exc) + "\nnothing was run")
    except OSError as exc:
        fail(f"cannot write the log or the model: {exc.strerror or exc}")
    for finding in result.findings:
        if finding.step in ("identify", "result"):
            say(finding.text())
    if as_json:
        emit_json({"ok": result.ok, "log": result.log_path, "model": result.model_path,
                   "fault": result.fault, "driver_state": result.driver_state,
                   "findings": [{"step": f.step, "ok": f.ok, "lines": f.lines, "fix": f.fix,
                                 "figures": f.figures} for f in result.findings]})
    else:
        click.echo(f"log: {result.log_path}")
    if result.fault:
        click.echo(f"hapticd: bring-up stopped by a fault: {result.fault}; the device is "
                   f"safe (zero current, amplifier disabled)", err=True)
        sys.exit(1)
    refused = next((f for f in result.findings if not f.ok), None)
    if refused is not None:
        click.echo(f"hapticd: bring-up stopped at step {refused.step}: {refused.fix}; the "
                   f"device is safe (zero current, amplifier disabled)", err=True)
        sys.exit(1)


def _result_only(log, model, fit_model, as_json) -> None:
    from hapticd.cli.logs import input_errors, read

    if log is None:
        fail("--step result: give the bring-up log to fit (--log LOG.mcap)")
    recorded = read(log, signals=["x"])
    span = recorded.metadata.get("hapticd.bringup", {}).get("identify_span")
    if not span:
        fail(f"{log}: not a bring-up log with an identification step (hapticd bringup "
             f"--step identify makes one)")
    a, b = (int(v) for v in span.split(":"))
    with input_errors():
        fit = fit_model(Path(log), (a, b))
    target = Path(model) if model else Path(log).with_name(Path(log).stem + "-model.yaml")
    target.write_text(fit.fragment(), encoding="utf-8")
    if as_json:
        emit_json({"model": target, "mass": fit.mass, "damping": fit.damping,
                   "coulomb": fit.coulomb, "delay": fit.delay})
        return
    click.echo(fit.summary())
    click.echo(f"wrote {target}\ntune gains on it: hapticd tune {target}")


def _range(text: str | None, what: str) -> tuple[float, float, int] | None:
    if text is None:
        return None
    try:
        lo, hi, n = text.split(":")
        out = (float(lo), float(hi), int(n))
    except ValueError:
        fail(f"--{what} {text}: expected START:STOP:N, e.g. 1000:40000:21")
    if not (out[2] >= 2 and out[1] > out[0] >= 0.0):
        fail(f"--{what} {text}: needs 0 <= START < STOP and N >= 2")
    return out


def _floats(text: str | None, what: str) -> tuple | None:
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        fail(f"--{what} {text}: expected numbers separated by commas")


@click.command()
@CONFIG_ARG
@SET_OPT
@click.option("--protocol", type=click.Choice(["in_contact", "wall_hit", "both"]),
              default="in_contact", show_default=True,
              help="The Z-width test whose stable area is maximised (both: stable in "
                   "both).")
@click.option("--stiffness", metavar="START:STOP:N",
              help="The fine K_e axis (N/m); default: up to twice the stiffest wall the "
                   "config's own gains render stably, 21 values.")
@click.option("--damping", metavar="START:STOP:N",
              help="The fine B_e axis (N·s/m); default 0 to 2.2 × wall.damping, 12 values.")
@click.option("--coarse", default="8,5", show_default=True, metavar="NK,NB",
              help="Values per axis of the coarse plane every candidate runs on.")
@click.option("--kinds", help="Estimator kinds to search, e.g. levant,hgo (default: "
                              "levant, implicit, fdm_lowpass, hgo, fdm).")
@click.option("--alphas", metavar="A1,A2,...", help="α values for levant/implicit.")
@click.option("--ratios", metavar="R1,R2,...", help="λ/√α values for levant/implicit.")
@click.option("--cutoffs", metavar="HZ,...", help="fdm_lowpass cut-offs.")
@click.option("--epsilons", metavar="S,...", help="hgo ε values.")
@click.option("--dvs", metavar="M/S,...", help="δv values (passivity.dv).")
@click.option("--variants", metavar="V1,V2", help="PC variants (paper, ve).")
@click.option("--refine", type=click.IntRange(min=0), default=2, show_default=True,
              help="Refine this many of the best with their neighbours.")
@click.option("--top", type=click.IntRange(min=1), default=4, show_default=True,
              help="Finalists mapped on the fine plane.")
@click.option("--require-k", type=click.FloatRange(min=0.0, min_open=True), metavar="N/M",
              help="Only candidates stable at this K_e (at the config's B_e).")
@click.option("--max-rms-error", default="10x", show_default=True,  # = MAX_RMS_FD
              metavar="M/S|Nx|none",
              help="Only estimators whose RMS velocity error on the estimator bench's "
                   "signals is at most this: m/s (0.05), or N times finite differences' "
                   "error on the same signals (the config's own gains exempt), or none.")
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), metavar="S",
              help="Length of each run (sets protocol.duration).")
@click.option("--hit-duration", type=click.FloatRange(min=0.0, max=60.0, min_open=True),
              default=2.0, show_default=True, metavar="S",
              help="The ranking's wall hit at the config's wall runs at least this long "
                   "(its settling time).")
@click.option("--out", type=click.Path(file_okay=False), default="tune", show_default=True,
              metavar="DIR", help="Directory for tuned.yaml, ranking.json and tune.png.")
@click.option("--workers", type=click.IntRange(min=1), metavar="N",
              help="Local worker processes (default: all cores).")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on a Dask cluster (tcp://host:8786), as zwidth does.")
@click.option("--no-figure", is_flag=True, help="Skip tune.png.")
@JSON_OPT
def tune(config, overrides, protocol, stiffness, damping, coarse, kinds, alphas, ratios,
         cutoffs, epsilons, dvs, variants, refine, top, require_k, max_rms_error, duration,
         hit_duration, out, workers, scheduler, no_figure, as_json) -> None:
    """Search estimator, gains, δv and PC variant for the widest stable K_e–B_e region.

    On a device model (the MODEL.yaml of hapticd bringup or identify, or any sim
    config, device-model effects included): every candidate on a coarse plane, the
    best few refined, the finalists on the fine plane (docs: Tuning). Prints the
    ranking (candidate, Z-width area, K_max at the config's B_e, settling time of a
    wall hit), writes the winner as OUT/tuned.yaml, an overlay that
    hapticd run CONFIG --set OUT/tuned.yaml takes, and OUT/tune.png, the winner's map
    beside the config's own gains'.
    """
    from hapticd.cli.tune_report import report, run_search

    sets = tuple(overrides) + ((f"protocol.duration={duration!r}",) if duration else ())
    base = load(config, sets)
    if base.driver.kind != "sim":
        fail(f"{base.source}: driver.kind: tune searches on a model (the sim driver), got "
             f"{base.driver.kind!r}: run hapticd bringup first, then tune its MODEL.yaml")
    try:
        nk, nb = (int(v) for v in coarse.split(","))
    except ValueError:
        fail(f"--coarse {coarse}: expected NK,NB, e.g. 8,5")
    spec = {k: v for k, v in {
        "kinds": tuple(kinds.split(",")) if kinds else None,
        "alphas": _floats(alphas, "alphas"), "ratios": _floats(ratios, "ratios"),
        "cutoffs": _floats(cutoffs, "cutoffs"), "epsilons": _floats(epsilons, "epsilons"),
        "dvs": _floats(dvs, "dvs"),
        "variants": tuple(variants.split(",")) if variants else None}.items() if v}
    protocols = ("in_contact", "wall_hit") if protocol == "both" else (protocol,)
    max_rms_error = rms_option(max_rms_error)
    result = run_search(base, protocols, _range(stiffness, "stiffness"),
                        _range(damping, "damping"), (max(nk, 2), max(nb, 2)), spec, refine,
                        top, require_k, max_rms_error, workers, scheduler, as_json,
                        hit_duration=hit_duration)
    report(base, result, Path(out), no_figure, as_json)


def rms_option(text: str) -> tuple[float | None, float | None]:
    """``--max-rms-error``: (m/s, None), (None, times finite differences') or (None, None)."""
    t = text.strip().lower()
    if t == "none":
        return None, None
    try:
        value = float(t[:-1] if t.endswith("x") else t)
    except ValueError:
        value = math.nan
    if not (value > 0.0 and math.isfinite(value)):
        fail(f"--max-rms-error {text}: expected a speed in m/s > 0 (0.05), a multiple > 0 of "
             f"finite differences' error (10x), or none")
    return (None, value) if t.endswith("x") else (value, None)


TUNE_COMMANDS = (bringup, tune)
