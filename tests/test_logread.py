"""Reading logs back: the fast reader agrees with mcap's reader; damaged and foreign files.

Every damaged-file case reads what can be trusted, says what was lost, and never touches
the input.
"""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from conftest import HAPTICD
from hapticd.logs.format import (EVENTS_TOPIC, SAMPLE_SCHEMA, SAMPLE_SCHEMA_DATA, SAMPLES_TOPIC, decode_batch, encode_batch)
from hapticd.logs.reader import (LogDamagedWarning, LogError, LogFormatError, NotHapticdLogError, NotMcapError, read_log)
from hapticd.logs.writer import LogWriter
from hapticd.control.record import RECORD_DTYPE
from test_log import some_records


def mcap_columns(path, topic=SAMPLES_TOPIC):
    """Every message decoded one by one through mcap's own reader: the reference."""
    cols = {}
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[topic], log_time_order=False):
            for name, col in decode_batch(message.data).items():
                cols.setdefault(name, []).append(col)
    return {name: np.concatenate(parts) for name, parts in cols.items()}


def assert_same(log_signals, reference):
    assert list(log_signals) == list(reference)
    for name, col in reference.items():
        assert log_signals[name].dtype == col.dtype, name
        assert log_signals[name].tobytes() == col.tobytes(), name


def chunked_log(path, n=5000, batch=100, per_flush=700, events_every=3):
    """A log with many chunks (one per add_batch), odd batch remainders, events between."""
    rec = some_records(n)
    with LogWriter(path, batch=batch, flush_interval=0.0) as w:
        w.start({"hapticd": {"version": "test"}}, start_ns=10**18)
        for k, i in enumerate(range(0, n, per_flush)):
            w.add_batch(rec[i:i + per_flush])
            if k % events_every == 0:
                w.add_event(i * 100_000, "info", "note", f"at {i}", tick=i)
    return path, rec


def test_a_real_run_reads_the_same_as_through_mcap_s_reader(cli, tmp_path):
    p = cli("run", "--duration", "0.3", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for path in sorted(tmp_path.glob("*.mcap")):
        log = read_log(path)
        assert len(log) == 3000 and log.finished and not log.problems
        assert_same(log.signals, mcap_columns(path))
        assert [e["kind"] for e in log.events] == ["start", "stop"]
        assert log.metadata["hapticd"]["log_format"] == "1"
        assert log.config().loop.rate_hz == 10000.0


@pytest.mark.parametrize("batch,per_flush", [(100, 700), (7, 50), (1, 13), (1000, 5000)])
def test_many_chunks_odd_batches_and_events_read_bit_for_bit(tmp_path, batch, per_flush):
    path, rec = chunked_log(tmp_path / "a.mcap", batch=batch, per_flush=per_flush)
    log = read_log(path)
    assert log.chunks > 1 or per_flush == 5000
    assert_same(log.signals, mcap_columns(path))
    for name in RECORD_DTYPE.names:
        assert log[name].tobytes() == rec[name].tobytes()
    assert [e["tick"] for e in log.events] == list(range(0, 5000, per_flush * 3))
    assert log.records().tobytes() == rec.tobytes()


def test_only_the_signals_asked_for(tmp_path):
    path, rec = chunked_log(tmp_path / "a.mcap")
    log = read_log(path, signals=["x", "E"])
    assert list(log.signals) == ["x", "E"]
    np.testing.assert_array_equal(log["E"], rec["E"])
    with pytest.raises(LogError, match="unknown signal.*nope; signals: tick, t_ns"):
        read_log(path, signals=["nope"])


def test_messages_outside_chunks_and_uncompressed_chunks(tmp_path):
    rec = some_records(250)
    for chunking, compression in ((False, "none"), (True, "none")):
        path = tmp_path / f"plain-{chunking}.mcap"
        from mcap.writer import CompressionType
        with open(path, "wb") as f:
            w = Writer(f, use_chunking=chunking, compression=CompressionType.NONE)
            w.start()
            sid = w.register_schema(SAMPLE_SCHEMA, "protobuf", SAMPLE_SCHEMA_DATA)
            cid = w.register_channel(SAMPLES_TOPIC, "protobuf", sid)
            for i in range(0, 250, 60):
                w.add_message(cid, i, encode_batch(rec[i:i + 60]), i)
            w.finish()
        log = read_log(path)
        assert not log.problems
        assert log["x"].tobytes() == rec["x"].tobytes()


def test_a_message_with_another_layout_in_the_middle_of_a_run(tmp_path):
    """Equal-length messages whose field order differs fall back to one-by-one decoding."""
    rec = some_records(30)
    a = encode_batch(rec[:10])
    b = encode_batch(rec[10:20])
    # swap the first two fields of b (tick and t_ns): same length, other layout
    cols = decode_batch(b)
    n1 = len(cols["tick"].tobytes()) + 2
    b = b[n1:2 * n1] + b[:n1] + b[2 * n1:]
    assert len(a) == len(b)
    path = tmp_path / "x.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(SAMPLE_SCHEMA, "protobuf", SAMPLE_SCHEMA_DATA)
        cid = w.register_channel(SAMPLES_TOPIC, "protobuf", sid)
        for i, data in enumerate((a, b, encode_batch(rec[20:]))):
            w.add_message(cid, i, data, i)
        w.finish()
    log = read_log(path)
    assert log["tick"].tobytes() == rec["tick"].tobytes()
    assert log["t_ns"].tobytes() == rec["t_ns"].tobytes()
    assert log["E"].tobytes() == rec["E"].tobytes()


# -- damaged and foreign files --------------------------------------------------------
def chunk_ends(path, starts=False):
    """Byte offset where each chunk record ends (or starts)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        out.append(ci.chunk_start_offset + (0 if starts else ci.chunk_length))
    return out


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_log_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path):
    path, rec = chunked_log(tmp_path / "full.mcap", n=7000, per_flush=1000, events_every=99)
    data = path.read_bytes()
    ends = chunk_ends(path)
    assert len(ends) == 7
    cuts = [ends[0] - 1, ends[0], ends[0] + 5, (ends[2] + ends[3]) // 2, ends[5] + 1,
            len(data) - 30, len(data) - 1]
    for cut in cuts:
        cut_path = tmp_path / f"cut-{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        before = digest(cut_path)
        complete = sum(1 for e in ends if e <= cut)
        if complete == 0:
            with pytest.raises(LogError, match="cut off before its first complete chunk"):
                read_log(cut_path)
            continue
        with pytest.warns(LogDamagedWarning) as caught:
            log = read_log(cut_path)
        assert not log.finished if cut < len(data) - 30 else True
        assert len(log) == 1000 * complete, cut
        assert log["x"].tobytes() == rec["x"][:len(log)].tobytes()
        text = " ".join(str(w.message) for w in caught)
        assert str(cut_path) in text
        assert ("cut off" in text or "without MCAP's footer" in text), text
        if not log.finished:
            assert f"hapticd recover {cut_path}" in text
        assert digest(cut_path) == before


def test_a_chunk_that_fails_its_crc_is_skipped_and_the_rest_read(tmp_path):
    path, rec = chunked_log(tmp_path / "a.mcap", n=3000, per_flush=1000)
    data = bytearray(path.read_bytes())
    data[chunk_ends(path, starts=True)[1] + 200] ^= 0xFF  # the second chunk's data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.warns(LogDamagedWarning, match="chunk at byte"):
        log = read_log(bad)
    assert len(log) == 2000
    np.testing.assert_array_equal(log["tick"], np.r_[0:1000, 2000:3000])


def test_not_mcap_empty_file_and_missing_file(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("x,v\n1,2\n")
    with pytest.raises(NotMcapError, match=r"notes.mcap: not an MCAP file: it starts with"):
        read_log(text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(NotMcapError, match="empty file"):
        read_log(empty)
    with pytest.raises(LogError, match="nope.mcap: cannot read: No such file"):
        read_log(tmp_path / "nope.mcap")


def test_a_log_of_a_newer_format_is_refused_naming_both_versions(tmp_path):
    path = tmp_path / "future.mcap"
    with LogWriter(path) as w:
        w.start({"hapticd": {"version": "9.0.0", "log_format": "7"}})
        w.add_batch(some_records(10))
    with pytest.raises(LogFormatError, match=r"log format 7 \(written by hapticd 9.0.0\);"
                                             r" this hapticd .* reads log format 1"):
        read_log(path)


def test_an_mcap_file_without_hapticd_channels_is_named_as_such(tmp_path):
    path = tmp_path / "ros.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00hi", 1)
        w.finish()
    with pytest.raises(NotHapticdLogError,
                       match=r"without hapticd's /hapticd/samples channel.*"
                             r"/chatter \(std_msgs/String, cdr\)"):
        read_log(path)
    wrong = tmp_path / "wrong.mcap"
    with open(wrong, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("other.Batch", "jsonschema", b"{}")
        cid = w.register_channel(SAMPLES_TOPIC, "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(NotHapticdLogError, match=r"holds other.Batch \(json\); hapticd "
                                                 r"reads hapticd.SampleBatch \(protobuf\)"):
        read_log(wrong)


def test_the_file_left_by_a_sigkilled_hapticd_run_reads_to_its_last_flush(tmp_path):
    """A real `hapticd run` process, killed with SIGKILL mid-run."""
    exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
    proc = subprocess.Popen(exe + ["run", "--pc", "on", "--duration", "600", "--out",
                                   str(tmp_path)], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            logs = list(tmp_path.glob("*.mcap"))
            if logs and logs[0].stat().st_size > 300_000:  # a few chunks flushed
                break
            time.sleep(0.05)
        else:
            pytest.fail("the run wrote no log")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    (path,) = logs
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_log(path)
    assert not log.finished and log.chunks >= 1
    assert any("writer did not finish" in str(w.message) for w in caught)
    n = len(log)
    assert n > 10000
    np.testing.assert_array_equal(log["tick"], np.arange(n))
    # the sim is deterministic: the first second equals a run of one second
    ref = tmp_path / "ref"
    p = subprocess.run(exe + ["run", "--pc", "on", "--out", str(ref)], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    (ref_path,) = ref.glob("*.mcap")
    ref_log = read_log(ref_path)
    for name in ("counts", "x", "v_e", "v_m", "E", "flags"):
        assert log[name][:10000].tobytes() == ref_log[name].tobytes(), name
    assert "hapticd.summary" not in log.metadata
    assert json.loads(json.dumps(log.events))[0]["kind"] == "start"


# -- recover --------------------------------------------------------------------------
def test_recover_writes_a_finished_copy_that_mcap_reads(cli, tmp_path):
    path, rec = chunked_log(tmp_path / "full.mcap", n=7000, per_flush=1000)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:chunk_ends(path)[4] + 3])
    before = digest(cut)
    p = cli("recover", str(cut))
    assert p.returncode == 0, p.stderr
    out = tmp_path / "derived" / "cut-recovered.mcap"  # out of a glob of the run logs
    assert f"wrote {out}: 5000 samples" in p.stdout
    assert "hapticd: warning:" in p.stderr and "cut off at byte" in p.stderr
    assert digest(cut) == before
    with open(out, "rb") as f:  # finished: mcap's seeking reader uses its summary
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count > 0
    assert_same(read_log(out).signals, mcap_columns(out))
    fixed = read_log(out)
    assert fixed.finished and not fixed.problems
    assert fixed["x"].tobytes() == rec["x"][:5000].tobytes()
    assert fixed.metadata["hapticd"]["version"] == "test"
    assert fixed.metadata["hapticd.recovery"]["samples"] == "5000"
    assert "cut off" in fixed.metadata["hapticd.recovery"]["problems"]
    assert [e["tick"] for e in fixed.events] == [0, 3000]
    # an intact log: nothing to do, nothing written
    p = cli("recover", str(out), "-o", str(tmp_path / "again.mcap"))
    assert p.returncode == 0 and "nothing to recover" in p.stdout
    assert not (tmp_path / "again.mcap").exists()
    p = cli("recover", str(cut), "-o", str(cut))
    assert p.returncode == 2 and "never writes over its input" in p.stderr
    p = cli("recover", str(tmp_path / "nope.mcap"))
    assert p.returncode == 2 and "cannot read" in p.stderr


def test_a_sigkilled_run_s_log_recovers_into_a_finished_log(cli, tmp_path):
    exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
    proc = subprocess.Popen(exe + ["run", "--pc", "off", "--duration", "600", "--out",
                                   str(tmp_path)], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            logs = list(tmp_path.glob("*.mcap"))
            if logs and logs[0].stat().st_size > 200_000:
                break
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    (path,) = logs
    p = cli("recover", str(path), "-o", str(tmp_path / "fixed.mcap"))
    assert p.returncode == 0, p.stderr
    fixed = read_log(tmp_path / "fixed.mcap")
    assert fixed.finished and len(fixed) > 5000  # 200 KB: several 0.1 s chunks
    np.testing.assert_array_equal(fixed["tick"], np.arange(len(fixed)))
    with open(tmp_path / "fixed.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count > 0
    p = cli("info", str(tmp_path / "fixed.mcap"))
    assert p.returncode == 0 and "finished)" in p.stdout
