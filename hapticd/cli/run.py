"""``hapticd run`` (the wall hit, offline or in real time), ``config`` (a config as
resolved) and ``sim-drive`` (a simulated CiA 402 drive on a CAN bus)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from hapticd import __version__
from hapticd.cli.common import CONFIG_ARG, JSON_OPT, SET_OPT, emit_json, fail, load, with_options

if TYPE_CHECKING:
    from hapticd.config import Config

__all__ = ["RUN_COMMANDS"]


@click.command()
@CONFIG_ARG
@click.option("--pc", type=click.Choice(["on", "off", "both"]),
              help="Run with the passivity controller off, on, or both (off first). "
                   "Default: both, or the one --set passivity.enabled=... names.")
@click.option("--duration", type=float, metavar="SECONDS",
              help="Length of each run (sets protocol.duration).")
@SET_OPT
@click.option("--out", type=click.Path(file_okay=False), metavar="DIR",
              help="Directory for the MCAP logs (default: log.dir of the config).")
@click.option("--realtime", is_flag=True,
              help="Pace the loop by the real-time clock in its own process, logging "
                   "through shared memory (see the realtime: config section).")
@click.option("--live", type=int, is_flag=False, flag_value=-1,
              default=None, metavar="[PORT]",
              help="With --realtime: serve the live view to Foxglove on live.host, port "
                   "PORT (default: live.port, 8765; 0: any free port).")
@JSON_OPT
def run(config: str | None, pc: str | None, duration: float | None, overrides: tuple[str, ...],
        out: str | None, realtime: bool, live: int | None, as_json: bool) -> None:
    """Run the automated wall hit on CONFIG's driver, log it, print a summary.

    Without --realtime the loop runs on a virtual clock, as fast as the machine allows;
    with it, at the configured rate on the wall clock, and the summary adds the loop's
    timing. Exit status: 0 when every run finished, 1 when a run ended in a fault (a
    storage fault included: the log could no longer be written), 2 for bad input or a
    run refused before it started (its log directory is missing, read-only, or has no
    room for its log: each run is checked before it starts). SIGTERM or Ctrl-C (SIGINT),
    offline or in real time, stops the run after its current tick: the log is finished,
    the summary printed (the runs not begun are skipped) and the exit status is 0.
    """
    from hapticd.drivers.base import DriverError
    from hapticd.logs.storage import StorageError
    from hapticd.options import set_value
    from hapticd.plan import tick_count
    from hapticd.runs.offline import run_wall_hit
    from hapticd.runs.report import summary_table

    if live is not None and not -1 <= live <= 65535:
        fail(f"--live {live}: a TCP port is 0 to 65535 (0: any free one)")
    if live is not None and not realtime:
        fail("--live needs --realtime: an offline run outruns the clock (nothing was run)")
    if pc == "both" and set_value(overrides, "passivity.enabled") is not None:
        fail(f"--set {set_value(overrides, 'passivity.enabled')[0]} and --pc both disagree: "
             f"--pc both runs PC off, then on; give one of them (nothing was run)")
    live_set = set_value(overrides, "live.enabled")
    if live_set is not None and live_set[1] is True and not realtime:
        fail(f"--set {live_set[0]}: an offline run has no live view (it outruns the "
             f"clock); add --realtime (nothing was run)")
    options = [(f"--pc {pc}", "passivity.enabled", {"on": "true", "off": "false"}.get(pc)),
               (f"--duration {duration!r}", "protocol.duration",
                None if duration is None else repr(duration)),
               (f"--out {out}", "log.dir", out)]
    if realtime and live is not None:  # the live view only when asked for: --live ...
        options.append(("--live", "live.enabled", "true"))
        if live >= 0:
            options.append((f"--live {live}", "live.port", str(live)))
    elif realtime and live_set is None:  # ... or by --set live.enabled=true
        options.append(("no --live", "live.enabled", "false"))
    overrides = with_options(overrides, options)
    cfg = load(config, overrides)
    if cfg.protocol.duration == 0.0:
        fail(f"{cfg.source}: protocol.duration: 0 (until stopped) is for daemon sessions "
             f"(`hapticd session start --protocol interactive`); `hapticd run` needs a "
             f"duration > 0 s, e.g. --duration 5")
    out_dir = Path(cfg.log.dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"{out_dir}: cannot create the log directory: {exc.strerror}")
    if pc is None:  # both, unless --set passivity.enabled named one
        pc = "both" if set_value(overrides, "passivity.enabled") is None else \
            ("on" if cfg.passivity.enabled else "off")
    modes = {"off": [False], "on": [True], "both": [False, True]}[pc]
    n_ticks = tick_count(cfg)
    what = {"wall_hit": "wall hit", "in_contact": "in-contact test"}.get(
        cfg.protocol.kind, cfg.protocol.kind)
    click.echo(f"hapticd {__version__}: {what} on {cfg.device.name} "
               f"(driver {cfg.driver.kind}, {cfg.loop.rate_hz:g} Hz, "
               f"{cfg.protocol.duration:g} s, estimator {cfg.estimator.kind}"
               f"{', real time' if realtime else ''}) from {cfg.source}",
               err=as_json)
    if realtime:
        _run_realtime(cfg, modes, out_dir, as_json)
        return
    reports = []
    stop = _stop_on_signals()
    for on in modes:
        if stop:
            break
        # A bar only where someone watches and the run takes a while (~2 s and more).
        show = sys.stderr.isatty() and n_ticks >= 200_000
        with click.progressbar(length=n_ticks, label=f"PC {'on ' if on else 'off'}",
                               file=sys.stderr, hidden=not show) as bar:
            try:
                reports.append(run_wall_hit(cfg, on, out_dir, progress=bar.update,
                                            stop=stop))
            except DriverError as exc:
                fail(str(exc), code=1)
            except StorageError as exc:
                _refused(exc, on, reports, as_json)
    if as_json:
        emit_json({"runs": reports})
    else:
        click.echo(summary_table(reports))
    _say_stopped(stop, reports, modes)
    if any(r.fault for r in reports):
        sys.exit(1)


def _stop_on_signals(runs: list | None = None) -> list:
    """A list that SIGTERM and SIGINT append their name to, instead of ending the process
    (the offline loop checks it before each tick). A real-time run appended to ``runs``
    is asked to stop at once (its loop ends after the current tick)."""
    import signal

    stop: list = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signal.Signals(signum).name)
        for run in runs or ():
            run.stop()  # the ring's control word: a memory write, safe in a handler

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    return stop


def _refused(exc: Exception, on: bool, reports: list, as_json: bool) -> None:
    """The pre-flight check refused a run: the summary of those that ran, one line; exit 2
    (1 if a run that ran ended in a fault)."""
    from hapticd.runs.report import summary_table

    if reports:
        if as_json:
            emit_json({"runs": reports})
        else:
            click.echo(summary_table(reports))
    fail(f"{exc}; PC {'on' if on else 'off'} not run, nothing enabled",
         1 if any(r.fault for r in reports) else 2)


def _say_stopped(stop: list, reports: list, modes: list[bool]) -> None:
    if stop:
        click.echo(f"hapticd: stopped by {stop[0]}" + (
            f"; skipped: PC {'on' if modes[-1] else 'off'}" if len(reports) < len(modes)
            else ""), err=True)


def _run_realtime(cfg: Config, modes: list[bool], out_dir: Path, as_json: bool) -> None:
    from hapticd.drivers.base import DriverError
    from hapticd.logs.storage import StorageError
    from hapticd.realtime.supervisor import EngineError
    from hapticd.runs.realtime import run_realtime_wall_hit
    from hapticd.runs.report import summary_table

    reports = []
    running: list = []
    stop = _stop_on_signals(running)

    def started(run) -> None:
        running[:] = [run]
        if stop:  # the signal came while the processes were starting
            run.stop()

    for on in modes:
        if stop:
            break
        try:
            reports.append(run_realtime_wall_hit(
                cfg, on, out_dir, on_start=started,
                on_warning=lambda w: click.echo(f"hapticd: warning: {w}", err=True)))
        except (DriverError, EngineError) as exc:
            fail(str(exc), code=1)
        except StorageError as exc:
            _refused(exc, on, reports, as_json)
        running.clear()
    if as_json:
        emit_json({"runs": reports})
        _say_stopped(stop, reports, modes)
        if any(r.fault for r in reports):
            sys.exit(1)
        return
    click.echo(summary_table(reports))
    for r in reports:
        if r.timing is not None:
            click.echo(r.timing.table(f"timing, PC {'on' if r.pc else 'off'} "
                                      f"({r.timing.rate_hz:g} Hz, period "
                                      f"{1e6 / r.timing.rate_hz:g} µs)"))
        if r.failure:
            click.echo(f"hapticd: error: PC {'on' if r.pc else 'off'}: {r.failure}", err=True)
    _say_stopped(stop, reports, modes)
    if any(r.fault for r in reports):
        sys.exit(1)


@click.command("sim-drive")
@CONFIG_ARG
@SET_OPT
@click.option("--duration", type=float, metavar="SECONDS",
              help="Stop after this long (default: run until interrupted).")
@click.option("--clock", type=click.Choice(["sync", "wall"]), default="sync",
              show_default=True, help="Plant time: the SYNC count times the cycle period "
                                      "0x1006 (the master's tick times), or the monotonic "
                                      "clock at each SYNC's arrival (its jitter too).")
@click.option("--fault", default="none", show_default=True,
              type=click.Choice(["none", "silent", "emcy", "fault_bit", "bus_off",
                                 "error_frame", "heartbeat_loss"]),
              help="A fault for the drive to inject.")
@click.option("--fault-at", type=float, default=0.5, show_default=True, metavar="SECONDS",
              help="When to inject it, in plant time from the first SYNC.")
@click.option("--mass", type=float, default=0.1, show_default=True, help="Plant mass (kg).")
@click.option("--damping", type=float, default=0.5, show_default=True,
              help="Plant viscous friction (N·s/m).")
@click.option("--max-current", type=float, default=20.0, show_default=True,
              help="Current the simulated drive saturates at (A).")
def sim_drive(config: str | None, overrides: tuple[str, ...], duration: float | None,
              clock: str, fault: str, fault_at: float, mass: float, damping: float,
              max_current: float) -> None:
    """Run a simulated CiA 402 drive on CONFIG's CAN bus, the sim plant behind it.

    CONFIG's driver section (kind can) gives the bus (interface, channel, bitrate) and
    the node-id; its device section the encoder and force scales. A master in another
    process must run in real time: `hapticd run`'s offline virtual clock outruns any
    drive on a real bus and ends in a 'drive silent' fault.
    """
    import signal

    from hapticd.drivers.base import DriverError
    from hapticd.drivers.can_sim import DriveSimulator, open_bus
    from hapticd.drivers.sim import SimDriver

    cfg = load(config, overrides)
    if cfg.driver.kind != "can":
        fail(f"{cfg.source}: driver.kind: sim-drive needs a 'can' driver section (the bus "
              f"to answer on), got {cfg.driver.kind!r}")
    p = cfg.driver.params
    try:
        plant = SimDriver.Params(mass, damping, max_current)
        bus = open_bus(p)
    except DriverError as exc:
        fail(str(exc), code=1)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    fifo = _fifo(cfg.realtime.priority)
    sim = DriveSimulator(bus, p.node_id, cfg.device, plant, clock=clock,
                         rate_hz=cfg.loop.rate_hz, fault=fault, fault_at=fault_at)
    click.echo(f"hapticd sim-drive: CiA 402 drive, node {p.node_id}, on {p.interface} "
               f"{p.channel!r} ({p.bitrate} bit/s); plant M = {mass:g} kg, "
               f"B = {damping:g} N·s/m; clock {clock}; fault {fault}"
               + (f" at {fault_at:g} s" if fault != "none" else "") + f"; {fifo}; ready")
    try:
        sim.serve(duration, stop=lambda: bool(stop))
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    click.echo(f"stopped: {sim.sync_count} SYNCs, {sim.frames_in} frames in, "
               f"{sim.frames_out} out; drive {sim.state}, NMT "
               f"{ {5: 'OPERATIONAL', 4: 'STOPPED', 127: 'PRE-OPERATIONAL'}[sim.nmt] }")


def _fifo(priority: int) -> str:
    """SCHED_FIFO for the drive, a step below the master's loop, as a drive's firmware
    answers each SYNC in time: a process left to the scheduler on a busy machine misses
    the master's silent_cycles now and then. It blocks in recv, so it holds no core."""
    import os

    prio = max(1, priority - 1)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError) as exc:
        return f"sched_fifo off ({getattr(exc, 'strerror', None) or exc}: answers may be late)"
    return f"sched_fifo {prio}"


@click.command("config")
@CONFIG_ARG
@SET_OPT
def show_config(config: str | None, overrides: tuple[str, ...]) -> None:
    """Print CONFIG as hapticd resolves it: defaults filled in, overrides applied."""
    cfg = load(config, overrides)
    click.echo(f"# {cfg.source}" + (f" with {' '.join(overrides)}" if overrides else ""))
    click.echo(cfg.to_yaml(), nl=False)


RUN_COMMANDS = (run, sim_drive, show_config)
