"""The CAN driver's per-tick cost and the bus load it causes.

    python benchmarks/bench_can.py [--ticks 20000]

* ``read`` (drain the queue: one TPDO) and ``write`` (RPDO + SYNC) of the CAN driver on
  python-can's virtual bus, median and p99, timed apart from the simulated drive that
  answers in the same process (its cost is printed too, but a real drive is another
  machine);
* the bus traffic per cycle as recorded on the bus by a third node during the run (every
  frame, heartbeats included, in worst-case bit times), beside what ``check_rate``
  assumes;
* the worst-case bus load of the cycle at 1 Mbit/s, classical and FD (5 Mbit/s data),
  for a few loop rates, with both 100 ms heartbeats, and the highest rate
  ``check_rate`` permits at the default 50 % limit.
"""

from __future__ import annotations

import argparse
import statistics
import time

import can

from hapticd.drivers import cia402 as co
from hapticd.drivers.can402 import Can402Driver
from hapticd.drivers.can_sim import CanSimDriver
from hapticd.config import config_from_dict


def q(samples: list[int]) -> str:
    s = sorted(samples)
    p99 = s[int(len(s) * 0.99)]
    return f"median {statistics.median(s) / 1e3:6.1f} µs, p99 {p99 / 1e3:6.1f} µs"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000)
    args = parser.parse_args()
    cfg = config_from_dict({"driver": {"kind": "can_sim", "channel": "bench-can"},
                            "loop": {"rate_hz": 1000}})
    drv = CanSimDriver(cfg.device, cfg.driver.params, cfg.loop.rate_hz)
    drv.open()
    drv.enable()
    reads, writes, polls = [], [], []
    clock = time.perf_counter_ns
    for k in range(args.ticks):
        t0 = clock()
        drv.read(k * 1_000_000)
        t1 = clock()
        Can402Driver.write(drv, 0.01)
        t2 = clock()
        drv.sim.poll()
        t3 = clock()
        reads.append(t1 - t0)
        writes.append(t2 - t1)
        polls.append(t3 - t2)
    # then 1000 cycles recorded by a third node (apart: it copies every frame once more)
    spy = can.Bus(interface="virtual", channel="bench-can")
    recorded_ticks = 1000
    for k in range(args.ticks, args.ticks + recorded_ticks):
        drv.read(k * 1_000_000)
        drv.write(0.01)
    recorded = []
    while (msg := spy.recv(0.0)) is not None:
        recorded.append(co.frame_bits(len(msg.data)))
    spy.shutdown()
    drv.close()
    print(f"CAN driver on python-can's virtual bus, {args.ticks} ticks")
    print(f"  read  (recv until empty: 1 TPDO)  {q(reads)}")
    print(f"  write (RPDO + SYNC)               {q(writes)}")
    print(f"  simulated drive, per SYNC          {q(polls)}")
    print(f"  recorded on the bus: {sum(recorded) / recorded_ticks:.1f} bits/cycle at worst "
          f"with stuffing, all frames ({len(recorded) / recorded_ticks:.3f} frames/cycle); "
          f"check_rate counts {drv.bus_load(drv.params).bits_per_cycle:.0f} + heartbeats")
    for fd, label in ((False, "classical CAN, 1 Mbit/s"), (True, "CAN FD, 1/5 Mbit/s")):
        params = Can402Driver.Params(fd=fd, data_bitrate=5_000_000 if fd else 0)
        load = Can402Driver.bus_load(params)
        rates = ", ".join(f"{r} Hz {load.load(r):.0%}" for r in (500, 1000, 2000, 10000))
        why = Can402Driver.check_rate(params, 10000) or ""
        best = why.rsplit("highest rate that fits is ", 1)[-1]
        print(f"{label}: {load.bits_per_cycle:.0f} bits/cycle; {rates}; "
              f"highest permitted at 50 %: {best}")


if __name__ == "__main__":
    main()
