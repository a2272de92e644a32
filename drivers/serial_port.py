"""The serial driver's port: opened with pyserial (imported only here, when a driver
opens), then read and written on its file descriptor, and what its errors mean.

Board pacing reads block up to a timeout without a ``select`` a tick: the port's
termios VMIN 0 and VTIME (tenths of a second), the descriptor blocking.
"""

from __future__ import annotations

import fcntl
import math
import os
import termios
from typing import Any

from hapticd.drivers.base import DriverFault, DriverUnavailable
from hapticd.extras import install_hint

__all__ = ["INSTALL_HINT", "open_port", "reset_cause", "port_gone"]

INSTALL_HINT = f"the serial driver needs pyserial: {install_hint('serial')}"

_RESET_CAUSES = ((0x08, "watchdog"), (0x04, "brown-out"), (0x02, "external reset"),
                 (0x01, "power-on"))


def reset_cause(mcusr: int) -> str:
    """An AVR's MCUSR (the BOOT frame's reset cause) in words."""
    causes = [name for bit, name in _RESET_CAUSES if mcusr & bit]
    return ", ".join(causes) if causes else f"MCUSR 0x{mcusr:02X}"


def port_gone(who: str, exc: OSError) -> DriverFault:
    return DriverFault(f"{who}: the port is gone ({exc.strerror}): unplugged?")


def open_port(who: str, port: str, baud: int, read_timeout: float | None) -> Any:
    """The pyserial ``Serial`` on ``port``, exclusive. ``read_timeout`` (s): its reads
    block up to that long (at least 0.1 s); None: they never block."""
    try:
        import serial
    except ImportError as exc:
        raise DriverUnavailable(f"serial driver: {INSTALL_HINT} ({exc})") from exc
    try:
        handle = serial.Serial(port, baud, timeout=0, write_timeout=0.5, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DriverUnavailable(f"{who}: cannot open the port: {exc} (is the board "
                                f"plugged in? `ls /dev/ttyACM* /dev/ttyUSB*`; are you "
                                f"in the dialout group?)") from exc
    if read_timeout is not None:
        fd = handle.fileno()
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        attrs = termios.tcgetattr(fd)
        attrs[6][termios.VMIN] = 0
        attrs[6][termios.VTIME] = min(255, max(1, math.ceil(read_timeout * 10)))
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    return handle
