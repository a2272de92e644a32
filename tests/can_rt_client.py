"""A real-time wall hit over CAN, for the cross-process test (run as a script).

    python can_rt_client.py CONFIG PC(on|off) TICKS OUT.json

Paces the loop with the real-time engine's clock (absolute deadlines, sleep then spin,
missed periods skipped; the overrun policy off, the test judges the run) and writes what
happened as JSON: fault, ticks, the driver's frame counts, lateness, and the number of
Python threads seen during the loop.
"""

import json
import sys
import threading

import numpy as np

from hapticd.drivers.base import load_driver
from hapticd.config import load_config
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import BatchSink, RealtimeClock, run_loop
from hapticd.control.metrics import wall_hit_metrics
from hapticd.control.record import RECORD_DTYPE
from hapticd.realtime.setup import make_sleep_until
from hapticd.plan import config_settle_position as settle_position
from hapticd.control.safety import Safety


class PacedClock(RealtimeClock):
    """The engine's clock, also noting how many Python threads run at each tick."""

    def __init__(self, config):
        rt = config.realtime
        super().__init__(config.loop.rate_hz, wait="hybrid", guard_ns=round(rt.guard_us * 1e3),
                         sleep_until=make_sleep_until(rt.sleep))
        self.threads = set()

    def ticks(self, n):
        for k in super().ticks(n):
            self.threads.add(threading.active_count())
            yield k


def main(path, pc, ticks, out):
    config = load_config(path)
    driver = load_driver(config.driver.kind)(config.device, config.driver.params,
                                             config.loop.rate_hz)
    records = []
    clock = PacedClock(config)
    with driver:
        driver.open()
        driver.enable()
        result = run_loop(driver, WallHitController(config, pc == "on"),
                          Safety.for_config(config), clock,
                          BatchSink(500, [lambda r: records.append(r.copy())]), int(ticks))
    log = np.concatenate(records) if records else np.zeros(0, RECORD_DTYPE)
    signals = {name: log[name] for name in log.dtype.names}
    metrics = wall_hit_metrics(signals, config.period, settle_position(config),
                               config.protocol.settle_band)
    lateness = log["lateness_ns"] / 1e3
    with open(out, "w") as f:
        json.dump({"fault": result.fault, "ticks": result.ticks, "ticks_run": clock.ticks_run,
                   "stats": driver.stats,
                   "threads": sorted(clock.threads),
                   "lateness_us": {"median": float(np.median(lateness)),
                                   "p99": float(np.percentile(lateness, 99)),
                                   "max": float(lateness.max())},
                   "first_contact": metrics.first_contact,
                   "contact_exits": metrics.contact_exits,
                   "settling_time": metrics.settling_time,
                   "E_final": metrics.E_final, "E_drift": metrics.E_drift}, f)


if __name__ == "__main__":
    main(*sys.argv[1:])
