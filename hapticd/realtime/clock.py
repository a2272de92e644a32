"""The loop's clocks: when each tick runs, and how late it was.

:class:`VirtualClock` hands out deadlines as fast as the machine goes (offline).
:class:`RealtimeClock` waits for each deadline on CLOCK_MONOTONIC (the host paces).
:class:`BoardClock` waits for nothing: the driver's ``read`` blocks until the device's
own clock takes the sample (``Driver.paces_loop``, a board-paced DAQ), and a tick's
lateness is measured from that sample to ``read``'s return.

Each raises :class:`TickFault` (or :class:`Overrun`) to end a run with a fault at a tick;
the exception names its ``reason`` for :meth:`hapticd.control.fault.Fault.of`.
"""

from __future__ import annotations

import time
from typing import Callable, Iterable, Iterator, Protocol

from hapticd.control.record import LATE
from hapticd.plan import period_ns as _period_ns

__all__ = ["Clock", "VirtualClock", "RealtimeClock", "BoardClock", "TickFault", "Overrun",
           "RUN", "STOP", "CONSUMER_GONE", "ESTOP", "LOG_FAILED", "LOGGER_STALLED",
           "STOP_REASONS"]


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

    @property
    def reason(self) -> str:
        """The Fault's reason: estop, logger (its death), storage (the log cannot be
        written), or stopped."""
        return {ESTOP: "estop", CONSUMER_GONE: "logger", LOGGER_STALLED: "logger",
                LOG_FAILED: "storage"}.get(self.code, "stopped")


class Overrun(TickFault):
    """The overrun policy tripped: a tick too late, or too many late in a row."""

    reason = "overrun"


class VirtualClock:
    """Deadlines ``tick × period`` with no waiting: simulated time, as fast as possible."""

    def __init__(self, rate_hz: float):
        self.period_ns = _period_ns(rate_hz)
        self.lateness_ns = 0
        self.flags = 0

    def ticks(self, n_ticks: int) -> range:
        return range(n_ticks)


# The control word a RealtimeClock polls once per tick (word 0 of a shared int64
# memoryview, e.g. hapticd.realtime.ring.Ring.control), written by other processes: RUN carries on,
# STOP ends the run cleanly after the current tick (or after the ticks the clock's
# ``stop_after`` asks for: an interactive session's ramp-out), any other code ends it with
# a fault at once, a ramp-out included.
# LOG_FAILED: the logger could not write the log (its StorageError reaches the supervisor,
# which adds it to the fault's message); LOGGER_STALLED: the ring sink dropped every record
# for realtime.logger_stall (the logger took nothing from the full ring).
RUN, STOP, CONSUMER_GONE, ESTOP, LOG_FAILED, LOGGER_STALLED = 0, 1, 2, 3, 4, 5
STOP_REASONS = {CONSUMER_GONE: "the logger process died: samples can no longer be logged",
                ESTOP: "e-stop", LOG_FAILED: "the log cannot be written",
                LOGGER_STALLED: "the logger took nothing from the full ring for "
                                "realtime.logger_stall: samples can no longer be logged"}


class _Policed:
    """What a real-time clock keeps, whoever paces: the LATE threshold, the overrun
    policy, the control word, and the counters of the run's timing summary."""

    def __init__(self, rate_hz: float, late_ns: int | None, overrun_ns: int,
                 overrun_ticks: int, control: memoryview | None, now: Callable[[], int],
                 start_ns: int | None):
        self.period_ns = _period_ns(rate_hz)
        self.late_ns = self.period_ns if late_ns is None else int(late_ns)
        self.overrun_ns = int(overrun_ns)
        self.overrun_ticks = int(overrun_ticks)
        self.control = control
        self._now = now
        self.start_ns = start_ns  # tick 0's deadline (None: see ticks())
        self.lateness_ns = 0
        self.flags = 0
        self.ticks_run = self.late = self.missed = 0
        self.max_lateness_ns = 0
        self.max_late_run = 0
        self.end_tick = 0
        # A STOP seen before tick k runs asks stop_after(k) how many ticks the run has
        # (k: none more; more: a ramp-out); None: the run ends at once.
        self.stop_after: Callable[[int], int] | None = None

    def _stop(self, k: int, n_ticks: int) -> int:
        """The run's length after a STOP seen before tick ``k`` (off the fast path)."""
        return k if self.stop_after is None else min(self.stop_after(k), n_ticks)


def _stopped(code: int, tick: int, lateness: int) -> TickFault:
    """The fault a control word other than RUN and STOP ends the run with."""
    return TickFault(STOP_REASONS.get(code, f"stopped with control code {code}"), tick,
                     lateness, code)


class RealtimeClock(_Policed):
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
        # start_ns None: tick 0 is one period after ticks() starts
        super().__init__(rate_hz, late_ns, overrun_ns, overrun_ticks, control, now, start_ns)
        self.wait = wait
        self.guard_ns = int(guard_ns) if wait == "hybrid" else 0
        self._sleep_until = sleep_until if wait != "spin" else None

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
        stopping = False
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
                    if code != STOP:
                        raise _stopped(code, k, lateness)
                    if not stopping:  # once: the ramp-out's ticks, if any, then the end
                        stopping = True
                        n_ticks = self._stop(k, n_ticks)
                    if k >= n_ticks:
                        return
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
                                  f"limit {overrun_ns / 1e6:g} ms, "
                                  f"realtime.overrun_lateness_ms)", k, lateness)
                if run >= overrun_ticks:
                    raise Overrun(f"tick {k} makes {run} ticks in a row late or after "
                                  f"missed periods (overrun limit {overrun_ticks}, "
                                  f"realtime.overrun_late_ticks; it started "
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
                                      f"limit {overrun_ns / 1e6:g} ms, "
                                      f"realtime.overrun_lateness_ms)", k, over)
                    skip_to = min((t - t0) // period + 1, n_ticks)  # none past the end
                    self.missed += skip_to - k
                    k = skip_to
        finally:
            self.end_tick = min(k, n_ticks)


class BoardClock(_Policed):
    """Ticks paced by the device's own clock: for a driver whose ``read`` blocks until
    the board takes the next sample (``Driver.paces_loop``; a Quanser HIL encoder reader
    task). It never waits itself; :meth:`pace` wraps the driver's ``read`` and times it.

    Lateness: the board takes sample k at ``s0 + k × period`` on its own clock, and a read
    that was waiting returns right after the sample (the task's blocking read); a read
    that comes late finds the sample already in the task's buffer and returns at once.
    So ``return − k × period`` is ``s0`` plus how late the tick is plus the board's fixed
    read latency, and the smallest value seen so far is the best estimate of ``s0`` plus
    that latency: a tick's lateness is ``return − k × period`` minus that minimum, the
    time from the board's sample (read latency aside) to the read's return. Late ticks
    drain the buffer back to back, so no period is ever missed here: a backlog larger
    than the task's buffer is the driver's fault (buffer overflow).

    The overrun policy (``overrun_ns``, ``overrun_ticks``), the LATE flag (``late_ns``),
    the control word and the counters are the :class:`RealtimeClock`'s; ``missed`` stays 0
    for such a buffered board.

    ``backlog_of`` (a driver with ``Driver.knows_backlog``, e.g. the serial board): the
    driver counts, at each read, the board's samples already waiting behind the one it
    returned (``Driver.backlog``), and a tick's lateness is that many periods of the
    board's own clock: how late the host is to the board, whatever the board's pace
    against the host's clock. Measured on the host's clock instead, a board slower than
    it (an Uno's ceramic resonator is within ±0.5 %, 5 ms a second; a simulated board
    at a fraction of real time) reads as later and later for the rest of the run, and
    the overrun policy ends a run the host kept up with.

    ``drops_late`` (``Driver.drops_late_samples``: NI's hardware-timed single point): the
    board keeps no backlog, and a late read gets the next sample to come, the ones in
    between lost. Such a read returns about a whole number m of periods after its own
    sample; the m samples are missed periods, as the :class:`RealtimeClock` skips them:
    ``missed`` counts them and the next tick's number jumps past them, so every later
    tick's sample is where the board took it and its lateness is measured from there
    (without this, each lost sample would read as one more period late for the rest of
    the run).
    """

    wait = "board"

    def __init__(self, rate_hz: float, *, late_ns: int | None = None, overrun_ns: int = 0,
                 overrun_ticks: int = 0, control: memoryview | None = None,
                 now: Callable[[], int] = time.monotonic_ns, start_ns: int | None = None,
                 drops_late: bool = False, backlog_of: object = None):
        # start_ns: when the run began (the supervisor's tick 0); None: when ticks() starts
        super().__init__(rate_hz, late_ns, overrun_ns, overrun_ticks, control, now, start_ns)
        self.drops_late = bool(drops_late)
        self.backlog_of = backlog_of  # a driver that counts its backlog (see the class)
        self._tick = 0
        self._run = 0
        self._skip = 0  # samples the last read skipped (drops_late): the next tick's jump
        self._base: int | None = None  # min over ticks of (read's return − k × period)

    def pace(self, read: Callable[[int], int]) -> Callable[[int], int]:
        """``read``, timed: each return sets the tick's lateness, flags and the policy."""
        now, period = self._now, self.period_ns
        big = 1 << 62
        overrun_ns = self.overrun_ns or big
        overrun_ticks = self.overrun_ticks or big
        late_ns = self.late_ns
        drops, half = self.drops_late, period // 2
        source = self.backlog_of

        def paced_read(t_ns: int) -> int:
            counts = read(t_ns)
            k = self._tick
            if source is not None:  # in the board's time: its samples already waiting
                lateness = source.backlog * period
            else:
                offset = now() - k * period
                base = self._base
                if base is None or offset < base:
                    self._base = base = offset
                lateness = offset - base
            if drops and lateness >= half:  # read m samples after its own: m were lost
                skipped = (lateness + half) // period
                self._skip = skipped
                self.missed += skipped
            self.lateness_ns = lateness
            if lateness > self.max_lateness_ns:
                self.max_lateness_ns = lateness
            if lateness >= late_ns:
                self.late += 1
                self.flags = LATE
                self._run += 1
                if self._run > self.max_late_run:
                    self.max_late_run = self._run
            else:
                self.flags = 0
                self._run = 0
            if lateness > overrun_ns:
                raise Overrun(f"tick {k} read its sample {lateness / 1e6:.3f} ms after the "
                              f"board took it (overrun limit {overrun_ns / 1e6:g} ms, "
                              f"realtime.overrun_lateness_ms)",
                              k, lateness)
            if self._run >= overrun_ticks:
                raise Overrun(f"tick {k} makes {self._run} ticks in a row late (overrun "
                              f"limit {overrun_ticks}, realtime.overrun_late_ticks; it read "
                              f"its sample "
                              f"{lateness / 1e6:.3f} ms after the board took it)", k, lateness)
            return counts

        return paced_read

    def ticks(self, n_ticks: int) -> Iterator[int]:
        control = self.control
        if self.start_ns is None:
            self.start_ns = self._now()
        k = 0
        stopping = False
        try:
            while k < n_ticks:
                if control is not None and control[0]:
                    code = control[0]
                    if code != STOP:
                        raise _stopped(code, k, 0)
                    if not stopping:  # as in RealtimeClock.ticks
                        stopping = True
                        n_ticks = self._stop(k, n_ticks)
                    if k >= n_ticks:
                        return
                self._tick = k
                self.ticks_run += 1
                yield k
                k += 1 + self._skip  # past the samples a late read lost (drops_late)
                self._skip = 0
        finally:
            self.end_tick = min(k, n_ticks)
