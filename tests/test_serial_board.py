"""The serial driver against the real firmware: hapticd_board built with the Arduino AVR
core, run on simavr in firmware/sim/paddle_sim (a simulated paddle, the UART on a pty
that ``hapticd run`` opens as it would /dev/ttyACM0).

This shared host cannot hold simavr at real time, so the board runs at most at
``SPEED`` of it (tests/serial_board.py) and the driver is board-paced
(``driver.pacing: board``): the board's clock sets the ticks, 1 kHz in its own time, and
the loop follows it at whatever pace simavr keeps. One test runs the host-paced mode,
slowly enough for any pace.
"""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hapticd.config import bundled_config, load_config
from hapticd.control.metrics import wall_hit_metrics
from hapticd.drivers.base import DriverError, DriverFault
from hapticd.drivers.serial import SerialDriver
from hapticd.drivers.serial_wire import STATE_LEN, frame_bytes
from hapticd.logs.reader import read_log
from hapticd.plan import config_settle_position
from hapticd.runs.offline import run_wall_hit

from conftest import HAPTICD
from serial_board import SPEED, Board, build, stall

RATE = 1000.0  # Hz in the board's time
WATCHDOG = 0.05  # s of the board's time: room for this host's stalls


def overrides(port) -> list[str]:
    """The Hapkit config on the simulated board (the paper's plant, M = 0.1 kg,
    B = 0.5 N·s/m), board-paced, a second's room for this shared host's stalls, and
    safety limits wide enough for a lively wall hit."""
    return [f"driver.port={port}", "driver.pacing=board", f"driver.watchdog={WATCHDOG}",
            "driver.max_missed=1000", "driver.open_timeout=10", "safety.workspace_min=-1",
            "safety.workspace_max=1", "safety.velocity_limit=20", "safety.max_jump=0.05"]


@pytest.fixture
def board(built, tmp_path):
    elf, harness = built
    b = Board(harness, elf, tmp_path / "ttyHAPKIT", mass=0.1, damping=0.5, garbage=12)
    yield b
    b.stop()


def config(board, *more):
    return load_config(bundled_config("hapkit"), overrides(board.port) + list(more))


def pwm_events(board):
    return [(t, rest.split()[0]) for t, rest in board.events("pwm")]


def driver(board, *more) -> SerialDriver:
    c = config(board, *more)
    return SerialDriver(c.device, c.driver.params, c.loop.rate_hz)


def spin(d: SerialDriver, ticks: int, current: float, start: int = 0) -> int:
    period = round(1e9 / d.rate_hz)
    for k in range(start, start + ticks):
        d.read(k * period)
        d.write(current)
    return start + ticks


def test_the_handshake_reports_the_board_and_holds_pwm_0_until_enabled(board):
    d = driver(board)
    d.open()
    try:
        i = d.ident
        assert (i.version, i.accepted, i.board, i.sensor_name) == \
            (1, True, "hapkit3-mr", "MR sensor, flip counting")
        assert (i.counts_per_rev, i.pwm_max, i.baud) == (1928, 255, 1_000_000)
        assert i.watchdog_s == pytest.approx(WATCHDOG)
        assert board.events("pwm") == []  # open: the motor never ran
    finally:
        d.close()


def test_a_board_of_another_build_is_refused_and_never_enabled(board):
    d = driver(board, "driver.counts_per_rev=16384")
    with pytest.raises(DriverError, match="reports 1928 counts per revolution"):
        d.open()
    assert d.state == "closed" and board.events("pwm") == []


def test_wall_hits_pc_off_and_on_through_the_board_as_any_run(board, tmp_path, cli):
    p = cli("run", "hapkit", *sum((["--set", o] for o in overrides(board.port)), []),
            "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"driver serial, {RATE:g} Hz" in p.stdout
    logs = sorted(tmp_path.glob("hapkit-*.mcap"))
    assert len(logs) == 2
    c = config(board)
    n = round(c.protocol.duration * RATE)
    sim = load_config(overrides=[
        f"loop.rate_hz={RATE:g}", f"device.counts_per_m={c.device.counts_per_m}",
        f"device.force_per_amp={c.device.force_per_amp}",
        f"device.current_limit={c.device.current_limit}",
        f"protocol.force={c.protocol.force}",
        f"protocol.start_distance={c.protocol.start_distance}",
        f"wall.stiffness={c.wall.stiffness}", f"wall.damping={c.wall.damping}",
        f"estimator.alpha={c.estimator.alpha}", f"estimator.lambda={c.estimator.lam}"])
    for path in logs:
        log = read_log(path)
        np.testing.assert_array_equal(log["tick"], np.arange(n))
        assert log.run["driver"] == "serial"
        m = wall_hit_metrics(log.signals, c.period, config_settle_position(c),
                             c.protocol.settle_band)
        assert m.first_contact is not None
        if log.run["pc"] == "off":
            # the first run starts at rest, as the sim driver's: the same paddle meets
            # the wall when the sim driver's does, the board's tick of delay aside (the
            # second run starts where the first left the handle, still moving)
            ref = run_wall_hit(sim, False, tmp_path / "sim").metrics
            assert abs(m.first_contact - ref.first_contact) <= 1.5 / RATE


def test_the_board_watchdog_stops_the_motor_when_the_host_goes_quiet(board):
    d = driver(board)
    d.open()
    d.enable()
    try:
        k = spin(d, 50, 0.5)
        board.wait_for("pwm", 1)
        # the host sends nothing from now on: the board's watchdog stops the motor
        t_off, rest = board.wait_for("pwm", 2, timeout=30)[1]
        assert rest.startswith("off")
        rx_ago = float(rest.split("rx_ago=")[1])
        # PWM 0 within the watchdog time and two ticks of its 250 µs clock after the
        # board took the last command (protocol.h); from that command's last byte on
        # the line, add the firmware's loop (up to a STATE frame sent, 0.2 ms) and one
        # 50 µs paddle step
        assert WATCHDOG <= rx_ago <= WATCHDOG + 2 * 250e-6 + 200e-6 + 50e-6
        # the samples it sent meanwhile, then the one that says why it stopped
        with pytest.raises(DriverFault, match="the board's watchdog tripped"):
            for _ in range(round(WATCHDOG * RATE) + 100):
                d.read(k * round(1e9 / RATE))
                k += 1
    finally:
        d.close()
    assert pwm_events(board)[-1][1] == "off"


def test_host_pacing_answers_the_newest_command_with_one_state(board):
    """The default pacing: the host's clock sets each tick, the board answers the newest
    CMD it has read (at 50 Hz, which any pace of simavr here keeps)."""
    d = driver(board, "driver.pacing=host", "loop.rate_hz=50", "driver.max_missed=25",
               "driver.watchdog=0.5")  # room for this host's stalls
    d.open()
    d.enable()
    try:
        spin(d, 50, 0.05)
        # the board answers the newest command it has drained (commands that queued
        # while a loaded host stalled simavr share one STATE): the last one is acked,
        # never a STATE unasked (51 commands: enable()'s exchange and 50 ticks), none
        # lost or garbled; how many ticks went without a fresh STATE is this host's load
        assert d._wait_for(lambda: d._dec.ack == d._enc.seq, 2.0)
        assert 25 < d._dec.states <= 51
        assert (d._dec.seq_gaps, d._dec.errors) == (0, 0)
    finally:
        d.close()
    assert pwm_events(board)[-1][1] == "off"


def test_the_commands_a_late_host_sends_in_a_burst_hold_no_sample_back(board):
    """Board pacing after a host stall: the host reads the STATEs that piled up one a
    tick and answers each at once, a burst of commands on the line; the board still
    samples on each of its periods (the positions a smooth push gives, no sample held
    back by the stream of bytes and sent periods late, a velocity spike to the host)."""
    d = driver(board)
    d.open()
    d.enable()
    period = round(1e9 / d.rate_hz)
    counts = []
    try:
        for k in range(120):
            counts.append(d.read(k * period))
            d.write(0.2)  # 0.7 N on 0.1 kg: smoothly faster, ~25 counts a tick by tick 60
            if k == 60:  # 25 of the board's periods (its watchdog: 50)
                stall(d.port.fileno(), 25 * frame_bytes(STATE_LEN))
    finally:
        d.close()
    steps = np.diff(counts)[55:]
    assert steps.min() > 10  # still pushed the same way
    # a sample held back a few periods reads as a step of several ticks' travel (the old
    # firmware: 87-92 counts among steps of 29-34, ~3x the median), then steps of a
    # fraction of one; the MR sensor's counts and the ADC's conversion time only jitter
    # each step by some counts (up to 12 of ~35 seen on a loaded VM)
    assert steps.max() <= 2.0 * np.median(steps), steps


def test_a_little_garbage_on_the_line_is_counted_and_the_loop_goes_on(board):
    d = driver(board)
    d.open()
    d.enable()
    try:
        k = spin(d, 30, 0.1)
        board.garbage()  # 12 bytes each way, two of them delimiters
        board.wait_for("garbage")
        k = spin(d, 60, 0.1, k)
        assert d._dec.errors >= 1  # the host dropped the garbage frames
        assert d._dec.bad_frames >= 1  # and the board its own
        assert d.stats["missed"] < 20
    finally:
        d.close()
    assert pwm_events(board)[-1][1] == "off"


def start_run(board, tmp_path, *more) -> subprocess.Popen:
    exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
    args = exe + ["run", "hapkit", "--pc", "off", "--duration", "30", "--out",
                  str(tmp_path)]
    for o in overrides(board.port) + list(more):
        args += ["--set", o]
    return subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def fault_of_run(board, tmp_path, inject, *more) -> tuple[str, float]:
    """Start a long wall hit, inject once the motor runs; (its stdout, when in board
    time the injection came). The run must end in a fault, exit status 1."""
    run = start_run(board, tmp_path, *more)
    try:
        board.wait_for("pwm", 1, timeout=30)
        time.sleep(0.5)
        inject()
        out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGKILL)
            run.wait()
    assert run.returncode == 1, out + err
    (path,) = tmp_path.glob("hapkit-*.mcap")
    events = [e for e in read_log(path).events if e["kind"] == "fault"]
    assert len(events) == 1 and "DriverFault" in events[0]["message"]
    return out, events[0]["message"]


def test_a_board_reset_mid_session_is_a_fault_and_the_board_stays_at_pwm_0(board, tmp_path):
    out, message = fault_of_run(board, tmp_path, board.reset)
    assert "DriverFault: serial driver" in out and "the board reset" in message
    (t_reset, _), = board.events("reset")
    after = [e for e in pwm_events(board) if e[0] >= t_reset]
    assert all(state == "off" for _, state in after)  # a reset board never drove again


def test_a_framing_error_storm_trips_the_board_and_ends_the_run(built, tmp_path):
    elf, harness = built
    b = Board(harness, elf, tmp_path / "ttyHAPKIT", mass=0.1, damping=0.5, garbage=120)
    try:
        out, message = fault_of_run(b, tmp_path, b.garbage)
        assert "framing-error storm" in message or "no STATE" in message, message
        assert pwm_events(b)[-1][1] == "off"
    finally:
        b.stop()


def test_an_unplugged_port_is_a_fault_and_the_board_stops_the_motor(board, tmp_path):
    out, message = fault_of_run(board, tmp_path, board.unplug)
    assert "the port is gone" in message or "no STATE" in message, message
    (t_unplug, _), = board.events("unplug")
    before = [e for e in pwm_events(board) if e[0] <= t_unplug]
    if before and before[-1][1] == "on":  # the motor ran: the board stopped it itself
        t_off, state = board.wait_for("pwm", len(before) + 1)[len(before)]
        assert state.startswith("off")
        assert t_off - t_unplug <= WATCHDOG + 2 * 250e-6 + 200e-6 + 50e-6
    time.sleep(0.2)
    assert pwm_events(board)[-1][1] == "off"  # and it never drove again


def test_the_spi_build_reads_a_14_bit_angle_sensor(built, tmp_path):
    """`make SENSOR=spi`: the same protocol, a 14-bit SPI angle sensor (turns counted
    on the board); a push moves the handle forward in its counts too."""
    elf, harness = build(tmp_path / "spi", "spi")
    b = Board(harness, elf, tmp_path / "ttySPI", sensor="spi", mass=0.1, damping=0.5)
    try:
        d = driver(b, "driver.counts_per_rev=16384", "driver.board=hapkit3-spi",
                   "device.counts_per_m=505731")  # 16384 / 1928 x the MR build's
        d.open()
        d.enable()
        try:
            assert (d.ident.sensor_name, d.ident.counts_per_rev) == ("14-bit SPI angle", 16384)
            period = round(1e9 / RATE)
            xs = []
            for k in range(100):
                xs.append(d.read(k * period))
                d.write(0.3)
            assert xs[0] == 0 and all(b >= a for a, b in zip(xs[10:], xs[11:]))
            # 0.3 A x 3.549 N/A on 0.1 kg (B = 0.5 N·s/m) for 0.1 s: ~50 mm, counted in
            # 16384 counts a turn of the pulley
            t = np.arange(100) * 1e-3
            a, tau = 0.3 * 3.549 / 0.1, 0.1 / 0.5
            x = a * tau * (t - tau * (1 - np.exp(-t / tau)))  # from rest, a step of force
            assert xs[-1] / 505731 == pytest.approx(x[-1], rel=0.1)
        finally:
            d.close()
    finally:
        b.stop()
