"""Real-time timing: the sim driver paced by the wall clock, with full-rate MCAP logging.

    python benchmarks/bench_realtime.py [--seconds 60] [--rate 10000]
        [--rates 1000,2000,5000,10000] [--table-seconds S] [--set SECTION.KEY=VALUE ...]
        [--keep-overrun] [--logs DIR]

Runs the code of ``hapticd run --realtime`` (the RT process, the shared-memory ring, the
logger process writing MCAP), wall hit with the PC on, root or not (the set-up row says
which real-time settings took effect). Prints:

* the machine: CPUs, kernel, RT throttling, load average, and the share of CPU time the
  hypervisor stole during each run (a loaded host shows here first);
* a baseline (``--baseline-seconds`` each): the real-time clock alone in its own
  process, same set-up, no driver, controller or logging, at the main rate with each
  sleeping call (libc ``clock_nanosleep`` on an absolute deadline, Python's
  ``time.sleep``) and at 1 kHz: what this machine allows at all, so that the engine's own
  cost can be told from the VM's stalls;
* the full timing summary of one run at ``--rate`` for ``--seconds`` (default 10 kHz,
  60 s): lateness p50/p99/p99.9/max, late ticks, missed periods, compute time, samples
  logged and dropped, ring high-water mark, CPU use, the real-time set-up;
* the bars of the real-time issue, each marked met or NOT MET: 0 samples dropped,
  p99 lateness <= 25 µs, <= 0.1 % of ticks late, median compute <= 3 µs (at 10 kHz),
  and <= 0.01 % late at 1 kHz;
* a table over ``--rates`` (``--table-seconds`` each, default ``--seconds``; the main
  run fills its own row).

A tick is *late* when it starts one period or more after its deadline
(``realtime.late_periods``); *missed periods* are the deadlines skipped after a late or
long tick. The overrun policy is switched off so that a stall of the VM does not end a
run early (every late tick is still counted); ``--keep-overrun`` keeps the config's. The
safety layer's limits are opened for the same reason (see OPEN_SAFETY).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time

import numpy as np

from hapticd.realtime.child import Child, describe_exit
from hapticd.config import load_config
from hapticd.runs.realtime import run_realtime_wall_hit
from hapticd.realtime.setup import plan_cpus, rt_throttling
from hapticd.realtime.runtime import ProbeJob

NO_OVERRUN = ["realtime.overrun_lateness_ms=0", "realtime.overrun_late_ticks=0"]
# At 1-2 kHz the paper's gains make the wall hit unstable: it pumps energy into the sim
# plant until, seconds in, the handle flies past the safety layer's workspace and speed
# limits and the run ends in a fault. This measures timing, so the limits are opened.
OPEN_SAFETY = ["safety.workspace_min=-1000", "safety.workspace_max=1000",
               "safety.velocity_limit=1000000", "safety.max_jump=1000"]


def cpu_times() -> tuple[int, int]:
    """(steal, total) jiffies over all CPUs, from /proc/stat."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except OSError:
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def run_once(rate: float, seconds: float, overrides: list[str], out: str):
    config = load_config(None, [f"loop.rate_hz={rate!r}", f"protocol.duration={seconds!r}",
                                *overrides])
    steal0, total0 = cpu_times()
    load0 = os.getloadavg()[0]
    report = run_realtime_wall_hit(
        config, True, out, stamp=f"bench-{rate:g}",
        on_warning=lambda w: print(f"  warning: {w}", file=sys.stderr))
    steal1, total1 = cpu_times()
    steal = (steal1 - steal0) / (total1 - total0) if total1 > total0 else 0.0
    if report.failure or report.timing is None:
        print(f"  run at {rate:g} Hz failed: {report.failure or report.fault}")
    elif report.fault:
        print(f"  run at {rate:g} Hz ended early: {report.fault}")
    return report, steal, load0


def baseline(rate: float, seconds: float, overrides: list[str]) -> str:
    """One line: the bare real-time clock at ``rate`` (hapticd.realtime.runtime.probe_main)."""
    config = load_config(None, [f"loop.rate_hz={rate!r}", *overrides])
    how = config.realtime.sleep if config.realtime.wait != "spin" else "spin"
    cpu, _, _ = plan_cpus(config.realtime.affinity, config.realtime.cpu)
    n = round(rate * seconds)
    steal0, total0 = cpu_times()
    child = Child("hapticd.realtime.runtime:probe_main", ProbeJob(config, n, cpu),
                  "probe")
    try:
        _, lateness, rep, _setup = child.conn.recv()
    except EOFError:
        child.join()
        return f"{rate:>7g} Hz: the probe process {describe_exit(child.exitcode)}"
    child.join()
    steal1, total1 = cpu_times()
    lat = np.frombuffer(lateness, np.int64)
    late = rep["late"] / max(rep["ticks_run"], 1)
    steal = (steal1 - steal0) / (total1 - total0) if total1 > total0 else 0.0
    return (f"{rate:>7g} Hz, {how:<15} {seconds:g} s: lateness p50 {np.percentile(lat, 50) / 1e3:.2f} / "
            f"p99 {np.percentile(lat, 99) / 1e3:.2f} / p99.9 "
            f"{np.percentile(lat, 99.9) / 1e3:.1f} / max {lat.max() / 1e3:.0f} µs, late "
            f"{100 * late:.3f} %, missed {100 * rep['missed'] / max(rep['ticks'], 1):.3f} %, "
            f"CPU {100 * rep['cpu_time'] / seconds:.0f} %, stolen {100 * steal:.2f} %")


def bar(ok: bool) -> str:
    return "met" if ok else "NOT MET"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the main run (s)")
    ap.add_argument("--rate", type=float, default=10000.0, help="rate of the main run (Hz)")
    ap.add_argument("--rates", default="1000,2000,5000,10000",
                    help="rates for the table, comma-separated ('' for none)")
    ap.add_argument("--table-seconds", type=float, help="length of each table run (s)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="SECTION.KEY=VALUE", help="config override (repeatable)")
    ap.add_argument("--keep-overrun", action="store_true",
                    help="keep the config's overrun policy (a stall may end a run)")
    ap.add_argument("--logs", help="keep the MCAP logs in this directory")
    ap.add_argument("--baseline-seconds", type=float, default=10.0,
                    help="length of each baseline run of the bare clock (0: none)")
    args = ap.parse_args()
    overrides = ([] if args.keep_overrun else NO_OVERRUN) + OPEN_SAFETY + args.overrides
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    table_s = args.table_seconds or args.seconds

    print("hapticd real-time benchmark: sim driver, wall hit PC on, full-rate MCAP logging")
    print(f"machine: {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
          f"Python {platform.python_version()}, RT throttling {rt_throttling()}, "
          f"euid {os.geteuid()}, load average {os.getloadavg()[0]:.2f}")
    print(f"overrides: {' '.join(overrides) or 'none'}")
    out = args.logs or tempfile.mkdtemp(prefix="hapticd-bench-")
    os.makedirs(out, exist_ok=True)

    if args.baseline_seconds > 0:
        print("\nbaseline: the real-time clock alone (same set-up; no driver, no logging)")
        for rate, sleep in [(args.rate, "clock_nanosleep"), (args.rate, "time_sleep"),
                            (1000.0, None)]:
            extra = [f"realtime.sleep={sleep}"] if sleep else []
            print("  " + baseline(rate, args.baseline_seconds, overrides + extra), flush=True)

    print(f"\nmain run: {args.rate:g} Hz for {args.seconds:g} s ...", flush=True)
    t0 = time.monotonic()
    main_report, steal, load = run_once(args.rate, args.seconds, overrides, out)
    print(f"  took {time.monotonic() - t0:.1f} s; load average at start {load:.2f}, "
          f"CPU time stolen by the host during the run {100 * steal:.2f} %")
    rows = {}
    t = main_report.timing
    if t is not None:
        rows[args.rate] = (main_report, steal)
        print(t.table(f"timing at {args.rate:g} Hz (period {1e6 / args.rate:g} µs)"))
        print("\nbars (this 2-core VM):")
        print(f"  samples dropped = 0                {t.dropped:>12}   {bar(t.dropped == 0)}")
        print(f"  p99 lateness <= 25 µs              {t.lateness_p99 / 1e3:>9.2f} µs   "
              f"{bar(t.lateness_p99 <= 25_000)}")
        print(f"  late ticks <= 0.1 %                {100 * t.late_fraction:>10.3f} %   "
              f"{bar(t.late_fraction <= 0.001)}")
        print(f"  median compute <= 3 µs             {t.compute_p50 / 1e3:>9.2f} µs   "
              f"{bar(t.compute_p50 <= 3_000)}")

    for rate in rates:
        if rate in rows and table_s == args.seconds:
            continue
        print(f"\ntable run: {rate:g} Hz for {table_s:g} s ...", flush=True)
        report, steal, _ = run_once(rate, table_s, overrides, out)
        if report.timing is not None:
            rows[rate] = (report, steal)
    if rates:
        print(f"\n{'rate':>7} {'ticks run':>10} {'p50':>7} {'p99':>8} {'p99.9':>8} {'max':>9} "
              f"{'late':>8} {'missed':>8} {'comp p50':>9} {'comp max':>9} {'dropped':>8} "
              f"{'RT CPU':>7} {'stolen':>7}")
        print(f"{'Hz':>7} {'':>10} {'µs':>7} {'µs':>8} {'µs':>8} {'µs':>9} {'%':>8} {'%':>8} "
              f"{'µs':>9} {'µs':>9} {'':>8} {'%':>7} {'%':>7}")
        for rate in sorted(r for r in rates if r in rows):
            report, steal = rows[rate]
            s = report.timing
            print(f"{rate:>7g} {s.ticks_run:>10} {s.lateness_p50 / 1e3:>7.2f} "
                  f"{s.lateness_p99 / 1e3:>8.2f} {s.lateness_p999 / 1e3:>8.1f} "
                  f"{s.lateness_max / 1e3:>9.0f} {100 * s.late_fraction:>8.3f} "
                  f"{100 * s.missed_periods / max(s.ticks_covered, 1):>8.3f} "
                  f"{s.compute_p50 / 1e3:>9.2f} {s.compute_max / 1e3:>9.1f} {s.dropped:>8} "
                  f"{100 * (s.rt_cpu or 0):>7.0f} {100 * steal:>7.2f}")
        if 1000.0 in rows:
            s = rows[1000.0][0].timing
            print(f"\nbar at 1 kHz: late ticks <= 0.01 %: {100 * s.late_fraction:.3f} %   "
                  f"{bar(s.late_fraction <= 0.0001)}")
    if args.logs:
        print(f"\nlogs kept in {out}")
    else:
        for name in os.listdir(out):
            os.remove(os.path.join(out, name))
        os.rmdir(out)


if __name__ == "__main__":
    main()
