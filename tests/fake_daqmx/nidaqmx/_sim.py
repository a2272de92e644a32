"""The simulated NI-DAQmx devices behind the fake (test hooks, not part of nidaqmx).

:func:`install_device` puts a device in the "system"; ``RUNTIME = False`` plays a machine
without the NI-DAQmx driver (``Task()`` raises ``DaqNotFoundError``, as nidaqmx does). A
:class:`SimDevice` has a clock (``time``, s), counters, analog outputs, a ``plant``
(``sample(t) -> {counter: ticks}``, ``output(channel, volts, t)``), the record ``writes``
of (time, channel, volts) actually put out, and ``advance(dt)`` (time passes: a stall).

Timing as NI-DAQmx documents it for hardware-timed single point (HWTSP): the counter,
sampled on the analog output's sample clock, returns from a read at the next clock edge
with the count latched there; a read that comes after that edge has passed again (the
loop missed a clock) fails with -209800 and the sample clock goes on; an analog value
written goes out at the next edge. USB X-series (``hwtsp=False``) refuse HWTSP with
-209857. The watchdog puts the analog outputs to their expiration states when not reset
for ``timeout`` s, and writes then fail with -200678 until the expiry is cleared.
"""

from __future__ import annotations

import math
from typing import Any

from nidaqmx.errors import DaqError, DaqNotFoundError

RUNTIME = True
DEVICES: dict[str, "SimDevice"] = {}


def runtime() -> None:
    if not RUNTIME:
        raise DaqNotFoundError("Could not find an installation of NI-DAQmx. Please ensure "
                               "that NI-DAQmx is installed on this machine or contact "
                               "National Instruments for support.")


def install_device(name: str = "Dev1", product: str = "PCIe-6321", *, counters: int = 4,
                   analog_outputs: int = 2, hwtsp: bool = True, ao_watchdog: bool = True,
                   max_rate: float = 100_000.0) -> "SimDevice":
    dev = SimDevice(name, product, counters, analog_outputs, hwtsp, ao_watchdog, max_rate)
    DEVICES[name] = dev
    return dev


def device(name: str) -> "SimDevice":
    dev = DEVICES.get(name)
    if dev is None:
        raise DaqError(f"Device identifier is invalid.\n\nDevice Specified: {name}", -200220)
    return dev


def physical(name: str, kind: str) -> tuple["SimDevice", int]:
    """("Dev1/ctr0", "ctr") -> (device, 0); NI's errors for a wrong name."""
    dev_name, _, chan = name.strip("/").partition("/")
    dev = device(dev_name)
    limit = dev.counters if kind == "ctr" else dev.analog_outputs
    if chan.startswith(kind) and chan[len(kind):].isdigit() and int(chan[len(kind):]) < limit:
        return dev, int(chan[len(kind):])
    raise DaqError(f"Physical channel specified does not exist on this device.\n\n"
                   f"Physical Channel Name: {chan}\nDevice: {dev_name}", -200170)


class Watchdog:
    def __init__(self, dev: "SimDevice", timeout: float):
        self.dev, self.timeout = dev, timeout
        self.ao_states: dict[int, float] = {}
        self.running = False
        self.expired = False
        self.last_reset = 0.0
        self.resets = 0

    def set_ao_state(self, channel: str, volts: float, output_type: Any) -> None:
        if not self.dev.ao_watchdog:
            raise DaqError("Specified property is not supported by the device or is not "
                           "applicable to the task.\n\nProperty: "
                           "DAQmx_Watchdog_AO_ExpirState", -200452)
        _, index = physical(channel, "ao")
        self.ao_states[index] = volts

    def start(self) -> None:
        self.running, self.last_reset = True, self.dev.time
        self.dev.watchdogs.append(self)

    def reset(self) -> None:
        self.dev.set_time(self.dev.time)
        if not self.expired:
            self.last_reset = self.dev.time
            self.resets += 1

    def is_expired(self) -> bool:
        self.dev.set_time(self.dev.time)
        return self.expired

    def clear(self) -> None:
        self.expired = False
        self.last_reset = self.dev.time

    def check(self) -> None:
        if self.running and not self.expired and self.timeout >= 0 and \
                self.dev.time - self.last_reset > self.timeout:
            self.expired = True
            for index, volts in self.ao_states.items():
                self.dev.output(index, volts)


class SimDevice:
    def __init__(self, name, product, counters, analog_outputs, hwtsp, ao_watchdog,
                 max_rate):
        self.name, self.product = name, product
        self.counters, self.analog_outputs = counters, analog_outputs
        self.hwtsp, self.ao_watchdog, self.max_rate = hwtsp, ao_watchdog, max_rate
        self.time = 0.0
        self.counts = [0.0] * counters
        self.ao = [0.0] * analog_outputs
        self.writes: list[tuple[float, int, float]] = []
        self.plant: Any = None
        self.watchdogs: list[Watchdog] = []
        self.clock: Any = None  # the running HWTSP analog-output task: the sample clock
        self.tasks: list[Any] = []

    def watchdog(self, timeout: float) -> Watchdog:
        return Watchdog(self, timeout)

    def locked(self) -> bool:
        return any(w.expired for w in self.watchdogs if w.running or w.expired)

    # time ------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        self.set_time(self.time + dt)

    def set_time(self, t: float) -> None:
        clock = self.clock
        if clock is not None:  # analog values due at the clock edges passed go out now
            while clock.pending is not None and clock.edge_time(clock.pending[0]) <= t:
                edge, value = clock.pending
                self.time = max(self.time, clock.edge_time(edge))
                self.output(clock.ao_index, value)
                clock.pending = None
        self.time = max(self.time, t)
        for w in self.watchdogs:
            w.check()

    def output(self, index: int, volts: float) -> None:
        self.ao[index] = volts
        self.writes.append((self.time, index, volts))
        if self.plant is not None:
            self.plant.output(index, volts, self.time)

    def sample(self, counter: int) -> float:
        if self.plant is not None:
            self.counts[counter] = float(self.plant.sample(self.time).get(counter, 0))
        return self.counts[counter]

    def edge_index(self, t: float) -> int:
        """The last sample clock edge at or before ``t`` (0: the one at start)."""
        return math.floor((t - self.clock.t0) * self.clock.rate + 1e-9)
