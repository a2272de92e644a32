"""The real-time engine: one run as three processes joined by a shared-memory ring.

::

    supervisor (this process): starts both children, relays their words, watches them
      ├── logger process (hapticd.realtime.logger): ring -> MCAP file, on the other CPUs
      └── real-time process (hapticd.realtime.rt_process): driver + controller + loop -> ring

:class:`RealtimeRun` is the supervisor's side of one run and knows nothing of wall hits or
the command line, so the daemon can drive it too: ``start()`` brings both children up
(logger first, so the ring has its consumer before the first tick) and sets tick 0's
deadline; ``stop()`` asks the loop to end after the current tick (the ring's control
word); ``wait()`` follows the run to its end and returns a :class:`RealtimeOutcome`.

Deaths: the real-time process dying makes the supervisor tell the logger, which finishes
the file with every sample the ring received (it would also notice by itself). The
logger dying makes the real-time process's ring sink post CONSUMER_GONE to the control
word; the loop goes to the safe state at the next tick and ends with that fault (the
supervisor posts it too, in case). :func:`run_realtime_wall_hit` is ``hapticd run
--realtime``: one wall hit through a RealtimeRun.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_for
from pathlib import Path
from typing import Any, Callable

from hapticd.drivers.base import DriverError
from hapticd.realtime.child import Child, describe_exit
from hapticd.config import Config, RealtimeSection
from hapticd.realtime.logger import LoggerJob, LoggerResult
from hapticd.realtime.loop import CONSUMER_GONE, RUN, STOP
from hapticd.realtime.ring import Ring, ring_geometry
from hapticd.realtime.setup import plan_cpus
from hapticd.realtime.rt_process import RealtimeJob
from hapticd.realtime.timing import TimingSummary
from hapticd.units import utc_iso

__all__ = ["EngineError", "RealtimeRun", "RealtimeOutcome", "describe_wait"]

START_TIMEOUT = 60.0  # s for a child to come up (a spawned Python imports numpy & co.)
START_LEAD_NS = 50_000_000  # tick 0 this long after "go": both children are waiting


class EngineError(RuntimeError):
    """A real-time run could not start: the message says which process and why."""


def describe_wait(rt: RealtimeSection) -> str:
    """How the loop waits for its deadlines, in words."""
    if rt.wait == "spin":
        return "spin"
    if rt.wait == "sleep":
        return f"sleep ({rt.sleep})"
    return f"hybrid: {rt.sleep} to {rt.guard_us:g} µs before the deadline, then spin"


@dataclass
class RealtimeOutcome:
    log_path: Path
    rt_report: dict[str, Any] | None  # the real-time process's own words (rt_process)
    logger: LoggerResult | None  # None: the logger died before finishing the file
    fault: str | None  # why the loop stopped early (overrun, driver fault, logger gone)
    failure: str | None  # a process died or misbehaved
    warnings: list[str] = field(default_factory=list)

    @property
    def timing(self) -> TimingSummary | None:
        return self.logger.timing if self.logger else None


class RealtimeRun:
    """Supervise one real-time run of ``n_ticks`` with the config's driver and the PC
    ``pc``, logged to ``log_path`` with ``metadata`` (name -> {key: value}) and ``events``
    ((level, kind, message) at tick 0). ``meter`` (update/result) runs in the logger."""

    def __init__(self, config: Config, pc: bool, log_path: str | Path,
                 metadata: dict[str, dict], n_ticks: int, events: list[tuple] = (),
                 meter: Any = None, on_warning: Callable[[str], None] | None = None):
        self.config = config
        self.pc = pc
        self.log_path = Path(log_path)
        self.metadata = dict(metadata)
        self.n_ticks = int(n_ticks)
        self.events = list(events)
        self.meter = meter
        self.on_warning = on_warning
        self.warnings: list[str] = []
        self.ring: Ring | None = None
        self.rt: Child | None = None
        self.logger: Child | None = None
        self.start_ns = 0  # tick 0 on CLOCK_MONOTONIC

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        if self.on_warning is not None:
            self.on_warning(text)

    # -- start ---------------------------------------------------------------------------
    def start(self) -> None:
        cfg, rt = self.config, self.config.realtime
        rate = cfg.loop.rate_hz
        cpu, logger_cpus, why = plan_cpus(rt.affinity, rt.cpu)
        if why:
            self._warn(f"real-time set-up: {why}")
        batch, slots = ring_geometry(rate, rt.ring_seconds, rt.ring_batch)
        self.ring = Ring.create(batch, slots)
        try:
            job = LoggerJob(
                ring_path=str(self.ring.path), log_path=str(self.log_path),
                compression=cfg.log.compression, batch=cfg.log.batch,
                flush_interval=cfg.log.flush_interval, rate_hz=rate,
                ticks_planned=self.n_ticks,
                late_ns=round(rt.late_periods * round(1e9 / rate)), wait=describe_wait(rt),
                cpus=logger_cpus, meter=self.meter, state_rate=cfg.log.state_rate,
                live=cfg.live if cfg.live.enabled else None)
            self.logger = Child("hapticd.realtime.logger:logger_main", job, "logger")
            _, _, logger_setup = self._expect(self.logger, "attached")
            self.rt = Child("hapticd.realtime.rt_process:rt_main",
                            RealtimeJob(cfg, self.pc, str(self.ring.path), self.n_ticks, cpu),
                            "real-time")
            _, rt_setup, warnings = self._expect(self.rt, "ready")
        except BaseException:
            self._abort()
            raise
        self.ring.unlink()  # both have it mapped: nothing is left behind whoever dies
        for w in warnings:
            self._warn(w)
        setup = {**rt_setup, **logger_setup}
        self.metadata["hapticd.realtime"] = {
            **setup, "wait": describe_wait(rt),
            "ring": f"{slots} slots x {batch} samples ({slots * batch / rate:g} s)",
            **{f"config.{k}": v for k, v in cfg.flat().items() if k.startswith("realtime.")}}
        now = time.monotonic_ns()
        self.start_ns = now + START_LEAD_NS
        wall_start = time.time_ns() + START_LEAD_NS
        if "hapticd" in self.metadata:  # the run's own record: when tick 0 really was
            self.metadata["hapticd"] = dict(self.metadata["hapticd"], start_ns=wall_start,
                                            start_utc=utc_iso(wall_start))
        events = [("warning", "realtime", w) for w in self.warnings] + self.events
        self.logger.conn.send(("start", self.metadata, wall_start, events, setup))
        self.rt.conn.send(("go", self.start_ns))

    @staticmethod
    def _expect(child: Child, kind: str) -> tuple:
        name = child.name
        if not child.conn.poll(START_TIMEOUT):
            raise EngineError(f"the {name} process did not come up within {START_TIMEOUT:g} s")
        try:
            msg = child.conn.recv()
        except EOFError:
            child.join(5)
            raise EngineError(f"the {name} process {describe_exit(child.exitcode)} while "
                              f"starting (its error is above)") from None
        if msg[0] == "error":
            _, err_kind, text = msg
            child.join(5)
            if err_kind.startswith("Driver"):
                raise DriverError(text)
            raise EngineError(f"the {name} process failed to start: {err_kind}: {text}")
        if msg[0] != kind:
            raise EngineError(f"the {name} process said {msg[0]!r}, expected {kind!r}")
        return msg

    def _abort(self) -> None:
        for child in (self.rt, self.logger):
            if child is not None:
                try:
                    child.conn.send(("abort",))
                except OSError:
                    pass
        for child in (self.rt, self.logger):
            if child is not None:
                if child.join(5) is None:
                    child.kill()
                    child.join()
                child.close()
        if self.ring is not None:
            self.ring.close()

    # -- while it runs -------------------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to end cleanly after the current tick."""
        if self.ring is not None and self.ring.control[0] == RUN:
            self.ring.control[0] = STOP

    def wait(self, timeout: float | None = None) -> RealtimeOutcome:
        """Follow the run to its end (both children gone). Ctrl-C stops the loop cleanly.

        ``timeout`` (s, default: the run's length + 30 s): then stop the loop, and kill it
        10 s later."""
        expected = self.n_ticks / self.config.loop.rate_hz
        give_up = time.monotonic() + (expected + 30.0 if timeout is None else timeout)
        rt_report = logger_result = None
        rt_failure = log_failure = None
        rt, logger = self.rt, self.logger
        rt_alive = log_alive = True  # until its pipe reads end-of-file
        stopped_at = None
        while rt_alive or log_alive:
            watch = ([rt.conn] if rt_alive else []) + ([logger.conn] if log_alive else [])
            try:
                ready = wait_for(watch, 0.5)
            except KeyboardInterrupt:
                self.stop()
                continue
            if rt.conn in ready:
                try:
                    msg = rt.conn.recv()
                except EOFError:  # it has exited
                    rt_alive = False
                    rt.join()
                    if rt_report is None:
                        rt_failure = rt_failure or \
                            f"the real-time process {describe_exit(rt.exitcode)}"
                        self._tell_logger(("died", rt_failure), log_alive)
                else:
                    if msg[0] == "done":
                        rt_report = msg[1]
                        self._tell_logger(("finish", rt_report), log_alive)
                    elif msg[0] == "error":
                        rt_failure = f"the real-time process failed: {msg[1]}: {msg[2]}"
            if logger.conn in ready:
                try:
                    msg = logger.conn.recv()
                except EOFError:
                    log_alive = False
                    logger.join()
                    if logger_result is None:
                        log_failure = f"the logger process {describe_exit(logger.exitcode)}"
                        if self.ring.control[0] == RUN:
                            self.ring.control[0] = CONSUMER_GONE
                else:
                    if msg[0] == "finished":
                        logger_result = msg[1]
            now = time.monotonic()
            if rt_alive and now > give_up:
                if stopped_at is None:
                    stopped_at = now
                    self.stop()
                elif now - stopped_at > 10.0:
                    rt.kill()
        rt.close()
        logger.close()
        self.ring.close()
        fault = rt_report["fault"] if rt_report else None
        failure = "; ".join(f for f in (rt_failure, log_failure) if f) or None
        return RealtimeOutcome(self.log_path, rt_report, logger_result, fault, failure,
                               self.warnings)

    def _tell_logger(self, msg: tuple, alive: bool) -> None:
        if alive:
            try:
                self.logger.conn.send(msg)
            except OSError:
                pass
