"""The control loop: pace → read → control → safety → write → record, tick after tick.

The same :func:`run_loop` runs offline, where a :class:`VirtualClock` hands out deadlines
as fast as the machine can go, and in real time, where a :class:`RealtimeClock` waits for
each one on CLOCK_MONOTONIC (absolute deadlines; late ticks counted, missed periods
skipped, never caught up in a burst; an overrun puts the device in the safe state), or a
:class:`BoardClock` lets the driver's blocking read wait for the board's sample clock
(:mod:`hapticd.realtime.clock`).
Samples go to a *sink*: a buffer of ``batch`` records that the loop fills with
``struct.pack_into`` and hands back with ``commit()`` when full (offline: straight to the
MCAP writer; real time: the shared-memory ring).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable, Protocol

import numpy as np

from hapticd.drivers.base import Driver
from hapticd.control.controller import WallHitController
from hapticd.control.fault import Fault
from hapticd.control.record import FAULT, RECORD, RECORD_DTYPE
from hapticd.control.safety import Safety
from hapticd.realtime.clock import (CONSUMER_GONE, ESTOP, RUN, STOP, STOP_REASONS, BoardClock,
                                    Clock, Overrun, RealtimeClock, TickFault, VirtualClock)

__all__ = ["VirtualClock", "RealtimeClock", "BoardClock", "TickFault", "Overrun", "BatchSink",
           "LoopResult", "run_loop", "RUN", "STOP", "CONSUMER_GONE", "ESTOP", "STOP_REASONS"]


class Sink(Protocol):
    batch: int

    def begin(self) -> tuple[bytearray | memoryview, int]:
        """Buffer and byte offset where the next batch of records goes."""

    def commit(self, n: int) -> tuple[bytearray | memoryview, int]:
        """``n`` records of the current batch are complete; return the next batch's place."""

    def close(self) -> None: ...


class BatchSink:
    """Offline sink: each full batch of records goes to every consumer, in order.

    A consumer is a callable taking a record array (e.g. ``LogWriter.add_batch``); it
    runs between ticks, never inside one.
    """

    def __init__(self, batch: int, consumers: list[Callable[[np.ndarray], None]]):
        self.batch = int(batch)
        self.consumers = list(consumers)
        self._buf = bytearray(RECORD.size * self.batch)
        self._records = np.frombuffer(self._buf, RECORD_DTYPE)

    def begin(self) -> tuple[bytearray, int]:
        return self._buf, 0

    def commit(self, n: int) -> tuple[bytearray, int]:
        records = self._records[:n]
        for consume in self.consumers:
            consume(records)
        return self._buf, 0

    def close(self) -> None:
        pass


@dataclass
class LoopResult:
    ticks: int  # ticks covered: run, or skipped by a real-time clock (missed periods)
    wall_time: float  # s
    cause: Fault | None = None  # why the loop stopped early, if it did (its tick included)

    @property
    def fault(self) -> str | None:
        """The fault as the log's fault event and the run summary put it."""
        return None if self.cause is None else str(self.cause)

    @property
    def fault_tick(self) -> int | None:
        return None if self.cause is None else self.cause.tick


def run_loop(driver: Driver, controller: WallHitController, safety: Safety,
             clock: Clock, sink: Sink, n_ticks: int) -> LoopResult:
    """Run ``n_ticks`` ticks. The driver must be enabled; it is left safe, not closed.

    A driver fault (or any other exception) in a tick puts the driver in the safe state
    before anything else happens; the tick is recorded with the FAULT flag, and the
    loop returns with ``cause`` set (:meth:`Fault.of` the exception). So does a
    :class:`TickFault` from the clock (an overrun), recorded against the tick the clock
    refused to run. A clock with ``pace`` (a :class:`BoardClock`) wraps the driver's read,
    and a tick's lateness is known once the read returns.

    A clock with ``stop_after`` (the real-time ones) asks the controller at a STOP how
    long the run goes on: :meth:`WallHitController.stop` (the wall hit: not at all; an
    interactive session: until its ramp-out ends).
    """
    period_ns = clock.period_ns
    if hasattr(clock, "stop_after"):
        clock.stop_after = lambda k: _ticks_before(controller.stop(k * period_ns * 1e-9),
                                                   period_ns)
    pace = getattr(clock, "pace", None)
    paced = pace is not None
    read = pace(driver.read) if paced else driver.read
    write, step, limit = driver.write, controller.step, safety.limit
    c, pc = controller, controller.pc
    pack = RECORD.pack_into
    size = RECORD.size
    perf = time.perf_counter_ns
    batch = sink.batch
    buf, base = sink.begin()
    j = 0
    tick = -1
    counts = 0
    lateness = 0
    cause = None
    wall0 = time.perf_counter()
    try:
        for tick in clock.ticks(n_ticks):
            t_ns = tick * period_ns
            c0 = perf()
            counts = read(t_ns)
            if paced:  # the read waited for the board's sample: compute starts there
                c0 = perf()
            lateness = clock.lateness_ns
            current = limit(counts, step(counts, t_ns * 1e-9), t_ns)
            write(current)
            c1 = perf()
            pack(buf, base + j * size, tick, t_ns, counts, c.x, c.v_e, pc.v_c, c.v_m,
                 c.f_e, c.f_c, c.f_h, current, pc.E, pc.dE,
                 c.flags | safety.flags | clock.flags, lateness, c1 - c0)
            j += 1
            if j == batch:
                buf, base = sink.commit(j)
                j = 0
        tick = getattr(clock, "end_tick", tick + 1)  # ticks covered, run or skipped
    except Exception as exc:  # every fault ends in the safe state first
        driver.safe()
        # a clock's fault names the tick it refused to run; otherwise this tick faulted
        tick = max(getattr(exc, "tick", tick), 0)
        lateness = getattr(exc, "lateness_ns", lateness)
        cause = Fault.of(exc, tick)
        if j < batch:  # record the faulted tick: zero current, FAULT flag
            pack(buf, base + j * size, tick, tick * period_ns, counts, c.x, c.v_e,
                 pc.v_c, c.v_m, c.f_e, c.f_c, c.f_h, 0.0, pc.E, pc.dE, c.flags | FAULT,
                 lateness, 0)
            j += 1
    if j:
        try:
            sink.commit(j)
        except Exception as exc:  # the sink itself failed: say so, the device is safe
            sunk = Fault.of(exc, tick)
            cause = sunk if cause is None else replace(
                cause, message=f"{cause.message}; then {sunk}")
    wall = time.perf_counter() - wall0
    driver.safe()
    return LoopResult(ticks=tick + 1 if cause else tick, wall_time=wall, cause=cause)


def _ticks_before(t_end: float, period_ns: int) -> int:
    """How many ticks start before ``t_end`` (s): ticks k with k × period < t_end."""
    end_ns = round(t_end * 1e9)
    return -(-end_ns // period_ns) if math.isfinite(t_end) else 1 << 62
