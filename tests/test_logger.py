"""The logger process on its own: it drains a ring it did not create, logs a full ring as
a gap, and finishes the file when the producer says it is done."""

import os

import numpy as np

from hapticd.realtime.child import Child
from hapticd.logs.reader import read_log
from hapticd.realtime.logger import LoggerJob
from hapticd.control.record import RECORD
from hapticd.realtime.ring import Ring, RingSink


def test_a_full_ring_is_logged_as_a_gap_and_every_other_sample_is_kept(tmp_path):
    ring = Ring.create(batch=4, slots=2, directory=tmp_path)
    path = tmp_path / "log.mcap"
    job = LoggerJob(ring_path=str(ring.path), log_path=str(path), compression="zstd",
                    batch=100, flush_interval=0.1, rate_hz=10000, ticks_planned=4000,
                    late_ns=100_000, wait="test", drain_interval=0.01)
    logger = Child("hapticd.realtime.logger:logger_main", job, "logger")
    kind, pid, _setup = logger.conn.recv()
    assert kind == "attached" and ring.consumer_pid == pid
    logger.conn.send(("start", {"hapticd": {"mode": "test"}}, 0, [], {"sched_fifo": "off"}))
    sink = RingSink(ring)
    buf, base = sink.begin()
    for tick in range(4000):  # far faster than a logger that looks every 10 ms
        RECORD.pack_into(buf, base + (tick % 4) * RECORD.size, tick, tick * 100_000, 0,
                         *([0.0] * 10), 0, 0, 1)
        if tick % 4 == 3:
            buf, base = sink.commit(4)
    sink.close()
    dropped = ring.dropped
    assert dropped > 0
    report = {"ticks": 4000, "ticks_run": 4000, "late": 0, "missed": 0,
              "max_lateness_ns": 0, "max_late_run": 0, "fault": None, "fault_tick": None,
              "wall_time": 0.4, "cpu_time": 0.2, "driver_state": "open"}
    logger.conn.send(("finish", report))
    kind, result = logger.conn.recv()
    assert kind == "finished" and logger.join(30) == 0
    log = read_log(path)
    assert len(log) == result.samples == 4000 - dropped
    gaps = [e for e in log.events if e["kind"] == "gap"]
    assert sum(int(e["message"].split()[2]) for e in gaps) == dropped
    first_gap = gaps[0]["tick"]  # the gap starts where the logged ticks jump
    assert first_gap - 1 in log["tick"] and first_gap not in log["tick"]
    assert np.all(np.diff(log["tick"]) >= 1)
    timing = log.metadata["hapticd.realtime.timing"]
    assert timing["dropped"] == str(dropped) and timing["setup.sched_fifo"] == "off"
    ring.close()
    assert os.listdir(tmp_path) == ["log.mcap"]
