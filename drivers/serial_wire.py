"""The hapticd board protocol, version 1, host side: frames encoded into and decoded
from fixed buffers (no buffer, bytes or tuple made per frame on the tick path: a STATE's
fields are read in place, its position and duty through int32/int16 memoryviews).

The board's side is ``firmware/hapticd_board/protocol.h``, the one definition the
firmware builds from; every constant here mirrors one there (a test compares them).

* **Frame**: COBS(payload) then a 0x00 delimiter; a receiver drops bytes up to the next
  0x00 after garbage, and the next frame is whole again. ``payload = type u8 | seq u8 |
  body | crc u16``, CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF; :func:`binascii.crc_hqx`)
  over type, seq and body. Every multi-byte field is little-endian. ``seq`` counts the
  sender's own frames mod 256, in each direction.
* **Host → board**: HELLO (version u8, watchdog u16 in 100 µs, period u16 in µs) →
  IDENT; CMD (flags u8, duty i16).
* **Pacing**, chosen by the HELLO's period: 0, host-paced, each CMD is answered by one
  STATE (CMDs read together: the newest); else board-paced, the board sends a STATE every period on its own clock (its
  crystal sets the sample instants, whatever the USB latency), each acking the last CMD.
* **Board → host**: BOOT (version, reset cause) once at start-up; IDENT (version,
  accepted, firmware version, board name, sensor kind, counts per revolution, PWM
  resolution, watchdog as applied, baud, period as applied); STATE (ack: the last
  CMD's seq, status bits,
  framing errors seen mod 256, position i32 in counts, duty i16 as applied).
* **Sizes on the wire**: a CMD is 9 bytes, a STATE 15 (COBS adds one byte to a payload
  shorter than 254, the delimiter one more): :func:`frame_bytes`.
"""

from __future__ import annotations

import binascii
import struct
import sys
from dataclasses import dataclass

__all__ = ["PROTOCOL_VERSION", "Ident", "Encoder", "Decoder", "frame_bytes", "crc16",
           "cobs_encode", "max_loop_rate"]

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 40
WIRE_MAX = MAX_PAYLOAD + 2

HELLO, CMD = 0x01, 0x02
BOOT, IDENT, STATE = 0x80, 0x81, 0x82
HELLO_LEN, CMD_LEN, BOOT_LEN, IDENT_LEN, STATE_LEN = 5, 3, 2, 31, 9
BOARD_NAME_LEN = 12

CMD_ENABLE = 0x01

ST_SESSION, ST_ENABLED, ST_WATCHDOG, ST_STORM, ST_SENSOR = 0x01, 0x02, 0x04, 0x08, 0x10

SENSOR_MR_FLIP, SENSOR_SPI14 = 1, 2
SENSOR_NAMES = {SENSOR_MR_FLIP: "MR sensor, flip counting", SENSOR_SPI14: "14-bit SPI angle"}

STORM_LIMIT, STORM_LEAK_MS = 8, 10
WATCHDOG_MIN, WATCHDOG_MAX = 5, 10000  # 100 µs units
TICK_US = 250
PERIOD_MAX = 60000  # µs

_HELLO = struct.Struct("<BBBHH")  # type, seq, version, watchdog, period
_CMD = struct.Struct("<BBBh")  # type, seq, flags, duty
_CRC = struct.Struct("<H")
_STATE = struct.Struct("<BBBBBih")  # type, seq, ack, status, bad, position, duty
_STATE_POSITION, _STATE_DUTY = 5, 9  # the i32 and i16 fields' offsets in a STATE payload
# A STATE's fields are read through memoryviews cast to the native int32/int16 (an index
# of one makes the field's int and nothing else: no tuple, no bytes); that is the wire's
# little-endian order only on a little-endian host with a 4-byte int and 2-byte short.
_NATIVE_STATE = (sys.byteorder == "little" and struct.calcsize("i") == 4
                 and struct.calcsize("h") == 2)
_BOOT = struct.Struct("<BBBB")  # type, seq, version, cause
_IDENT = struct.Struct(f"<BBBBBB{BOARD_NAME_LEN}sBIHHIH")


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, 0xFFFF)


def frame_bytes(body_len: int) -> int:
    """Bytes on the wire of a frame with a body of ``body_len`` bytes."""
    return 2 + body_len + 2 + 1 + 1  # type, seq, body, crc; COBS code; delimiter


def max_loop_rate(baud: float, bits_per_byte: int = 10) -> dict[str, float]:
    """The loop rates the protocol allows at ``baud`` (8N1: 10 bits a byte): one CMD and
    one STATE each tick, full duplex (each direction carries its own frame), and the
    tighter bound when a tick waits for its reply before the next command (half duplex
    in time: both frames back to back)."""
    byte_s = bits_per_byte / baud
    cmd, state = frame_bytes(CMD_LEN), frame_bytes(STATE_LEN)
    return {"cmd_bytes": cmd, "state_bytes": state,
            "full_duplex_hz": 1.0 / (max(cmd, state) * byte_s),
            "round_trip_hz": 1.0 / ((cmd + state) * byte_s)}


def cobs_encode(src: bytes | bytearray | memoryview, n: int, out: bytearray) -> int:
    """COBS-encode ``src[:n]`` (n < 254) into ``out`` and append the 0x00; returns the
    bytes written."""
    code_at, code, o = 0, 1, 1
    for i in range(n):
        b = src[i]
        if b == 0:
            out[code_at] = code
            code_at, code = o, 1
            o += 1
        else:
            out[o] = b
            o += 1
            code += 1
    out[code_at] = code
    out[o] = 0
    return o + 1


@dataclass(frozen=True)
class Ident:
    """What a board says of itself in its IDENT."""

    version: int
    accepted: bool
    firmware: str
    board: str
    sensor: int
    counts_per_rev: int
    pwm_max: int
    watchdog_s: float
    baud: int
    period_s: float  # board-paced: the board's sample period; 0: host-paced

    @property
    def sensor_name(self) -> str:
        return SENSOR_NAMES.get(self.sensor, f"unknown sensor kind {self.sensor}")


class Encoder:
    """Host frames, built in place: :meth:`cmd` rewrites one fixed 9-byte frame."""

    def __init__(self) -> None:
        self.seq = 0
        self._payload = bytearray(MAX_PAYLOAD)
        self._cmd_body = memoryview(self._payload)[:2 + CMD_LEN]
        self._out = bytearray(WIRE_MAX)
        self._cmd_wire = memoryview(self._out)[:frame_bytes(CMD_LEN)]

    def cmd(self, flags: int, duty: int) -> memoryview:
        """The CMD frame (next seq) on the wire; valid until the next call."""
        seq = self.seq = (self.seq + 1) & 0xFF
        p = self._payload
        _CMD.pack_into(p, 0, CMD, seq, flags, duty)
        _CRC.pack_into(p, 2 + CMD_LEN, crc16(self._cmd_body))
        cobs_encode(p, 4 + CMD_LEN, self._out)
        return self._cmd_wire

    def hello(self, watchdog_100us: int, period_us: int = 0,
              version: int = PROTOCOL_VERSION) -> bytes:
        seq = self.seq = (self.seq + 1) & 0xFF
        p = self._payload
        _HELLO.pack_into(p, 0, HELLO, seq, version, watchdog_100us, period_us)
        _CRC.pack_into(p, 2 + HELLO_LEN, crc16(memoryview(p)[:2 + HELLO_LEN]))
        n = cobs_encode(p, 4 + HELLO_LEN, self._out)
        return b"\0" + bytes(self._out[:n])  # a 0x00 first: ends any partial frame


class Decoder:
    """Board frames from a byte stream: :meth:`feed` takes what the port gave.

    A STATE updates ``ack``, ``status``, ``bad_frames``, ``position``, ``duty`` and adds
    one to ``states``; a BOOT sets ``boot_cause`` and adds one to ``boots``; an IDENT
    sets ``ident``. A frame that fails (COBS, CRC, length, unknown type) adds one to
    ``errors``; ``seq_gaps`` counts board frames lost between two received ones.
    """

    def __init__(self) -> None:
        self._raw = bytearray(WIRE_MAX)
        self._n = 0
        self._overflow = False
        self._payload = bytearray(WIRE_MAX)
        payload = memoryview(self._payload)
        self._state_view = payload[:2 + STATE_LEN]
        self._position = payload[_STATE_POSITION:_STATE_POSITION + 4].cast("i")
        self._duty = payload[_STATE_DUTY:_STATE_DUTY + 2].cast("h")
        self.ack = self.status = self.bad_frames = self.position = self.duty = 0
        self.states = self.boots = self.errors = self.seq_gaps = 0
        self.boot_cause = -1
        self.ident: Ident | None = None
        self._last_seq = -1

    def reset_counts(self) -> None:
        self.states = self.boots = self.errors = self.seq_gaps = 0
        self.ident = None

    def feed(self, data: bytearray | memoryview, n: int, start: int = 0,
             one_state: bool = False) -> int:
        """Take ``data[start:n]``; with ``one_state``, stop right after a STATE (a
        board-paced read takes one sample a tick). Returns where it stopped."""
        raw = self._raw
        cap = len(raw)
        states = self.states
        for i in range(start, n):
            b = data[i]
            if b:
                if self._n < cap:
                    raw[self._n] = b
                    self._n += 1
                else:
                    self._overflow = True
                continue
            if self._overflow:
                self.errors += 1
            elif self._n:
                self._frame()
            self._n = 0
            self._overflow = False
            if one_state and self.states != states:
                return i + 1
        return n

    def _frame(self) -> None:
        raw, out, n = self._raw, self._payload, self._n
        i = o = 0
        while i < n:  # COBS decode
            code = raw[i]
            i += 1
            if i + code - 1 > n:
                self.errors += 1
                return
            for _ in range(code - 1):
                out[o] = raw[i]
                o += 1
                i += 1
            if code < 0xFF and i < n:
                out[o] = 0
                o += 1
        if o < 4:
            self.errors += 1
            return
        body = o - 2
        crc = out[body] | (out[body + 1] << 8)
        kind = out[0]
        if kind == STATE and body == 2 + STATE_LEN:
            if crc16(self._state_view) != crc:
                self.errors += 1
                return
            if _NATIVE_STATE:  # the tick path: each field read in place
                seq = out[1]
                self.ack = out[2]
                self.status = out[3]
                self.bad_frames = out[4]
                self.position = self._position[0]
                self.duty = self._duty[0]
            else:
                (_, seq, self.ack, self.status, self.bad_frames, self.position,
                 self.duty) = _STATE.unpack_from(out, 0)
            self.states += 1
            self._count_gap(seq)
            return
        if crc16(memoryview(out)[:body]) != crc:  # rare frames: off the tick path
            self.errors += 1
        elif kind == BOOT and body == 2 + BOOT_LEN:
            _, seq, _, self.boot_cause = _BOOT.unpack_from(out, 0)
            self.boots += 1
            self._last_seq = seq
        elif kind == IDENT and body == 2 + IDENT_LEN:
            (_, seq, version, accepted, major, minor, name, sensor, cpr, pwm_max, wd,
             baud, period) = _IDENT.unpack_from(out, 0)
            self.ident = Ident(version, bool(accepted), f"{major}.{minor}",
                               name.rstrip(b"\0").decode("ascii", "replace"), sensor, cpr,
                               pwm_max, wd * 1e-4, baud, period * 1e-6)
            self._count_gap(seq)
        else:
            self.errors += 1

    def _count_gap(self, seq: int) -> None:
        last = self._last_seq
        if last >= 0:
            self.seq_gaps += (seq - last - 1) & 0xFF
        self._last_seq = seq
