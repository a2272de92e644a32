"""The logger process: drains the shared-memory ring into one MCAP log.

It runs on the CPUs the real-time process does not use, at normal priority. Started by
a supervisor (:mod:`hapticd.realtime.supervisor`) with a :class:`LoggerJob` and one end of a pipe; it
never writes to the real-time process, only reads the ring (and, when it must stop the
loop, writes the ring's control word).

Conversation with the supervisor over the pipe::

    logger -> ("attached", pid, set-up)      ring mapped, this process registered as consumer
    sup.   -> ("start", metadata, start_ns, events, set-up)   open the log; or ("abort",)
    logger -> ("storage", text)              the log cannot be written (a StorageError:
                                             errno and path); the loop was told to stop
                                             (the ring's control word: LOG_FAILED)
    logger -> ("progress", dict)             every ``progress_interval`` s while it drains:
                                             ticks logged, late, lateness p50/p99/max, and
                                             the latest tick's tick, x and E
    sup.   -> ("finish", rt_report[, metadata])   the loop ended and said how (see
                                             runtime.loop_report: "fault" is the loop's
                                             Fault); metadata records to add at the end
           or ("died", why)                  the real-time process died without a word
    logger -> ("finished", LoggerResult)     the file is complete

A storage fault (a write fails, or the file is gone from its directory: see
:class:`~hapticd.logs.writer.LogWriter`) puts LOG_FAILED in the ring's control word, so
the loop goes to the safe state at its next tick; the logger then writes nothing more
(what reached the disk stays a cut, readable log) but goes on draining the ring to the
loop's end, so its figures (ticks, timing, the wall-hit metrics) cover what ran.

Whatever happens to the device process, the logger writes every sample that reached the
ring and finishes the file: it also watches the producer's pid itself, so it finishes even
when the supervisor is gone too. SIGINT is ignored (the supervisor decides); SIGTERM asks
the loop to stop, and the logger carries on until the loop has.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hapticd.logs.state import state_every
from hapticd.logs.storage import StorageError
from hapticd.logs.writer import LogWriter
from hapticd.plan import period_ns as plan_period_ns
from hapticd.realtime.clock import LOG_FAILED, RUN, STOP
from hapticd.realtime.live import LiveLog, start_live
from hapticd.realtime.ring import DONE, Ring, RingReader
from hapticd.realtime.setup import RealtimeSetup, pin_to
from hapticd.realtime.timing import TimingStats, TimingSummary, timing_summary

if TYPE_CHECKING:
    from hapticd.config import LiveSection

__all__ = ["LoggerJob", "LoggerResult", "logger_main"]


@dataclass
class LoggerJob:
    ring_path: str
    log_path: str
    compression: str
    batch: int  # samples per MCAP message
    flush_interval: float  # s
    rate_hz: float
    ticks_planned: int
    late_ns: int
    wait: str  # how the loop waits, for the summary
    cpus: set[int] | None = None  # CPUs to run on (None: leave as is)
    meter: Any = None  # optional: .update(records) per chunk, .result() at the end
    drain_interval: float = 0.01  # s between looks at the ring when it is empty
    progress_interval: float = 0.25  # s between progress reports to the supervisor
    trim_interval: float = 30.0  # s between handing freed heap back to the OS (trim_heap)
    producer_grace: float = 2.0  # s to wait for the supervisor's word once the loop is gone
    state_rate: float = 1000.0  # Hz of /hapticd/state in the log (log.state_rate)
    live: LiveSection | None = None  # serve the live view (hapticd.realtime.live); None: not


@dataclass
class LoggerResult:
    log_path: str
    samples: int
    timing: TimingSummary
    metrics: Any  # the meter's result, if there was a meter
    end: str  # "finished", "fault: ...", "died: ..."
    storage: str | None = None  # the StorageError that stopped the writing, if one did


def logger_main(job: LoggerJob, conn) -> None:
    """Entry point of the logger process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    setup = RealtimeSetup()
    pin_to(setup, job.cpus, "logger_affinity")
    ring = Ring.attach(job.ring_path)
    reader = RingReader(ring)
    terminate = []
    signal.signal(signal.SIGTERM, lambda *_: terminate.append(1))
    live, live_why = (start_live(job.live.host, job.live.port, job.live.rate, job.rate_hz)
                      if job.live is not None else (None, ""))
    attached = setup.as_metadata()
    if job.live is not None:
        attached["live"] = live.url if live is not None else f"failed: {live_why}"
    conn.send(("attached", os.getpid(), attached))
    try:
        msg = conn.recv()
    except EOFError:  # the supervisor is gone before the start
        msg = ("abort",)
    if msg[0] != "start":
        if live is not None:
            live.stop()
        reader.close()
        ring.close()
        return
    _, metadata, start_ns, events, setup = msg
    args = (job.log_path, job.compression, job.batch, job.flush_interval)
    every = state_every(job.rate_hz, job.state_rate)

    def on_error(error: Exception) -> None:  # the loop goes safe at its next tick
        if ring.control[0] in (RUN, STOP):
            ring.control[0] = LOG_FAILED
        try:
            conn.send(("storage", str(error)))
        except OSError:
            pass

    try:
        writer = LiveLog(live, *args, state_every=every, on_error=on_error) \
            if live is not None else LogWriter(*args, state_every=every, on_error=on_error)
    except StorageError as exc:  # the file cannot even be made: nothing was logged
        on_error(exc)
        writer = _NoLog(job.log_path, exc)
        if live is not None:
            live.stop()
    try:
        writer.start(metadata, start_ns)
        for level, kind, text in events:
            writer.add_event(0, level, kind, text)
        if live_why:
            writer.add_event(0, "warning", "live", live_why)
        result = _drain(job, ring, reader, writer, conn, terminate, setup)
    except BaseException as exc:
        writer.add_event(0, "error", "error", f"logger failed: {type(exc).__name__}: {exc}")
        writer.finish()
        raise
    try:
        conn.send(("finished", result))
    except OSError:  # the supervisor is gone; the file is complete all the same
        pass
    reader.close()
    ring.close()


class _NoLog:
    """Stands in for a log writer whose file could not be opened: writes nothing."""

    def __init__(self, path: str, failed: StorageError):
        self.path, self.failed = path, failed

    def __getattr__(self, name: str) -> Any:
        return lambda *args, **kw: None


def trim_heap() -> None:
    """Hand freed heap pages back to the OS (glibc's ``malloc_trim``; a no-op elsewhere).

    The logger allocates record arrays of every size as the ring drains; without this,
    glibc keeps the freed pages and the process's RSS creeps up for the first minutes of
    a session (bench_memory.py: ~2 MB over 10 minutes, then slower), with it it is flat.
    """
    global _malloc_trim
    if _malloc_trim is None:
        try:
            import ctypes
            _malloc_trim = ctypes.CDLL(None).malloc_trim
        except (OSError, AttributeError):
            _malloc_trim = False
    if _malloc_trim:
        _malloc_trim(0)


_malloc_trim: Any = None


def _progress(stats: TimingStats, latest: np.void) -> dict[str, Any]:
    """What the supervisor may show while the run goes on (plain data)."""
    return {"ticks_logged": stats.ticks, "late": stats.late,
            "lateness_p50_ns": stats.lateness.percentile(50),
            "lateness_p99_ns": stats.lateness.percentile(99),
            "lateness_max_ns": stats.lateness.max,
            "tick": int(latest["tick"]), "x": float(latest["x"]), "E": float(latest["E"]),
            "f_e": float(latest["f_e"]), "v_c": float(latest["v_c"]),
            "flags": int(latest["flags"])}


def _drain(job: LoggerJob, ring: Ring, reader: RingReader, writer: LogWriter, conn,
           terminate: list, setup: dict[str, str]) -> LoggerResult:
    period_ns = plan_period_ns(job.rate_hz)
    stats = TimingStats(job.late_ns)
    pending: list[np.ndarray] = []
    n_pending = 0
    last_write = time.monotonic()
    end: tuple | None = None  # the supervisor's word
    parent = True  # the pipe to the supervisor still works
    gone_at = None  # when the producer was first seen gone
    last_progress = last_trim = time.monotonic()
    latest = None  # the newest record received

    def write(records: np.ndarray | None, force: bool = False) -> None:
        nonlocal n_pending, last_write
        if records is not None and len(records):
            pending.append(records)
            n_pending += len(records)
        now = time.monotonic()
        if not n_pending or (n_pending < job.batch and not force
                             and now - last_write < job.flush_interval):
            return
        recs = np.concatenate(pending) if len(pending) > 1 else pending[0]
        whole = len(recs) if force or now - last_write >= job.flush_interval \
            else len(recs) // job.batch * job.batch
        writer.add_batch(recs[:whole])
        pending.clear()
        n_pending = len(recs) - whole
        if n_pending:
            pending.append(recs[whole:])
        last_write = now

    while True:
        chunk = reader.read()
        if chunk is not None:
            for at, first, count in chunk.gaps:
                writer.add_event(first * period_ns, "warning", "gap",
                                 f"ring full: {count} samples dropped from tick {first} "
                                 f"(the logger fell behind)", first)
            stats.update(chunk.records)
            if job.meter is not None:
                job.meter.update(chunk.records)
            write(chunk.records)
            latest = chunk.records[-1]
        if parent and latest is not None and \
                time.monotonic() - last_progress >= job.progress_interval:
            last_progress = time.monotonic()
            try:
                conn.send(("progress", _progress(stats, latest)))
            except OSError:
                parent = False
            if last_progress - last_trim >= job.trim_interval:
                last_trim = last_progress
                trim_heap()
        if terminate and ring.control[0] == RUN:
            ring.control[0] = STOP
        if parent and end is None:
            try:
                if conn.poll():
                    end = conn.recv()
            except (EOFError, OSError):
                parent = False
        drained = reader.drained
        if drained and end is not None:
            break
        if drained and reader.producer_gone():
            if ring.state == DONE and not parent:
                break
            gone_at = gone_at or time.monotonic()
            if not parent or time.monotonic() - gone_at > job.producer_grace:
                break  # no word from anyone: finish with what arrived
        if chunk is None:
            time.sleep(job.drain_interval)
    write(None, force=True)

    tail = reader.unreported_dropped
    if tail:
        first = reader.unreported_first_tick
        if first < 0:  # the producer died: the drops began after the last tick logged
            first = (stats.last_tick if stats.last_tick is not None else -1) + 1
        writer.add_event(first * period_ns, "warning", "gap",
                         f"ring full: {tail} samples dropped from tick {first}, at the end "
                         f"of the run (the logger fell behind)", first)
    rt = died = None
    if end is not None and end[0] == "finish":
        rt = end[1]
        status = f"fault: {rt['fault']}" if rt["fault"] else "finished"
    elif end is not None:
        died = end[1]
    elif ring.state != DONE:
        died = "the real-time process ended without finishing"
    if died:
        status = f"died: {died}"
    elif rt is None:
        status = "finished (the supervisor is gone: no report from the real-time process)"
    summary = timing_summary(
        stats, rt, rate_hz=job.rate_hz, ticks_planned=job.ticks_planned, dropped=ring.dropped,
        ring_capacity=ring.capacity, ring_high_water=ring.high_water, wait=job.wait,
        setup=setup)
    end_ns = (rt["ticks"] if rt else (stats.last_tick or 0) + 1) * period_ns
    if rt is not None and rt["fault"]:
        fault = rt["fault"]  # the loop's Fault: str() is its log line
        writer.add_event(fault.tick * period_ns, "error", "fault",
                         f"safe state at tick {fault.tick}: {fault}", fault.tick)
    elif died:
        writer.add_event(end_ns, "error", "fault", f"{died}; {stats.ticks} samples logged")
    elif rt is None:
        writer.add_event(end_ns, "warning", "report", status)
    writer.add_event(end_ns, "info", "stop",
                     f"{summary.ticks_run} ticks run, {summary.missed_periods} periods missed, "
                     f"{summary.late_ticks} late, {stats.ticks} logged")
    metrics = job.meter.result() if job.meter is not None and stats.ticks else None
    if metrics is not None:
        meta = metrics.as_strings()
        meta.update(wall_time_s=repr(rt["wall_time"]) if rt else "",
                    fault=str(rt["fault"] or "") if rt else status)
        writer.add_metadata("hapticd.summary", meta)
    writer.add_metadata("hapticd.realtime.timing", summary.as_metadata())
    if end is not None and end[0] == "finish" and len(end) > 2:
        for name, data in end[2].items():
            writer.add_metadata(name, data)
    writer.finish()
    failed = writer.failed
    return LoggerResult(job.log_path, stats.ticks, summary, metrics, status,
                        None if failed is None else str(failed))
