"""MCAP logs: lossless round trip, readable by mcap's own reader and Google's protobuf."""

import json
import os

import numpy as np
import pytest
from mcap.reader import make_reader

from hapticd.logs.format import (EVENTS_TOPIC, SAMPLE_SCHEMA, SAMPLES_TOPIC, decode_batch, encode_batch)
from hapticd.logs.writer import LogWriter
from hapticd.logs.reader import read_log
from hapticd.control.record import RECORD, RECORD_DTYPE, SIGNALS


def some_records(n, seed=1):
    rng = np.random.default_rng(seed)
    rec = np.zeros(n, RECORD_DTYPE)
    for name in RECORD_DTYPE.names:
        if rec[name].dtype.kind == "f":
            rec[name] = rng.standard_normal(n) * 10.0 ** rng.integers(-9, 3, n)
        else:
            rec[name] = rng.integers(0, 2**31, n)
    rec["tick"] = np.arange(n)
    rec["t_ns"] = np.arange(n) * 100_000
    rec["E"][3] = -0.0  # signed zero and specials survive bit for bit
    rec["x"][4] = np.nextafter(0.0, 1.0)
    return rec


def write_log(path, rec, batch=7):
    with LogWriter(path, batch=batch) as w:
        w.start({"hapticd": {"version": "test"}, "hapticd.config": {"loop.rate_hz": "10000"}},
                start_ns=1_700_000_000_000_000_000)
        w.add_batch(rec[:50])
        w.add_event(123, "warning", "note", "hello", tick=2)
        w.add_batch(rec[50:])
    return path


def test_record_layout_matches_the_numpy_dtype():
    assert RECORD.size == RECORD_DTYPE.itemsize
    buf = bytearray(RECORD.size)
    values = [i + 1 for i in range(len(SIGNALS))]
    RECORD.pack_into(buf, 0, *values)
    rec = np.frombuffer(bytes(buf), RECORD_DTYPE)[0]
    assert [rec[name] for name in RECORD_DTYPE.names] == values


def test_every_sample_reads_back_bit_for_bit(tmp_path):
    rec = some_records(123)
    log = read_log(write_log(tmp_path / "a.mcap", rec))
    assert len(log) == 123
    for name in RECORD_DTYPE.names:
        assert log[name].dtype == rec[name].dtype
        assert log[name].tobytes() == rec[name].tobytes(), name
    np.testing.assert_array_equal(log["t"], rec["t_ns"] * 1e-9)
    assert log.metadata["hapticd"]["version"] == "test"
    assert log.events[0]["message"] == "hello" and log.events[0]["tick"] == 2


def test_the_file_opens_in_mcap_s_reader_with_standard_encodings(tmp_path):
    path = write_log(tmp_path / "a.mcap", some_records(100), batch=10)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert topics[SAMPLES_TOPIC].message_encoding == "protobuf"
        assert summary.schemas[topics[SAMPLES_TOPIC].schema_id].name == SAMPLE_SCHEMA
        assert summary.schemas[topics[EVENTS_TOPIC].schema_id].encoding == "jsonschema"
        counts = summary.statistics.channel_message_counts
        assert counts[topics[SAMPLES_TOPIC].id] == 10  # 100 samples, 10 per message
        times = [m.log_time for _, _, m in reader.iter_messages(topics=[SAMPLES_TOPIC])]
        assert times == [1_700_000_000_000_000_000 + k * 1_000_000 for k in range(10)]
        events = [json.loads(m.data) for _, _, m in reader.iter_messages([EVENTS_TOPIC])]
        assert events[0]["level"] == 3 and events[0]["timestamp"]["sec"] == 1_700_000_000


def test_google_protobuf_decodes_our_messages_to_the_same_values(tmp_path):
    pytest.importorskip("google.protobuf")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    rec = some_records(40)
    path = write_log(tmp_path / "a.mcap", rec, batch=40)
    with open(path, "rb") as f:
        reader = make_reader(f)
        schema, _, message = next(reader.iter_messages(topics=[SAMPLES_TOPIC]))
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for proto in fds.file:
        pool.Add(proto)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(SAMPLE_SCHEMA))
    msg = cls.FromString(message.data)
    ours = decode_batch(message.data)
    for name in RECORD_DTYPE.names:
        np.testing.assert_array_equal(np.array(getattr(msg, name), dtype=rec[name].dtype),
                                      rec[name], err_msg=name)
        np.testing.assert_array_equal(ours[name], rec[name])
    assert cls.FromString(message.data).SerializeToString() == encode_batch(rec)


def test_unknown_fields_of_a_later_version_are_skipped():
    rec = some_records(5)
    extra = bytes([0x98, 0x06, 0x05]) + bytes([0xA1, 0x06]) + bytes(8)  # fields 99, 100
    out = decode_batch(encode_batch(rec) + extra)
    np.testing.assert_array_equal(out["x"], rec["x"])


def test_the_writer_holds_no_memory_per_chunk(tmp_path):
    """A chunk every flush: memory after 3000 more chunks is what it was (mcap's writer
    held a chunk index entry per chunk, ~400 B each: ~35 MB an hour at a chunk per 0.1 s);
    the finished file is indexed all the same."""
    import tracemalloc

    rec = some_records(20)
    path = tmp_path / "long.mcap"

    def chunk(k):
        r = rec.copy()
        r["tick"] += 20 * k
        r["t_ns"] += 20 * k * 100_000
        return r

    with LogWriter(path, batch=10, flush_interval=0.0) as w:
        w.start({"hapticd": {"version": "test"}}, start_ns=10**18)
        for k in range(500):
            w.add_batch(chunk(k))
        tracemalloc.start()
        before = tracemalloc.get_traced_memory()[0]
        for k in range(500, 3500):
            w.add_batch(chunk(k))
        grown = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
    assert grown < 60_000, f"{grown} bytes for 3000 chunks"
    assert os.listdir(tmp_path) == ["long.mcap"]  # the spilled index is gone
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.chunk_count == 3500 == len(summary.chunk_indexes)
        starts = [c.chunk_start_offset for c in summary.chunk_indexes]
        assert starts == sorted(starts) and len(set(starts)) == 3500
        t0 = 10**18 + 1000 * 20 * 100_000  # chunk 1000: a query through the index
        msgs = list(reader.iter_messages([SAMPLES_TOPIC], starting_at=t0,
                                         ending_before=t0 + 20 * 100_000))
        assert [m.log_time for _, _, m in msgs] == [t0, t0 + 10 * 100_000]
    log = read_log(path)
    assert len(log) == 3500 * 20 and log.finished and not log.problems
