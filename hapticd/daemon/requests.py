"""The daemon's answers to control-socket requests (``status``, ``session.start``, ...).

:class:`Requests` is the request side of :class:`hapticd.daemon.server.Daemon` (its base
class): each ``_cmd_*`` takes the request's arguments and the peer, changes the daemon's
state and returns the answer (plain data), or raises :class:`ControlError`.
"""

from __future__ import annotations

import os
import secrets
import socket as _socket
import time

from hapticd import __version__
from hapticd.control.fault import Fault
from hapticd.daemon.arguments import check_request
from hapticd.daemon.protocol import Peer
from hapticd.daemon.wire import ControlError
from hapticd.daemon.session import Session, session_config
from hapticd.logs.storage import StorageError, check_log_dir
from hapticd.plan import RunPlan
from hapticd.realtime.supervisor import EngineError, RealtimeRun, SessionRefused, describe_wait
from hapticd.units import utc_iso

__all__ = ["Requests"]


class Requests:
    """The requests a :class:`~hapticd.daemon.server.Daemon` answers."""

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
            "last_session": self.last_session,
            "fault": self.fault.as_dict() if self.fault else None,
            "device_process": self.device.pid if self.device else None,
            "realtime": {**self.device_setup,
                         "wait": describe_wait(c.realtime, self.paces_loop)},
            "warnings": list(self.warnings),
        }

    def _cmd_start(self, args: dict, peer: Peer) -> dict:
        config = session_config(self.config, args)  # bad input first: wrong in any state
        if self.state == "faulted" or self.fault:
            raise ControlError("faulted", f"a fault is latched: {self.fault.message}; "
                               f"`hapticd fault clear` first")
        if self.session is not None:
            raise ControlError("busy", f"session {self.session.id} is running; "
                               f"`hapticd session stop` first")
        if self.device is None or self.state != "idle":
            raise ControlError("not_ready", f"the daemon is {self.state}")
        pc = config.passivity.enabled
        sid = f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"
        plan = RunPlan.build(config, pc, self.log_dir, "daemon", stamp=sid, who=peer.user)
        try:  # before anything is enabled: the log must be writable, with room for it
            check_log_dir(self.log_dir, plan.log_bytes,
                          "a session until stopped" if not config.protocol.duration
                          else f"the {plan.n_ticks}-tick log")
        except StorageError as exc:
            raise ControlError("storage", f"log.dir {exc}") from None
        started = time.time()
        meta = self._session_meta(sid, peer.user, started)
        plan.metadata["hapticd"].update(session_id=sid)
        plan.metadata["hapticd.session"] = meta
        run = RealtimeRun.from_plan(
            plan, device=self.device, logger_cpus=self._logger_cpus,
            end_metadata=lambda report: {"hapticd.session": {
                **meta, "stop_utc": utc_iso(time.time_ns()), "end": session.end()}})
        session = Session(sid, peer.user, run, started)
        try:
            run.start()
        except SessionRefused as exc:
            raise ControlError("faulted", str(exc)) from None
        except (EngineError, EOFError, OSError) as exc:
            raise ControlError("internal", f"session could not start: {exc}") from None
        self.session = session
        self.state = "running"
        length = f"{config.protocol.duration:g} s" if config.protocol.duration \
            else "until stopped"
        self.say(f"session {sid} started by {peer.user}: "
                 f"{config.protocol.kind.replace('_', ' ')}, PC {'on' if pc else 'off'}, "
                 f"{length}; log {plan.log_path}")
        return {"session": sid, "log": str(plan.log_path), "pc": "on" if pc else "off",
                "duration_s": config.protocol.duration, "ticks": plan.n_ticks,
                **session.live()}

    def _session_meta(self, sid: str, user: str, started: float) -> dict[str, str]:
        return {"session_id": sid, "start_utc": utc_iso(int(started * 1e9)),
                "host": _socket.gethostname(), "version": __version__, "user": user,
                "daemon_pid": str(os.getpid()), "socket": str(self.socket_path),
                "daemon_config": self.config.source}

    def _stop_session(self) -> None:
        s = self.session
        if s.stop_asked is None:
            s.stop_asked = time.monotonic()
        s.run.stop()

    def _cmd_stop(self, args: dict, peer: Peer) -> dict:
        if self.session is None:
            raise ControlError("no_session", "no session is running")
        self._stop_session()
        protocol = self.session.config.protocol
        return {"session": self.session.id, "log": str(self.session.log_path),
                "stopping": True,  # the ramp-out the loop runs first (interactive), s
                "ramp_out_s": protocol.ramp_out if protocol.kind == "interactive" else 0.0}

    def _cmd_estop(self, args: dict, peer: Peer) -> dict:
        why = str(args.get("reason") or f"by {peer.user}")
        fault = Fault("estop", f"e-stop: {why}")
        if self.session is not None and self.session.run.estop(why):
            self.session.estop = fault  # the loop goes safe at its next tick; its own
            #                             fault (with the reason and tick) then replaces it
        elif self.device is not None:
            self.device.send(("estop", why))
        self._latch(fault, self.session.id if self.session else None)
        self.say(f"e-stop: {why}")
        return {"state": self.state, "fault": self.fault.as_dict()}

    def _cmd_clear(self, args: dict, peer: Peer) -> dict:
        if self.session is not None:
            raise ControlError("busy", "a session is running; faults clear between sessions")
        cleared = self.fault
        try:
            if self.device is None:
                self._start_device()  # it died: open the device again
            else:
                self.device.send(("clear",))
                self.device.reply(5.0, "cleared", doing="clearing the fault")
        except (self.Error, EngineError, OSError) as exc:
            raise ControlError("internal", f"could not clear: {exc}") from None
        self.fault = None
        self.state = "idle"
        self.say(f"fault cleared by {peer.user}" + (f": {cleared.message}" if cleared else ""))
        return {"cleared": cleared.as_dict() if cleared else None, "state": self.state}

    def _cmd_shutdown(self, args: dict, peer: Peer) -> dict:
        self._stop_requested = True
        self.state = "stopping"
        self.say(f"shutdown requested by {peer.user}")
        return {"state": "stopping"}

    def _status_line(self) -> str:
        if self.session is not None:
            p = self.session.run.progress
            return (f"running session {self.session.id}: tick {p.get('tick', 0)}, "
                    f"E {p.get('E', 0.0):.4g} J")
        if self.fault:
            return f"faulted: {self.fault.message}"
        return f"{self.state}: {self.config.device.name} open and safe"
