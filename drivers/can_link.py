"""The CAN side of the CiA 402 driver: its ``driver:`` keys, the python-can bus, the
bus-load check, EMCY classes and SocketCAN error classes.

Shared by :mod:`hapticd.drivers.can402` (the driver) and :mod:`hapticd.drivers.can_sim`
(the drive simulator), so neither needs the other's internals.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import DriverUnavailable, spec

__all__ = ["CanParams", "ERROR_CLASSES", "CAN_ERR_BUSOFF", "bus_kwargs", "bus_load",
           "check_params", "error_class", "import_can", "parse_emcy_codes"]

CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bits, in an error frame's identifier

#: SocketCAN error classes (linux/can/error.h), for messages.
ERROR_CLASSES = {0x1: "TX timeout", 0x2: "lost arbitration", 0x4: "controller problem",
                 0x8: "protocol violation", 0x10: "transceiver status", 0x20: "no ACK",
                 0x40: "bus-off", 0x80: "bus error", 0x100: "controller restarted"}

def error_class(can_id: int) -> str:
    names = [name for bit, name in ERROR_CLASSES.items() if can_id & bit]
    return ", ".join(names) if names else f"class 0x{can_id:X}"


def parse_emcy_codes(text: str) -> tuple[frozenset[int], frozenset[int]]:
    """``driver.emcy_warnings``: hex codes ("0x4210") and classes ("0x42xx"), separated
    by spaces or commas -> (codes, classes as code & 0xFF00). ValueError if malformed."""
    codes, classes = set(), set()
    for token in text.replace(",", " ").split():
        t = token.lower()
        try:
            if t.endswith("xx"):
                classes.add(int(t[:-2], 16) << 8)
            else:
                codes.add(int(t, 16))
        except ValueError:
            raise ValueError(f"driver.emcy_warnings: {token!r} is not an EMCY code such as "
                             f"0x4210 or a class such as 0x42xx") from None
    if any(not 0 < c <= 0xFFFF for c in codes | classes):
        raise ValueError(f"driver.emcy_warnings: codes are 16 bits: {text!r}")
    return frozenset(codes), frozenset(classes)


def import_can() -> Any:
    try:
        import can
    except ImportError as exc:  # a dependency of hapticd; only a broken install lacks it
        raise DriverUnavailable(
            f"can driver: python-can is not importable ({exc}); "
            f"install it with: python -m pip install python-can") from exc
    return can


def bus_kwargs(params: Any) -> dict[str, Any]:
    """``can.Bus(**kwargs)`` for a ``can`` driver section (interface, channel, bitrate, FD)."""
    kwargs: dict[str, Any] = {"interface": params.interface, "channel": params.channel,
                              "bitrate": params.bitrate}
    if params.fd:
        kwargs.update(fd=True, data_bitrate=params.data_bitrate or params.bitrate)
    elif params.interface == "udp_multicast":
        kwargs["fd"] = False  # python-can's udp_multicast defaults to FD
    return kwargs



@dataclasses.dataclass(frozen=True)
class CanParams:
    """The ``driver:`` keys of a CiA 402 drive on CAN."""

    interface: str = spec("virtual", doc="python-can interface: socketcan, pcan, "
                                         "kvaser, vector, virtual, udp_multicast, …")
    channel: str = spec("hapticd", doc="python-can channel: can0, PCAN_USBBUS1, a "
                                       "virtual channel name, a multicast group, …")
    bitrate: int = spec(1_000_000, unit="bit/s", ge=1000, le=1_000_000,
                        doc="nominal (arbitration) bitrate")
    fd: bool = spec(False, doc="CAN FD: PDOs sent as FD frames with bitrate switch")
    data_bitrate: int = spec(0, unit="bit/s", ge=0, le=16_000_000,
                             doc="CAN FD data-phase bitrate (0: same as bitrate)")
    node_id: int = spec(1, ge=1, le=127, doc="the drive's CANopen node-id")
    eds: str = spec("", doc="the drive's EDS/DCF file: which objects exist and are "
                            "writable, known before set-up writes them (needs canopen)")
    rated_current: float = spec(1.0, unit="A", gt=0.0, le=1000.0,
                                doc="motor rated current, written to 0x6075 where "
                                    "the drive has it")
    torque_constant: float = spec(0.04, unit="N·m/A", gt=0.0, le=100.0,
                                  doc="motor torque constant: torque = amps × this; "
                                      "0x6076 = rated_current × this where writable")
    heartbeat_ms: int = spec(100, unit="ms", ge=0, le=65535,
                             doc="the drive's heartbeat period, 0x1017 (0: none)")
    heartbeat_timeout: float = spec(0.35, unit="s", gt=0.0, le=60.0,
                                    doc="no heartbeat for this long is a fault (either "
                                        "way: the drive's 0x1016 uses it too)")
    master_node_id: int = spec(127, ge=1, le=127,
                               doc="node-id of hapticd's heartbeat (0x700 + this)")
    master_heartbeat_ms: int = spec(100, unit="ms", ge=0, le=65535,
                                    doc="hapticd's heartbeat period, watched by the "
                                        "drive's 0x1016 (0: none)")
    abort_connection: int = spec(1, ge=-32768, le=32767,
                                 doc="0x6007: the drive's reaction to a lost master "
                                     "(1 fault, 2 disable voltage, 3 quick stop)")
    emcy_warnings: str = spec(co.EMCY_WARNINGS,
                              doc="EMCY codes (0x4210) or classes (0x42xx) that are "
                                  "warnings, not faults")
    silent_cycles: int = spec(3, ge=1, le=1_000_000,
                              doc="cycles without a TPDO before the drive is "
                                  "declared silent")
    max_error_frames: int = spec(0, ge=0, le=1_000_000_000,
                                 doc="error frames tolerated in a session before "
                                     "it faults")
    max_bus_load: float = spec(0.5, gt=0.0, le=1.0,
                               doc="highest bus load a loop rate may cause (0-1)")
    sdo_timeout: float = spec(0.5, unit="s", gt=0.0, le=60.0,
                              doc="wait for an SDO answer during set-up")
    state_timeout: float = spec(1.0, unit="s", gt=0.0, le=60.0,
                                doc="wait for each CiA 402 state during enable")
    bus_state_poll: int = spec(100, unit="ticks", ge=0, le=1_000_000_000,
                               doc="read bus.state every this many ticks (0: never)")


def bus_load(params: Any) -> co.CycleLoad:
    """The bus traffic of one cycle with these params."""
    return co.cycle_load(params.bitrate, fd=params.fd,
                         data_bitrate=params.data_bitrate or params.bitrate,
                         heartbeat_ms=params.heartbeat_ms,
                         master_heartbeat_ms=params.master_heartbeat_ms)

def check_params(params: Any, rate_hz: float) -> str | None:
    """Why these params cannot run at ``rate_hz`` (bus load, bad keys), or None."""
    try:
        parse_emcy_codes(params.emcy_warnings)
    except ValueError as exc:
        return str(exc)
    if params.master_heartbeat_ms and params.master_node_id == params.node_id:
        return (f"driver.master_node_id ({params.master_node_id}) is the drive's "
                f"driver.node_id: the master's heartbeat needs a node-id of its own")
    load = bus_load(params)
    used = load.load(rate_hz)
    if used <= params.max_bus_load:
        return None
    kind = "CAN FD" if params.fd else "classical CAN"
    best = load.max_rate(params.max_bus_load)
    return (f"{rate_hz:g} Hz over {kind} at {params.bitrate / 1e6:g} Mbit/s would load "
            f"the bus {used:.0%} ({load.describe()} at worst with bit stuffing, "
            f"{load.bits_per_cycle * rate_hz / 1e6:.3g} Mbit/s); the limit is "
            f"{params.max_bus_load:.0%} (driver.max_bus_load), so the highest rate "
            f"that fits is {math.floor(best):d} Hz")

