"""The Quanser HIL driver against a faithful fake of the HIL API (tests/fake_hil)."""

import sys
from array import array
from pathlib import Path

import numpy as np
import pytest

from hapticd.drivers.base import Device, DriverError, DriverFault, DriverUnavailable
from hapticd.drivers.sim import SimDriver
from hapticd.config import ConfigError, bundled_config, config_from_dict, load_config
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.control.safety import Safety

FAKE = Path(__file__).parent / "fake_hil"


@pytest.fixture
def hil(monkeypatch):
    """The fake ``quanser`` package on sys.path; its board registry, empty."""
    monkeypatch.syspath_prepend(str(FAKE))
    for name in list(sys.modules):
        if name == "quanser" or name.startswith("quanser."):
            monkeypatch.delitem(sys.modules, name)
    import quanser.hardware.hil as fake
    fake.BOARDS.clear()
    yield fake
    fake.BOARDS.clear()


class HilPlant:
    """The sim plant wired to a fake board: amplifier A/V on the analog output, the
    handle's encoder on the encoder input (the paper's wiring)."""

    def __init__(self, amp_gain, device, rate_hz, enc=0, ao=0):
        self.sim = SimDriver(device, SimDriver.Params(), rate_hz)
        self.sim.open()
        self.sim.enable()  # an analog current amplifier is always on; 0 V is 0 A
        self.gain, self.enc, self.ao = amp_gain, enc, ao
        self.t_ns, self.last = 0, 0

    def sample(self, t):
        t_ns = round(t * 1e9)
        if t_ns > self.t_ns:
            self.last = self.sim.read(t_ns)
            self.t_ns = t_ns
        return {self.enc: self.last}

    def output(self, channel, volts, t):
        if channel == self.ao:
            self.sample(t)
            self.sim.write(volts * self.gain)


def params(**kw):
    from hapticd.drivers.quanser import QuanserDriver
    return QuanserDriver.Params(**kw)


def make(hil, rate=10_000.0, device=None, **kw):
    from hapticd.drivers.quanser import QuanserDriver
    board = hil.BOARDS.get((kw.get("board", "q4"), kw.get("identifier", "0"))) or \
        hil.install_board(kw.get("board", "q4"), kw.get("identifier", "0"))
    kw.setdefault("amp_gain", 0.5)
    device = device or Device(counts_per_m=1e6, force_per_amp=1.0, current_limit=4.0)
    return QuanserDriver(device, params(**kw), rate), board


def test_missing_library_says_it_ships_with_the_sdk_and_how_to_install(monkeypatch):
    from hapticd.drivers.quanser import QuanserDriver
    monkeypatch.setitem(sys.modules, "quanser", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "quanser.hardware", raising=False)
    drv = QuanserDriver(Device(), params(amp_gain=2.0), 1000.0)
    with pytest.raises(DriverUnavailable) as err:
        drv.open()
    text = str(err.value)
    assert text.startswith("quanser driver: Quanser's HIL API")
    for needed in ("not on PyPI", "Quanser SDK", "quanser_sdk_win64", "apt-get install "
                   "quanser-sdk", "python -m pip install", "quanser_api-", "QUARC"):
        assert needed in text
    assert drv.state == "closed"


def test_missing_library_through_the_cli_is_an_error_not_a_traceback(cli, tmp_path):
    # The test environment has no Quanser SDK: the real import fails.
    r = cli("run", str(bundled_config("quanser-q4")), "--pc", "off", "--duration", "0.01",
            "--out", str(tmp_path))
    assert r.returncode == 1, r.stderr
    assert "hapticd: error: quanser driver: Quanser's HIL API" in r.stderr
    assert "Traceback" not in r.stderr


def test_open_sets_4x_quadrature_zeroes_the_encoder_writes_0_V_and_arms_expiry(hil):
    drv, board = make(hil, encoder_channel=2, analog_channel=3)
    board.counts[2] = 12345
    board.analog[3] = 5.0
    drv.open()
    assert board.quadrature[2] == 4
    assert board.counts[2] == 0
    assert board.analog[3] == 0.0 and board.writes[-1][1:] == (3, 0.0)
    assert board.expiration == {3: 0.0}
    assert not board.watchdog_started  # only when the loop starts
    (task,) = board.tasks
    assert task.channels == [2] and not task.running
    drv.enable()
    assert board.watchdog_started and board.watchdog_timeout == 0.01
    assert task.running and task.frequency == 10_000.0 and task.clock == 0
    drv.close()
    assert board.opened == 0 and board.tasks == []


def test_scaling_volts_from_amperes_clipped_and_signs(hil):
    drv, board = make(hil, amp_gain=0.5, voltage_limit=3.0, output_sign=-1,
                      encoder_sign=-1, pacing="host",
                      device=Device(current_limit=1.0))
    drv.open()
    drv.enable()
    drv.write(0.75)
    assert board.analog[0] == pytest.approx(-1.5)  # 0.75 A / 0.5 A/V, flipped
    drv.write(-5.0)
    assert board.analog[0] == 3.0  # clipped at the voltage limit
    board.counts[0] = 250
    assert drv.read(0) == -250
    drv.close()


def test_a_current_limit_the_voltage_range_cannot_reach_is_refused(hil):
    drv, _ = make(hil, amp_gain=0.5, voltage_limit=10.0, device=Device(current_limit=8.0))
    with pytest.raises(DriverError, match="current_limit 8 A needs 16 V at driver.amp_gain "
                                          "0.5 A/V, above driver.voltage_limit 10 V"):
        drv.open()


def test_a_missing_board_is_named(hil):
    from hapticd.drivers.quanser import QuanserDriver
    drv = QuanserDriver(Device(current_limit=1.0), params(board="q8", identifier="1"), 1e3)
    with pytest.raises(DriverUnavailable, match="q8 board '1': cannot open the board: The "
                                                "specified board could not be found"):
        drv.open()


def test_board_pacing_reads_one_sample_per_tick_and_reloads_the_watchdog(hil):
    drv, board = make(hil, rate=10_000.0)
    drv.open()
    drv.enable()
    for k in range(250):
        drv.read(k * 100_000)
        drv.write(0.1)
    assert board.reloads == 250
    assert board.time == pytest.approx(249 * 1e-4)  # sample k at k/10 kHz
    assert not board.watchdog_expired
    drv.close()
    assert board.analog[0] == 0.0 and not board.watchdog_started


def test_a_stopped_encoder_task_is_a_fault_not_a_stale_sample(hil):
    drv, board = make(hil)
    drv.open()
    drv.enable()
    drv.read(0)
    board.tasks[0].running = False  # e.g. stopped from elsewhere
    with pytest.raises(DriverFault, match="encoder reader task returned no sample"):
        drv.read(1)
    drv.close()


def test_host_pacing_uses_immediate_reads_and_no_task(hil):
    drv, board = make(hil, pacing="host")
    assert drv.paces_loop is False
    drv.open()
    drv.enable()
    assert board.tasks == []
    board.counts[0] = 7
    assert drv.read(0) == 7 and board.reloads == 1
    drv.close()


def test_a_stall_lets_the_board_watchdog_drop_the_output_and_the_driver_faults(hil):
    drv, board = make(hil, pacing="host", watchdog=0.01)
    drv.open()
    drv.enable()
    drv.read(0)
    drv.write(1.0)
    assert board.analog[0] == 2.0
    board.advance(0.02)  # the process stalls for 20 ms
    assert board.watchdog_expired and board.analog[0] == 0.0  # the board's own doing
    with pytest.raises(DriverFault, match="watchdog had expired .* put 0 V on the output"):
        drv.read(1)
    drv.safe()  # writing fails on an expired watchdog: logged, not raised
    assert board.analog[0] == 0.0
    drv.close()


def run(driver, config, n):
    records = []
    sink = BatchSink(500, [lambda r: records.append(r.copy())])
    with driver:
        driver.open()
        driver.enable()
        result = run_loop(driver, WallHitController(config, True), Safety.for_config(config),
                          VirtualClock(config.loop.rate_hz), sink, n)
    return result, np.concatenate(records)


def quanser_config(**driver):
    return config_from_dict({"device": {"current_limit": 20.0},
                             "driver": {"kind": "quanser", "amp_gain": 2.0, **driver}})


def test_zero_volts_on_stop(hil):
    config = quanser_config()
    drv, board = make(hil, device=config.device, amp_gain=2.0)
    board.plant = HilPlant(2.0, config.device, config.loop.rate_hz)
    result, _ = run(drv, config, 300)
    assert result.fault is None
    assert any(v != 0.0 for _, _, v in board.writes)
    assert board.writes[-1][2] == 0.0 and board.analog[0] == 0.0
    assert not board.watchdog_started and board.tasks == []


def test_zero_volts_on_a_board_fault_mid_run(hil):
    config = quanser_config()
    drv, board = make(hil, device=config.device, amp_gain=2.0)
    board.plant = HilPlant(2.0, config.device, config.loop.rate_hz)

    class FailAt:
        def __init__(self, plant, t):
            self.plant, self.t = plant, t

        def sample(self, t):
            if t >= self.t:
                board.fail["task_read_encoder"] = hil.QERR_BUFFER_OVERFLOW
            return self.plant.sample(t)

        def output(self, *a):
            self.plant.output(*a)

    board.plant = FailAt(board.plant, 0.02)
    result, records = run(drv, config, 1000)
    assert result.fault.startswith("DriverFault: quanser driver, q4 board '0': encoder "
                                   "read failed: For a read operation, the buffer has "
                                   "overflowed")
    assert result.fault.endswith("(HIL error -111)")  # -QERR_BUFFER_OVERFLOW
    first = next(k for k in range(1000) if k * (1.0 / 10_000.0) >= 0.02)
    assert result.fault_tick == first + 1  # the read after the sample that broke it
    assert board.analog[0] == 0.0 and board.writes[-1][2] == 0.0
    assert records["current"][-1] == 0.0  # the faulted tick is logged with zero current


def test_wall_hit_through_the_board_is_the_sim_drivers(hil):
    """Board-paced, with the sim plant behind the fake board, the run is the sim driver's
    run: same sample times, same held current (2 A/V: the volts round-trip exactly)."""
    config = quanser_config()
    drv, board = make(hil, device=config.device, amp_gain=2.0)
    board.plant = HilPlant(2.0, config.device, config.loop.rate_hz)
    q_result, q = run(drv, config, 3000)
    s_result, s = run(SimDriver(config.device, SimDriver.Params(), config.loop.rate_hz),
                      config, 3000)
    assert q_result.fault is None and s_result.fault is None
    np.testing.assert_array_equal(q["counts"], s["counts"])
    np.testing.assert_array_equal(q["current"], s["current"])
    assert board.reloads == 3000


def test_q8_usb_rates_are_checked_against_its_clock():
    with pytest.raises(ConfigError) as err:
        config_from_dict({"driver": {"kind": "quanser", "board": "q8_usb"},
                          "loop": {"rate_hz": 10000}})
    assert ("loop.rate_hz: 10000 Hz is above what a q8_usb supports: its hardware clock "
            "makes timebases up to 1000 Hz with the normal update rate; "
            "driver.card_options: \"update_rate=fast;\" raises it to 8000 Hz") in str(err.value)
    fast = {"kind": "quanser", "board": "q8_usb", "card_options": "update_rate=fast;"}
    config_from_dict({"driver": fast, "loop": {"rate_hz": 8000}})
    with pytest.raises(ConfigError, match="up to 8000 Hz with card option update_rate=fast"):
        config_from_dict({"driver": fast, "loop": {"rate_hz": 10000}})
    config_from_dict({"driver": {"kind": "quanser", "board": "q4"},
                      "loop": {"rate_hz": 10000}})


def test_a_watchdog_shorter_than_two_periods_is_refused():
    with pytest.raises(ConfigError, match="driver.watchdog = 0.0001 s\\) must last at least "
                                          "two loop periods \\(0.0002 s at 10000 Hz\\)"):
        config_from_dict({"driver": {"kind": "quanser", "watchdog": 0.0001},
                          "loop": {"rate_hz": 10000}})


def test_the_fake_board_refuses_a_too_fast_task_as_the_board_would(hil):
    from quanser.hardware import HIL, HILError
    hil.install_board("q8_usb")
    card = HIL("q8_usb", "0")
    task = card.task_create_encoder_reader(10, array("I", [0]), 1)
    with pytest.raises(HILError) as err:
        card.task_start(task, 0, 2000.0, 100)
    assert "too high" in err.value.get_error_message()
    card.set_card_specific_options("update_rate=fast;", 50)
    card.task_start(task, 0, 2000.0, 100)
    card.close()


def test_the_fake_takes_buffers_as_cffi_does(hil):
    """The wrapper hands buffers to ``ffi.from_buffer``: a list is a TypeError, a wrong
    dtype is read as raw bytes (misread, not refused), and where C would overrun or write
    into a read-only buffer the fake raises BufferError (undefined on the real board)."""
    from quanser.hardware import HIL
    board = hil.install_board("q4")
    board.counts[0] = 7
    card = HIL("q4", "0")
    with pytest.raises(TypeError, match="from_buffer"):
        card.read_encoder([0], 1, array("i", [0]))
    with pytest.raises(TypeError):
        card.read_encoder(array("I", [0]), 1, [0])
    misread = array("d", [0.0])  # 8 bytes: the board writes the first 4 as an int32
    card.read_encoder(array("I", [0]), 1, misread)
    assert misread[0] != 0.0 and misread.tobytes()[:4] == (7).to_bytes(4, "little")
    with pytest.raises(BufferError, match="undefined"):
        card.read_encoder(array("I", [0]), 1, array("h", [0]))  # 2 bytes for 4
    with pytest.raises(BufferError, match="read-only"):
        card.read_encoder(array("I", [0]), 1, b"\0\0\0\0")
    card.read_encoder(np.array([0], np.uint32), 1, np.zeros(1, np.int32))  # the SDK's own
    card.close()


def test_the_fake_raises_the_sdks_error_codes(hil):
    from quanser.hardware import HIL, HILError
    with pytest.raises(HILError) as err:
        HIL("q8", "3")
    assert err.value.error_code == -108  # -QERR_BOARD_NOT_FOUND
    assert hil.QERR_BUFFER_OVERFLOW == 111 and hil.QERR_INVALID_CARD_HANDLE == 88


def test_q8_series_boards_get_tristate_digital_expiry_or_keep_their_voltage(hil, monkeypatch):
    """Quanser: a Q8-series card puts 0 V on its analog outputs at expiry only if its
    digital outputs are set to go tristate too; without them, nothing is reconfigured."""
    from hapticd.drivers.quanser import QuanserDriver
    drv, board = make(hil, board="q8", pacing="host")
    drv.open()
    assert board.digital_expiration == {line: 2 for line in range(32)}  # TRISTATE
    drv.close()
    other, qpid = make(hil, board="qpid_e", pacing="host")
    other.open()
    assert qpid.digital_expiration == {}  # not a Q8-series board: not needed
    other.close()
    # the analog-only set-up hapticd had: the amplifier keeps its last command
    monkeypatch.setattr(QuanserDriver, "_set_digital_expiry", lambda self, card, hw: None)
    hil.BOARDS.clear()
    drv, board = make(hil, board="q8", pacing="host", watchdog=0.01)
    drv.open()
    drv.enable()
    drv.read(0)
    drv.write(1.0)
    board.advance(0.05)
    assert board.watchdog_expired and board.analog[0] == 2.0
    drv.close()


def test_safe_after_an_expiry_clears_it_zeroes_and_stops_all_so_enable_works_again(
        hil, caplog):
    drv, board = make(hil, pacing="board", watchdog=0.002)
    drv.open()
    drv.enable()
    (task,) = board.tasks
    drv.read(0)
    drv.write(1.0)
    board.advance(0.005)  # stalled: the watchdog expires, the card locks its outputs
    with pytest.raises(DriverFault, match="watchdog had expired"):
        drv.read(1)
    drv.safe()
    assert not board.watchdog_expired  # cleared, so that 0 V could be written
    assert board.writes[-1][1:] == (0, 0.0) and board.analog[0] == 0.0
    assert not board.watchdog_started and not task.running
    assert "failed" not in caplog.text
    drv.enable()  # no task_start on a task that was never stopped
    assert task.running and board.watchdog_started
    drv.read(2)
    drv.close()
    assert board.tasks == [] and not board.watchdog_started


def test_the_bundled_config_is_the_papers_hardware():
    config = load_config(bundled_config("quanser-q4"))
    assert config.driver.kind == "quanser" and config.driver.params.board == "q4"
    assert config.loop.rate_hz == 10000
    assert (config.estimator.alpha, config.estimator.lam) == (13000.0, 50.0)
    assert config.device.counts_per_m == 1e6
    assert config.device.current_limit * config.device.force_per_amp == 4.0


def test_a_realtime_run_with_board_pacing_is_paced_by_the_board_alone(cli, tmp_path):
    """`run --realtime` with `pacing: board` against a fake board whose clock is real
    (CLOCK_MONOTONIC) and whose task read really blocks until each sample: the loop never
    sleeps to host deadlines (each read is called right after the tick before it and
    waits for the board), and each tick's lateness is the time from the board's sample to
    the read's return, exactly as the board saw it; a stall is caught up from the task's
    buffer, tick by tick, with no period missed."""
    import json
    import os

    from hapticd.control.record import LATE
    from hapticd.logs.reader import read_log

    rate, n, stall_tick, stall = 1000, 600, 300, 0.005
    trace = tmp_path / "trace.json"
    env = {"PYTHONPATH": os.pathsep.join(p for p in (str(FAKE), os.environ.get("PYTHONPATH"))
                                         if p),
           "HAPTICD_FAKE_HIL": json.dumps([{"board": "q4", "identifier": "0", "realtime": True,
                                            "stalls": {str(stall_tick): stall},
                                            "trace_path": str(trace)}])}
    p = cli("run", str(bundled_config("quanser-q4")), "--realtime", "--pc", "on",
            "--duration", str(n / rate), "--out", str(tmp_path / "logs"),
            "--set", f"loop.rate_hz={rate}", "--set", "realtime.overrun_lateness_ms=0",
            "--set", "realtime.overrun_late_ticks=0",
            # above other real-time tests that may share this CPU at the default priority
            "--set", "realtime.priority=80", env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    (path,) = (tmp_path / "logs").glob("*.mcap")
    log = read_log(path)
    assert log.metadata["hapticd.realtime"]["wait"].startswith("board")
    timing = log.metadata["hapticd.realtime.timing"]
    assert timing["missed_periods"] == "0" and timing["ticks_run"] == str(n)
    np.testing.assert_array_equal(log["tick"], np.arange(n))  # every tick, none skipped

    reads = np.array(json.loads(trace.read_text()), dtype=np.int64)  # k, sample, call, return
    assert len(reads) == n and np.array_equal(reads[:, 0], np.arange(n))
    period = 1_000_000
    # No host deadline sleep: the next read is called as soon as the tick before it is done
    # (its compute time), and it is the board's read that waits for the rest of the period.
    gap = reads[1:, 2] - reads[:-1, 3]
    blocked = reads[:, 3] - reads[:, 2]
    assert np.median(gap) < 0.25 * period, np.median(gap)
    assert np.median(blocked) > 0.5 * period, np.median(blocked)
    # Lateness against the board's samples: the board's sample-to-return time, less the
    # smallest seen so far (the read's own latency), as the loop logged it.
    on_board = reads[:, 3] - reads[:, 1]
    expected = on_board - np.minimum.accumulate(on_board)
    # (the loop reads its clock just after the fake stamps the return: a VM stall there,
    # now and then, puts one tick off by the stall, not the measure)
    off = np.abs(log["lateness_ns"] - expected)
    assert np.median(off) < 50_000 and np.mean(off >= 200_000) <= 0.01, np.sort(off)[-5:]
    late = log["lateness_ns"][stall_tick]
    assert late > stall * 1e9 - 1.5 * period and log["flags"][stall_tick] & LATE
    # the ticks after the stall read the buffered samples back to back: each one period
    # less late, until the loop is back on the board's clock
    after = log["lateness_ns"][stall_tick:stall_tick + 3]
    assert np.all(np.diff(after) < -0.8 * period), after
