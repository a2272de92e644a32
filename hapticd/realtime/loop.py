"""The control loop: pace → read → control → safety → write → record, tick after tick.

The same :func:`run_loop` runs offline, where a :class:`VirtualClock` hands out deadlines
as fast as the machine can go, and in real time, where a :class:`RealtimeClock` waits for
each one on CLOCK_MONOTONIC (absolute deadlines; late ticks counted, missed periods
skipped, never caught up in a burst; an overrun puts the device in the safe state).
Samples go to a *sink*: a buffer of ``batch`` records that the loop fills with
``struct.pack_into`` and hands back with ``commit()`` when full (offline: straight to the
MCAP writer; real time: the shared-memory ring).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable, Protocol

import numpy as np

from hapticd.drivers.base import Driver
from hapticd.control.controller import WallHitController
from hapticd.control.record import FAULT, LATE, RECORD, RECORD_DTYPE
from hapticd.control.safety import Safety

__all__ = ["VirtualClock", "RealtimeClock", "TickFault", "Overrun", "BatchSink",
           "LoopResult", "run_loop", "RUN", "STOP", "CONSUMER_GONE", "ESTOP", "STOP_REASONS"]


class Clock(Protocol):
    period_ns: int
    lateness_ns: int  # how late the tick last handed out started
    flags: int  # record flags of the tick last handed out (LATE)

    def ticks(self, n_ticks: int) -> Iterable[int]:
        """The ticks to run, each handed out at its deadline ``tick × period_ns``.
        Missed deadlines are skipped, never caught up in a burst. Raising
        :class:`TickFault` ends the run in the safe state with a fault at that tick."""


class TickFault(Exception):
    """Raised by a clock to end the run with a fault at ``tick`` (which did not run)."""

    def __init__(self, message: str, tick: int, lateness_ns: int = 0, code: int = 0):
        super().__init__(message)
        self.tick = tick
        self.lateness_ns = lateness_ns
        self.code = code  # the control word that ended the run, if one did


class Overrun(TickFault):
    """The overrun policy tripped: a tick too late, or too many late in a row."""


class VirtualClock:
    """Deadlines ``tick × period`` with no waiting: simulated time, as fast as possible."""

    def __init__(self, rate_hz: float):
        self.period_ns = round(1e9 / rate_hz)
        self.lateness_ns = 0
        self.flags = 0

    def ticks(self, n_ticks: int) -> range:
        return range(n_ticks)


# The control word a RealtimeClock polls once per tick (word 0 of a shared int64
# memoryview, e.g. hapticd.realtime.ring.Ring.control), written by other processes: RUN carries on,
# STOP ends the run cleanly after the current tick, any other code ends it with a fault.
RUN, STOP, CONSUMER_GONE, ESTOP = 0, 1, 2, 3
STOP_REASONS = {CONSUMER_GONE: "the logger process died: samples can no longer be logged",
                ESTOP: "e-stop"}


class RealtimeClock:
    """Hands out ticks at absolute CLOCK_MONOTONIC deadlines ``start_ns + tick × period``.

    Waiting (``wait``): ``hybrid`` calls ``sleep_until(deadline - guard_ns)`` and then
    spins on ``now()`` to the deadline; ``sleep`` only sleeps; ``spin`` only spins.

    ``lateness_ns`` is the wake-up time minus the deadline. A tick is *late* when that is
    ``late_ns`` or more (one period by default); its record gets the LATE flag. When a
    tick ends after the next deadline, the periods missed are skipped: the next tick
    handed out is the first whose deadline is still ahead, so there is never a burst.

    Overrun policy: a tick later than ``overrun_ns`` (late to wake, or because the tick
    before it ran that long past this one's deadline), or ``overrun_ticks`` ticks in a
    row each late or after missed periods, raises :class:`Overrun` instead of handing out
    the tick (0 turns a rule off). A ``control`` word other than RUN ends the run.

    A run that starts after tick 0's deadline begins at the first deadline ahead.
    Counters for the summary: ``ticks_run``, ``late``, ``missed`` (periods skipped),
    ``max_lateness_ns``, ``max_late_run`` (the longest run the second rule counts),
    ``end_tick``.
    """

    def __init__(self, rate_hz: float, *, wait: str = "hybrid", guard_ns: int = 50_000,
                 sleep_until: Callable[[int], None] | None = None,
                 late_ns: int | None = None, overrun_ns: int = 0, overrun_ticks: int = 0,
                 control: memoryview | None = None,
                 now: Callable[[], int] = time.monotonic_ns, start_ns: int | None = None):
        if wait not in ("hybrid", "sleep", "spin"):
            raise ValueError(f"wait {wait!r}: allowed are hybrid, sleep, spin")
        if wait != "spin" and sleep_until is None:
            raise ValueError(f"wait {wait!r} needs a sleep_until function")
        self.period_ns = round(1e9 / rate_hz)
        self.wait = wait
        self.guard_ns = int(guard_ns) if wait == "hybrid" else 0
        self._sleep_until = sleep_until if wait != "spin" else None
        self.late_ns = self.period_ns if late_ns is None else int(late_ns)
        self.overrun_ns = int(overrun_ns)
        self.overrun_ticks = int(overrun_ticks)
        self.control = control
        self._now = now
        self.start_ns = start_ns  # tick 0's deadline; None: one period after ticks() starts
        self.lateness_ns = 0
        self.flags = 0
        self.ticks_run = self.late = self.missed = 0
        self.max_lateness_ns = 0
        self.max_late_run = 0
        self.end_tick = 0

    def ticks(self, n_ticks: int) -> Iterable[int]:
        period, guard, now, sleep_until = self.period_ns, self.guard_ns, self._now, self._sleep_until
        late_ns = self.late_ns
        big = 1 << 62
        overrun_ns = self.overrun_ns or big
        overrun_ticks = self.overrun_ticks or big
        control = self.control
        if self.start_ns is None:
            self.start_ns = now() + period
        t0 = self.start_ns
        k = 0
        run = 0  # ticks in a row late or after missed periods
        missed_before = False
        t = now()
        if t0 <= t:  # started after tick 0's deadline: those periods are missed, not run
            k = min((t - t0) // period + 1, n_ticks)
            self.missed += k
        try:
            while k < n_ticks:
                deadline = t0 + k * period
                if sleep_until is not None:
                    wake = deadline - guard
                    if now() < wake:
                        sleep_until(wake)
                t = now()
                while t < deadline:
                    t = now()
                lateness = t - deadline
                if control is not None and control[0]:
                    code = control[0]
                    if code == STOP:
                        return
                    raise TickFault(STOP_REASONS.get(code, f"stopped with control code {code}"),
                                    k, lateness, code)
                if lateness > self.max_lateness_ns:
                    self.max_lateness_ns = lateness
                if lateness >= late_ns:
                    self.late += 1
                    self.flags = LATE
                    run += 1
                elif missed_before:
                    self.flags = 0
                    run += 1
                else:
                    self.flags = 0
                    run = 0
                if run > self.max_late_run:
                    self.max_late_run = run
                if lateness > overrun_ns:
                    raise Overrun(f"tick {k} started {lateness / 1e6:.3f} ms late (overrun "
                                  f"limit {overrun_ns / 1e6:g} ms)", k, lateness)
                if run >= overrun_ticks:
                    raise Overrun(f"tick {k} makes {run} ticks in a row late or after "
                                  f"missed periods (overrun limit {overrun_ticks}; it started "
                                  f"{lateness / 1e6:.3f} ms late)", k, lateness)
                self.lateness_ns = lateness
                self.ticks_run += 1
                yield k
                k += 1
                t = now()
                missed_before = t0 + k * period <= t
                if missed_before:  # ran past the next deadline: skip what was missed
                    over = t - (t0 + k * period)
                    if over > overrun_ns:  # a tick that stalled counts like a late wake-up
                        raise Overrun(f"tick {k - 1} overran: tick {k} could start only "
                                      f"{over / 1e6:.3f} ms after its deadline (overrun "
                                      f"limit {overrun_ns / 1e6:g} ms)", k, over)
                    skip_to = min((t - t0) // period + 1, n_ticks)  # none past the end
                    self.missed += skip_to - k
                    k = skip_to
        finally:
            self.end_tick = min(k, n_ticks)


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
    fault: str | None = None  # why the loop stopped early, if it did
    fault_tick: int | None = None
    error: Exception | None = None  # what ended it: SafetyFault, TickFault, DriverFault, ...


def run_loop(driver: Driver, controller: WallHitController, safety: Safety,
             clock: Clock, sink: Sink, n_ticks: int) -> LoopResult:
    """Run ``n_ticks`` ticks. The driver must be enabled; it is left safe, not closed.

    A driver fault (or any other exception) in a tick puts the driver in the safe state
    before anything else happens; the tick is recorded with the FAULT flag, and the
    loop returns with ``fault`` set. So does a :class:`TickFault` from the clock (an
    overrun), recorded against the tick the clock refused to run.
    """
    period_ns = clock.period_ns
    read, write, step, limit = driver.read, driver.write, controller.step, safety.limit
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
    fault = None
    error = None
    wall0 = time.perf_counter()
    try:
        for tick in clock.ticks(n_ticks):
            lateness = clock.lateness_ns
            t_ns = tick * period_ns
            c0 = perf()
            counts = read(t_ns)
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
        fault = f"{type(exc).__name__}: {exc}"
        error = exc
        if j < batch:  # record the faulted tick: zero current, FAULT flag
            pack(buf, base + j * size, tick, tick * period_ns, counts, c.x, c.v_e,
                 pc.v_c, c.v_m, c.f_e, c.f_c, c.f_h, 0.0, pc.E, pc.dE, c.flags | FAULT,
                 lateness, 0)
            j += 1
    if j:
        try:
            sink.commit(j)
        except Exception as exc:  # the sink itself failed: say so, the device is safe
            fault = (fault + "; then " if fault else "") + f"{type(exc).__name__}: {exc}"
    wall = time.perf_counter() - wall0
    driver.safe()
    return LoopResult(ticks=tick + 1 if fault else tick, wall_time=wall, fault=fault,
                      fault_tick=tick if fault else None, error=error)
