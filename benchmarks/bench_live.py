"""The live view's cost to the loop: lateness with a Foxglove client connected vs without.

    python benchmarks/bench_live.py [--seconds 5] [--repeat 3] [--rate 10000]
        [--live-rate 200] [--set SECTION.KEY=VALUE ...]

Runs the code of ``hapticd run --realtime`` (PC on) in three conditions, interleaved in
the same run so that the machine's load is shared alike: no live view; the live view
served and nobody connected; the live view with a client (tests/foxglove_client.py, the
Foxglove WebSocket protocol on `websockets`) subscribed to /hapticd/state and
/hapticd/events for the whole run. Prints each run's lateness p50 / p99 / p99.9 / max,
late ticks and missed periods, the messages the client received, then the medians per
condition and their ratio to the no-live-view baseline. The live server runs in the
logger process on the other CPU; the loop never sees it, so the ratios should be 1
within the run-to-run noise (which the spread of the baseline's own runs shows).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from foxglove_client import FoxgloveClient  # noqa: E402

from hapticd.config import load_config  # noqa: E402
from hapticd.runs.realtime import run_realtime_wall_hit  # noqa: E402

NO_OVERRUN = ["realtime.overrun_lateness_ms=0", "realtime.overrun_late_ticks=0"]
OPEN_SAFETY = ["safety.workspace_min=-1000", "safety.workspace_max=1000",
               "safety.velocity_limit=1000000", "safety.max_jump=1000"]
CONDITIONS = ("no live view", "live, no client", "live + client")


def run_once(condition: str, args, out: str) -> dict:
    live = condition != "no live view"
    config = load_config(None, [f"loop.rate_hz={args.rate!r}",
                                f"protocol.duration={args.seconds!r}",
                                f"live.enabled={'true' if live else 'false'}", "live.port=0",
                                f"live.rate={args.live_rate!r}",
                                *NO_OVERRUN, *OPEN_SAFETY, *args.overrides])
    got: dict = {"messages": 0}

    def on_start(run) -> None:
        if condition != "live + client":
            return
        url = run.metadata["hapticd.realtime"]["live"]

        def follow() -> None:
            client = FoxgloveClient(url)
            client.wait_for_channels({"/hapticd/state", "/hapticd/events"})
            client.subscribe({"/hapticd/state", "/hapticd/events"})
            client.collect(args.seconds + 10)
            got["messages"] = len(client.messages)
            client.close()

        got["thread"] = threading.Thread(target=follow, daemon=True)
        got["thread"].start()

    report = run_realtime_wall_hit(config, True, out, on_start=on_start,
                                   on_warning=lambda w: print(f"  warning: {w}",
                                                              file=sys.stderr))
    if "thread" in got:
        got["thread"].join(15)
    t = report.timing
    if report.failure or t is None:
        raise SystemExit(f"run failed: {report.failure or report.fault}")
    return {"p50": t.lateness_p50 / 1e3, "p99": t.lateness_p99 / 1e3,
            "p999": t.lateness_p999 / 1e3, "max": t.lateness_max / 1e3,
            "late": 100.0 * t.late_fraction, "missed": t.missed_periods,
            "messages": got["messages"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rate", type=float, default=10000.0)
    ap.add_argument("--live-rate", type=float, default=200.0)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    print(f"hapticd live-view benchmark: {args.rate:g} Hz, {args.seconds:g} s per run, "
          f"{args.repeat} rounds of {len(CONDITIONS)} conditions, live.rate "
          f"{args.live_rate:g} Hz")
    print(f"{'condition':<17} {'p50 µs':>8} {'p99 µs':>9} {'p99.9 µs':>9} {'max µs':>9} "
          f"{'late %':>7} {'missed':>7} {'client msgs':>11}")
    results: dict[str, list[dict]] = {c: [] for c in CONDITIONS}
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.repeat):
            for condition in CONDITIONS:
                r = run_once(condition, args, out)
                results[condition].append(r)
                print(f"{condition:<17} {r['p50']:8.2f} {r['p99']:9.1f} {r['p999']:9.1f} "
                      f"{r['max']:9.0f} {r['late']:7.3f} {r['missed']:7d} "
                      f"{r['messages']:11d}", flush=True)
    print("medians (ratio to no live view; the baseline's own spread in brackets):")
    base = results[CONDITIONS[0]]
    for condition in CONDITIONS:
        rs = results[condition]
        cells = []
        for key in ("p50", "p99", "p999", "late"):
            med = statistics.median(r[key] for r in rs)
            ref = statistics.median(r[key] for r in base)
            ratio = med / ref if ref else float("nan")
            cells.append(f"{key} {med:.3g} ({ratio:.2f}x)")
        spread = ""
        if condition == CONDITIONS[0]:
            lo, hi = (f(r["p99"] for r in base) for f in (min, max))
            spread = f"  [p99 {lo:.3g} … {hi:.3g} µs]"
        print(f"  {condition:<17} " + ", ".join(cells) + spread)


if __name__ == "__main__":
    main()
