"""Back-to-back daemon sessions leave nothing behind (issue 22, class 5).

The device process kept ~5.5 KB per session (a ``struct timespec`` class made for each
session's sleep, which ``ctypes.POINTER`` keeps for ever) and the daemon every session's
objects until a rare full collection (a callback holding its session: a cycle). Measured
here with the daemon's tracemalloc hook (:mod:`hapticd.realtime.memtrace`): the Python
memory both processes hold (after a full collection, CPython's method cache cleared: see
memtrace) after session 10 and after session 30, which must grow by less than 300 B per
session: now it does not grow (±2 KB in all); before, the device's grew 5.9 KB per
session. What the daemon's RSS does over hundreds of sessions, bounded caches and all,
is ``benchmarks/bench_memory.py --sessions``'s (docs/method/benchmarks.md).
"""

from __future__ import annotations

import ctypes
import time
import tracemalloc

from hapticd.daemon.client import call
from hapticd.realtime import memtrace
from hapticd.realtime.setup import make_sleep_until
from test_daemon import Served

BAR_BYTES_PER_SESSION = 300  # held after sessions 10 and 30 agree to ~2 KB in all


def test_a_session_s_sleep_leaves_nothing_behind():
    for _ in range(5):
        make_sleep_until("clock_nanosleep")
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(300):
            make_sleep_until("clock_nanosleep")(0)  # an absolute time long past: returns
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 300 * 100, f"{grown / 300:.0f} B per sleep made"  # before: ~5.5 KB
    assert len(getattr(ctypes, "_pointer_type_cache", {})) < 1000  # per class, not per call


def one_session(sock) -> None:
    """A 0.05 s session, start to end, over the control socket as the CLI speaks it."""
    call(sock, "session.start", {"duration": 0.05, "pc": "on"})
    give_up = time.monotonic() + 60
    while True:
        s = call(sock, "status")
        if s["session"] is None and s["state"] != "running":
            assert s["state"] == "idle", s
            return
        assert time.monotonic() < give_up, s
        time.sleep(0.02)


def test_back_to_back_sessions_leave_nothing_behind(tmp_path):
    traces = tmp_path / "traces"
    d = Served(tmp_path, "loop.rate_hz=1000", "realtime.wait=sleep", "realtime.priority=0",
               "live.enabled=false",
               env={memtrace.ENV_DIR: str(traces), memtrace.ENV_EVERY: "10"})
    try:
        for _ in range(30):
            one_session(d.sock)
            for f in d.logs.glob("*.mcap"):
                f.unlink()
    finally:
        assert d.stop() == 0
    for role in ("daemon", "device"):
        snaps = memtrace.snapshots(traces, role)
        assert sorted(snaps) == [1, 10, 20, 30], (role, sorted(snaps))
        held = {k: memtrace.traced_bytes(p) for k, p in snaps.items()}
        print(role, held)  # (pytest -s shows it)
        grown = held[30] - held[10]
        assert grown < 20 * BAR_BYTES_PER_SESSION, \
            f"the {role} process kept {grown / 20:.0f} B per session (sessions 10 to 30)"
