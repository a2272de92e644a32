"""A CiA 402 drive simulator on a python-can bus, with hapticd's simulated plant behind it.

:class:`DriveSimulator` is a CANopen slave: NMT, an expedited SDO server over a small
object dictionary, PDOs mapped from 0x1600/0x1A00 as a master configures them, SYNC,
EMCY, heartbeat, and the CiA 402 state machine in cyclic synchronous torque mode. On
each SYNC it steps the plant of :mod:`hapticd.drivers.sim` (the same class, so the same exact
ZOH) to the SYNC's time under the torque it held since the previous SYNC, samples the
position, applies the RPDO received before this SYNC, and answers with the TPDO::

    master:  RPDO_k (controlword, torque) ─ SYNC_k ───────────── RPDO_k+1 ─ SYNC_k+1
    drive:                       step plant, sample x, apply torque_k ─ TPDO_k(x)

Time is either the SYNC count × the communication cycle period 0x1006 (``clock="sync"``,
deterministic: used in one process) or the monotonic clock (``clock="wall"``, the
standalone ``hapticd sim-drive``).

It can inject the faults the CAN driver must catch: ``silent`` (stops answering
anything), ``emcy`` (EMCY 0x2310 and FAULT), ``fault_bit`` (FAULT without an EMCY),
``bus_off`` (an error frame of class bus-off, as the master's controller would report
it, then silence), ``error_frame`` (one protocol-violation error frame), and
``heartbeat_loss`` (PDOs go on, heartbeats stop).

:class:`CanSimDriver` (``driver: {kind: can_sim}``) is the CAN driver of
:mod:`hapticd.drivers.can402`, unchanged, talking over python-can's ``virtual`` interface to a
simulator in the same process that is stepped right after each ``write`` — so CI runs
the wall hit over CAN, deterministically, with no thread.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
import time
from typing import Any, Callable

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import Device, DriverError, spec
from hapticd.drivers.can402 import Can402Driver, _import_can, bus_kwargs
from hapticd.drivers.sim import SimDriver

__all__ = ["DriveSimulator", "CanSimDriver", "FAULTS", "open_bus"]

log = logging.getLogger("hapticd.drivers.can_sim")

FAULTS = ("none", "silent", "emcy", "fault_bit", "bus_off", "error_frame",
          "heartbeat_loss")

_CW_FAULT_RESET = 0x80

# 402 states -> statusword (bit 4 voltage enabled, bit 9 remote added where they apply)
_SW = {"NOT READY TO SWITCH ON": 0x0000, "SWITCH ON DISABLED": 0x0040,
       "READY TO SWITCH ON": 0x0031, "SWITCHED ON": 0x0033, "OPERATION ENABLED": 0x0037,
       "QUICK STOP ACTIVE": 0x0017, "FAULT REACTION ACTIVE": 0x001F, "FAULT": 0x0008}
_REMOTE = 0x0200


@dataclasses.dataclass
class _Entry:
    fmt: str
    value: int
    access: str  # "ro", "rw", "const"
    pdo: str = ""  # "r": mappable into an RPDO, "t": into a TPDO


def _command(cw: int) -> str:
    """The CiA 402 device control command a controlword encodes (bit 7 handled apart)."""
    if not cw & 0x02:
        return "disable voltage"
    if not cw & 0x04:
        return "quick stop"
    if not cw & 0x01:
        return "shutdown"
    if not cw & 0x08:
        return "switch on"  # also "disable operation"
    return "enable operation"


# (state, command) -> next state; CiA 402 transitions 2-12 and 16
_TRANSITIONS = {
    ("SWITCH ON DISABLED", "shutdown"): "READY TO SWITCH ON",
    ("READY TO SWITCH ON", "switch on"): "SWITCHED ON",
    ("READY TO SWITCH ON", "enable operation"): "OPERATION ENABLED",  # 3 then 4
    ("READY TO SWITCH ON", "disable voltage"): "SWITCH ON DISABLED",
    ("READY TO SWITCH ON", "quick stop"): "SWITCH ON DISABLED",
    ("SWITCHED ON", "enable operation"): "OPERATION ENABLED",
    ("SWITCHED ON", "shutdown"): "READY TO SWITCH ON",
    ("SWITCHED ON", "disable voltage"): "SWITCH ON DISABLED",
    ("SWITCHED ON", "quick stop"): "SWITCH ON DISABLED",
    ("OPERATION ENABLED", "switch on"): "SWITCHED ON",
    ("OPERATION ENABLED", "shutdown"): "READY TO SWITCH ON",
    ("OPERATION ENABLED", "disable voltage"): "SWITCH ON DISABLED",
    ("OPERATION ENABLED", "quick stop"): "QUICK STOP ACTIVE",
    ("QUICK STOP ACTIVE", "disable voltage"): "SWITCH ON DISABLED",
    ("QUICK STOP ACTIVE", "enable operation"): "OPERATION ENABLED",
}


class DriveSimulator:
    """A CiA 402 drive answering on ``bus`` as ``node_id``, the sim plant behind it.

    ``poll()`` handles every frame waiting on the bus and returns; ``serve()`` runs until
    stopped. ``plant`` is a :class:`hapticd.drivers.sim.SimDriver` whose ``x``/``v`` are the
    handle's true position and velocity.
    """

    def __init__(self, bus: Any, node_id: int = 1, device: Device | None = None,
                 plant: SimDriver.Params | None = None, *, clock: str = "sync",
                 rate_hz: float = 1000.0, fault: str = "none", fault_at: float = 0.0):
        if clock not in ("sync", "wall"):
            raise ValueError(f"clock must be 'sync' or 'wall', got {clock!r}")
        if fault not in FAULTS:
            raise ValueError(f"fault must be one of {', '.join(FAULTS)}, got {fault!r}")
        self._can = _import_can()
        self.bus = bus
        self.node_id = node_id
        self.device = device or Device()
        self.plant_params = plant or SimDriver.Params()
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.fault = fault
        self.fault_at_ns = round(fault_at * 1e9)
        self.frames_in = 0
        self.frames_out = 0
        self.sync_count = 0
        self._boot()

    # -- state ---------------------------------------------------------------------------
    def _boot(self) -> None:
        """Power-on: object dictionary defaults, NMT pre-operational, 402 SWITCH ON
        DISABLED, the boot-up message."""
        self.od: dict[tuple[int, int], _Entry] = {}
        self._reset_communication()
        self._reset_application()
        self.plant = None  # made at the first SYNC, with its period
        self.t_ns = 0
        self._t0: int | None = None
        self._next_hb_ns = 0
        self.silent = False
        self.heartbeat_on = True
        self.injected: list[str] = []
        self.nmt = co.HB_PRE_OPERATIONAL
        self._send(co.heartbeat_id(self.node_id), bytes((co.HB_BOOTUP,)))

    def _reset_communication(self) -> None:
        n = self.node_id
        e = self._define
        e(co.OD.DEVICE_TYPE, 0, "<I", 0x00020000 | co.DEVICE_PROFILE_402, "const")
        e(co.OD.ERROR_REGISTER, 0, "<B", 0, "ro")
        e(co.OD.COB_ID_SYNC, 0, "<I", co.SYNC_ID, "rw")
        e(co.OD.CYCLE_PERIOD, 0, "<I", 0, "rw")
        e(co.OD.PRODUCER_HEARTBEAT, 0, "<H", 0, "rw")
        e(co.OD.IDENTITY, 0, "<B", 4, "const")
        for sub, value in enumerate((0x0000_0000, 0x0000_0402, 0x0001_0000, n), 1):
            e(co.OD.IDENTITY, sub, "<I", value, "const")
        e(co.OD.RPDO1_COMM, 0, "<B", 2, "const")
        e(co.OD.RPDO1_COMM, 1, "<I", co.rpdo_id(n), "rw")
        e(co.OD.RPDO1_COMM, 2, "<B", 0xFF, "rw")
        e(co.OD.TPDO1_COMM, 0, "<B", 5, "const")
        e(co.OD.TPDO1_COMM, 1, "<I", co.tpdo_id(n) | co.PDO_NO_RTR, "rw")
        e(co.OD.TPDO1_COMM, 2, "<B", 0xFF, "rw")
        e(co.OD.TPDO1_COMM, 3, "<H", 0, "rw")
        e(co.OD.TPDO1_COMM, 5, "<H", 0, "rw")
        for mapping, default in ((co.OD.RPDO1_MAP, co.map_entry(co.OD.CONTROLWORD, 0, 16)),
                                 (co.OD.TPDO1_MAP, co.map_entry(co.OD.STATUSWORD, 0, 16))):
            e(mapping, 0, "<B", 1, "rw")
            for sub in range(1, 9):
                e(mapping, sub, "<I", default if sub == 1 else 0, "rw")
        self._rpdo_pending: bytes | None = None

    def _reset_application(self) -> None:
        e = self._define
        e(co.OD.ERROR_CODE, 0, "<H", 0, "ro")
        e(co.OD.CONTROLWORD, 0, "<H", 0, "rw", "r")
        e(co.OD.STATUSWORD, 0, "<H", 0, "ro", "t")
        e(co.OD.MODES_OF_OPERATION, 0, "<b", 0, "rw", "r")
        e(co.OD.MODES_DISPLAY, 0, "<b", 0, "ro", "t")
        e(co.OD.POSITION_ACTUAL, 0, "<i", 0, "ro", "t")
        e(co.OD.TARGET_TORQUE, 0, "<h", 0, "rw", "r")
        e(co.OD.MAX_TORQUE, 0, "<H", 3000, "rw", "r")
        e(co.OD.TORQUE_ACTUAL, 0, "<h", 0, "ro", "t")
        e(co.OD.RATED_CURRENT, 0, "<I", 1000, "rw")
        e(co.OD.RATED_TORQUE, 0, "<I", 40, "rw")
        self.state = "SWITCH ON DISABLED"  # NOT READY TO SWITCH ON passes at power-on
        self._last_cw = 0
        self._drive_fault = False

    def _define(self, index: int, sub: int, fmt: str, value: int, access: str,
                pdo: str = "") -> None:
        self.od[(index, sub)] = _Entry(fmt, value, access, pdo)

    def __getitem__(self, key: tuple[int, int]) -> int:
        """An object's value: ``sim[0x6041, 0]``."""
        if key == (co.OD.STATUSWORD, 0):
            return self.statusword
        return self.od[key].value

    @property
    def statusword(self) -> int:
        return _SW[self.state] | _REMOTE

    # -- frames out ----------------------------------------------------------------------
    def _send(self, can_id: int, data: bytes, **flags: Any) -> None:
        msg = self._can.Message(arbitration_id=can_id, is_extended_id=False, data=data,
                                **flags)
        try:
            self.bus.send(msg, 0.1)
            self.frames_out += 1
        except self._can.CanError as exc:
            log.warning("drive simulator, node %d: send failed: %s", self.node_id, exc)

    def _emcy(self, code: int, register: int) -> None:
        self.od[(co.OD.ERROR_CODE, 0)].value = code
        self.od[(co.OD.ERROR_REGISTER, 0)].value = register
        self._send(co.emcy_id(self.node_id), co.EMCY.pack(code, register, b"\0" * 5))

    def _heartbeat(self) -> None:
        if self.heartbeat_on and not self.silent:
            self._send(co.heartbeat_id(self.node_id), bytes((self.nmt,)))

    # -- frames in -----------------------------------------------------------------------
    def poll(self) -> int:
        """Handle every frame waiting on the bus; return how many there were."""
        n = 0
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return n
            n += 1
            self.handle(msg)

    def serve(self, duration: float | None = None,
              stop: Callable[[], bool] | None = None) -> None:
        """Answer frames until ``duration`` s have passed or ``stop()`` is true."""
        end = None if duration is None else time.monotonic() + duration
        while not (stop and stop()):
            now = time.monotonic()
            if end is not None and now >= end:
                return
            wait = 0.05
            if self.clock == "wall":
                self._wall_heartbeat()
                period = self._hb_period_ns()
                if period:
                    wait = min(wait, max((self._next_hb_ns - time.monotonic_ns()) / 1e9, 0))
            msg = self.bus.recv(timeout=wait)
            if msg is not None:
                self.handle(msg)

    def handle(self, msg: Any) -> None:
        """React to one received frame."""
        self.frames_in += 1
        if self.silent or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        can_id = msg.arbitration_id
        data = bytes(msg.data)
        n = self.node_id
        if can_id == co.NMT:
            if len(data) == 2 and data[1] in (0, n):
                self._on_nmt(data[0])
        elif can_id == self.od[(co.OD.COB_ID_SYNC, 0)].value & 0x7FF:
            self._on_sync()
        elif can_id == co.sdo_rx_id(n):
            if self.nmt != co.HB_STOPPED and len(data) == 8:
                self._on_sdo(data)
        elif self.nmt == co.HB_OPERATIONAL:
            cob = self.od[(co.OD.RPDO1_COMM, 1)].value
            if not cob & co.PDO_INVALID and can_id == cob & 0x7FF:
                self._on_rpdo(data)

    def _on_nmt(self, command: int) -> None:
        if command == co.NMT_START:
            self.nmt = co.HB_OPERATIONAL
        elif command == co.NMT_STOP:
            self.nmt = co.HB_STOPPED
        elif command == co.NMT_PRE_OPERATIONAL:
            self.nmt = co.HB_PRE_OPERATIONAL
        elif command == co.NMT_RESET_COMMUNICATION:
            self._reset_communication()
            self.nmt = co.HB_PRE_OPERATIONAL
            self._send(co.heartbeat_id(self.node_id), bytes((co.HB_BOOTUP,)))
        elif command == co.NMT_RESET_NODE:
            plant = self.plant
            self._boot()
            self.plant = plant  # the handle does not move because the drive rebooted
            if plant is not None:
                plant.safe()

    def _on_rpdo(self, data: bytes) -> None:
        size = self._pdo_size(co.OD.RPDO1_MAP)
        if len(data) != size:
            self._emcy(0x8210, 0x11)  # PDO not processed due to length error
            return
        if self.od[(co.OD.RPDO1_COMM, 2)].value <= 240:
            self._rpdo_pending = data  # synchronous: taken at the next SYNC
        else:
            self._apply_rpdo(data)

    def _apply_rpdo(self, data: bytes) -> None:
        offset = 0
        for index, sub, bits in self._mapping(co.OD.RPDO1_MAP):
            entry = self.od[(index, sub)]
            entry.value = struct.unpack_from(entry.fmt, data, offset)[0]
            offset += bits // 8
            if (index, sub) == (co.OD.CONTROLWORD, 0):
                self._controlword(entry.value)
            elif (index, sub) == (co.OD.MODES_OF_OPERATION, 0):
                self._set_mode(entry.value)

    def _mapping(self, mapping: int) -> list[tuple[int, int, int]]:
        entries = []
        for sub in range(1, self.od[(mapping, 0)].value + 1):
            raw = self.od[(mapping, sub)].value
            entries.append((raw >> 16, (raw >> 8) & 0xFF, raw & 0xFF))
        return entries

    def _pdo_size(self, mapping: int) -> int:
        return sum(bits for _, _, bits in self._mapping(mapping)) // 8

    # -- SDO server ----------------------------------------------------------------------
    def _on_sdo(self, data: bytes) -> None:
        command, index, sub = struct.unpack_from("<BHB", data)
        ccs = command >> 5
        if ccs == 4:  # the client aborted
            return
        if ccs == 1:
            if not command & 0x02:
                return self._abort(index, sub, 0x06010000)  # segmented: not supported
            n = 4 - ((command >> 2) & 0x3) if command & 0x01 else 4
            code = self._write(index, sub, data[4:4 + n])
            if code:
                return self._abort(index, sub, code)
            return self._send(co.sdo_tx_id(self.node_id),
                              struct.pack("<BHB4x", 0x60, index, sub))
        if ccs == 2:
            entry = self.od.get((index, sub))
            if entry is None:
                return self._abort(index, sub, self._missing(index))
            raw = struct.pack(entry.fmt, self[index, sub])
            response = 0x43 | ((4 - len(raw)) << 2)
            return self._send(co.sdo_tx_id(self.node_id),
                              struct.pack("<BHB", response, index, sub) + raw.ljust(4, b"\0"))
        self._abort(index, sub, 0x05040001)

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._send(co.sdo_tx_id(self.node_id), struct.pack("<BHBI", 0x80, index, sub, code))

    def _missing(self, index: int) -> int:
        return 0x06090011 if any(i == index for i, _ in self.od) else 0x06020000

    def _write(self, index: int, sub: int, raw: bytes) -> int:
        """Write an object from an SDO; return an abort code, 0 on success."""
        entry = self.od.get((index, sub))
        if entry is None:
            return self._missing(index)
        if entry.access != "rw":
            return 0x06010002
        if len(raw) != struct.calcsize(entry.fmt):
            return 0x06070010
        value = struct.unpack(entry.fmt, raw)[0]
        if index in (co.OD.RPDO1_MAP, co.OD.TPDO1_MAP):
            code = self._check_mapping(index, sub, value)
            if code:
                return code
        elif index in (co.OD.RPDO1_COMM, co.OD.TPDO1_COMM) and sub == 1:
            old = entry.value
            if not old & co.PDO_INVALID and not value & co.PDO_INVALID and \
                    (old & 0x7FF) != (value & 0x7FF):
                return 0x06090030  # a valid PDO's COB-ID cannot change
        elif (index, sub) == (co.OD.MODES_OF_OPERATION, 0):
            if value not in (0, co.MODE_CST):
                return 0x06090030  # this drive does cyclic synchronous torque only
        entry.value = value
        if (index, sub) == (co.OD.CONTROLWORD, 0):
            self._controlword(value)
        elif (index, sub) == (co.OD.MODES_OF_OPERATION, 0):
            self._set_mode(value)
        elif (index, sub) == (co.OD.PRODUCER_HEARTBEAT, 0):
            self._next_hb_ns = self._now_ns()
        return 0

    def _check_mapping(self, mapping: int, sub: int, value: int) -> int:
        comm = co.OD.RPDO1_COMM if mapping == co.OD.RPDO1_MAP else co.OD.TPDO1_COMM
        if not self.od[(comm, 1)].value & co.PDO_INVALID:
            return 0x08000022  # mapping changes need the PDO invalid (CiA 301)
        direction = "r" if mapping == co.OD.RPDO1_MAP else "t"
        if sub == 0:
            if value > 8:
                return 0x06090030
            bits = 0
            for s in range(1, value + 1):
                raw = self.od[(mapping, s)].value
                target = self.od.get((raw >> 16, (raw >> 8) & 0xFF))
                if target is None or direction not in target.pdo:
                    return 0x06040041
                if raw & 0xFF != struct.calcsize(target.fmt) * 8:
                    return 0x06040041
                bits += raw & 0xFF
            return 0x06040042 if bits > 64 else 0
        if self.od[(mapping, 0)].value != 0:
            return 0x08000022  # entries change only while sub-index 0 is 0
        return 0

    # -- CiA 402 -------------------------------------------------------------------------
    def _set_mode(self, mode: int) -> None:
        self.od[(co.OD.MODES_DISPLAY, 0)].value = mode

    def _controlword(self, cw: int) -> None:
        rising = cw & _CW_FAULT_RESET and not self._last_cw & _CW_FAULT_RESET
        self._last_cw = cw
        if self.state in ("FAULT", "FAULT REACTION ACTIVE"):
            if rising and not self._drive_fault:
                self.state = "SWITCH ON DISABLED"  # transition 15
                self.od[(co.OD.ERROR_CODE, 0)].value = 0
                self.od[(co.OD.ERROR_REGISTER, 0)].value = 0
            return
        if cw & _CW_FAULT_RESET:
            return  # bit 7 set: no other command is taken
        self.state = _TRANSITIONS.get((self.state, _command(cw)), self.state)

    def _go_fault(self, code: int, register: int, emcy: bool) -> None:
        self.state = "FAULT"  # through FAULT REACTION ACTIVE: the power stage is off now
        if emcy:
            self._emcy(code, register)
        else:
            self.od[(co.OD.ERROR_CODE, 0)].value = code
            self.od[(co.OD.ERROR_REGISTER, 0)].value = register

    # -- faults --------------------------------------------------------------------------
    def inject(self, kind: str) -> None:
        """Inject a fault now (see the module for the kinds)."""
        if kind not in FAULTS or kind == "none":
            raise ValueError(f"unknown fault {kind!r}; faults: {', '.join(FAULTS[1:])}")
        self.injected.append(kind)
        if kind == "silent":
            self.silent = True
        elif kind == "emcy":
            self._go_fault(0x2310, 0x03, emcy=True)  # continuous over-current
        elif kind == "fault_bit":
            self._go_fault(0x5000, 0x01, emcy=False)  # device hardware
        elif kind == "bus_off":
            self._send(0x40, bytes(8), is_error_frame=True)
            self.silent = True
        elif kind == "error_frame":
            self._send(0x88, bytes(8), is_error_frame=True)  # protocol violation, bus error
        elif kind == "heartbeat_loss":
            self.heartbeat_on = False

    # -- SYNC: the plant steps -----------------------------------------------------------
    def _period_ns(self) -> int:
        us = self.od[(co.OD.CYCLE_PERIOD, 0)].value
        return us * 1000 if us else round(1e9 / self.rate_hz)

    def _hb_period_ns(self) -> int:
        return self.od[(co.OD.PRODUCER_HEARTBEAT, 0)].value * 1_000_000

    def _now_ns(self) -> int:
        if self.clock == "wall":
            return time.monotonic_ns()
        return self.t_ns

    def _wall_heartbeat(self) -> None:
        period = self._hb_period_ns()
        now = time.monotonic_ns()
        if period and now >= self._next_hb_ns:
            self._heartbeat()
            self._next_hb_ns = max(self._next_hb_ns + period, now)

    def _on_sync(self) -> None:
        if self.plant is None:
            period = self._period_ns()
            self.plant = SimDriver(self.device, self.plant_params, 1e9 / period)
            self.plant.open()
            self.t_ns = 0
        elif self.clock == "sync":
            self.t_ns += self._period_ns()
        if self.clock == "wall":
            now = time.monotonic_ns()
            if self._t0 is None:
                self._t0 = now
            self.t_ns = now - self._t0
        self.sync_count += 1
        if self.fault != "none" and self.t_ns >= self.fault_at_ns and not self.injected:
            self.inject(self.fault)
        if self.silent:
            return
        plant = self.plant
        counts = plant.read(self.t_ns)
        self.od[(co.OD.POSITION_ACTUAL, 0)].value = \
            ((counts + 0x80000000) & 0xFFFFFFFF) - 0x80000000
        if self._rpdo_pending is not None:
            data, self._rpdo_pending = self._rpdo_pending, None
            self._apply_rpdo(data)
        torque = 0
        if self.state == "OPERATION ENABLED" and \
                self.od[(co.OD.MODES_DISPLAY, 0)].value == co.MODE_CST:
            limit = self.od[(co.OD.MAX_TORQUE, 0)].value
            torque = max(-limit, min(limit, self.od[(co.OD.TARGET_TORQUE, 0)].value))
            if plant.state == "open":
                plant.enable()
            plant.write(torque / 1000.0 * self.od[(co.OD.RATED_CURRENT, 0)].value / 1000.0)
        elif plant.state == "enabled":
            plant.safe()
        self.od[(co.OD.TORQUE_ACTUAL, 0)].value = torque
        if self.nmt == co.HB_OPERATIONAL:
            cob = self.od[(co.OD.TPDO1_COMM, 1)].value
            kind = self.od[(co.OD.TPDO1_COMM, 2)].value
            if not cob & co.PDO_INVALID and 1 <= kind <= 240 and \
                    self.sync_count % kind == 0:
                self._send(cob & 0x7FF, self._tpdo_data())
        if self.clock == "sync":
            period = self._hb_period_ns()
            if period and self.t_ns >= self._next_hb_ns:
                self._heartbeat()
                self._next_hb_ns = self.t_ns + period

    def _tpdo_data(self) -> bytes:
        out = b""
        for index, sub, _ in self._mapping(co.OD.TPDO1_MAP):
            out += struct.pack(self.od[(index, sub)].fmt, self[index, sub])
        return out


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
        fault_at: float = spec(0.5, unit="s", ge=0.0, le=604800.0, doc="when the drive injects it")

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
        p = self.params
        return DriveSimulator(bus, p.node_id, self.device,
                              SimDriver.Params(p.mass, p.damping, p.max_current),
                              clock="sync", rate_hz=self.rate_hz, fault=p.fault,
                              fault_at=p.fault_at)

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
        self.sim.poll()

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
    can = _import_can()
    try:
        return can.Bus(**bus_kwargs(params))
    except Exception as exc:
        raise DriverError(f"cannot open python-can bus interface={params.interface!r} "
                          f"channel={params.channel!r}: {type(exc).__name__}: {exc}") from exc
