"""The serial board protocol, host side: its constants are the firmware's, its frames
survive garbage, and the driver's rate check follows from the frame sizes."""

import re
import sys
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from hapticd.config import ConfigError, bundled_config, load_config
from hapticd.drivers import serial_wire as wire

PROTOCOL_H = Path(__file__).resolve().parents[1] / "firmware/hapticd_board/protocol.h"


def _defines() -> dict[str, int]:
    out = {}
    for name, value in re.findall(r"#define HB_(\w+) (0x[0-9A-Fa-f]+|\d+)",
                                  PROTOCOL_H.read_text()):
        out[name] = int(value, 0)
    return out


def test_every_constant_is_the_firmwares():
    defines = _defines()
    assert len(defines) >= 25
    for name, value in defines.items():
        assert getattr(wire, name, None) == value, \
            f"HB_{name} is {value} in protocol.h, {getattr(wire, name, None)} in serial_wire"


def _state_frame(seq=7, ack=3, status=wire.ST_SESSION, bad=0, position=-123456, duty=-17):
    payload = bytearray(wire._STATE.pack(wire.STATE, seq, ack, status, bad, position, duty))
    payload += wire._CRC.pack(wire.crc16(payload))
    out = bytearray(wire.WIRE_MAX)
    n = wire.cobs_encode(payload, len(payload), out)
    return bytes(out[:n])


def _feed(dec, data: bytes) -> None:
    buf = bytearray(data)
    dec.feed(buf, len(buf))


def test_a_state_frame_is_15_bytes_and_decodes_whole():
    frame = _state_frame()
    assert len(frame) == wire.frame_bytes(wire.STATE_LEN) == 15
    assert frame[-1] == 0 and 0 not in frame[:-1]
    dec = wire.Decoder()
    _feed(dec, frame)
    assert (dec.states, dec.ack, dec.status, dec.position, dec.duty, dec.errors) == \
        (1, 3, wire.ST_SESSION, -123456, -17, 0)


def test_a_cmd_frame_is_9_bytes_and_counts_its_sequence():
    enc = wire.Encoder()
    a = bytes(enc.cmd(wire.CMD_ENABLE, -255))
    b = bytes(enc.cmd(0, 0))
    assert len(a) == len(b) == wire.frame_bytes(wire.CMD_LEN) == 9
    assert enc.seq == 2 and a != b


@given(st.binary(max_size=200), st.integers(-2**31, 2**31 - 1), st.integers(0, 255))
def test_after_any_garbage_the_next_frame_after_a_delimiter_is_whole(junk, position, ack):
    """A frame following garbage and one 0x00 always decodes; garbage never decodes as
    a STATE with another position (the CRC)."""
    dec = wire.Decoder()
    _feed(dec, junk + b"\x00" + _state_frame(ack=ack, position=position))
    assert dec.position == position and dec.ack == ack
    assert dec.states >= 1


@pytest.mark.parametrize("in_place", [True, False], ids=["in place", "struct"])
@given(seq=st.integers(0, 255), ack=st.integers(0, 255), status=st.integers(0, 255),
       bad=st.integers(0, 255), position=st.integers(-2**31, 2**31 - 1),
       duty=st.integers(-2**15, 2**15 - 1))
def test_every_field_of_a_state_decodes_as_sent_either_way(in_place, seq, ack, status, bad,
                                                            position, duty):
    """The in-place reads (this little-endian host's path) and the struct path (a
    big-endian host's) give the fields the frame carries, extremes included."""
    if in_place and not wire._NATIVE_STATE:
        pytest.skip("a big-endian host decodes with struct")
    dec = wire.Decoder()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(wire, "_NATIVE_STATE", in_place)
        _feed(dec, _state_frame(seq, ack, status, bad, position, duty))
    assert (dec.states, dec.errors, dec.ack, dec.status, dec.bad_frames, dec.position,
            dec.duty, dec._last_seq) == (1, 0, ack, status, bad, position, duty, seq)


def test_decoding_a_state_calls_nothing_but_the_crc():
    """The tick's decode unpacks no tuple (struct.unpack_from made one a frame): the
    only C functions a STATE frame's decoding calls are the CRC and len()."""
    if not wire._NATIVE_STATE:
        pytest.skip("a big-endian host decodes with struct")
    dec = wire.Decoder()
    frame = bytearray(_state_frame())
    n = len(frame)
    dec.feed(frame, n)
    called = []

    def profile(frame_, event, arg):
        if event == "c_call":
            called.append(getattr(arg, "__qualname__", repr(arg)))

    sys.setprofile(profile)
    try:
        dec.feed(frame, n)
    finally:
        sys.setprofile(None)
    assert dec.states == 2 and dec.position == -123456
    assert set(called) - {"setprofile", "len"} == {"crc_hqx"}, called


def test_a_corrupted_frame_is_one_error_and_the_stream_goes_on():
    frame = bytearray(_state_frame(position=42))
    frame[5] ^= 0x01
    dec = wire.Decoder()
    _feed(dec, bytes(frame) + _state_frame(position=43))
    assert (dec.errors, dec.states, dec.position) == (1, 1, 43)


def test_sequence_gaps_are_counted():
    dec = wire.Decoder()
    _feed(dec, _state_frame(seq=1) + _state_frame(seq=2) + _state_frame(seq=5))
    assert dec.seq_gaps == 2


def test_the_loop_rate_limit_follows_from_the_frame_bytes():
    r = wire.max_loop_rate(1_000_000)
    assert (r["cmd_bytes"], r["state_bytes"]) == (9, 15)
    assert r["full_duplex_hz"] == pytest.approx(1e6 / 10 / 15)
    assert r["round_trip_hz"] == pytest.approx(1e6 / 10 / 24)


def test_a_rate_the_baud_cannot_carry_is_refused_before_anything_opens():
    with pytest.raises(ConfigError) as e:
        load_config(bundled_config("hapkit"), ["driver.baud=115200"])
    assert "1000 Hz is above what 115200 bit/s carries" in str(e.value)
    assert "at most 768 frames/s" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load_config(bundled_config("hapkit"), ["driver.watchdog=0.001"])
    assert "at least two loop periods" in str(e.value)


def test_the_bundled_serial_configs_load():
    for name in ("hapkit", "serial-paddle"):
        c = load_config(bundled_config(name))
        assert c.driver.kind == "serial" and c.loop.rate_hz == 1000
    hapkit = load_config(bundled_config("hapkit"))
    # 1928 counts a pulley turn through the 193.94/m transmission: 0.0107° of sector a count
    assert hapkit.device.counts_per_m == pytest.approx(1928 * 0.073152 /
                                                       (2 * 3.141592653589793 * 0.004191 * 0.09),
                                                       rel=1e-4)


def test_board_pacing_needs_a_whole_number_of_the_boards_ticks():
    ok = load_config(bundled_config("hapkit"), ["driver.pacing=board", "loop.rate_hz=2000",
                                                "driver.watchdog=0.005"])
    assert ok.driver.params.pacing == "board"
    with pytest.raises(ConfigError) as e:
        load_config(bundled_config("hapkit"), ["driver.pacing=board", "loop.rate_hz=3000"])
    assert "whole number of the board's 250 µs ticks" in str(e.value)
    # host pacing has no such rule
    load_config(bundled_config("hapkit"), ["loop.rate_hz=3000"])
