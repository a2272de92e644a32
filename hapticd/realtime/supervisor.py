"""The supervisor's side of real time: the device process, and one session on it.

::

    supervisor (this process): starts the children, relays their words, watches them
      ├── device process (hapticd.realtime.device): driver + safety + loop -> ring
      └── logger process (hapticd.realtime.logger), one per session: ring -> MCAP file

:class:`DeviceProcess` (:mod:`hapticd.realtime.device_link`) starts the device process
and waits for its answers.
:class:`RealtimeRun` is one session on it, and knows nothing of wall hits, sockets or
the command line: ``start()`` makes the session's ring, brings its logger up (so the ring
has its consumer before the first tick), arms the device process and sets tick 0's
deadline; ``stop()`` asks the loop to end after the current tick (the ring's control
word); ``serve(ready)`` takes what either child said, for a supervisor that waits on
other things too (the daemon's control socket); ``wait()`` follows the session to its
end and returns a :class:`RealtimeOutcome`. ``hapticd run --realtime`` gives it no
device process: it then starts one for this session and shuts it down at the end.
``hapticd serve`` gives it the daemon's, which outlives its sessions.

Deaths: the device process dying makes the supervisor tell the logger, which finishes
the file with every sample the ring received (it would also notice by itself). The
logger dying makes the device process's ring sink post CONSUMER_GONE to the control
word; the loop goes to the safe state at the next tick and ends with that fault (the
supervisor posts it too, in case). The fault, whoever found it, is the loop's one
:class:`~hapticd.control.fault.Fault`: ``RealtimeOutcome.cause``.

Storage: a logger that cannot write the log posts LOG_FAILED (the loop goes safe at its
next tick) and tells the supervisor why, which joins the loop's ``storage`` fault as an
e-stop's reason does. A dead logger leaves the ring's last records in ``outcome.held``.
"""

from __future__ import annotations

import signal
import time
from dataclasses import replace
from multiprocessing.connection import wait as wait_for
from pathlib import Path
from typing import Any, Callable

from hapticd.config import Config
from hapticd.control.fault import Fault
from hapticd.drivers.base import DriverError
from hapticd.plan import RunPlan, period_ns, record_start
from hapticd.realtime.child import Child, describe_exit
from hapticd.realtime.clock import CONSUMER_GONE, ESTOP, RUN, STOP
from hapticd.realtime.device import SessionJob
from hapticd.realtime.device_link import (START_LEAD_NS, START_TIMEOUT, STOP_GRACE,
                                          DeviceProcess, DeviceStartError, EngineError,
                                          SessionRefused, describe_wait, ring_description)
from hapticd.realtime.logger import LoggerJob, LoggerResult
from hapticd.realtime.outcome import RealtimeOutcome
from hapticd.realtime.ring import Ring, held_records, ring_geometry
from hapticd.realtime.setup import plan_cpus

__all__ = ["RealtimeRun", "RealtimeOutcome",  # and, from device_link, for its users:
           "DeviceProcess", "EngineError", "DeviceStartError", "SessionRefused",
           "describe_wait", "ring_description", "START_TIMEOUT", "START_LEAD_NS", "STOP_GRACE"]

class RealtimeRun:
    """Supervise one session of ``n_ticks`` with the config's driver and the PC ``pc``,
    logged to ``log_path`` with ``metadata`` (name -> {key: value}) and ``events``
    ((level, kind, message) at tick 0); ``meter`` (update/result) runs in the logger.
    :meth:`from_plan` takes all of these from a :class:`hapticd.plan.RunPlan`.

    ``device``: the device process to run it on (started); None starts one for this
    session alone. ``realtime_meta``: keys to add to the log's ``hapticd.realtime``
    record; ``end_metadata(report)``: records the logger adds at the end."""

    def __init__(self, config: Config, pc: bool, log_path: str | Path,
                 metadata: dict[str, dict], n_ticks: int, events: list[tuple] = (),
                 meter: Any = None, on_warning: Callable[[str], None] | None = None, *,
                 device: DeviceProcess | None = None, logger_cpus: set[int] | None = None,
                 realtime_meta: dict[str, str] | None = None,
                 end_metadata: Callable[[dict], dict] | None = None):
        self.config = config
        self.pc = pc
        self.log_path = Path(log_path)
        self.metadata = dict(metadata)
        self.n_ticks = int(n_ticks)
        self.events = list(events)
        self.meter = meter
        self.on_warning = on_warning
        self.warnings: list[str] = []
        self.device = device
        self._own_device = device is None
        self.logger_cpus = logger_cpus
        self.realtime_meta = dict(realtime_meta or {})
        self.end_metadata = end_metadata
        self.ring: Ring | None = None
        self.logger: Child | None = None
        self.start_ns = 0  # tick 0 on CLOCK_MONOTONIC
        self.progress: dict[str, Any] = {}  # the logger's latest word while it drains
        self.report: dict[str, Any] | None = None  # the device process's word at the end
        self.result: LoggerResult | None = None  # the logger's, once the file is finished
        self.rt_failure: str | None = None
        self.killed_by: str | None = None
        self.log_failure: str | None = None
        self.device_alive = self.logger_alive = False
        self.estop_why = ""  # the reason of an e-stop asked for (see estop())
        self.storage_why = ""  # the logger's StorageError, if it could not write the log
        self.kill_why = ""  # why the supervisor killed the device process, if it did
        self.live: str | None = None  # the live view's URL, or "failed: why" (see start())

    @classmethod
    def from_plan(cls, plan: RunPlan, **kw: Any) -> "RealtimeRun":
        return cls(plan.config, plan.pc, plan.log_path, plan.metadata, plan.n_ticks,
                   plan.events, plan.meter(), **kw)

    @property
    def rt(self) -> Child | None:  # the device process's Child (tests signal it)
        return self.device.child if self.device is not None else None

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        if self.on_warning is not None:
            self.on_warning(text)

    # -- start ---------------------------------------------------------------------------
    def start(self) -> None:
        cfg, rt = self.config, self.config.realtime
        rate = cfg.loop.rate_hz
        if self._own_device:
            cpu, self.logger_cpus, why = plan_cpus(rt.affinity, rt.cpu)
            if why:
                self._warn(f"real-time set-up: {why}")
            self.device = DeviceProcess(cfg, cpu)
            try:
                self.device.start()
            except DeviceStartError as exc:
                if exc.kind.startswith("Driver"):  # the driver's own words
                    raise DriverError(exc.text) from None
                raise
            except BaseException:
                self.device.child.kill()
                self.device.child.join()
                self.device.child.close()
                raise
            for w in self.device.warnings:
                self._warn(w)
        device = self.device
        self.device_alive = True
        batch, slots = ring_geometry(rate, rt.ring_seconds, rt.ring_batch)
        self.ring = Ring.create(batch, slots)
        wait = describe_wait(rt, device.paces_loop)
        armed = False
        try:
            job = LoggerJob(
                ring_path=str(self.ring.path), log_path=str(self.log_path),
                compression=cfg.log.compression, batch=cfg.log.batch,
                flush_interval=cfg.log.flush_interval, rate_hz=rate,
                ticks_planned=self.n_ticks, late_ns=round(rt.late_periods * period_ns(rate)),
                wait=wait, cpus=self.logger_cpus, meter=self.meter,
                state_rate=cfg.log.state_rate, live=cfg.live if cfg.live.enabled else None)
            self.logger = Child("hapticd.realtime.logger:logger_main", job, "logger")
            self.logger_alive = True
            _, _, logger_setup = self._expect_logger()
            self.live = logger_setup.get("live")  # the logger serves it, if asked to
            device.send(("session", SessionJob(cfg, self.pc, str(self.ring.path),
                                               self.n_ticks)))
            msg = device.reply(START_TIMEOUT, "armed", "refused", doing="arming")
            if msg[0] == "refused":
                raise SessionRefused(msg[1])
            if msg[0] == "error":
                raise EngineError(f"the real-time process failed: {msg[1]}: {msg[2]}")
            armed = True
        except BaseException:
            self._abort(armed)
            raise
        self.ring.unlink()  # both have it mapped: nothing is left behind whoever dies
        setup = {**device.setup, **logger_setup}
        self.metadata["hapticd.realtime"] = {**setup, "wait": wait, **self.realtime_meta}
        self.start_ns = time.monotonic_ns() + START_LEAD_NS
        wall_start = time.time_ns() + START_LEAD_NS
        record_start(self.metadata, wall_start)  # when tick 0 really was
        events = [("warning", "realtime", w) for w in self.warnings] + self.events
        self.logger.conn.send(("start", self.metadata, wall_start, events, setup))
        device.send(("go", self.start_ns))

    def _expect_logger(self) -> tuple:
        logger = self.logger
        if not logger.conn.poll(START_TIMEOUT):
            raise EngineError(f"the logger process did not come up within {START_TIMEOUT:g} s")
        try:
            msg = logger.conn.recv()
        except EOFError:
            logger.join(5)
            raise EngineError(f"the logger process {describe_exit(logger.exitcode)} while "
                              f"starting (its error is above)") from None
        if msg[0] != "attached":
            raise EngineError(f"the logger process said {msg[0]!r}, expected 'attached'")
        return msg

    def _abort(self, armed: bool) -> None:
        if self.logger is not None:
            try:
                self.logger.conn.send(("abort",))
            except OSError:
                pass
            if self.logger.join(5) is None:
                self.logger.kill()
                self.logger.join()
            self.logger.close()
            self.logger_alive = False
        if armed:
            try:
                self.device.send(("abort",))
            except OSError:
                pass
        if self._own_device:
            self.device.shutdown()
        self.device_alive = False
        if self.ring is not None:
            self.ring.close()

    # -- while it runs -------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end cleanly after the current tick."""
        if self.ring is not None and self.report is None and self.ring.control[0] == RUN:
            self.ring.control[0] = STOP

    def estop(self, why: str = "") -> bool:
        """E-stop the loop at its next tick; False if the loop has already ended. ``why``
        stays here (the control word is all the loop sees) and joins the loop's e-stop
        fault when the loop reports it, before the log and the session's end have it."""
        if self.report is not None or not self.device_alive:
            return False
        self.estop_why = why
        self.ring.control[0] = ESTOP
        return True

    @property
    def ended(self) -> bool:
        """Both children are done with this session (the log is finished or lost)."""
        return not self.logger_alive and (self.report is not None or not self.device_alive)

    def watched(self) -> list:
        """The pipes to wait on for this session."""
        out = [self.logger.conn] if self.logger_alive else []
        if self.device_alive:
            out.append(self.device.conn)
        return out

    def serve(self, ready: list) -> None:
        """Take what the children said (``ready``: the pipes that have something)."""
        device = self.device
        while self.device_alive and device.pending:
            self._on_device(device.pending.pop(0))
        if self.device_alive and device.conn in ready:
            try:
                msg = device.conn.recv()
            except (EOFError, ConnectionResetError):  # reset: it exited with words unread
                self._device_gone()
            else:
                self._on_device(msg)
        if self.logger_alive and self.logger.conn in ready:
            self._on_logger()

    def _on_device(self, msg: tuple) -> None:
        if msg[0] == "done" and self.report is None:
            self.report = msg[1]
            self._explain("estop", self.estop_why)
            self._explain("storage", self.storage_why)
            extra = self.end_metadata(self.report) if self.end_metadata else None
            self._tell_logger(("finish", self.report) + ((extra,) if extra else ()))
            if self._own_device:  # its one session is over
                try:
                    self.device.send(("shutdown",))
                except OSError:
                    pass
        elif msg[0] == "error":
            self.rt_failure = f"the real-time process failed: {msg[1]}: {msg[2]}"

    def _explain(self, reason: str, why: str) -> None:
        """Add ``why`` (known to the supervisor alone) to the report's fault of ``reason``."""
        for key in ("fault", "latched") if why and self.report else ():
            f = self.report.get(key)
            if isinstance(f, Fault) and f.reason == reason and not f.message.endswith(why):
                self.report[key] = f.because(why)

    def _device_gone(self) -> None:
        self.device_alive = False
        self.device.child.join(5)
        if self.report is None:
            self._note_signal(self.device.child.exitcode)
            self.rt_failure = self.rt_failure or \
                f"the real-time process {describe_exit(self.device.child.exitcode)}" + \
                (f" (by the supervisor: {self.kill_why})" if self.kill_why else "")
            self._tell_logger(("died", self.rt_failure))

    def _note_signal(self, exitcode: int | None) -> None:
        """Remember the first signal that killed a child of this session."""
        if exitcode is not None and exitcode < 0 and self.killed_by is None:
            try:
                self.killed_by = signal.Signals(-exitcode).name
            except ValueError:
                self.killed_by = f"signal {-exitcode}"

    def _on_logger(self) -> None:
        logger = self.logger
        try:
            msg = logger.conn.recv()
        except (EOFError, ConnectionResetError):
            self.logger_alive = False
            logger.join(5)
            if self.result is None:
                self._note_signal(logger.exitcode)
                self.log_failure = f"the logger process {describe_exit(logger.exitcode)}"
                if self.ring.control[0] == RUN:  # the loop must not run without its logger
                    self.ring.control[0] = CONSUMER_GONE
            return
        if msg[0] == "progress":
            self.progress = msg[1]
        elif msg[0] == "storage":
            self.storage_why = self.storage_why or msg[1]
            self._explain("storage", self.storage_why)
        elif msg[0] == "finished":
            self.result = msg[1]
            self.logger_alive = False
            logger.join(10)

    def _tell_logger(self, msg: tuple) -> None:
        if self.logger_alive:
            try:
                self.logger.conn.send(msg)
            except OSError:
                pass

    def kill_device(self, why: str = "the loop is stuck or will not stop") -> None:
        """Kill the device process (SIGKILL); ``why`` joins the session's failure."""
        self.kill_why = self.kill_why or why
        self.device.child.kill()

    def close(self) -> RealtimeOutcome:
        """Release the session (after :attr:`ended`, or to give up on it)."""
        if self.logger_alive:  # given up on: it has not finished the file
            self.logger.kill()
            self.logger.join()
            self.logger_alive = False
            self.log_failure = self.log_failure or ("the supervisor killed the logger "
                                                    "process (SIGKILL): the session was given up on")
        self.logger.close()
        if self._own_device:
            if self.device_alive:
                self.device.child.join(STOP_GRACE)
            self.device.child.close()
        held = held_records(self.ring) if self.result is None else None
        self.ring.close()
        return replace(self.outcome(), held=held)

    def outcome(self) -> RealtimeOutcome:
        cause = self.report.get("fault") if self.report else None
        storage = f"the log cannot be written: {self.storage_why}" if self.storage_why and \
            (cause is None or cause.reason != "storage") else None  # after the loop's end
        failure = "; ".join(f for f in (self.rt_failure, self.log_failure, storage) if f) or None
        return RealtimeOutcome(self.log_path, self.report, self.result, cause, failure,
                               self.warnings, self.killed_by)

    def wait(self, timeout: float | None = None) -> RealtimeOutcome:
        """Follow the session to its end (both children done; a device process of its own
        gone). Ctrl-C stops the loop cleanly.

        ``timeout`` (s, default: the run's length + 30 s): then stop the loop, and kill it
        10 s later."""
        expected = self.n_ticks / self.config.loop.rate_hz
        give_up = time.monotonic() + (expected + 30.0 if timeout is None else timeout)
        stopped_at = None
        while not self.ended or (self._own_device and self.device_alive):
            try:
                ready = wait_for(self.watched(), 0.5)
            except KeyboardInterrupt:
                self.stop()
                continue
            self.serve(ready)
            now = time.monotonic()
            if self.device_alive and now > give_up:
                if stopped_at is None:
                    stopped_at = now
                    self.stop()
                elif now - stopped_at > STOP_GRACE:
                    self.kill_device(f"the loop did not stop within {STOP_GRACE:g} s of the "
                                     f"stop asked at the run's time limit")
        return self.close()
