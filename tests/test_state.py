"""The per-sample /hapticd/state topic: decoded by the official mcap + protobuf stack,
equal to the lossless samples at its ticks, written in bulk exactly as mcap's own
add_message would, shipped as .proto files; old logs (without it) still read."""

import re
from importlib import resources

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from hapticd.config import ConfigError, load_config
from hapticd.control.flags import FLAGS
from hapticd.control.record import RECORD_DTYPE
from hapticd.logs.bulk import add_fixed_messages
from hapticd.logs.format import (EVENTS_TOPIC, LOG_SCHEMA, SAMPLE_SCHEMA, SAMPLE_SCHEMA_DATA,
                                 SAMPLES_TOPIC, encode_batch)
from hapticd.logs.reader import read_log
from hapticd.logs.state import (MESSAGE_BYTES, STATE_FIELDS, STATE_SCHEMA, STATE_SCHEMA_DATA,
                                STATE_TOPIC, decode_state, decode_states, encode_states,
                                read_states, state_every)
from hapticd.logs.writer import LogWriter
from hapticd.runs.offline import run_wall_hit


def _records(n: int, first: int = 0) -> np.ndarray:
    rng = np.random.default_rng(first)
    r = np.zeros(n, RECORD_DTYPE)
    r["tick"] = np.arange(first, first + n)
    r["t_ns"] = r["tick"] * 100_000
    for name in ("x", "v_e", "v_c", "v_m", "f_e", "f_c", "f_h", "current", "E", "dE"):
        r[name] = rng.normal(size=n)
    r["counts"] = rng.integers(-10**6, 10**6, n)
    r["flags"] = rng.integers(0, 64, n)
    r["lateness_ns"] = rng.integers(0, 10**5, n)
    return r


def test_an_offline_run_logs_state_at_log_state_rate_decoded_by_mcap_protobuf(tmp_path):
    from mcap_protobuf.decoder import DecoderFactory

    cfg = load_config(None, ["protocol.duration=0.05", "log.state_rate=2000"])
    report = run_wall_hit(cfg, True, tmp_path)
    log = read_log(report.log_path)
    assert STATE_TOPIC in log.channels and len(log) == 500
    with open(report.log_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got = [(m.log_time, msg) for _, _, m, msg in reader.iter_decoded_messages(
            topics=[STATE_TOPIC])]
    assert [m.tick for _, m in got] == list(range(0, 500, 5))  # 10 kHz / 2 kHz
    start_ns = int(log.run["start_ns"])
    for t, m in got:
        i = m.tick
        assert t == start_ns + int(log["t_ns"][i])
        for name in RECORD_DTYPE.names:
            if name != "t_ns":
                assert getattr(m, name) == log[name][i], name
        assert m.t == log["t"][i]
        for flag, bit in FLAGS.items():
            assert getattr(m, flag) == bool(log["flags"][i] & bit)


@pytest.mark.parametrize("rate, state_rate, every", [
    (10000, 1000, 10), (10000, 10000, 1), (10000, 1e6, 1), (1000, 300, 3), (1000, 1, 1000)])
def test_state_every_is_the_rate_ratio_rounded_and_at_least_one(rate, state_rate, every):
    assert state_every(rate, state_rate) == every


def test_log_state_rate_is_validated():
    with pytest.raises(ConfigError, match="log.state_rate"):
        load_config(None, ["log.state_rate=0"])


@pytest.mark.parametrize("chunk_size", [4 << 20, 20_000])
def test_the_bulk_path_writes_what_add_message_would(tmp_path, chunk_size):
    recs = _records(3000)
    t_ns, data = encode_states(recs, 7)
    files = {}
    for how in ("bulk", "one by one", "mixed"):
        path = files[how] = tmp_path / f"{how}.mcap"
        with open(path, "wb") as f:
            w = Writer(f, chunk_size=chunk_size)
            w.start()
            cid = w.register_channel(STATE_TOPIC, "protobuf",
                                     w.register_schema(STATE_SCHEMA, "protobuf",
                                                       STATE_SCHEMA_DATA))
            for a in range(0, len(t_ns), 100):
                b = min(a + 100, len(t_ns))
                if how == "bulk" or (how == "mixed" and a % 200):  # mixed: block, one by one, ...
                    add_fixed_messages(w, cid, t_ns[a:b], data[a * MESSAGE_BYTES:
                                                               b * MESSAGE_BYTES],
                                       MESSAGE_BYTES, a)
                else:
                    for k in range(a, b):
                        t = int(t_ns[k])
                        w.add_message(cid, t, data[k * MESSAGE_BYTES:(k + 1) * MESSAGE_BYTES],
                                      t, k)
            w.finish()
    if chunk_size > len(data) * 2:  # one chunk: the same bytes (its message index too)
        assert files["bulk"].read_bytes() == files["one by one"].read_bytes()
        assert files["mixed"].read_bytes() == files["one by one"].read_bytes()
    # several: a block closes its chunk after its last message, add_message after the
    # message that crossed chunk_size; mcap's reader, by the index, reads the same
    seen = {}
    for how, path in files.items():
        with open(path, "rb") as f:
            reader = make_reader(f)
            msgs = list(reader.iter_messages(topics=[STATE_TOPIC]))
            assert reader.get_summary().statistics.message_count == len(t_ns)
            seen[how] = [(m.log_time, m.sequence, m.data) for _, _, m in msgs]
    assert seen["bulk"] == seen["one by one"] == seen["mixed"]
    assert [m.sequence for _, _, m in msgs] == list(range(len(t_ns)))
    assert decode_state(msgs[3][2].data)["tick"] == recs["tick"][21]


def test_the_shipped_proto_files_match_the_encoders():
    from google.protobuf import descriptor_pb2

    types = {1: "double", 7: "fixed32", 16: "sfixed64", 8: "bool"}
    proto_dir = resources.files("hapticd.logs") / "proto" / "hapticd"
    for data, name in ((SAMPLE_SCHEMA_DATA, "sample_batch.proto"),
                       (STATE_SCHEMA_DATA, "state.proto")):
        text = (proto_dir / name).read_text()
        declared = re.findall(r"^\s+(repeated )?(\w+) (\w+) = (\d+);", text, re.M)
        fd = descriptor_pb2.FileDescriptorSet.FromString(data).file[0]
        assert fd.package == "hapticd" and f"message {fd.message_type[0].name} {{" in text
        assert [(bool(rep), typ, n, int(num)) for rep, typ, n, num in declared] == [
            (f.label == 3, types[f.type], f.name, f.number) for f in fd.message_type[0].field]
    assert [n for _, n, _ in STATE_FIELDS][:4] == ["tick", "t", "counts", "x"]


def test_a_log_without_the_state_channel_still_reads(tmp_path):
    """The layout of hapticd 0.1.0's logs: samples and events only."""
    path = tmp_path / "old.mcap"
    recs = _records(1000)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(library="hapticd 0.1.0")
        sid = w.register_channel(SAMPLES_TOPIC, "protobuf",
                                 w.register_schema(SAMPLE_SCHEMA, "protobuf", SAMPLE_SCHEMA_DATA))
        w.register_channel(EVENTS_TOPIC, "json",
                           w.register_schema("foxglove.Log", "jsonschema", LOG_SCHEMA))
        w.add_metadata("hapticd", {"version": "0.1.0", "rate_hz": "10000.0"})
        for i in range(0, 1000, 100):
            t = int(recs["t_ns"][i])
            w.add_message(sid, t, encode_batch(recs[i:i + 100]), t, i // 100)
        w.finish()
    log = read_log(path)
    assert len(log) == 1000 and STATE_TOPIC not in log.channels
    np.testing.assert_array_equal(log.records(), recs)


def test_the_reader_reads_the_samples_not_the_state(tmp_path):
    path = tmp_path / "new.mcap"
    recs = _records(2000)
    with LogWriter(path, state_every=1) as w:  # full rate: as many state messages as ticks
        w.start({})
        w.add_batch(recs)
    log = read_log(path)
    np.testing.assert_array_equal(log.records(), recs)
    assert set(log.streams) == {SAMPLES_TOPIC}


def test_decode_states_is_encode_states_backwards(tmp_path):
    recs = _records(1000)
    t_ns, data = encode_states(recs, 4)
    cols = decode_states(data)
    picked = recs[::4]
    for name in RECORD_DTYPE.names:
        if name != "t_ns":
            np.testing.assert_array_equal(cols[name], picked[name])
    np.testing.assert_array_equal(cols["contact"], (picked["flags"] & 4) != 0)
    with pytest.raises(ValueError, match="whole number"):
        decode_states(data[:-1])
    path = tmp_path / "s.mcap"
    with LogWriter(path, state_every=4) as w:
        w.start({}, start_ns=10**18)
        w.add_batch(recs)
    back = read_states(str(path))
    np.testing.assert_array_equal(back["x"], picked["x"])
    np.testing.assert_array_equal(back["log_time"], 10**18 + picked["t_ns"])
