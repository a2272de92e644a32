"""What the serial link allows: the board protocol's frame sizes and loop-rate limits, the
round trip to hapticd's firmware on simavr over a pty, and the lateness of a 1 kHz
session through it beside the sim driver's host-clock loop, in the same run.

    python benchmarks/bench_serial.py [--exchanges 500] [--seconds 2] [--decode-only]

Needs the firmware toolchain and simavr (tests/serial_board.py builds them into a
temporary directory). Printed:

* **Protocol**: bytes of a CMD and a STATE on the wire, the loop rates they allow at a
  few baud rates (full duplex: one frame each way a tick; round trip: both frames back
  to back in one tick), computed from the frame bytes.
* **Decoding a STATE** (no board needed), the tick's share of the host side: the
  fields read in place through the decoder's int32/int16 memoryviews, against
  ``struct.unpack_from`` (a 7-tuple a frame: the decoder before, still its path on a
  big-endian host), in the same run; the field reads alone, then a whole 15-byte frame
  through ``Decoder.feed`` (COBS, CRC, fields), best of ``--repeats``.
* **Round trip** over the pty, host-paced (a CMD, then its STATE): median, p99, max and
  the jitter (p99 − median) in wall time, with the board's pace against the wall clock
  (simavr here runs slower than real time when the host is loaded: the board's share
  of a round trip is stretched by 1 / pace), and a pty echo's round trip in the same
  run (the pty and Python alone: the baseline).
* **Lateness of a 1 kHz session** (``hapticd run --realtime``, PC off, ``--seconds``
  long), the serial driver host-paced with the board at up to real time, beside the sim
  driver on the host clock: lateness p50 / p99 / max, late ticks, and the serial
  driver's ticks without a fresh STATE. On this machine the board cannot keep real
  time; a real Uno's crystal does, and then the link's round trip is what counts.
* USB full-speed CDC, **public figures, not measured here**: see the printout.
"""

from __future__ import annotations

import argparse
import os
import pty
import select
import statistics
import sys
import tempfile
import threading
import time
import timeit
import tty
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from serial_board import Board, build, toolchain_missing  # noqa: E402

from hapticd.config import bundled_config, load_config  # noqa: E402
from hapticd.drivers import serial_wire as wire  # noqa: E402
from hapticd.drivers.serial import SerialDriver  # noqa: E402
from hapticd.runs.realtime import run_realtime_wall_hit  # noqa: E402


def quantiles(ms: list[float]) -> str:
    s = sorted(ms)
    p50, p99 = statistics.median(s), s[min(len(s) - 1, int(len(s) * 0.99))]
    return (f"median {p50:6.3f} ms, p99 {p99:6.3f} ms, max {s[-1]:6.3f} ms, "
            f"jitter (p99 - median) {p99 - p50:6.3f} ms")


def protocol() -> None:
    print("protocol (computed from the frame bytes, 8N1: 10 bits a byte)")
    for baud in (115200, 500000, 1000000, 2000000):
        r = wire.max_loop_rate(baud)
        print(f"  {baud:>8} bit/s: CMD {r['cmd_bytes']} B, STATE {r['state_bytes']} B: "
              f"{r['full_duplex_hz']:7.0f} Hz full duplex, {r['round_trip_hz']:7.0f} Hz "
              f"with both frames in one tick")


def state_frame(position: int = -123456, duty: int = -17) -> bytearray:
    payload = bytearray(wire._STATE.pack(wire.STATE, 7, 3, wire.ST_SESSION, 0, position,
                                         duty))
    payload += wire._CRC.pack(wire.crc16(payload))
    out = bytearray(wire.WIRE_MAX)
    return out[:wire.cobs_encode(payload, len(payload), out)]


def decode(repeats: int) -> None:
    """A STATE decoded in place against struct.unpack_from, in the same run."""
    n = 200_000
    dec = wire.Decoder()
    frame = state_frame()
    dec.feed(frame, len(frame))
    out, pos, duty = dec._payload, dec._position, dec._duty
    unpack = wire._STATE.unpack_from

    def fields_struct() -> None:
        (_, seq, dec.ack, dec.status, dec.bad_frames, dec.position,
         dec.duty) = unpack(out, 0)

    def fields_in_place() -> None:
        seq = out[1]  # noqa: F841 (as the decoder reads it)
        dec.ack = out[2]
        dec.status = out[3]
        dec.bad_frames = out[4]
        dec.position = pos[0]
        dec.duty = duty[0]

    def best(old, new, setup_old=None, setup_new=None) -> tuple[float, float]:
        """Best ns a call of each, the two timed in turn (a host whose load moves
        slows both alike)."""
        t = {old: [], new: []}
        for _ in range(repeats):
            for f, setup in ((old, setup_old), (new, setup_new)):
                if setup:
                    setup()
                t[f].append(timeit.timeit(f, number=n) / n * 1e9)
        return min(t[old]), min(t[new])

    print(f"\ndecoding a STATE, best of {repeats} x {n}, timed in turn (ns each; in place: "
          f"the driver's path on this {sys.byteorder}-endian host)")
    a, b = best(fields_struct, fields_in_place)
    print(f"  the fields alone:  struct.unpack_from {a:6.1f} ns, in place {b:6.1f} ns: "
          f"{a / b:.2f}x")
    feed = dec.feed
    size = len(frame)

    def whole_struct() -> None:
        feed(frame, size)

    def whole_in_place() -> None:
        feed(frame, size)

    def path(native: bool):
        return lambda: setattr(wire, "_NATIVE_STATE", native)

    native = wire._NATIVE_STATE
    a, b = best(whole_struct, whole_in_place, path(False), path(native))
    wire._NATIVE_STATE = native
    assert dec.position == -123456 and dec.duty == -17 and dec.errors == 0
    print(f"  a whole frame fed: struct.unpack_from {a:6.1f} ns, in place {b:6.1f} ns: "
          f"{a / b:.2f}x")


def pty_echo(n: int) -> list[float]:
    master, slave = pty.openpty()
    tty.setraw(master)
    tty.setraw(slave)

    def echo() -> None:
        while True:
            try:
                data = os.read(master, 64)
            except OSError:
                return
            os.write(master, data)

    threading.Thread(target=echo, daemon=True).start()
    out = []
    frame = b"\x01" * 9
    for _ in range(n):
        t = time.perf_counter()
        os.write(slave, frame)
        got = 0
        while got < 15 and got < 9:
            select.select([slave], [], [])
            got += len(os.read(slave, 64))
        out.append((time.perf_counter() - t) * 1e3)
    os.close(slave)
    return out


def pace(board: Board) -> float | None:
    """Board seconds a wall second since the harness started (its last "speed" line);
    None before its first (the harness says it once a wall second)."""
    lines = board.events("speed")
    if not lines:
        return None
    avr, rest = lines[-1]
    return avr / float(rest.split("wall=")[1].split()[0])


def pace_text(board: Board, unit: str = "") -> str:
    """The board's pace as printed: ``0.97 s of board time a second (1.00: real time)``,
    or why there is none."""
    p = pace(board)
    if p is None:
        return ("n/a (the board reports its pace once a wall second, and had not run one "
                "yet: a longer run, more --exchanges or --seconds, gives it)")
    return f"{p:.2f}{unit} (1.00: real time)"


def round_trip(board: Board, n: int) -> list[float]:
    c = load_config(bundled_config("hapkit"), [f"driver.port={board.port}",
                                               "driver.watchdog=0.5"])
    d = SerialDriver(c.device, c.driver.params, c.loop.rate_hz)
    d.open()
    d.enable()
    out = []
    try:
        for _ in range(n):
            t = time.perf_counter()
            d._exchange(wire.CMD_ENABLE, 0, 1.0)
            out.append((time.perf_counter() - t) * 1e3)
    finally:
        d.close()
    return out


def session(config, label: str, out: Path) -> None:
    r = run_realtime_wall_hit(config, False, out, stamp=label)
    t = r.timing
    extra = f", fault: {r.fault}" if r.fault else ""
    if t is None:
        print(f"  {label:<24} no timing ({r.fault or r.failure})")
        return
    print(f"  {label:<24} lateness p50 {t.lateness_p50 / 1e3:7.1f} µs, p99 "
          f"{t.lateness_p99 / 1e3:7.1f} µs, max {t.lateness_max / 1e3:8.1f} µs, late "
          f"{t.late_ticks} of {t.ticks_run} ticks, missed periods {t.missed_periods}"
          f"{extra}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--exchanges", type=int, default=500)
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--decode-only", action="store_true",
                        help="the protocol and decoding figures only (no board)")
    args = parser.parse_args()
    protocol()
    decode(args.repeats)
    if args.decode_only:
        return
    missing = toolchain_missing()
    if missing:
        print(f"round trip and sessions: not measured ({missing})")
        return
    with tempfile.TemporaryDirectory(prefix="bench-serial-") as tmp:  # none left behind
        measure(args, Path(tmp))


def measure(args: argparse.Namespace, work: Path) -> None:
    """The round trips and the sessions, the firmware and the harness built in ``work``."""
    elf, harness = build(work)
    print(f"\nround trip over a pty, host-paced, {args.exchanges} exchanges")
    print(f"  pty echo (baseline)     {quantiles(pty_echo(args.exchanges))}")
    board = Board(harness, elf, work / "tty", speed=1.0, mass=0.1, damping=0.5)
    try:
        rt = round_trip(board, args.exchanges)
        print(f"  firmware on simavr      {quantiles(rt)}")
        print(f"  the board's pace: {pace_text(board, ' s of board time a second')}")
        print(f"  frame time alone at 1 Mbit/s: {24 * 10 / 1e6 * 1e3:.3f} ms")
    finally:
        board.stop()

    print(f"\n1 kHz sessions, {args.seconds:g} s, hapticd run --realtime, PC off")
    sim = load_config(overrides=["loop.rate_hz=1000", f"protocol.duration={args.seconds}",
                                 "live.enabled=false"])
    session(sim, "sim driver (host clock)", work / "logs")
    board = Board(harness, elf, work / "tty", speed=1.0, mass=0.1, damping=0.5,
                  timescale="host")
    try:
        serial = load_config(bundled_config("hapkit"), [
            f"driver.port={board.port}", f"protocol.duration={args.seconds}",
            "live.enabled=false",
            "driver.max_missed=1000", "driver.watchdog=0.05", "safety.workspace_min=-1",
            "safety.workspace_max=1", "safety.velocity_limit=20", "safety.max_jump=0.05"])
        session(serial, "serial, host-paced", work / "logs")
        print(f"  the board's pace meanwhile: {pace_text(board)}")
    finally:
        board.stop()
    print("\nUSB full-speed CDC, public figures (not measured here): USB 2.0 full speed "
          "schedules bulk transfers in 1 ms frames; an Uno's ATmega16U2 bridge or an "
          "FTDI FT232R (latency timer 16 ms by default, 1 ms at best: FTDI AN232B-04) "
          "gives round trips of about 1-2 ms once the timer is at 1 ms: a host-paced "
          "1 kHz loop then reads a position 1-2 ticks old; board pacing keeps the "
          "sample instants on the board's crystal whatever that latency.")


if __name__ == "__main__":
    main()
