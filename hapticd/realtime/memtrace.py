"""A debugging hook: Python allocations of the daemon and the device process, per session.

Off unless the environment asks for it::

    HAPTICD_TRACEMALLOC=DIR [HAPTICD_TRACEMALLOC_EVERY=50] hapticd serve ...

Then each process that calls :func:`start` (the daemon's supervisor and its device
process) starts :mod:`tracemalloc` (25 frames) and :func:`session_ended` — called
between sessions, never on the tick path — writes a snapshot
``DIR/ROLE-PID-NNNNNN.tracemalloc`` after session 1 and every ``EVERY`` sessions, after
a full collection and with CPython's method cache cleared, so that it holds what the
program keeps, not garbage cycles awaiting the collector, the free lists of tuples and
floats, or the method cache's attribute names (4096 entries at most: each keeps the name
it was last looked up with, often a string of a past session's unpickled objects, ~60 B;
that is 0.25 MB at most, reached after some hundred sessions). Diff
two of them with ``python -m hapticd.realtime.memtrace OLD NEW``. Tracing slows every
allocation, which the loop's tick does not make; it is a tool, never for a real device.
"""

from __future__ import annotations

import gc
import os
import sys
import tracemalloc
from pathlib import Path

__all__ = ["start", "session_ended", "traced_bytes", "snapshots", "diff", "ENV_DIR",
           "ENV_EVERY"]

ENV_DIR = "HAPTICD_TRACEMALLOC"
ENV_EVERY = "HAPTICD_TRACEMALLOC_EVERY"
_state: dict = {"dir": None, "role": "", "every": 50, "n": 0}


def start(role: str) -> bool:
    """Start tracing in this process if ``HAPTICD_TRACEMALLOC`` names a directory."""
    where = os.environ.get(ENV_DIR)
    if not where:
        return False
    Path(where).mkdir(parents=True, exist_ok=True)
    try:
        every = max(int(os.environ.get(ENV_EVERY) or 50), 1)
    except ValueError:
        every = 50
    _state.update(dir=Path(where), role=role, every=every)
    tracemalloc.start(25)
    return True


def session_ended() -> None:
    """After a session (between sessions): a snapshot after the first and every EVERY-th."""
    if _state["dir"] is None:
        return
    _state["n"] += 1
    n = _state["n"]
    if n == 1 or n % _state["every"] == 0:
        _clear_type_cache()  # CPython's attribute-name cache: bounded (see below)
        gc.collect()  # cycles, and the free lists of tuples, floats...: what lives counts
        name = f"{_state['role']}-{os.getpid()}-{n:06d}.tracemalloc"
        tracemalloc.take_snapshot().dump(str(_state["dir"] / name))


def _clear_type_cache() -> None:
    clear = getattr(sys, "_clear_internal_caches", None) or \
        getattr(sys, "_clear_type_cache", None)
    if clear is not None:
        clear()


def traced_bytes(path: str | Path) -> int:
    """Bytes a dumped snapshot holds, tracemalloc's own frames left out."""
    snap = tracemalloc.Snapshot.load(str(path)).filter_traces(
        [tracemalloc.Filter(False, tracemalloc.__file__)])
    return sum(s.size for s in snap.statistics("filename"))


def snapshots(directory: str | Path, role: str) -> dict[int, Path]:
    """``{session number: snapshot}`` of ``role`` (daemon, device) in ``directory``."""
    return {int(p.stem.rsplit("-", 1)[1]): p
            for p in sorted(Path(directory).glob(f"{role}-*.tracemalloc"))}


def diff(old: str, new: str, top: int = 15) -> None:
    """Print the ``top`` allocation sites (by traceback) that grew most from old to new."""
    a, b = tracemalloc.Snapshot.load(old), tracemalloc.Snapshot.load(new)
    keep = [tracemalloc.Filter(False, tracemalloc.__file__)]
    a, b = a.filter_traces(keep), b.filter_traces(keep)
    total = sum(s.size for s in b.statistics("filename")) - \
        sum(s.size for s in a.statistics("filename"))
    print(f"{old} -> {new}: {total:+d} B traced")
    for stat in b.compare_to(a, "traceback")[:top]:
        print(f"{stat.size_diff:+9d} B {stat.count_diff:+6d} blocks")
        for line in stat.traceback.format(limit=8, most_recent_first=True):
            print("    " + line)


if __name__ == "__main__":
    diff(*sys.argv[1:3])
