"""``hapticd serve``: one daemon per device, sessions started and stopped over a socket.

::

    supervisor (this process): lock, control socket, sessions, sd_notify, watchdog
      ├── device process (hapticd.realtime.device): driver + safety + loop, for the daemon's life
      └── logger process (hapticd.realtime.logger), one per session: ring -> that session's MCAP

The supervisor is single-threaded: one ``wait()`` on the control socket and the
children's pipes, then whatever is ready. It holds no Python thread in the device
process and never blocks it: requests reach the loop through the session ring's control
word, polled once per tick.

State, as ``hapticd status`` shows it: ``idle`` (device open and safe, ready for a
session), ``running`` (a session), ``faulted`` (a fault is latched: sessions are refused
until ``hapticd fault clear``), ``stopping``.

Deaths: the device process dying (even by SIGKILL) faults the daemon, the session's
logger finishes the file with every sample it received, and ``fault clear`` starts a new
device process (which opens the device again). The logger dying puts the loop in the safe
state at its next tick (the ring sink notices). The supervisor killed with SIGKILL: its
children get SIGTERM (PR_SET_PDEATHSIG), so the loop stops after the current tick and the
logger finishes the file; were they killed too, the file is readable up to its last
flushed chunk (``log.flush_interval``) and ``hapticd recover`` finishes it.
"""

from __future__ import annotations

import fcntl
import os
import secrets
import signal
import socket as _socket
import time
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_for
from pathlib import Path
from typing import Any, Callable

from hapticd import __version__
from hapticd.config import Config, ConfigError, config_from_dict, parse_override
from hapticd.daemon.protocol import ControlError, ControlServer, Peer
from hapticd.daemon.arguments import check_request
from hapticd.daemon.sdnotify import notify, watchdog_interval
from hapticd.plan import RunPlan
from hapticd.realtime.child import Child, describe_exit
from hapticd.realtime.device import DeviceJob, SessionJob
from hapticd.realtime.logger import LoggerJob
from hapticd.realtime.loop import CONSUMER_GONE, ESTOP, RUN, STOP
from hapticd.realtime.ring import Ring, ring_geometry
from hapticd.realtime.setup import plan_cpus
from hapticd.realtime.supervisor import START_LEAD_NS, START_TIMEOUT, describe_wait
from hapticd.units import utc_iso

__all__ = ["Daemon", "DaemonError", "SESSION_SECTIONS"]

# What a session may change with --set; the rest belongs to the device and the daemon.
SESSION_SECTIONS = ("estimator", "wall", "passivity", "protocol")
STOP_GRACE = 10.0  # s a stopping session gets before its process is killed


class DaemonError(RuntimeError):
    """``hapticd serve`` could not start; the message says why and what to do."""


@dataclass
class Session:
    id: str
    config: Config
    pc: bool
    log_path: Path
    ring: Ring
    logger: Child
    n_ticks: int
    user: str
    started: float = field(default_factory=time.time)
    progress: dict[str, Any] = field(default_factory=dict)
    report: dict[str, Any] | None = None  # the device process's word at the end
    stop_asked: float | None = None
    seq_seen: int = 0  # ring slots published when the watchdog last looked
    seq_time: float = field(default_factory=time.monotonic)

    def summary(self) -> dict[str, Any]:
        return {"id": self.id, "pc": "on" if self.pc else "off", "log": str(self.log_path),
                "user": self.user, "started_utc": utc_iso(int(self.started * 1e9)),
                "elapsed_s": round(time.time() - self.started, 3),
                "duration_s": self.config.protocol.duration, "ticks_planned": self.n_ticks,
                "progress": dict(self.progress)}


class Daemon:
    """The supervisor. ``serve()`` returns the exit status."""

    def __init__(self, config: Config, say: Callable[[str], None] = print):
        self.config = config
        self.say = say
        self.socket_path = Path(config.daemon.socket_path(config.device.name))
        self.lock_path = self.socket_path.with_name(self.socket_path.name + ".lock")
        self.log_dir = Path(config.log.dir).resolve()
        self.state = "starting"
        self.fault: dict[str, Any] | None = None
        self.session: Session | None = None
        self.last_session: dict[str, Any] | None = None
        self.device: Child | None = None
        self.device_setup: dict[str, str] = {}
        self.warnings: list[str] = []
        self.started = time.time()
        self._lock_fd: int | None = None
        self._server: ControlServer | None = None
        self._stop_requested = False
        self._pending_device: list[tuple] = []  # device messages read while waiting
        cpu, self._logger_cpus, why = plan_cpus(config.realtime.affinity, config.realtime.cpu)
        self._cpu = cpu
        if why:
            self.warnings.append(f"real-time set-up: {why}")

    # -- start and stop ----------------------------------------------------------------
    def serve(self) -> int:
        self._lock()
        try:
            try:
                self.log_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DaemonError(f"{self.log_dir}: cannot create the log directory "
                                  f"(log.dir): {exc.strerror}") from None
            self._start_device()
            d = self.config.daemon
            self._server = ControlServer(self.socket_path, self._handle, d.allowed_users,
                                         d.allowed_groups, d.socket_group or None)
            try:
                self._server.open()
            except (OSError, ControlError) as exc:
                raise DaemonError(f"{self.socket_path}: cannot create the control socket: "
                                  f"{getattr(exc, 'strerror', None) or exc}") from None
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._on_signal)
            self.state = "idle"
            self.say(f"hapticd {__version__} serving {self.config.device.name} "
                     f"({self.config.driver.kind}, {self.config.loop.rate_hz:g} Hz) on "
                     f"{self.socket_path}; logs in {self.log_dir}")
            for w in self.warnings:
                self.say(f"warning: {w}")
            notify("READY=1", f"STATUS=idle: {self.config.device.name} open and safe",
                   f"MAINPID={os.getpid()}")
            self._loop()
        finally:
            self._close()
        return 0

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._stop_requested = True

    def _lock(self) -> None:
        """One daemon per device: a lock held for the daemon's life, beside the socket."""
        try:
            self.lock_path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise DaemonError(
                f"{self.lock_path}: cannot create the daemon's lock file: {exc.strerror} "
                f"(run as the hapticd service, see the README, or choose a directory you "
                f"may write with --socket PATH)") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise DaemonError(
                f"device {self.config.device.name!r} is already served by hapticd (pid "
                f"{other}, socket {self.socket_path}); stop it first (`hapticd shutdown "
                f"--socket {self.socket_path}`)") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd

    def _close(self) -> None:
        notify("STOPPING=1")
        if self.session is not None:
            self._stop_session("the daemon is stopping")
            self._finish_session_blocking()
        if self.device is not None:
            try:
                self.device.conn.send(("shutdown",))
            except OSError:
                pass
            if self.device.join(STOP_GRACE) is None:
                self.device.kill()
                self.device.join()
            self.device.close()
            self.device = None
        if self._server is not None:
            self._server.close()
        if self._lock_fd is not None:
            try:
                self.lock_path.unlink()
            except FileNotFoundError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None

    # -- the device process --------------------------------------------------------------
    def _start_device(self) -> None:
        self.device = Child("hapticd.realtime.device:device_main", DeviceJob(self.config, self._cpu),
                            "real-time")
        msg = self._device_reply(START_TIMEOUT, "ready", doing="starting")
        if msg[0] == "error":
            self.device.join(5)
            self.device.close()
            self.device = None
            raise DaemonError(f"cannot open the device: {msg[1]}: {msg[2]}")
        _, self.device_setup, warnings, _state = msg
        self.warnings.extend(warnings)

    def _device_reply(self, timeout: float, *kinds: str, doing: str = "") -> tuple:
        """Wait for the device process's answer (other messages are kept for the loop)."""
        give_up = time.monotonic() + timeout
        while True:
            left = give_up - time.monotonic()
            if left <= 0 or not self.device.conn.poll(left):
                raise DaemonError(f"the real-time process did not answer within "
                                  f"{timeout:g} s ({doing or kinds[0]})")
            try:
                msg = self.device.conn.recv()
            except EOFError:
                self.device.join(5)
                raise DaemonError(f"the real-time process {describe_exit(self.device.exitcode)}"
                                  f" ({doing or kinds[0]})") from None
            if msg[0] in kinds or msg[0] == "error":
                return msg
            self._pending_device.append(msg)

    def _device_died(self) -> None:
        why = f"the real-time process {describe_exit(self.device.exitcode)}"
        self.device.close()
        self.device = None
        self._latch({"reason": "device_process", "message": f"{why}; the device is left to "
                     f"its own watchdog until `hapticd fault clear` opens it again"})
        if self.session is not None:
            self._tell_logger(("died", why))
        self.say(f"fault: {why}")

    # -- the main loop -----------------------------------------------------------------
    def _loop(self) -> None:
        ping_every = watchdog_interval()
        last_ping = 0.0
        while not self._stop_requested:
            watch: list[Any] = [self._server]
            if self.device is not None:
                watch.append(self.device.conn)
            if self.session is not None:
                watch.append(self.session.logger.conn)
            ready = wait_for(watch, 0.05)
            if self._server in ready:
                self._server.poll(0)
            self._serve_children(ready)
            self._watch_session()
            now = time.monotonic()
            if ping_every and now - last_ping >= ping_every and self._healthy():
                notify("WATCHDOG=1", f"STATUS={self._status_line()}")
                last_ping = now

    def _serve_children(self, ready: list) -> None:
        """Take what the device process and the session's logger said (``ready``: the
        pipes that have something)."""
        while self._pending_device:
            self._on_device(self._pending_device.pop(0))
        if self.device is not None and self.device.conn in ready:
            try:
                self._on_device(self.device.conn.recv())
            except EOFError:
                self.device.join(5)
                self._device_died()
        if self.session is not None and self.session.logger.conn in ready:
            self._on_logger()

    def _healthy(self) -> bool:
        s = self.session
        return s is None or time.monotonic() - s.seq_time < self.config.daemon.watchdog

    def _watch_session(self) -> None:
        """Loop-stall watchdog: a session whose ring stops filling has a stuck loop."""
        s = self.session
        if s is None or s.report is not None or self.device is None:
            return
        seq = s.ring.write_seq
        now = time.monotonic()
        if seq != s.seq_seen or not s.seq_seen and now - s.seq_time < START_TIMEOUT:
            if seq != s.seq_seen:
                s.seq_seen, s.seq_time = seq, now
            return
        if now - s.seq_time > self.config.daemon.watchdog:
            why = (f"loop stalled: no samples for {now - s.seq_time:.3f} s (daemon.watchdog "
                   f"{self.config.daemon.watchdog:g} s); the real-time process was killed")
            self.say(f"fault: {why}")
            self._latch({"reason": "stall", "message": why})
            self.device.kill()  # it is stuck: nothing it does next can be trusted

    def _on_device(self, msg: tuple) -> None:
        if msg[0] == "done" and self.session is not None:
            s = self.session
            s.report = msg[1]
            latched = s.report.get("latched")
            if latched and s.report.get("fault"):
                self._latch({**latched, "tick": s.report.get("fault_tick"),
                             "session": s.id})
            self._tell_logger(("finish", s.report, {"hapticd.session": {
                **self._session_meta(s), "stop_utc": utc_iso(time.time_ns()),
                "end": s.report.get("fault") or ("stopped" if s.stop_asked else "completed"),
            }}))

    def _on_logger(self) -> None:
        s = self.session
        try:
            msg = s.logger.conn.recv()
        except EOFError:
            s.logger.join(5)
            if s.ring.control[0] == RUN:  # the loop must not run without its logger
                s.ring.control[0] = CONSUMER_GONE
            self._end_session(None, f"the logger process {describe_exit(s.logger.exitcode)}")
            return
        if msg[0] == "progress":
            s.progress = msg[1]
        elif msg[0] == "finished":
            s.logger.join(10)
            self._end_session(msg[1], None)

    def _end_session(self, result: Any, failure: str | None) -> None:
        s = self.session
        self.session = None
        s.logger.close()
        s.ring.close()
        ended = {**s.summary(), "end": (s.report or {}).get("fault") or failure or
                 ("stopped" if s.stop_asked else "completed")}
        if result is not None:
            ended["samples"] = result.samples
            ended["timing"] = _timing_brief(result.timing)
            if result.metrics is not None:
                ended["metrics"] = {k: v for k, v in result.metrics.as_strings().items()}
        if failure:
            ended["failure"] = failure
        self.last_session = ended
        if self.state == "running":
            self.state = "faulted" if self.fault else "idle"
        self.say(f"session {s.id} ended: {ended['end']}; log {s.log_path}")

    def _finish_session_blocking(self) -> None:
        """At shutdown: follow the session to its end (bounded)."""
        give_up = time.monotonic() + STOP_GRACE + 20
        while self.session is not None and time.monotonic() < give_up:
            watch = [self.session.logger.conn] + ([self.device.conn] if self.device else [])
            self._serve_children(wait_for(watch, 0.1))
            s = self.session
            if s is not None and s.stop_asked and self.device is not None and \
                    time.monotonic() - s.stop_asked > STOP_GRACE:
                self.device.kill()
        if self.session is not None:
            self.session.logger.kill()
            self._end_session(None, "the session did not end in time at shutdown")

    def _tell_logger(self, msg: tuple) -> None:
        try:
            self.session.logger.conn.send(msg)
        except OSError:
            pass

    def _latch(self, fault: dict[str, Any]) -> None:
        if self.fault is None:
            self.fault = {**fault, "time_utc": utc_iso(time.time_ns())}
        if self.state != "stopping":
            self.state = "faulted" if self.session is None else self.state

    # -- requests ------------------------------------------------------------------------
    def _handle(self, cmd: str, args: dict, peer: Peer) -> dict:
        args = check_request(cmd, args)  # types and ranges, as hapticd.daemon.arguments declares
        handler = {
            "status": self._cmd_status, "session.start": self._cmd_start,
            "session.stop": self._cmd_stop, "estop": self._cmd_estop,
            "fault.clear": self._cmd_clear, "shutdown": self._cmd_shutdown,
        }.get(cmd)
        if handler is None:
            raise ControlError("unknown_command", f"unknown command {cmd!r}; known: status, "
                               f"session.start, session.stop, estop, fault.clear, shutdown")
        return handler(args, peer)

    def _cmd_status(self, args: dict, peer: Peer) -> dict:
        c = self.config
        return {
            "state": self.state, "device": c.device.name, "driver": c.driver.kind,
            "rate_hz": c.loop.rate_hz, "pid": os.getpid(), "version": __version__,
            "socket": str(self.socket_path), "log_dir": str(self.log_dir),
            "uptime_s": round(time.time() - self.started, 3), "config": c.source,
            "session": self.session.summary() if self.session else None,
            "last_session": self.last_session, "fault": self.fault,
            "device_process": self.device.pid if self.device else None,
            "realtime": {**self.device_setup, "wait": describe_wait(c.realtime)},
            "warnings": list(self.warnings),
        }

    def _cmd_start(self, args: dict, peer: Peer) -> dict:
        config = self._session_config(args)  # bad input first: it is wrong in any state
        if self.state == "faulted" or self.fault:
            raise ControlError("faulted", f"a fault is latched: {self.fault['message']}; "
                               f"`hapticd fault clear` first")
        if self.session is not None:
            raise ControlError("busy", f"session {self.session.id} is running; "
                               f"`hapticd session stop` first")
        if self.device is None or self.state != "idle":
            raise ControlError("not_ready", f"the daemon is {self.state}")
        pc = config.passivity.enabled
        rate = config.loop.rate_hz
        sid = f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"
        plan = RunPlan.build(config, pc, self.log_dir, "daemon", stamp=sid, who=peer.user)
        n_ticks, log_path = plan.n_ticks, plan.log_path
        rt = config.realtime
        batch, slots = ring_geometry(rate, rt.ring_seconds, rt.ring_batch)
        ring = Ring.create(batch, slots)
        meter = plan.meter()
        job = LoggerJob(ring_path=str(ring.path), log_path=str(log_path),
                        compression=config.log.compression, batch=config.log.batch,
                        flush_interval=config.log.flush_interval, rate_hz=rate,
                        ticks_planned=n_ticks, late_ns=round(rt.late_periods * plan.period_ns),
                        wait=describe_wait(rt), cpus=self._logger_cpus, meter=meter)
        logger = None
        try:
            logger = Child("hapticd.realtime.logger:logger_main", job, "logger")
            if not logger.conn.poll(START_TIMEOUT):
                raise ControlError("internal", "the logger process did not come up")
            _, _, logger_setup = logger.conn.recv()
            self.device.conn.send(("session", SessionJob(config, pc, str(ring.path), n_ticks)))
            msg = self._device_reply(START_TIMEOUT, "armed", "refused", doing="arming")
            if msg[0] == "refused":
                raise ControlError("faulted", f"the device refused: {msg[1]['message']}")
            if msg[0] == "error":
                raise ControlError("internal", f"the real-time process: {msg[1]}: {msg[2]}")
        except (ControlError, DaemonError, EOFError, OSError) as exc:
            if logger is not None:
                try:
                    logger.conn.send(("abort",))
                except OSError:
                    pass
                logger.join(5)
                logger.close()
            ring.close()
            if isinstance(exc, ControlError):
                raise
            raise ControlError("internal", f"session could not start: {exc}") from None
        ring.unlink()
        session = Session(sid, config, pc, log_path, ring, logger, n_ticks, peer.user)
        start_ns = time.monotonic_ns() + START_LEAD_NS
        wall_start = time.time_ns() + START_LEAD_NS
        plan.started(wall_start)
        metadata = plan.metadata
        metadata["hapticd"].update(session_id=sid)
        metadata["hapticd.session"] = self._session_meta(session)
        metadata["hapticd.realtime"] = {**self.device_setup, **logger_setup,
                                        "wait": describe_wait(rt)}
        events = plan.events
        logger.conn.send(("start", metadata, wall_start, events, logger_setup))
        self.device.conn.send(("go", start_ns))
        self.session = session
        self.state = "running"
        self.say(f"session {sid} started by {peer.user}: PC {'on' if pc else 'off'}, "
                 f"{config.protocol.duration:g} s; log {log_path}")
        return {"session": sid, "log": str(log_path), "pc": "on" if pc else "off",
                "duration_s": config.protocol.duration, "ticks": n_ticks}

    def _session_meta(self, s: Session) -> dict[str, str]:
        return {"session_id": s.id, "start_utc": utc_iso(int(s.started * 1e9)),
                "host": _socket.gethostname(), "version": __version__, "user": s.user,
                "daemon_pid": str(os.getpid()), "socket": str(self.socket_path),
                "daemon_config": self.config.source}

    def _session_config(self, args: dict) -> Config:
        """The daemon's config with the session's changes, validated like the YAML."""
        overrides = list(args.get("set") or [])
        if not all(isinstance(o, str) for o in overrides):
            raise ControlError("bad_request", "'set' must be a list of SECTION.KEY=VALUE")
        for text in overrides:
            try:
                path, _ = parse_override(text)
            except ConfigError as exc:
                raise ControlError("invalid_config", str(exc)) from None
            if path[0] not in SESSION_SECTIONS:
                raise ControlError("invalid_config", (
                    f"--set {text}: a session may change {', '.join(SESSION_SECTIONS)}; "
                    f"'{path[0]}' is the device's and the daemon's (restart `hapticd serve` "
                    f"with a changed config to change it)"))
        if args.get("pc") is not None:
            if args["pc"] not in ("on", "off"):
                raise ControlError("bad_request", f"pc must be 'on' or 'off', got {args['pc']!r}")
            overrides.append(f"passivity.enabled={'true' if args['pc'] == 'on' else 'false'}")
        if args.get("duration") is not None:
            overrides.append(f"protocol.duration={args['duration']!r}")
        if args.get("protocol") is not None:
            kind = str(args["protocol"]).replace("-", "_")
            overrides.append(f"protocol.kind={kind}")
        try:
            return config_from_dict(self.config.to_dict(), f"session (on {self.config.source})",
                                    overrides)
        except ConfigError as exc:
            raise ControlError("invalid_config", str(exc)) from None

    def _stop_session(self, why: str) -> None:
        s = self.session
        if s.stop_asked is None:
            s.stop_asked = time.monotonic()
        if s.ring.control[0] == RUN:
            s.ring.control[0] = STOP

    def _cmd_stop(self, args: dict, peer: Peer) -> dict:
        if self.session is None:
            raise ControlError("no_session", "no session is running")
        self._stop_session(f"stopped by {peer.user}")
        return {"session": self.session.id, "log": str(self.session.log_path),
                "stopping": True}

    def _cmd_estop(self, args: dict, peer: Peer) -> dict:
        why = str(args.get("reason") or f"by {peer.user}")
        if self.session is not None and self.session.report is None:
            self.session.ring.control[0] = ESTOP  # the loop goes safe at its next tick
        elif self.device is not None:
            self.device.conn.send(("estop", why))
        self._latch({"reason": "estop", "message": f"e-stop: {why}"})
        self.say(f"e-stop: {why}")
        return {"state": self.state, "fault": self.fault}

    def _cmd_clear(self, args: dict, peer: Peer) -> dict:
        if self.session is not None:
            raise ControlError("busy", "a session is running; faults clear between sessions")
        cleared = self.fault
        try:
            if self.device is None:
                self._start_device()  # it died: open the device again
            else:
                self.device.conn.send(("clear",))
                self._device_reply(5.0, "cleared", doing="clearing the fault")
        except (DaemonError, OSError) as exc:
            raise ControlError("internal", f"could not clear: {exc}") from None
        self.fault = None
        self.state = "idle"
        self.say(f"fault cleared by {peer.user}" + (f": {cleared['message']}" if cleared else ""))
        return {"cleared": cleared, "state": self.state}

    def _cmd_shutdown(self, args: dict, peer: Peer) -> dict:
        self._stop_requested = True
        self.state = "stopping"
        self.say(f"shutdown requested by {peer.user}")
        return {"state": "stopping"}

    def _status_line(self) -> str:
        if self.session is not None:
            p = self.session.progress
            return (f"running session {self.session.id}: tick {p.get('tick', 0)}, "
                    f"E {p.get('E', 0.0):.4g} J")
        if self.fault:
            return f"faulted: {self.fault['message']}"
        return f"{self.state}: {self.config.device.name} open and safe"


def _timing_brief(t: Any) -> dict[str, Any]:
    if t is None:
        return {}
    return {"ticks_run": t.ticks_run, "late": t.late_ticks, "missed": t.missed_periods,
            "dropped": t.dropped, "lateness_p50_ns": t.lateness_p50,
            "lateness_p99_ns": t.lateness_p99, "lateness_p999_ns": t.lateness_p999,
            "lateness_max_ns": t.lateness_max, "compute_p50_ns": t.compute_p50}
