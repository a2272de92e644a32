"""The way from a device to a tuned session, on the real firmware: ``hapticd bringup
hapkit`` against hapticd_board on simavr (firmware/sim/paddle_sim, its scripted hand
moving the handle in step 1), ``hapticd tune`` on the model it wrote, and ``hapticd run
hapkit`` with the tuned overlay, all with the ``hapkit`` config's own safety limits.

The board runs at most at ``SPEED`` of real time (tests/serial_board.py), board-paced:
the loop's lateness is measured in the board's time, so a board slower than the host's
clock is no overrun, and a host late to the board's own clock still is one.
"""


import numpy as np
import pytest

from hapticd.config import bundled_config, load_config
from hapticd.drivers import serial_wire as wire
from hapticd.drivers.serial import SerialDriver
from hapticd.logs.reader import read_log
from hapticd.realtime.clock import Overrun
from hapticd.realtime.runtime import driver_clock

from serial_board import Board, stall

PADDLE = dict(mass=0.1, damping=0.5)  # the paper's plant behind the Hapkit's ratios
WATCHDOG = 0.05  # s of the board's time: room for this host's stalls
STATE_BYTES = wire.frame_bytes(wire.STATE_LEN)


def board_overrides(port) -> list[str]:
    """The ``hapkit`` config on the simulated board, board-paced, with room for this
    shared host's stalls; its safety limits are the Hapkit's, untouched."""
    return [f"driver.port={port}", "driver.pacing=board", f"driver.watchdog={WATCHDOG}",
            "driver.max_missed=1000", "driver.open_timeout=10"]


def sets(overrides) -> list[str]:
    return sum((["--set", o] for o in overrides), [])


def start(built, tmp_path, **more) -> Board:
    elf, harness = built
    return Board(harness, elf, tmp_path / "ttyHAPKIT", **PADDLE, **more)


def test_bringup_tune_and_run_on_the_simulated_hapkit_with_its_own_limits(built, tmp_path,
                                                                          cli):
    board = start(built, tmp_path, hand=0.015)  # 15 mm towards the wall and back
    try:
        over = sets(board_overrides(board.port))
        model = tmp_path / "hapkit-model.yaml"
        p = cli("bringup", "hapkit", *over, "--encoder-time", "3", "--chirp-time", "6",
                "--out", str(tmp_path / "logs"), "-o", str(model), cwd=tmp_path)
        assert p.returncode == 0, p.stdout + p.stderr
        for text in ("encoder: ok", "towards the wall is +", "signs: ok",
                     "current and encoder agree", "identify: ok", "result: ok"):
            assert text in p.stdout, p.stdout
        assert board.events("hand") and board.events("hand")[-1][1].startswith("off")
        # the model: the simulated paddle as the board moved it
        fit = load_config(model)
        assert fit.driver.kind == "sim"
        assert fit.driver.params.mass == pytest.approx(PADDLE["mass"], rel=0.1)
        assert fit.driver.params.damping == pytest.approx(PADDLE["damping"], rel=0.25)
        assert fit.safety == load_config(bundled_config("hapkit")).safety
        # the device left safe: zero current last, the driver open (amplifier disabled),
        # and the board's motor stopped by the host's command, not by its watchdog
        (log_path,) = (tmp_path / "logs").glob("*-bringup.mcap")
        log = read_log(log_path)
        assert float(np.asarray(log["current"])[-1]) == 0.0
        summary = log.metadata["hapticd.summary"]
        assert summary["fault"] == "" and summary["driver_state"] == "open"
        pwm = board.events("pwm")
        assert pwm[-1][1].startswith("off")
        assert float(pwm[-1][1].split("rx_ago=")[1]) < WATCHDOG
        # the chirp stayed within the Hapkit's limits: no safety fault, and the handle's
        # speed (as the safety layer measures it) within the 1 m/s limit
        span = [int(v) for v in log.metadata["hapticd.bringup"]["identify_span"].split(":")]
        counts = np.asarray(log["counts"])[span[0]:span[1]]
        speed = np.abs(np.diff(counts)) / fit.device.counts_per_m * fit.loop.rate_hz
        assert speed.max() < fit.safety.velocity_limit

        tuned = tmp_path / "tuned"
        t = cli("tune", str(model), "--max-rms-error", "0.05", "--kinds", "levant",
                "--alphas", "30,200", "--ratios", "1.6", "--dvs", "0.1", "--variants",
                "paper", "--coarse", "4,3",
                "--refine", "0", "--top", "1", "--stiffness", "200:2000:4",
                "--damping", "0:2:3", "--duration", "0.5", "--hit-duration", "1",
                "--workers", "1", "--no-figure", "--out", str(tuned), cwd=tmp_path)
        assert t.returncode == 0, t.stdout + t.stderr
        assert "winner:" in t.stdout and (tuned / "tuned.yaml").is_file()

        r = cli("run", "hapkit", *over, "--set", str(tuned / "tuned.yaml"), "--out",
                str(tmp_path / "runs"), cwd=tmp_path)
        assert r.returncode == 0, r.stdout + r.stderr
        for path in (tmp_path / "runs").glob("hapkit-*.mcap"):
            assert read_log(path).metadata["hapticd.summary"]["fault"] == ""
    finally:
        board.stop()


def test_with_nobody_at_the_handle_step_one_says_no_motion_and_stops(built, tmp_path, cli):
    board = start(built, tmp_path)  # no hand
    try:
        p = cli("bringup", "hapkit", *sets(board_overrides(board.port)), "--encoder-time",
                "1", "--out", str(tmp_path / "logs"), cwd=tmp_path)
        assert p.returncode == 1
        assert "no motion: the encoder read one value throughout" in p.stdout
        assert "stopped at step encoder" in p.stderr and "\nsigns: " not in p.stdout
        assert board.events("pwm") == []  # not one pulse
    finally:
        board.stop()


def test_a_host_late_to_the_boards_clock_is_an_overrun_a_slow_board_is_not(built, tmp_path):
    board = start(built, tmp_path)
    try:
        # the overrun limit 200 ms of the board's time: on the host's clock a board at
        # half speed or less would pass it within 400 ticks
        c = load_config(bundled_config("hapkit"), board_overrides(board.port) + [
            "driver.watchdog=1.0", "realtime.overrun_lateness_ms=200",
            "realtime.overrun_late_ticks=0"])
        d = SerialDriver(c.device, c.driver.params, c.loop.rate_hz)
        clock = driver_clock(c, d)  # as bringup and run --realtime make it
        assert clock.backlog_of is d
        read = clock.pace(d.read)
        ran = 0
        with d:
            d.open()
            d.enable()
            with pytest.raises(Overrun, match="after the board took it") as late:
                for k in clock.ticks(2000):
                    read(k * clock.period_ns)
                    d.write(0.0)
                    ran += 1
                    if k == 500:  # the host stalls while 250 of the board's STATEs
                        stall(d.port.fileno(), 250 * STATE_BYTES)  # pile up (250 ms)
        assert ran == 501 and late.value.tick == 501
        assert late.value.lateness_ns >= 240 * clock.period_ns
    finally:
        board.stop()


def test_a_realtime_run_follows_a_board_slower_than_real_time(built, tmp_path, cli):
    # the wall hits paced by the board at half of real time or less: no overrun (on the
    # host's clock, its 50 ms limit was past by about tick 50)
    board = start(built, tmp_path)
    try:
        p = cli("run", "hapkit", "--realtime", *sets(board_overrides(board.port)), "--out",
                str(tmp_path / "runs"), cwd=tmp_path)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "Overrun" not in p.stdout
        assert "board: the driver's read waits for each sample" in p.stdout
        for path in (tmp_path / "runs").glob("hapkit-*.mcap"):
            log = read_log(path)
            assert log.metadata["hapticd.summary"]["fault"] == ""
            assert len(log["tick"]) == 1000
    finally:
        board.stop()
