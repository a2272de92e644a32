"""The real-time clock's mechanisms, on a fake time source (no timing is asserted):
missed periods skipped and never caught up, late ticks flagged, the overrun policy ending
the run in the safe state, the control word; then once on the real clock with a stall."""

import time

import numpy as np
import pytest

from hapticd.config import load_config
from hapticd.drivers.sim import SimDriver
from hapticd.realtime.clock import BoardClock
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import (CONSUMER_GONE, STOP, BatchSink, Overrun, RealtimeClock, TickFault,
                          run_loop)
from hapticd.control.record import FAULT, LATE
from hapticd.control.safety import Safety

P = 100_000  # ns: 10 kHz


GUARD = 50_000


class FakeTime:
    """Monotonic ns that moves 1 µs per reading; sleeping jumps to the wake time, and a
    stall (``stalls[tick] = ns``) makes the wake-up for that tick come ``ns`` after its
    deadline."""

    def __init__(self, now=1_000_000_000):
        self.t = now
        self.start = now + P  # tick 0's deadline
        self.stalls = {}
        self.sleeps = []

    def now(self):
        self.t += 1_000
        return self.t

    def sleep_until(self, t):
        self.sleeps.append(t)
        tick = (t + GUARD - self.start) // P  # the tick whose deadline this wakes for
        self.t = max(self.t, t)
        if tick in self.stalls:
            self.t = t + GUARD + self.stalls.pop(tick)


def clock(fake, **kw):
    kw.setdefault("guard_ns", GUARD)
    return RealtimeClock(10_000, sleep_until=fake.sleep_until, now=fake.now,
                         start_ns=fake.start, **kw)


def handed_out(clk, n, work=None):
    got = []
    for k in clk.ticks(n):
        got.append((k, clk.lateness_ns, clk.flags))
        if work:
            work(k)
    return got


def test_on_time_ticks_wake_before_the_deadline_and_spin_to_it():
    fake = FakeTime()
    clk = clock(fake)
    got = handed_out(clk, 20)
    assert [k for k, _, _ in got] == list(range(20))
    assert all(0 <= lat < 2_000 and flags == 0 for _, lat, flags in got)
    assert fake.sleeps[:3] == [fake.start + k * P - GUARD for k in range(3)]  # absolute
    assert (clk.ticks_run, clk.late, clk.missed, clk.end_tick) == (20, 0, 0, 20)


def test_a_late_wake_up_is_flagged_and_the_missed_periods_are_skipped_not_caught_up():
    fake = FakeTime()
    fake.stalls[5] = 350_000  # the wake-up for tick 5 comes 3.5 periods late
    clk = clock(fake)
    got = handed_out(clk, 20)
    ticks = [k for k, _, _ in got]
    assert ticks == [0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
    k, lateness, flags = got[5]
    assert 350_000 <= lateness < 360_000 and flags == LATE
    assert all(lat < 10_000 and f == 0 for _, lat, f in got[6:])  # back on time at once
    assert (clk.late, clk.missed, clk.ticks_run, clk.end_tick) == (1, 3, 17, 20)
    assert clk.max_lateness_ns == lateness


def test_a_tick_that_runs_past_the_next_deadlines_skips_them():
    fake = FakeTime()
    clk = clock(fake)

    def work(k):
        if k == 12:
            fake.t += 2 * P + 20_000  # tick 12 takes 2.2 periods

    ticks = [k for k, _, _ in handed_out(clk, 20, work)]
    assert ticks == list(range(13)) + [15, 16, 17, 18, 19]
    assert (clk.late, clk.missed) == (0, 2)


def test_a_tick_that_overruns_by_more_than_the_limit_trips_the_overrun_policy():
    fake = FakeTime()
    clk = clock(fake, overrun_ns=3 * P)

    def work(k):
        if k == 5:
            fake.t += 2 * P  # tick 6 and 7 missed: skipped, counted
        if k == 9:
            fake.t += 5 * P  # over by 4 periods: too much

    with pytest.raises(Overrun, match=r"tick 9 overran: tick 10 could start only 0\.4"):
        handed_out(clk, 20, work)
    assert clk.missed == 2


def test_periods_missed_past_the_end_of_the_run_are_not_counted():
    fake = FakeTime()
    clk = clock(fake)

    def work(k):
        if k == 17:
            fake.t += 10 * P  # the last ticks' deadlines and then some go by

    ticks = [k for k, _, _ in handed_out(clk, 20, work)]
    assert ticks == list(range(18))
    assert clk.missed == 2 and clk.ticks_run + clk.missed == 20 and clk.end_tick == 20


def test_lateness_over_the_limit_trips_the_overrun_policy():
    fake = FakeTime()
    fake.stalls[7] = 300_000
    clk = clock(fake, overrun_ns=200_000)
    with pytest.raises(Overrun, match=r"tick 7 started 0\.3\d* ms late \(overrun limit 0\.2 ms, "
                       r"realtime\.overrun_lateness_ms\)"):
        handed_out(clk, 20)


def test_too_many_late_ticks_in_a_row_trip_the_overrun_policy():
    fake = FakeTime()
    for k in range(10, 20):
        fake.stalls[k] = 150_000  # every wake-up from tick 10 on misses its period
    clk = clock(fake, overrun_ticks=3)
    with pytest.raises(Overrun, match=r"tick 13 makes 3 ticks in a row late") as info:
        handed_out(clk, 40)
    # 10 late; 12 on time but after the missed 11 (waking late for 12 left no time to
    # sleep); 13 late: three in a row
    assert info.value.tick == 13 and clk.late == 2


def test_the_control_word_stops_cleanly_or_with_a_fault():
    control = memoryview(bytearray(8)).cast("q")
    clk = clock(FakeTime(), control=control)
    got = handed_out(clk, 100, work=lambda k: k == 30 and control.__setitem__(0, STOP))
    assert len(got) == 31 and clk.end_tick == 31
    control[0] = CONSUMER_GONE
    with pytest.raises(TickFault, match="logger process died"):
        handed_out(clock(FakeTime(), control=control), 10)


def test_a_start_after_tick_0_s_deadline_misses_those_periods_rather_than_bursting():
    fake = FakeTime()
    clk = RealtimeClock(10_000, sleep_until=fake.sleep_until, now=fake.now,
                        start_ns=fake.t - 3 * P - 1)  # tick 3's deadline just passed
    got = handed_out(clk, 10)
    assert [k for k, _, _ in got] == list(range(4, 10))
    assert clk.missed == 4 and clk.late == 0


def test_spinning_needs_no_sleep_and_sleeping_needs_a_sleep_function():
    clk = RealtimeClock(10_000, wait="spin", now=FakeTime().now)
    assert [k for k, _, _ in handed_out(clk, 5)] == list(range(5))
    with pytest.raises(ValueError, match="needs a sleep_until"):
        RealtimeClock(10_000, wait="hybrid")


def sim(config):
    driver = SimDriver(config.device, config.driver.params, config.loop.rate_hz)
    driver.open()
    driver.enable()
    return driver


def loop(config, driver, clk, n):
    batches = []
    result = run_loop(driver, WallHitController(config, True), Safety.for_config(config), clk,
                      BatchSink(64, [lambda r: batches.append(r.copy())]), n)
    return result, np.concatenate(batches)


def test_an_overrun_puts_the_device_in_the_safe_state_and_names_tick_and_lateness(sim_config):
    fake = FakeTime()
    fake.stalls[321] = 2_500_000
    driver = sim(sim_config)
    result, rec = loop(sim_config, driver, clock(fake, overrun_ns=2_000_000), 1000)
    assert result.fault_tick == 321
    assert "Overrun: tick 321 started 2.5" in result.fault and "limit 2 ms" in result.fault
    assert driver.state == "open" and driver._current == 0.0  # zero current, amplifier off
    np.testing.assert_array_equal(rec["tick"], np.arange(322))
    last = rec[-1]
    assert last["flags"] & FAULT and last["current"] == 0.0
    assert last["lateness_ns"] >= 2_500_000
    assert not (rec["flags"][:-1] & FAULT).any()


def test_the_loop_records_late_ticks_and_the_gap_of_skipped_ones(sim_config):
    fake = FakeTime()
    fake.stalls[50] = 1_000_000  # 10 periods
    result, rec = loop(sim_config, sim(sim_config), clock(fake), 200)
    assert result.fault is None and result.ticks == 200
    assert rec["flags"][50] & LATE and rec["lateness_ns"][50] >= 1_000_000
    assert rec["tick"][51] == 61 and len(rec) == 190
    assert not (np.delete(rec["flags"], 50) & LATE).any()


class StallingPlant(SimDriver):
    """The sim plant whose first read from tick 100 on blocks for 5 ms, like a stalled bus."""

    stalled_at = None

    def read(self, t_ns):
        if self.stalled_at is None and t_ns >= 100 * self._period_ns:
            self.stalled_at = t_ns // self._period_ns
            time.sleep(0.005)
        return super().read(t_ns)


def test_on_the_real_clock_a_stall_skips_periods_instead_of_bursting(sim_config):
    from hapticd.realtime.setup import make_sleep_until
    driver = StallingPlant(sim_config.device, sim_config.driver.params, 10_000)
    driver.open()
    driver.enable()
    clk = RealtimeClock(10_000, sleep_until=make_sleep_until("clock_nanosleep"))
    result, rec = loop(sim_config, driver, clk, 400)
    s = driver.stalled_at
    after = rec["tick"][np.searchsorted(rec["tick"], s) + 1]
    assert after > s + 50  # 5 ms = 50 periods passed: they are skipped, not run in a burst
    assert not np.isin(np.arange(s + 1, s + 50), rec["tick"]).any()
    assert clk.missed >= 49 and result.ticks == 400
    # the plant followed the wall clock across the gap: it was read at the tick's deadline
    assert np.all(np.diff(rec["t_ns"]) == np.diff(rec["tick"]) * 100_000)


class FakeBoard:
    """A board-paced read on fake time: sample k is taken at ``s0 + k × P``; a read
    blocks until its sample (time jumps there) plus a fixed read latency, or returns at
    once if called after it; ``stalls[k] = ns`` delays the call of read k."""

    def __init__(self, s0=5_000_000, latency=7_000):
        self.t = 0
        self.s0, self.latency = s0, latency
        self.k = 0
        self.stalls = {}

    def now(self):
        return self.t

    def read(self, t_ns):
        self.t += 10_000 + self.stalls.get(self.k, 0)  # the tick's compute, a stall
        self.t = max(self.t, self.s0 + self.k * P + self.latency)  # blocks for the sample
        self.k += 1
        return 0


def test_the_board_clock_never_waits_and_measures_lateness_from_the_boards_samples():
    board = FakeBoard()
    board.stalls = {50: 350_000}  # the call of read 50 comes 350 µs late
    clock = BoardClock(1e9 / P, now=board.now)
    read = clock.pace(board.read)
    lateness, flags = [], []
    for k in clock.ticks(100):
        read(k * P)
        lateness.append(clock.lateness_ns)
        flags.append(clock.flags)
    assert board.k == 100 and clock.ticks_run == 100 and clock.missed == 0
    assert lateness[:50] == [0] * 50  # on the board's clock: the read latency is the floor
    # sample 50 read 260 µs after the board took it (the stall, less the 90 µs the read
    # would have waited anyway); the buffered ones after it back to back, one compute
    # time each, until caught up
    assert lateness[50] == 350_000 + 10_000 - P and flags[50] == LATE
    assert lateness[51] == lateness[50] + 10_000 - P
    assert lateness[55:] == [0] * 45 and clock.late == 2
    assert clock.max_lateness_ns == lateness[50]


class FakeUnbufferedBoard(FakeBoard):
    """As FakeBoard, but with no backlog (NI's hardware-timed single point): a read
    returns the next sample to come after its call; the samples it was late for are
    lost."""

    def read(self, t_ns):
        self.t += 10_000 + self.stalls.get(t_ns // P, 0)
        j = max(self.k, -(-(self.t - self.latency - self.s0) // P))  # the next to come
        self.t = self.s0 + j * P + self.latency
        self.k = j + 1
        return 0


@pytest.mark.parametrize("drops_late", [True, False])
def test_a_board_that_drops_late_samples_counts_them_as_missed_periods(drops_late):
    board = FakeUnbufferedBoard()
    board.stalls = {50: 350_000}  # tick 50's read comes 3.6 periods late: 3 samples lost
    clock = BoardClock(1e9 / P, now=board.now, drops_late=drops_late)
    read = clock.pace(board.read)
    ticks, lateness = [], []
    for k in clock.ticks(100):
        read(k * P)
        ticks.append(k)
        lateness.append(clock.lateness_ns)
    assert lateness[50] == 3 * P  # tick 50 read sample 53, three periods after its own
    if drops_late:  # the lost samples are missed periods: the ticks jump past them, and
        # every later tick's lateness is measured from its own sample again
        assert clock.missed == 3 and ticks[50:52] == [50, 54] and len(ticks) == 97
        assert lateness[51:] == [0] * 46 and clock.late == 1 and board.k == 100
    else:  # counted from the tick number, the rest of the run reads as 3 periods late
        assert clock.missed == 0 and lateness[51:] == [3 * P] * 49


def test_the_board_clocks_overrun_policy_ends_the_run_at_the_late_tick():
    config_rate = 1e9 / P
    board = FakeBoard()
    board.stalls = {30: 3_000_000}
    clock = BoardClock(config_rate, overrun_ns=2_000_000, now=board.now)
    config = load_config(None, ["loop.rate_hz=10000"])
    plant = SimDriver(config.device, SimDriver.Params(), config_rate)
    plant.open()
    plant.enable()
    plant.read = board.read  # the board's blocking read, the sim's write
    records = []
    result = run_loop(plant, WallHitController(config, True), Safety.for_config(config),
                      clock, BatchSink(10, [lambda r: records.append(r.copy())]), 100)
    assert result.cause.reason == "overrun" and result.fault_tick == 30
    assert result.fault.startswith("Overrun: tick 30 read its sample 2.9")
    recs = np.concatenate(records)
    assert recs["flags"][-1] & FAULT and recs["current"][-1] == 0.0 and len(recs) == 31


class FakeSlowBoard(FakeBoard):
    """As FakeBoard, its clock running at ``speed`` of the host's (a simulated board, a
    slow resonator), counting the samples waiting behind the one read (``backlog``)."""

    knows_backlog = True

    def __init__(self, speed, **kw):
        super().__init__(**kw)
        self.speed, self.backlog = speed, 0

    def read(self, t_ns):
        self.t += 10_000 + self.stalls.get(self.k, 0)
        took = self.s0 + round(self.k * P / self.speed)  # sample k, on the host's clock
        self.t = max(self.t, took + self.latency)
        self.backlog = int((self.t - self.s0) * self.speed // P) - self.k
        self.k += 1
        return 0


def test_lateness_in_the_boards_time_a_slow_board_is_no_overrun_a_late_host_is():
    board = FakeSlowBoard(0.3)  # the board's clock 0.3 × the host's
    host = BoardClock(1e9 / P, overrun_ns=2_000_000, now=board.now)
    read = host.pace(board.read)
    with pytest.raises(Overrun):  # on the host's clock: later and later, an overrun
        for k in host.ticks(100):
            read(k * P)
    assert host.ticks_run < 100
    board = FakeSlowBoard(0.3)
    board.stalls = {60: 10_000_000}  # the host stalls 10 ms: 3 ms, 30 samples, the board's
    clock = BoardClock(1e9 / P, overrun_ns=2_000_000, now=board.now, backlog_of=board)
    read = clock.pace(board.read)
    lateness = []
    with pytest.raises(Overrun, match="tick 60 read its sample 2.900 ms after") as late:
        for k in clock.ticks(100):
            read(k * P)
            lateness.append(clock.lateness_ns)
    assert lateness == [0] * 60 and late.value.tick == 60  # the slow board: never late
