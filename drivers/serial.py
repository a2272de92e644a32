"""An Arduino-class board over USB serial (a Hapkit, a haptic paddle) running hapticd's
reference firmware (``firmware/``): the board is I/O, the loop stays here.

``driver: {kind: serial, port: /dev/ttyACM0, baud: 1000000, full_duty_current: 1.64}``

* **Protocol**: :mod:`hapticd.drivers.serial_wire` (COBS frames, CRC-16, a sequence
  number each way). ``open()`` sends HELLO until the board answers IDENT (the Uno resets
  when its port opens and its boot-loader waits ~1-2 s first: ``open_timeout``), checks
  the protocol version and what the board says of itself (sensor kind, counts per
  revolution, PWM resolution; ``counts_per_rev`` and ``board`` if set must match), and
  reads one STATE. ``enable()`` says HELLO again (a new session: the board's latched
  trips cleared) and takes where the handle rests as x = 0 (board pacing: at tick 0).
* **Scales**: duty = current / ``full_duty_current`` (the motor current at 100 % duty,
  a stall figure: supply voltage over winding resistance) × the board's PWM maximum, with
  ``output_sign``; position = the board's counts × ``sensor_sign`` (``device.counts_per_m``
  turns them into metres).
* **Pacing** (``pacing``), by this driver either way (``paces_loop``; offline runs too:
  a board moves in real time). ``host`` (the default): ``read`` waits on the host's
  monotonic clock for the tick's deadline, takes what the board sent, and returns the
  newest position; ``write`` sends the tick's CMD, which the board answers with the
  STATE the next ``read`` takes (so the position is up to one period old, as over CAN).
  A read already late does not wait (``drops_late_samples``: the real-time loop skips
  the periods it missed). ``board``: the board samples every period on its own clock
  (a whole number of its 250 µs ticks) and sends each STATE unasked; ``read`` takes the
  next one, waiting for it (up to ``max_missed`` periods, at least 0.1 s), and ``write``
  sends the CMD the board applies as it comes. The sample instants are then the
  board's crystal's, whatever the USB latency; a late host reads the STATEs buffered,
  one a tick, as from a DAQ task's buffer, and counts those still waiting (``backlog``).
* **Faults** (:class:`~hapticd.drivers.base.DriverFault`, the board left at PWM 0 by its
  own safety): no STATE for ``max_missed`` ticks in a row; a BOOT frame (the board
  reset); a STATE without a session, or with the board's watchdog or framing-storm trip
  latched; the port gone (EIO: unplugged); a short write. ``safe()`` sends a CMD with
  the motor disabled; if that cannot reach the board, the board's watchdog stops the
  motor ``watchdog`` s after the last command.
"""

from __future__ import annotations

import array
import dataclasses
import fcntl
import logging
import math
import os
import select
import termios
import time
from typing import Any

from hapticd.drivers import serial_wire as wire
from hapticd.drivers.base import Driver, DriverError, DriverFault, DriverUnavailable, spec
from hapticd.drivers.serial_port import open_port, port_gone, reset_cause

__all__ = ["SerialDriver"]

log = logging.getLogger("hapticd.drivers.serial")
_STATE_BYTES = wire.frame_bytes(wire.STATE_LEN)  # a STATE on the wire (15 bytes)

class SerialDriver(Driver):
    """A board running hapticd's firmware on a serial port (see the module)."""

    kind = "serial"
    paces_loop = True
    drops_late_samples = True

    @dataclasses.dataclass(frozen=True)
    class Params:
        port: str = spec("/dev/ttyACM0", doc="the board's serial port (a pty for the "
                                             "simulated board)")
        baud: int = spec(1000000, unit="bit/s", ge=9600, le=4000000,
                         doc="as the firmware was built (BAUD, 1 Mbit/s by default)")
        full_duty_current: float = spec(1.0, unit="A", gt=0.0, le=1000.0,
                                        doc="motor current at 100 % PWM duty (stall: "
                                            "supply voltage / winding resistance)")
        sensor_sign: int = spec(1, choices=(1, -1),
                                doc="-1 if the board's counts go down towards the wall")
        output_sign: int = spec(1, choices=(1, -1),
                                doc="-1 if a positive duty pushes away from the wall")
        watchdog: float = spec(0.005, unit="s", ge=0.0005, le=1.0,
                               doc="board watchdog: PWM 0 this long after the last "
                                   "valid command")
        max_missed: int = spec(3, ge=1, le=1000,
                               doc="ticks in a row without a STATE from the board: a fault")
        open_timeout: float = spec(3.0, unit="s", gt=0.0, le=60.0,
                                   doc="how long open() says HELLO before giving up (an "
                                       "Uno resets when its port opens)")
        counts_per_rev: int = spec(0, ge=0, le=1 << 31,
                                   doc="the board must report these counts per revolution "
                                       "(0: any)")
        board: str = spec("", doc="the board must call itself this (\"\": any)")
        pacing: str = spec("host", choices=("host", "board"),
                           doc="host: each tick's deadline on the host clock, the board "
                               "answers each command; board: the board samples every "
                               "period on its own clock")

    @classmethod
    def check_rate(cls, params: Any, rate_hz: float) -> str | None:
        limit = wire.max_loop_rate(params.baud)
        if rate_hz > limit["full_duplex_hz"]:
            return (f"{rate_hz:g} Hz is above what {params.baud} bit/s carries: a STATE "
                    f"frame is {limit['state_bytes']} bytes, so at most "
                    f"{limit['full_duplex_hz']:.0f} frames/s (raise driver.baud, and the "
                    f"firmware's BAUD)")
        if params.pacing == "board":
            ticks = 1e6 / rate_hz / wire.TICK_US
            if abs(ticks - round(ticks)) > 1e-6 or not 1 <= round(ticks) <= \
                    wire.PERIOD_MAX // wire.TICK_US:
                return (f"driver.pacing: board needs a period that is a whole number of the "
                        f"board's {wire.TICK_US} µs ticks, at most {wire.PERIOD_MAX} µs "
                        f"(e.g. 4000, 2000, 1000, 500, 200, 100 Hz); {rate_hz:g} Hz is "
                        f"{1e6 / rate_hz:g} µs")
        if params.watchdog < 2.0 / rate_hz:
            return (f"the board watchdog (driver.watchdog = {params.watchdog:g} s) must "
                    f"last at least two loop periods ({2.0 / rate_hz:g} s at {rate_hz:g} Hz)")
        return None

    def __init__(self, device: Any, params: Any = None, rate_hz: float = 1000.0):
        super().__init__(device, params, rate_hz)
        p = self.params
        self._who = f"serial driver, {p.port}"
        self.port: Any = None
        self.ident: wire.Ident | None = None
        self._fd = -1
        self._enc = wire.Encoder()
        self._dec = wire.Decoder()
        self._rx = bytearray(4096)
        self._rx_bufs = [memoryview(self._rx)]
        self._rx_pos = self._rx_len = 0  # bytes of _rx read but not yet decoded
        self._board = p.pacing == "board"
        self.drops_late_samples = not self._board
        self.knows_backlog = self._board  # board pacing: lateness in the board's time
        self._avail = array.array("i", [0])
        self._period_ns = round(1e9 / self.rate_hz)
        self._t0: int | None = None
        self._flags = 0
        self._origin = 0
        self._seen = 0
        self._missed = 0
        self._primed = False
        self.stats = dict.fromkeys(("late_states", "missed", "max_lag"), 0)
        self._reported = False  # the session's link figures logged (once, by safe())

    def resource(self) -> str:
        """The port, its symlinks resolved (one process drives a board at a time)."""
        return f"serial-{os.path.realpath(self.params.port)}"

    # -- lifecycle hooks ---------------------------------------------------------------
    def _open(self) -> None:
        p = self.params
        if self.device.current_limit > p.full_duty_current:
            raise DriverError(
                f"{self._who}: device.current_limit {self.device.current_limit:g} A is above "
                f"driver.full_duty_current {p.full_duty_current:g} A (100 % duty): commands "
                f"would be clipped")
        self._timeout = max(0.1, p.max_missed / self.rate_hz)
        self.port = open_port(self._who, p.port, p.baud,
                              self._timeout if self._board else None)
        self._fd = self.port.fileno()
        try:
            self._handshake(p.open_timeout)
            self._exchange(0, 0, 0.2)
        except BaseException:
            self._close()
            raise

    def _handshake(self, timeout: float) -> wire.Ident:
        """HELLO until the board answers IDENT; check what it says of itself."""
        p = self.params
        wd = max(wire.WATCHDOG_MIN, min(wire.WATCHDOG_MAX, round(p.watchdog * 1e4)))
        period_us = round(1e6 / self.rate_hz) if self._board else 0
        dec = self._dec
        dec.reset_counts()
        end = time.monotonic() + timeout
        while dec.ident is None:
            if time.monotonic() > end:
                raise DriverUnavailable(
                    f"{self._who}: no answer to HELLO within {timeout:g} s at {p.baud} "
                    f"bit/s: is the board flashed with hapticd's firmware (firmware/, "
                    f"`make upload`) built for this baud, and is this its port?")
            self._send(self._enc.hello(wd, period_us))
            self._wait_for(lambda: dec.ident is not None, 0.2)
        ident = self.ident = dec.ident
        if not ident.accepted or ident.version != wire.PROTOCOL_VERSION:
            raise DriverError(
                f"{self._who}: the board ({ident.board}, firmware {ident.firmware}) speaks "
                f"protocol version {ident.version}, this hapticd version "
                f"{wire.PROTOCOL_VERSION}: flash the firmware that comes with this hapticd")
        if p.counts_per_rev and ident.counts_per_rev != p.counts_per_rev:
            raise DriverError(
                f"{self._who}: the board reports {ident.counts_per_rev} counts per "
                f"revolution ({ident.sensor_name}), driver.counts_per_rev is "
                f"{p.counts_per_rev}: a different sensor or build (check device.counts_per_m)")
        if abs(ident.period_s - period_us * 1e-6) > 1e-9:
            raise DriverError(f"{self._who}: the board samples every {ident.period_s:g} s, "
                              f"not the {period_us * 1e-6:g} s asked for")
        if p.board and ident.board != p.board:
            raise DriverError(f"{self._who}: the board calls itself {ident.board!r}, "
                              f"driver.board is {p.board!r}")
        self._duty_per_amp = p.output_sign * ident.pwm_max / p.full_duty_current
        self._duty_max = min(ident.pwm_max,
                             math.floor(self.device.current_limit / p.full_duty_current
                                        * ident.pwm_max))
        dec.reset_counts()
        return ident

    def _enable(self) -> None:
        termios.tcflush(self._fd, termios.TCIFLUSH)  # what came while nobody read
        self._rx_pos = self._rx_len = 0
        self._handshake(0.5)
        # host pacing: the motor enabled, at 0; board pacing: not yet: tick 0's read
        # starts the board's sample clock, and its first sample is x = 0
        self._exchange(0 if self._board else wire.CMD_ENABLE, 0, 0.2)
        self._check(self._dec)
        self._origin = self._dec.position
        self._flags = wire.CMD_ENABLE
        self._t0 = None
        self._seen = self._dec.states
        self._missed = -1  # the first tick reads the primed sample
        self._primed = self._board  # board pacing: tick 0 starts the board's clock
        self.stats = dict.fromkeys(self.stats, 0)
        self._reported = False

    def _safe(self) -> None:
        """A CMD with the motor off, confirmed by its STATE if the board answers soon;
        else the board's watchdog stops the motor."""
        self._flags = 0
        if self._fd < 0:
            return
        try:
            self._exchange(0, 0, 0.05)
        except DriverError as exc:
            log.warning("%s: safe(): PWM 0 not confirmed (%s); the board's watchdog stops "
                        "the motor %g s after the last command", self._who, exc,
                        self.params.watchdog)
        s = self.stats
        if (s["missed"] or s["late_states"]) and not self._reported:
            self._reported = True  # safe() repeats (fault, end of run, close): say it once
            late = (f"{s['late_states']} STATE(s) read with more of the board's "
                    f"bytes already waiting (a tick or more late)" if self._board else
                    f"{s['late_states']} STATE(s) answering an older command (lag up to "
                    f"{s['max_lag']} commands)")
            log.warning("%s: this session: %d tick(s) without a new STATE, %s, %d framing "
                        "error(s) here", self._who, s["missed"], late, self._dec.errors)

    def _close(self) -> None:
        port, self.port, self._fd = self.port, None, -1
        if port is not None:
            try:
                port.close()
            except Exception as exc:
                log.warning("%s: closing the port failed: %s", self._who, exc)

    # -- set-up I/O (off the tick path) ------------------------------------------------
    def _send(self, frame: bytes | memoryview) -> None:
        try:
            n = os.write(self._fd, frame)
        except OSError as exc:
            raise port_gone(self._who, exc) from exc
        if n != len(frame):
            raise DriverFault(f"{self._who}: wrote {n} of {len(frame)} bytes: the port's "
                              f"buffer is full (is the board reading?)")

    def _wait_for(self, done: Any, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            select.select([self._fd], [], [], left)
            self._drain()
        return True

    def _exchange(self, flags: int, duty: int, timeout: float) -> None:
        """One CMD and its STATE, waited for (set-up, the first tick, safe())."""
        dec = self._dec
        self._send(self._enc.cmd(flags, duty))
        seq = self._enc.seq
        before = dec.states
        if not self._wait_for(lambda: dec.states > before and dec.ack == seq, timeout):
            raise DriverError(f"{self._who}: no STATE in answer to a command within "
                              f"{timeout * 1e3:g} ms")

    # -- the per-tick path -------------------------------------------------------------
    def _drain(self) -> None:
        fd, avail, dec = self._fd, self._avail, self._dec
        if self._rx_pos < self._rx_len:
            dec.feed(self._rx, self._rx_len, self._rx_pos)
            self._rx_pos = self._rx_len = 0
        try:
            while True:
                fcntl.ioctl(fd, termios.FIONREAD, avail)
                n = avail[0]
                if n <= 0:
                    return
                got = os.readv(fd, self._rx_bufs)
                if got <= 0:
                    raise OSError(5, "end of file")
                dec.feed(self._rx, got)
        except OSError as exc:
            raise port_gone(self._who, exc) from exc

    def _check(self, dec: wire.Decoder) -> None:
        if dec.boots:
            raise DriverFault(f"{self._who}: the board reset ({reset_cause(dec.boot_cause)})"
                              f" during the session; it starts at PWM 0")
        status = dec.status
        if status & wire.ST_WATCHDOG:
            raise DriverFault(f"{self._who}: the board's watchdog tripped (no valid command "
                              f"for {self.params.watchdog * 1e3:g} ms): it set PWM 0")
        if status & wire.ST_STORM:
            raise DriverFault(f"{self._who}: the board saw a framing-error storm "
                              f"({wire.STORM_LIMIT} bad frames within ~"
                              f"{wire.STORM_LIMIT * wire.STORM_LEAK_MS} ms): it set PWM 0")
        if not status & wire.ST_SESSION:
            raise DriverFault(f"{self._who}: the board has no session (it reset or lost "
                              f"the handshake): it holds PWM 0")
        if status & wire.ST_SENSOR:
            raise DriverFault(f"{self._who}: the board's sensor reports an error")

    def _next_state(self) -> None:
        """Board pacing: decode up to the next STATE, waiting for it if need be."""
        dec = self._dec
        before = dec.states
        while dec.states == before:
            if self._rx_pos < self._rx_len:
                self._rx_pos = dec.feed(self._rx, self._rx_len, self._rx_pos, True)
                if dec.boots:
                    self._check(dec)
                continue
            try:
                got = os.readv(self._fd, self._rx_bufs)  # blocks up to the timeout
            except OSError as exc:
                raise port_gone(self._who, exc) from exc
            if got == 0:
                raise DriverFault(f"{self._who}: no STATE from the board for "
                                  f"{self._timeout:g} s")
            self._rx_pos, self._rx_len = 0, got

    def read(self, t_ns: int) -> int:
        if self._board:
            if self._primed:  # tick 0: the motor enabled at 0 starts the board's clock
                self._send(self._enc.cmd(wire.CMD_ENABLE, 0))
            self._next_state()
            if self._primed:  # its first sample is x = 0: tick 1's comes a period later
                self._primed, self._origin = False, self._dec.position
            dec = self._dec
            if self._rx_pos < self._rx_len:  # more already here: this read is late
                self.stats["late_states"] += 1
            try:  # the board's samples waiting behind this one: the clock's lateness
                fcntl.ioctl(self._fd, termios.FIONREAD, self._avail)
            except OSError as exc:
                raise port_gone(self._who, exc) from exc
            self.backlog = (self._rx_len - self._rx_pos + self._avail[0]) // _STATE_BYTES
            if dec.boots or dec.status & (wire.ST_WATCHDOG | wire.ST_STORM | wire.ST_SENSOR) \
                    or not dec.status & wire.ST_SESSION:
                self._check(dec)
            return (dec.position - self._origin) * self.params.sensor_sign
        t0 = self._t0
        if t0 is None:
            t0 = self._t0 = time.monotonic_ns() - t_ns
        wait = t0 + t_ns - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        self._drain()
        dec = self._dec
        if dec.states == self._seen:
            self._missed += 1
            self.stats["missed"] += 1
            if self._missed >= self.params.max_missed:
                raise DriverFault(f"{self._who}: no STATE from the board for "
                                  f"{self._missed} ticks in a row")
        else:
            self._seen = dec.states
            self._missed = 0
            lag = (self._enc.seq - dec.ack) & 0xFF
            if lag:
                self.stats["late_states"] += 1
                if lag > self.stats["max_lag"]:
                    self.stats["max_lag"] = lag
        if dec.boots or dec.status & (wire.ST_WATCHDOG | wire.ST_STORM | wire.ST_SENSOR) \
                or not dec.status & wire.ST_SESSION:
            self._check(dec)
        return (dec.position - self._origin) * self.params.sensor_sign

    def write(self, current: float) -> None:
        d = current * self._duty_per_amp
        dmax = self._duty_max
        duty = round(d)
        if duty > dmax:
            duty = dmax
        elif duty < -dmax:
            duty = -dmax
        frame = self._enc.cmd(self._flags, duty)
        try:
            n = os.write(self._fd, frame)
        except OSError as exc:
            raise port_gone(self._who, exc) from exc
        if n != 9:
            raise DriverFault(f"{self._who}: wrote {n} of 9 bytes of a command")
