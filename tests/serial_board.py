"""The simulated board for the serial driver's tests and benchmark: hapticd's firmware
built with the Arduino AVR core and run on simavr in firmware/sim/paddle_sim (a
simulated paddle, the UART on a pty), started as a real process.

:func:`toolchain_missing` says what is missing to build it (None: nothing); tests skip
with that reason, except where ``HAPTICD_REQUIRE_FIRMWARE=1`` (CI), where a missing
toolchain fails them.
"""

from __future__ import annotations

import array
import fcntl
import os
import shutil
import signal
import subprocess
import termios
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"

#: At most how fast the simulated board runs against the wall clock (AVR seconds per
#: second; it runs slower where simavr cannot keep up): room for a loaded host.
SPEED = float(os.environ.get("HAPTICD_SIM_SPEED", "0.5"))


def stall(fd: int, n_bytes: int, timeout: float = 20.0) -> None:
    """The host stalls: sleep until ``n_bytes`` wait unread on the port ``fd`` (the
    board's STATEs piling up, whatever its pace)."""
    waiting = array.array("i", [0])
    end = time.monotonic() + timeout
    while waiting[0] < n_bytes:
        if time.monotonic() > end:
            raise AssertionError(f"only {waiting[0]} bytes came from the board")
        time.sleep(0.01)
        fcntl.ioctl(fd, termios.FIONREAD, waiting)


def toolchain_missing() -> str | None:
    needs = {"avr-gcc (apt-get install gcc-avr avr-libc)": shutil.which("avr-gcc"),
             "the Arduino AVR core (apt-get install arduino-core-avr)":
                 Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino").is_dir(),
             "arduino-mk (apt-get install arduino-mk)":
                 Path("/usr/share/arduino/Arduino.mk").is_file(),
             "libsimavr (apt-get install simavr libsimavr-dev)":
                 Path("/usr/include/simavr/sim_avr.h").is_file(),
             "make": shutil.which("make"), "a C compiler": shutil.which("cc")}
    missing = [name for name, ok in needs.items() if not ok]
    return ("the firmware toolchain is missing: " + ", ".join(missing)) if missing else None


def build(out: Path, sensor: str = "mr") -> tuple[Path, Path]:
    """Build the firmware (``sensor`` mr or spi) and the harness into ``out``:
    (firmware .elf, harness)."""
    out.mkdir(parents=True, exist_ok=True)
    objdir = out / f"fw-{sensor}"
    args = ["make", "-s", "-C", str(FIRMWARE / "hapticd_board"), f"OBJDIR={objdir}"]
    if sensor == "spi":
        args.append("SENSOR=spi")
    _make(args)
    _make(["make", "-s", "-C", str(FIRMWARE / "sim"), f"OUT={out}"])
    return objdir / "hapticd_board.elf", out / "paddle_sim"


def _make(args: list[str]) -> None:
    p = subprocess.run(args, capture_output=True, text=True, timeout=300)
    if p.returncode:
        raise RuntimeError(f"{' '.join(args)} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")


class Board:
    """One paddle_sim process: ``port`` is the pty's symlink, ``events()`` its lines."""

    def __init__(self, harness: Path, elf: Path, port: Path, speed: float = SPEED,
                 **paddle: float | str):
        self.port = port
        self.speed = speed
        args = [str(harness), str(elf), f"pty={port}", f"speed={speed}"]
        args += [f"{k}={v}" for k, v in paddle.items()]
        self.log = port.with_suffix(".log")
        self._out = open(self.log, "w")
        self.proc = subprocess.Popen(args, stdout=self._out, stderr=subprocess.STDOUT)
        end = time.monotonic() + 10
        while "ready" not in self.text():
            if self.proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f"paddle_sim did not start: {self.text()}")
            time.sleep(0.02)

    def text(self) -> str:
        return self.log.read_text()

    def events(self, kind: str) -> list[tuple[float, str]]:
        """(AVR time, rest of the line) of each event line of this kind."""
        out = []
        for line in self.text().splitlines():
            parts = line.split(" ", 2)
            if len(parts) >= 2 and parts[1] == kind:
                out.append((float(parts[0]), parts[2] if len(parts) > 2 else ""))
        return out

    def wait_for(self, kind: str, count: int = 1, timeout: float = 10.0) -> list:
        end = time.monotonic() + timeout
        while len(self.events(kind)) < count:
            if time.monotonic() > end:
                raise AssertionError(f"no {kind!r} event from the board:\n{self.text()[-2000:]}")
            time.sleep(0.02)
        return self.events(kind)

    def garbage(self) -> None:
        self.proc.send_signal(signal.SIGUSR1)

    def reset(self) -> None:
        self.proc.send_signal(signal.SIGUSR2)

    def unplug(self) -> None:
        self.proc.send_signal(signal.SIGHUP)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
