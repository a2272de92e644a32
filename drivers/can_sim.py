"""The CAN driver against a simulated CiA 402 drive in the same process (``kind: can_sim``).

:class:`CanSimDriver` (``driver: {kind: can_sim}``) is the CAN driver of
:mod:`hapticd.drivers.can402`, unchanged, talking over python-can's ``virtual`` interface to a
:class:`~hapticd.drivers.can_sim_drive.DriveSimulator` in the same process that is stepped
right after each ``write`` — so CI runs the wall hit over CAN, deterministically, with no
thread. Time, for the driver's silence check, is the count of SYNCs it sent × the period
(the simulated drive answers within the cycle); during set-up, each SDO round trip takes
one cycle.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hapticd.drivers.base import DriverError, spec
from hapticd.drivers.can402 import Can402Driver
from hapticd.drivers.can_link import bus_kwargs, import_can
from hapticd.drivers.can_sim_drive import FAULTS, DriveSimulator
from hapticd.drivers.sim import SimDriver

__all__ = ["DriveSimulator", "CanSimDriver", "FAULTS", "open_bus"]


class CanSimDriver(Can402Driver):
    """The CAN driver against a simulated CiA 402 drive in this process (see the module).

    The simulator is stepped after each ``write`` (and during set-up waits), standing in
    for a drive that answers within the cycle. ``sim`` is the :class:`DriveSimulator`.
    """

    kind = "can_sim"

    @dataclasses.dataclass(frozen=True)
    class Params(Can402Driver.Params):
        interface: str = spec("virtual", choices=("virtual",),
                              doc="python-can's in-process virtual bus, always")
        channel: str = spec("hapticd-sim", doc="virtual channel name; the driver and the "
                                               "simulated drive are alone on it")
        mass: float = spec(0.1, unit="kg", gt=0.0, le=1000.0, doc="simulated handle mass M")
        damping: float = spec(0.5, unit="N·s/m", ge=0.0, le=1.0e5, doc="simulated viscous friction B")
        max_current: float = spec(20.0, unit="A", gt=0.0, le=1000.0,
                                  doc="the simulated drive's current saturation")
        fault: str = spec("none", choices=FAULTS, doc="fault the drive injects")
        fault_at: float = spec(0.5, unit="s", ge=0.0, le=604800.0, doc="when the drive injects it, "
                                                          "after its first enabled cycle")

    def _make_bus(self, **kwargs: Any) -> Any:
        can = self._can
        channel = self.params.channel
        self.sim_bus = can.Bus(interface="virtual", channel=channel)
        try:
            bus = can.Bus(interface="virtual", channel=channel)
            self.sim = self._make_sim(self.sim_bus)
        except BaseException:
            self.sim_bus.shutdown()
            raise
        return bus

    def _make_sim(self, bus: Any) -> DriveSimulator:
        self._syncs = self._requests = 0
        self._period_ns = round(1e9 / self.rate_hz)
        p = self.params
        return DriveSimulator(bus, p.node_id, self.device,
                              SimDriver.Params(p.mass, p.damping, p.max_current),
                              clock="sync", rate_hz=self.rate_hz, fault=p.fault,
                              fault_at=p.fault_at, torque_constant=p.torque_constant)

    def _recv_setup(self, timeout: float) -> Any:
        self.sim.poll()
        return self.bus.recv(timeout=0.0)

    def _drain_setup(self) -> None:
        self.sim.poll()
        super()._drain_setup()

    def _send_setup(self, msg: Any, what: str) -> None:
        super()._send_setup(msg, what)
        self.sim.poll()

    def _can_wait(self) -> bool:
        return False

    def write(self, current: float) -> None:
        Can402Driver.write(self, current)
        self._syncs += 1
        self.sim.poll()

    def _setup_cycle(self) -> None:
        super()._setup_cycle()
        self._syncs += 1
        self.sim.poll()

    def _now_ns(self) -> int:
        return self._syncs * self._period_ns

    def _send_raw(self, can_id: int, data: bytes, what: str) -> None:
        self._requests += 1
        super()._send_raw(can_id, data, what)

    def _setup_now_ns(self) -> int:
        return self._requests * self._period_ns  # each SDO/NMT round trip: one cycle

    def _safe(self) -> None:
        super()._safe()
        if getattr(self, "sim", None) is not None:
            self.sim.poll()

    def _shutdown_bus(self) -> None:
        try:
            super()._shutdown_bus()
        finally:
            sim_bus = getattr(self, "sim_bus", None)
            if sim_bus is not None:
                self.sim_bus = None
                sim_bus.shutdown()


def open_bus(params: Any) -> Any:
    """A python-can bus from a ``can`` driver's params (interface, channel, bitrate, fd)."""
    can = import_can()
    try:
        return can.Bus(**bus_kwargs(params))
    except Exception as exc:
        raise DriverError(f"cannot open python-can bus interface={params.interface!r} "
                          f"channel={params.channel!r}: {type(exc).__name__}: {exc}") from exc
