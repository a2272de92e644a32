"""Memory over a long session: RSS of every hapticd process, sampled, as growth per hour;
or over many short sessions, back to back: growth per session.

    python benchmarks/bench_memory.py [--minutes 10] [--rate 10000] [--every 5]
        [--warmup 30] [--set SECTION.KEY=VALUE ...] [--logs DIR]
    python benchmarks/bench_memory.py --sessions 200 [--session-seconds 0.05]
        [--tracemalloc] [--rate 10000] [--set ...]

``--sessions N``: N sessions of ``--session-seconds`` one after the other, each started
and awaited over the control socket as the CLI does (``hapticd.daemon.client.call``), its
log removed after it. After each, the RSS of the supervisor and of the device process;
printed: RSS after session 1, N/2 and N, and a line fitted over the second half, in KB
per session, against the bar of at most 1 KB per session (1000 sessions: under 1 MB).
``--tracemalloc`` also runs the daemon with ``HAPTICD_TRACEMALLOC`` (see
:mod:`hapticd.realtime.memtrace`) and prints the Python memory each process holds at
sessions 1, N/2 and N, and its growth per session over the second half; RSS is then
inflated by the tracing itself.

Starts ``hapticd serve`` on the sim driver (its own socket and log directory in a temp
dir), starts one session of ``--minutes`` at ``--rate`` Hz and samples the resident set
size (VmRSS, /proc/PID/status) of the supervisor, the device (real-time) process and the
session's logger every ``--every`` s. After ``--warmup`` s (imports, the ring, the first
chunks, the allocator settling) it fits a line to each process's RSS and prints, per
process: RSS at the end of the warm-up and at the end, the largest, and the slope in
MB per hour, against the bar of issue 10: at most 2 MB/h in any process at 10 kHz.

The loop sleeps (``realtime.wait=sleep``, priority 0) so that a long run does not take a
CPU from a shared machine; the memory paths (ring, logger, MCAP writer) are the same as
with spinning.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BAR_MB_PER_H = 2.0
BAR_KB_PER_SESSION = 1.0
GENTLE = ["realtime.wait=sleep", "realtime.priority=0", "realtime.overrun_lateness_ms=0",
          "realtime.overrun_late_ticks=0", "realtime.affinity=false",
          "safety.workspace_min=-1000", "safety.workspace_max=1000",
          "safety.velocity_limit=1000000", "safety.max_jump=1000"]


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def stop_serve(serve: subprocess.Popen, err) -> None:
    """SIGTERM to the daemon, a minute for it to finish its logs, then SIGKILL."""
    serve.send_signal(signal.SIGTERM)
    try:
        serve.wait(60)
    except subprocess.TimeoutExpired:
        os.killpg(serve.pid, signal.SIGKILL)
    err.close()


def children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


_EXE = Path(sys.executable).with_name("hapticd")
CMD = [str(_EXE)] if _EXE.exists() else [sys.executable, "-m", "hapticd"]


def hapticd(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(CMD + list(args), capture_output=True, text=True, timeout=timeout)


def growth_per_session(kb: list[int], half: int) -> float | None:
    """RSS growth (KB per session) of a line fitted over sessions ``half + 1`` to the
    last; None with fewer than 3 of them to fit (fewer than 5 sessions in all)."""
    if len(kb) - half < 3:
        return None
    return float(np.polyfit(np.arange(half, len(kb)), np.array(kb[half:], float), 1)[0])


def too_few(n: int, half: int) -> str:
    return (f"n/a (a fit over sessions {half + 1}-{n} needs 3 of them: run --sessions 5 "
            f"or more)")


def sessions(a: argparse.Namespace) -> int:
    """``--sessions N``: back-to-back sessions, RSS (and traced memory) per session."""
    from hapticd.daemon.client import call
    from hapticd.realtime import memtrace

    tmp = tempfile.TemporaryDirectory(prefix="hapticd-mem-")
    sock = Path(tmp.name) / "mem.sock"
    logs = Path(a.logs or Path(tmp.name) / "logs")
    traces = Path(tmp.name) / "traces"
    env = dict(os.environ)
    if a.tracemalloc:
        env.update({memtrace.ENV_DIR: str(traces),
                    memtrace.ENV_EVERY: str(max(a.sessions // 2, 1))})
    sets = [f"loop.rate_hz={a.rate:g}", f"log.dir={logs}", "live.enabled=false", *GENTLE,
            *a.overrides]
    err = open(Path(tmp.name) / "serve.err", "w")
    serve = subprocess.Popen([*CMD, "serve", "--socket", str(sock),
                              *[x for s in sets for x in ("--set", s)]], env=env,
                             stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    rss: dict[str, list[int]] = {"supervisor": [], "device": []}
    t0 = time.monotonic()
    try:
        give_up = time.monotonic() + 60
        while True:
            try:
                device = call(sock, "status")["device_process"]
                break
            except Exception:
                if serve.poll() is not None or time.monotonic() > give_up:
                    print(open(err.name).read(), file=sys.stderr)
                    return 1
                time.sleep(0.2)
        for i in range(a.sessions):
            call(sock, "session.start", {"duration": a.session_seconds, "pc": "on"})
            while True:
                s = call(sock, "status")
                if s["session"] is None and s["state"] != "running":
                    break
                time.sleep(0.02)
            if s["state"] != "idle":
                print(f"session {i + 1} left the daemon {s['state']}: {s.get('fault')}",
                      file=sys.stderr)
                return 1
            for f in logs.glob("*.mcap"):
                f.unlink()
            for name, pid in (("supervisor", serve.pid), ("device", device)):
                rss[name].append(rss_kb(pid) or 0)
    finally:
        stop_serve(serve, err)
    n, half = a.sessions, max(a.sessions // 2, 1)  # (one session: after 1 is after half)
    print(f"{n} sessions of {a.session_seconds:g} s at {a.rate:g} Hz, back to back, in "
          f"{time.monotonic() - t0:.0f} s; RSS after each; growth fitted over sessions "
          f"{half + 1}-{n}")
    print(f"{'process':<12}{'after 1':>11}{f'after {half}':>12}{f'after {n}':>12}"
          f"{'growth':>16}  bar <= {BAR_KB_PER_SESSION:g} KB/session")
    worst = None
    for name, kb in rss.items():
        slope = growth_per_session(kb, half)
        figures = (f"{kb[0] / 1024:>8.2f} MB{kb[half - 1] / 1024:>9.2f} MB"
                   f"{kb[-1] / 1024:>9.2f} MB")
        if slope is None:
            print(f"{name:<12}{figures}  {too_few(n, half)}")
            continue
        worst = max(0.0 if worst is None else worst, slope)  # as ever: at least 0
        print(f"{name:<12}{figures}{slope:>+9.2f} KB/ses.  "
              f"{'met' if slope <= BAR_KB_PER_SESSION else 'NOT MET'}")
    if a.tracemalloc:
        print("Python memory held (tracemalloc), after session:")
        for role in ("daemon", "device"):
            snaps = memtrace.snapshots(traces, role)
            held = {k: memtrace.traced_bytes(p) for k, p in snaps.items()}
            marks = "  ".join(f"{k}: {v / 1024:.1f} KB" for k, v in held.items())
            late = [k for k in held if k >= half]
            per = (f"{(held[late[-1]] - held[late[0]]) / max(late[-1] - late[0], 1):+.0f} "
                   f"B/session over the second half" if len(late) >= 2 else
                   f"growth n/a (fewer than 2 snapshots from session {half} on)")
            print(f"  {role:<8}{marks}   {per}")
    if worst is None:
        print(f"worst RSS growth {too_few(n, half)}")
    else:
        print(f"worst RSS growth {worst:+.2f} KB/session ({worst:+.0f} KB over 1000 "
              f"sessions)")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="session length (default 10)")
    ap.add_argument("--rate", type=float, default=10000.0, help="loop rate, Hz")
    ap.add_argument("--every", type=float, default=5.0, help="s between RSS samples")
    ap.add_argument("--warmup", type=float, default=30.0, help="s left out of the fit")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="SECTION.KEY=VALUE")
    ap.add_argument("--logs", help="log directory (default: a temp dir, removed)")
    ap.add_argument("--sessions", type=int, default=0,
                    help="N back-to-back sessions instead of one long one")
    ap.add_argument("--session-seconds", type=float, default=0.05,
                    help="length of each of --sessions (default 0.05 s)")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="with --sessions: the Python memory each process holds, too")
    a = ap.parse_args()
    if a.sessions:
        return sessions(a)

    tmp = tempfile.TemporaryDirectory(prefix="hapticd-mem-")
    sock = Path(tmp.name) / "mem.sock"
    logs = Path(a.logs or Path(tmp.name) / "logs")
    sets = [f"loop.rate_hz={a.rate:g}", f"log.dir={logs}", *GENTLE, *a.overrides]
    exe = Path(sys.executable).with_name("hapticd")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "hapticd"]
    err = open(Path(tmp.name) / "serve.err", "w")
    serve = subprocess.Popen([*cmd, "serve", "--socket", str(sock),
                              *[x for s in sets for x in ("--set", s)]],
                             stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        give_up = time.monotonic() + 60
        while hapticd("status", "--socket", str(sock)).returncode != 0:
            if serve.poll() is not None or time.monotonic() > give_up:
                print(open(err.name).read(), file=sys.stderr)
                return 1
            time.sleep(0.2)
        seconds = a.minutes * 60
        device = children(serve.pid)  # before the session: the device process only
        p = hapticd("session", "start", "--socket", str(sock), "--pc", "on",
                    "--duration", f"{seconds + 30:g}")
        if p.returncode:
            print(p.stderr, file=sys.stderr)
            return 1
        print(p.stdout.strip())
        t0 = time.monotonic()
        series: dict[str, list[tuple[float, int]]] = {}
        pids: dict[str, int] = {"supervisor": serve.pid}
        while time.monotonic() - t0 < seconds:
            kids = children(serve.pid)
            # the device process was there before the session; the logger is the new one
            for pid in kids:
                pids.setdefault("device" if pid in device else "logger", pid)
            now = time.monotonic() - t0
            for name, pid in pids.items():
                kb = rss_kb(pid)
                if kb is not None:
                    series.setdefault(name, []).append((now, kb))
            time.sleep(a.every)
        status = json.loads(hapticd("status", "--json", "--socket", str(sock)).stdout)
        prog = (status.get("session") or {}).get("progress") or {}
        hapticd("session", "stop", "--socket", str(sock))
    finally:
        stop_serve(serve, err)

    print(f"\nsession of {a.minutes:g} min at {a.rate:g} Hz: {prog.get('ticks_logged', '?')} "
          f"ticks logged; RSS sampled every {a.every:g} s, the first {a.warmup:g} s left "
          f"out of the fit")
    print(f"{'process':<12}{'pid':>8}{'RSS after warm-up':>20}{'RSS at end':>13}"
          f"{'max':>10}{'growth':>14}  bar <= {BAR_MB_PER_H:g} MB/h")
    worst = 0.0
    for name, pts in series.items():
        t = np.array([p[0] for p in pts])
        kb = np.array([p[1] for p in pts], float)
        keep = t >= min(a.warmup, t[-1] / 2)
        if keep.sum() < 3:
            print(f"{name:<12} too few samples")
            continue
        slope_kb_s = np.polyfit(t[keep], kb[keep], 1)[0]
        per_h = slope_kb_s * 3600 / 1024
        worst = max(worst, per_h)
        print(f"{name:<12}{pids[name]:>8}{kb[keep][0] / 1024:>17.1f} MB{kb[-1] / 1024:>10.1f} MB"
              f"{kb.max() / 1024:>7.1f} MB{per_h:>+10.2f} MB/h  "
              f"{'met' if per_h <= BAR_MB_PER_H else 'NOT MET'}")
    print(f"worst growth {worst:+.2f} MB/h ({worst * 8:+.1f} MB over an 8-hour session)")
    print("RSS (MB) about every minute:")
    for name, pts in series.items():
        step = max(int(60 / a.every), 1)
        print(f"  {name:<11}" + " ".join(f"{kb / 1024:.2f}" for _, kb in pts[::step]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
