"""The ``hapticd`` commands of the daemon: ``serve``, and the clients that talk to it over
its control socket (``session start|stop``, ``status``, ``estop``, ``fault clear``,
``shutdown``).

A client finds the daemon's socket from ``--socket``, ``$HAPTICD_SOCKET``, or the one
socket in ``/run/hapticd/``. Exit status: 0 done, 1 the daemon refused (a fault is
latched, a session is running, ...), 2 bad input, 3 no daemon to talk to.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from pathlib import Path

import click

from hapticd.cli.common import (CONFIG_ARG, JSON_OPT, complete_set, emit_json, fail,
                                interrupted_by, load, with_options)
from hapticd.cli.keys import SessionKeys, key_help
from hapticd.cli.watch import LiveLine
from hapticd.daemon.client import call
from hapticd.daemon.wire import ControlError

RUN_DIR = Path("/run/hapticd")
SOCKET_OPT = click.option("--socket", "socket_path", metavar="PATH", envvar="HAPTICD_SOCKET",
                          help="The daemon's control socket (default: $HAPTICD_SOCKET, or "
                               "the one socket in /run/hapticd).")


def _socket(path: str | None) -> str:
    if path:
        return path
    found = sorted(RUN_DIR.glob("*.sock")) if RUN_DIR.is_dir() else []
    if len(found) == 1:
        return str(found[0])
    if not found:
        fail(f"no hapticd daemon socket in {RUN_DIR} (is `hapticd serve` running? "
              f"else pass --socket PATH)", 3)
    fail(f"several daemons run here ({', '.join(p.name for p in found)}): pick one with "
          f"--socket PATH", 2)
    raise AssertionError


def _call(socket_path: str | None, cmd: str, args: dict | None = None) -> dict:
    path = _socket(socket_path)
    try:
        return call(path, cmd, args)
    except ControlError as exc:
        code = {"not_running": 3, "forbidden": 1, "invalid_config": 2, "bad_request": 2,
                "timeout": 3, "disconnected": 3, "unreachable": 3,
                "bad_socket": 2}.get(exc.code, 1)
        fail(exc.message + ("\nnothing was started" if cmd == "session.start" else ""), code)
    raise AssertionError


@click.command()
@CONFIG_ARG
@click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
              shell_complete=complete_set, help="Override a config value (repeatable).")
@click.option("--socket", "socket_path", metavar="PATH",
              help="Control socket (default: daemon.socket of the config).")
def serve(config: str | None, overrides: tuple[str, ...], socket_path: str | None) -> None:
    """Serve one device: open it, hold it safe, run sessions asked for over the socket.

    Runs until SIGTERM/SIGINT or `hapticd shutdown`: the session in progress is stopped,
    the current zeroed, the log finished; then exit 0. Under systemd (Type=notify) it
    reports READY=1 once the device is open and safe, and WATCHDOG=1 while healthy.
    """
    from hapticd.daemon.server import Daemon, DaemonError

    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="hapticd: %(levelname)s %(name)s: %(message)s")
    overrides = with_options(overrides, [(f"--socket {socket_path}", "daemon.socket",
                                          socket_path or None)])
    cfg = load(config, overrides)
    say = lambda text: click.echo(f"hapticd: {text}", err=True)  # noqa: E731
    try:
        code = Daemon(cfg, say).serve()
    except DaemonError as exc:
        fail(str(exc), 1)
    sys.exit(code)


@click.group()
def session() -> None:
    """Start or stop a session on a running daemon."""


@session.command("start")
@click.option("--protocol", type=click.Choice(["wall-hit", "interactive"]),
              help="The experiment: the automated wall hit (the default, unless --set "
                   "protocol.kind=... names one), or a person at the handle feeling the "
                   "wall (see `hapticd session watch` for the e-stop key).")
@click.option("--pc", type=click.Choice(["on", "off"]),
              help="Passivity controller on or off (default: the daemon's config).")
@click.option("--duration", type=float, metavar="SECONDS",
              help="Length of the session (interactive: default until `hapticd session "
                   "stop`).")
@click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
              shell_complete=complete_set,
              help="Change the session's gains (estimator, wall, passivity, protocol).")
@click.option("--wait", is_flag=True,
              help="Wait for the session to end; print how it ended (exit status 1 if "
                   "in a fault).")
@JSON_OPT
@SOCKET_OPT
def session_start(protocol: str, pc: str | None, duration: float | None,
                  overrides: tuple[str, ...], wait: bool, as_json: bool,
                  socket_path: str | None) -> None:
    """Start a session; print its id and log path."""
    kind = length = None
    if overrides:  # the config loads only when needed: a client starts fast
        from hapticd.options import set_value
        kind, length = set_value(overrides, "protocol.kind"), \
            set_value(overrides, "protocol.duration")
    if protocol is None and kind is None:
        protocol = "wall-hit"
    if (protocol or str(kind[1])).replace("_", "-") == "interactive" and duration is None \
            and length is None:
        duration = 0.0  # until stopped
    r = _call(socket_path, "session.start", {"protocol": protocol, "pc": pc,
                                             "duration": duration, "set": list(overrides)})
    if not as_json:
        length = (f"{r['duration_s']:g} s ({r['ticks']} ticks)" if r["duration_s"]
                  else "until `hapticd session stop`")
        click.echo(f"session {r['session']} started: PC {r['pc']}, {length}")
        click.echo(f"log: {r['log']}")
        if r.get("live") or r.get("live_error"):
            click.echo(f"live view: {r.get('live') or r['live_error']}")
    if not wait:
        if as_json:
            emit_json(r)
        return
    # Waiting in this terminal gives the person at the device its keys (e-stop, stop).
    click.echo(f"waiting for session {r['session']} to end; {key_help()}", err=True)
    ended = watch_session(socket_path, r["session"])
    if ended is None:
        if as_json:
            emit_json({**r, "ended": None})
        else:
            click.echo(f"stopped watching session {r['session']}; it goes on")
        return
    if as_json:
        emit_json({**r, "ended": ended})
    else:
        click.echo(f"session {r['session']} ended: {ended.get('end', '?')}")
    if ended.get("end") not in ("completed", "stopped"):  # a fault's or a failure's text
        sys.exit(1)


@session.command("watch")
@SOCKET_OPT
def session_watch(socket_path: str | None) -> None:
    """Follow the running session in this terminal, with the keys of the person at the
    device: SPACE, e or Enter e-stop it (safe state at once), s stops it (the wall ramps
    out), q stops watching; Ctrl-C is an e-stop too. Exit status 1 if it ended in a
    fault."""
    r = _call(socket_path, "status")
    if not r.get("session"):
        fail("no session is running", 1)
    sid = r["session"]["id"]
    click.echo(f"watching session {sid}; {key_help()}", err=True)
    ended = watch_session(socket_path, sid)
    if ended is None:
        click.echo(f"stopped watching session {sid}; it goes on")
        return
    click.echo(f"session {sid} ended: {ended.get('end', '?')}")
    if ended.get("end") not in ("completed", "stopped"):
        sys.exit(1)


def watch_session(socket_path: str | None, sid: str, stream=None) -> dict | None:
    """Follow session ``sid`` until it ends, acting on the keys of :mod:`hapticd.cli.keys`
    read from ``stream`` (default: stdin); the ``last_session`` record at its end, or
    None if the person quit watching. A waiting command (``session start --wait``)
    calls this to give its terminal the e-stop key."""
    line = LiveLine()
    with SessionKeys(stream) as keys:
        while True:
            try:
                action = keys.poll(0.1)
                if action == "quit":
                    line.end()
                    return None
                if action == "stop":
                    _call(socket_path, "session.stop")
                    line.say("stopping: the wall ramps out")
                r = _call(socket_path, "status")
            except KeyboardInterrupt:
                if interrupted_by() == signal.SIGTERM:  # not the person's Ctrl-C
                    line.end()
                    raise
                action, r = "estop", None
            if action == "estop":
                _call(socket_path, "estop", {"reason": "key at the device"})
                line.say("e-stop sent")
                continue
            last = r.get("last_session") or {}
            if last.get("id") == sid and (r.get("session") or {}).get("id") != sid:
                line.end()
                return last
            line.show(r)


@session.command("stop")
@JSON_OPT
@SOCKET_OPT
def session_stop(as_json: bool, socket_path: str | None) -> None:
    """Stop the running session after its current tick (an interactive one ramps the wall
    out first, and this returns at once); its log is finished. Prints how it ended, as
    `status` and the log say: "stopped", or "completed" when the stop came as it ran its
    last tick."""
    import time

    r = _call(socket_path, "session.stop")
    end = None
    if r.get("ramp_out_s"):
        if as_json:
            emit_json({**r, "end": end})
        else:
            click.echo(f"session {r['session']} stopping: the wall ramps out over "
                       f"{r['ramp_out_s']:g} s; log: {r['log']}")
        return
    give_up = time.monotonic() + 10.0  # the end of the log, on a loaded machine
    while end is None and time.monotonic() < give_up:
        s = _call(socket_path, "status")
        last = s.get("last_session") or {}
        if last.get("id") == r["session"] and (s.get("session") or {}).get("id") != r["session"]:
            end = last.get("end")
        else:
            time.sleep(0.05)
    if as_json:
        emit_json({**r, "end": end})
        return
    click.echo(f"session {r['session']} {end or 'stopping'}; log: {r['log']}")


@click.command()
@JSON_OPT
@SOCKET_OPT
def status(as_json: bool, socket_path: str | None) -> None:
    """Show the daemon's state, session, energy, timing and last fault."""
    r = _call(socket_path, "status")
    if as_json:
        emit_json(r)
        return
    click.echo(format_status(r))


@click.command()
@click.option("--reason", default=None, help="Why (goes in the log).")
@SOCKET_OPT
def estop(reason: str | None, socket_path: str | None) -> None:
    """Emergency stop: zero current at the next tick, fault latched."""
    r = _call(socket_path, "estop", {"reason": reason or f"hapticd estop by {_user()}"})
    click.echo(f"e-stop: device safe, fault latched ({r['fault']['message']}); "
               f"`hapticd fault clear` to go on")


@click.group()
def fault() -> None:
    """The daemon's latched fault."""


@fault.command("clear")
@SOCKET_OPT
def fault_clear(socket_path: str | None) -> None:
    """Unlatch the fault (between sessions); the daemon is idle again."""
    r = _call(socket_path, "fault.clear")
    cleared = r.get("cleared")
    click.echo(f"cleared: {cleared['message']}" if cleared else "no fault was latched")


@click.command()
@SOCKET_OPT
def shutdown(socket_path: str | None) -> None:
    """Stop the daemon: the session ends, the device goes safe, the log is finished."""
    _call(socket_path, "shutdown")
    click.echo("daemon stopping")


def _user() -> str:
    import pwd
    try:
        return pwd.getpwuid(os.getuid()).pw_name
    except KeyError:
        return str(os.getuid())


def _ms(v: str | None, none: str = "—") -> str:
    return f"{float(v) * 1e3:.1f} ms" if v else none


def _ns(v: float | int | None) -> str:
    return "—" if v is None else f"{float(v) / 1e3:.1f} µs"


def format_status(r: dict) -> str:
    """``hapticd status`` for people."""
    lines = [f"state        {r['state']}",
             f"device       {r['device']} (driver {r['driver']}, {r['rate_hz']:g} Hz), daemon "
             f"pid {r['pid']}, up {r['uptime_s']:.0f} s, hapticd {r['version']}",
             f"socket       {r['socket']}; logs in {r['log_dir']}"]
    s = r.get("session")
    if s:
        p = s.get("progress") or {}
        of = f"of {s['duration_s']:g} s" if s["duration_s"] else "s, until stopped"
        lines.append(f"session      {s['id']} (by {s['user']}): PC {s['pc']}, "
                     f"{s['elapsed_s']:.1f} {of}")
        if p:
            lines.append(f"  now        tick {p['tick']}, x {p['x'] * 1e3:.3f} mm, "
                         f"f_e {p['f_e']:.3f} N, E {p['E'] * 1e3:.3f} mJ")
            lines.append(f"  lateness   p50 {_ns(p['lateness_p50_ns'])}, p99 "
                         f"{_ns(p['lateness_p99_ns'])}, max {_ns(p['lateness_max_ns'])}; "
                         f"{p['late']} late of {p['ticks_logged']}")
        lines.append(f"  log        {s['log']}")
        if s.get("live"):
            lines.append(f"  live       {s['live']} (Foxglove: Open connection, Foxglove "
                         f"WebSocket)")
        elif s.get("live_error"):
            lines.append(f"  live       {s['live_error']}")
    else:
        lines.append("session      none")
    last = r.get("last_session")
    if last:
        lines.append(f"last session {last['id']}: {last['end']}; log {last['log']}")
        m, t = last.get("metrics") or {}, last.get("timing") or {}
        if m and "contact_time" in m and last.get("wall_ahead") is False:
            lines.append(f"  interactive no wall ahead in this scene (no contact figures), "
                         f"peak {float(m['peak_force']):.3f} N, E final "
                         f"{float(m['E_final']) * 1e3:.3f} mJ")
        elif m and "contact_time" in m:  # an interactive session
            lines.append(f"  interactive {m['contacts']} contacts, "
                         f"{float(m['contact_time']):.3f} s in contact, peak "
                         f"{float(m['peak_force']):.3f} N, E drift in contact "
                         f"{float(m['E_drift_contact']) * 1e3:.3f} mW, PC active "
                         f"{100 * float(m['pc_active']):.0f} %")
        elif m:
            settled = (f"settled {_ms(m['settling_time'])} after contact"
                       if m.get("settling_time") else "not settled")
            lines.append(f"  wall hit   first contact {_ms(m.get('first_contact'))}, "
                         f"{m.get('contact_exits')} contact exits, {settled}, "
                         f"E final {float(m['E_final']) * 1e3:.3f} mJ")
        if t:
            lines.append(f"  timing     lateness p50 {_ns(t['lateness_p50_ns'])}, p99 "
                         f"{_ns(t['lateness_p99_ns'])}, max {_ns(t['lateness_max_ns'])}; "
                         f"{t['late']} late, {t['missed']} missed, {t['dropped']} dropped")
    f = r.get("fault")
    at = f"tick {f['tick']}, " if f and f.get("tick") is not None else ""
    lines.append(f"fault        {f['reason']}: {f['message']} ({at}{f['time_utc']})" if f
                 else "fault        none")
    return "\n".join(lines)


DAEMON_COMMANDS = (serve, session, status, estop, fault, shutdown)
