"""``hapticd serve``: one daemon per device, sessions started and stopped over a socket.

::

    supervisor (this process): lock, control socket, sessions, sd_notify, watchdog
      ├── device process (hapticd.realtime.device): driver + safety + loop, for the daemon's life
      └── logger process (hapticd.realtime.logger), one per session: ring -> that session's MCAP

A session is a :class:`hapticd.realtime.supervisor.RealtimeRun` on the daemon's
:class:`~hapticd.realtime.supervisor.DeviceProcess`: the same supervisor, device process
and logger as ``hapticd run --realtime``. A fault is the loop's
:class:`~hapticd.control.fault.Fault`, latched here as found (:class:`Latched`).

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

import gc
import os
import signal
import time
from multiprocessing.connection import wait as wait_for
from pathlib import Path
from typing import Any, Callable

from hapticd import __version__
from hapticd.config import Config
from hapticd.control.fault import Fault
from hapticd.daemon.lock import DeviceLock, LockError
from hapticd.daemon.protocol import ControlServer
from hapticd.daemon.wire import ControlError
from hapticd.daemon.requests import Requests
from hapticd.daemon.sdnotify import notify, watchdog_interval
from hapticd.daemon.session import SESSION_SECTIONS, Latched, Session
from hapticd.logs.storage import StorageError, check_log_dir
from hapticd.plan import UNTIL_STOPPED, plan_log_bytes
from hapticd.realtime import memtrace
from hapticd.realtime.child import describe_exit
from hapticd.realtime.setup import plan_cpus
from hapticd.realtime.device_link import (START_TIMEOUT, STOP_GRACE, DeviceProcess,
                                          DeviceStartError, EngineError)
from hapticd.units import utc_iso

__all__ = ["Daemon", "DaemonError", "SESSION_SECTIONS"]


class DaemonError(RuntimeError):
    """``hapticd serve`` could not start; the message says why and what to do."""


class Daemon(Requests):
    """The supervisor. ``serve()`` returns the exit status; the control socket's
    requests are answered by :class:`~hapticd.daemon.requests.Requests`."""

    Error = DaemonError

    def __init__(self, config: Config, say: Callable[[str], None] = print):
        self.config = config
        self.say = say
        self.socket_path = Path(config.daemon.socket_path(config.device.name))
        self.lock = DeviceLock(self.socket_path.with_name(self.socket_path.name + ".lock"),
                               config.device.name, self.socket_path)
        self.log_dir = Path(config.log.dir).resolve()
        self.state = "starting"
        self.fault: Latched | None = None
        self.session: Session | None = None
        self.last_session: dict[str, Any] | None = None
        self.device: DeviceProcess | None = None
        self.device_setup: dict[str, str] = {}
        self.paces_loop = False
        self.warnings: list[str] = []
        self.started = time.time()
        self._server: ControlServer | None = None
        self._stop_requested = False
        cpu, self._logger_cpus, why = plan_cpus(config.realtime.affinity, config.realtime.cpu)
        self._cpu = cpu
        if why:
            self.warnings.append(f"real-time set-up: {why}")

    @property
    def lock_path(self) -> Path:
        return self.lock.path

    # -- start and stop ----------------------------------------------------------------
    def serve(self) -> int:
        memtrace.start("daemon")  # a debugging hook, off unless HAPTICD_TRACEMALLOC is set
        try:
            self.lock.acquire()
        except LockError as exc:
            raise DaemonError(str(exc)) from None
        try:
            try:
                self.log_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DaemonError(f"{self.log_dir}: cannot create the log directory "
                                  f"(log.dir): {exc.strerror}") from None
            try:  # before the device is opened: no session could log
                check_log_dir(self.log_dir, plan_log_bytes(self.config, UNTIL_STOPPED),
                              "a session until stopped")
            except StorageError as exc:
                raise DaemonError(f"log.dir {exc}") from None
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

    def _close(self) -> None:
        notify("STOPPING=1")
        if self.session is not None:
            self._stop_session()
            self._finish_session_blocking()
        if self.device is not None:
            self.device.shutdown(STOP_GRACE)
            self.device = None
        if self._server is not None:
            self._server.close()
        self.lock.release()

    # -- the device process --------------------------------------------------------------
    def _start_device(self) -> None:
        device = DeviceProcess(self.config, self._cpu)
        try:
            device.start()
        except DeviceStartError as exc:
            raise DaemonError(f"cannot open the device: {exc.kind}: {exc.text}") from None
        except EngineError as exc:
            device.child.kill()
            device.child.join()
            device.child.close()
            raise DaemonError(str(exc)) from None
        self.device = device
        self.device_setup, self.paces_loop = device.setup, device.paces_loop
        self.warnings.extend(device.warnings)

    def _device_died(self) -> None:
        why = f"the real-time process {describe_exit(self.device.child.exitcode)}"
        self.device.child.close()
        self.device = None
        self._latch(Fault("device_process", f"{why}; the device is left to its own watchdog "
                          f"until `hapticd fault clear` opens it again"))
        self.say(f"fault: {why}")

    # -- the main loop -----------------------------------------------------------------
    def _loop(self) -> None:
        ping_every = watchdog_interval()
        last_ping = 0.0
        while not self._stop_requested:
            ready = wait_for([self._server] + self._watched(), 0.05)
            if self._server in ready:
                self._server.poll(0)
            self._serve_children(ready)
            self._watch_session()
            now = time.monotonic()
            if ping_every and now - last_ping >= ping_every and self._healthy():
                notify("WATCHDOG=1", f"STATUS={self._status_line()}")
                last_ping = now

    def _watched(self) -> list:
        if self.session is not None:  # the session serves the device's pipe meanwhile
            return self.session.run.watched()
        return [self.device.conn] if self.device is not None else []

    def _serve_children(self, ready: list) -> None:
        """Take what the device process and the session's logger said (``ready``: the
        pipes that have something)."""
        s = self.session
        if s is not None:
            s.run.serve(ready)
            if not s.run.device_alive and self.device is not None:
                self._device_died()
            if s.run.ended:
                self._end_session()
        elif self.device is not None:
            self.device.pending.clear()  # nothing is waiting for a word between sessions
            if self.device.conn in ready:
                try:
                    self.device.conn.recv()
                except (EOFError, ConnectionResetError):
                    self.device.child.join(5)
                    self._device_died()

    def _healthy(self) -> bool:
        s = self.session
        return s is None or time.monotonic() - s.beat_time < self.config.daemon.watchdog

    def _watch_session(self) -> None:
        """Loop-stall watchdog: a session whose loop's heartbeat (``Ring.beat``, records
        committed whether the ring took them or not) stops has a stuck loop. A logger
        that falls behind does not stop it: that costs dropped samples and a gap event."""
        s = self.session
        if s is None or s.run.report is not None or self.device is None:
            return
        beat = s.run.ring.beat
        now = time.monotonic()
        if beat != s.beat_seen or not s.beat_seen and now - s.beat_time < START_TIMEOUT:
            if beat != s.beat_seen:
                s.beat_seen, s.beat_time = beat, now
            return
        if now - s.beat_time > self.config.daemon.watchdog:
            why = (f"loop stalled: no tick for {now - s.beat_time:.3f} s (daemon.watchdog "
                   f"{self.config.daemon.watchdog:g} s); the daemon killed the real-time "
                   f"process (SIGKILL: a stuck loop cannot be trusted to stop)")
            self.say(f"fault: {why}")
            self._latch(Fault("stall", why))
            s.run.kill_device(why)  # it is stuck: nothing it does next can be trusted

    def _end_session(self) -> None:
        s = self.session
        self.session = None
        s.run.close()
        report = s.run.report or {}
        latched = report.get("latched") if report.get("fault") else None
        if latched is not None:
            if s.estop is not None and self.fault is not None and \
                    self.fault.fault is s.estop and latched.reason == "estop":
                self.fault = Latched(latched, self.fault.time_utc, s.id)  # with its tick
            self._latch(latched, s.id)
        ended = s.ended()
        # the end-metadata callback holds the session (a cycle): dropped, the session's
        # objects go with their last reference, not at a rare full collection (issue 22)
        s.run.end_metadata = None
        self.last_session = ended
        if self.state == "running":
            self.state = "faulted" if self.fault else "idle"
        self.say(f"session {s.id} ended: {ended['end']}; log {s.log_path}")
        del s
        gc.collect()  # between sessions, as the device process does: its garbage and the
        #               free lists go now (the loop runs in the device process, not here)
        memtrace.session_ended()

    def _finish_session_blocking(self) -> None:
        """At shutdown: follow the session to its end (bounded)."""
        give_up = time.monotonic() + STOP_GRACE + 20
        while self.session is not None and time.monotonic() < give_up:
            s = self.session
            self._serve_children(wait_for(s.run.watched(), 0.1))
            if self.session is not None and s.stop_asked and self.device is not None and \
                    time.monotonic() - s.stop_asked > STOP_GRACE:
                s.run.kill_device(f"the loop did not stop within {STOP_GRACE:g} s at "
                                  f"shutdown")
        if self.session is not None:
            self._end_session()  # closing it kills a logger still there
            self.last_session["end"] = "the session did not end in time at shutdown"

    def _latch(self, fault: Fault, session: str | None = None) -> None:
        if self.fault is None:
            self.fault = Latched(fault, utc_iso(time.time_ns()), session)
        if self.state != "stopping":
            self.state = "faulted" if self.session is None else self.state
