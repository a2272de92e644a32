"""A CiA 402 drive simulator on a python-can bus, with hapticd's simulated plant behind it.

:class:`DriveSimulator` is a CANopen slave: NMT, an expedited SDO server over a small
object dictionary, PDOs mapped from 0x1600/0x1A00 as a master configures them, SYNC,
EMCY, heartbeat, and the CiA 402 state machine in cyclic synchronous torque mode. On
each SYNC it steps the plant of :mod:`hapticd.drivers.sim` (the same class, so the same exact
ZOH) to the SYNC's time under the torque it held since the previous SYNC, samples the
position, applies the RPDO received before this SYNC, and answers with the TPDO::

    master:  RPDO_k (controlword, torque) ─ SYNC_k ───────────── RPDO_k+1 ─ SYNC_k+1
    drive:                       step plant, sample x, apply torque_k ─ TPDO_k(x)

The plant's time is either the SYNC count × the communication cycle period 0x1006
(``clock="sync"``: the master's tick k is at k × T, so the plant moves tick for tick as in
one process, however late a SYNC reaches this process; the default, also of ``hapticd
sim-drive``) or the monotonic clock at the SYNC's arrival (``clock="wall"``: the delays
of the bus and of this process's scheduling become the plant's jitter). While
:meth:`serve` runs (a drive in its own process) the heartbeat keeps the wall clock with
either, as a drive's does, so that it beats before the first SYNC too.

It can inject, ``fault_at`` s after its first cycle in OPERATION ENABLED, the faults the
CAN driver must catch: ``silent`` (stops answering
anything), ``emcy`` (EMCY 0x2310 and FAULT), ``fault_bit`` (FAULT without an EMCY),
``bus_off`` (an error frame of class bus-off, as the master's controller would report
it, then silence), ``error_frame`` (one protocol-violation error frame), and
``heartbeat_loss`` (PDOs go on, heartbeats stop).

Its object dictionary and SDO server are :mod:`hapticd.drivers.can_sim_od`.
"""

from __future__ import annotations

import logging
import struct
import time
from typing import Any, Callable

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import Device
from hapticd.drivers.can_link import import_can
from hapticd.drivers.can_sim_od import DriveDictionary, _Entry
from hapticd.drivers.sim import SimDriver

__all__ = ["DriveSimulator", "FAULTS"]

log = logging.getLogger("hapticd.drivers.can_sim")

FAULTS = ("none", "silent", "emcy", "fault_bit", "bus_off", "error_frame",
          "heartbeat_loss")

_CW_FAULT_RESET = 0x80

# 402 states -> statusword (bit 4 voltage enabled, bit 9 remote added where they apply)
_SW = {"NOT READY TO SWITCH ON": 0x0000, "SWITCH ON DISABLED": 0x0040,
       "READY TO SWITCH ON": 0x0031, "SWITCHED ON": 0x0033, "OPERATION ENABLED": 0x0037,
       "QUICK STOP ACTIVE": 0x0017, "FAULT REACTION ACTIVE": 0x001F, "FAULT": 0x0008}
_REMOTE = 0x0200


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


class DriveSimulator(DriveDictionary):
    """A CiA 402 drive answering on ``bus`` as ``node_id``, the sim plant behind it.

    ``poll()`` handles every frame waiting on the bus and returns; ``serve()`` runs until
    stopped. ``plant`` is a :class:`hapticd.drivers.sim.SimDriver` whose ``x``/``v`` are the
    handle's true position and velocity.
    """

    def __init__(self, bus: Any, node_id: int = 1, device: Device | None = None,
                 plant: SimDriver.Params | None = None, *, clock: str = "sync",
                 rate_hz: float = 1000.0, fault: str = "none", fault_at: float = 0.0,
                 torque_constant: float = 0.04):
        if clock not in ("sync", "wall"):
            raise ValueError(f"clock must be 'sync' or 'wall', got {clock!r}")
        if fault not in FAULTS:
            raise ValueError(f"fault must be one of {', '.join(FAULTS)}, got {fault!r}")
        self._can = import_can()
        self.bus = bus
        self.node_id = node_id
        self.device = device or Device()
        self.plant_params = plant or SimDriver.Params()
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.fault = fault
        self.fault_at_ns = round(fault_at * 1e9)
        self.torque_constant = torque_constant  # the motor's, N·m/A
        self.frames_in = 0
        self.frames_out = 0
        self.sync_count = 0
        self._serving = False  # serve() runs: the heartbeat keeps the wall clock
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
        self._enabled_ns: int | None = None
        self.nmt = co.HB_PRE_OPERATIONAL
        self._send(co.heartbeat_id(self.node_id), bytes((co.HB_BOOTUP,)))

    @property
    def statusword(self) -> int:
        sw = _SW[self.state] | _REMOTE
        if self.state == "OPERATION ENABLED" and \
                self.od[(co.OD.MODES_DISPLAY, 0)].value == co.MODE_CST:
            sw |= co.SW_FOLLOWING  # bit 12: the target torque is applied
        return sw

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
        """Answer frames until ``duration`` s have passed or ``stop()`` is true; the
        heartbeat on the wall clock."""
        end = None if duration is None else time.monotonic() + duration
        self._serving = True
        while not (stop and stop()):
            now = time.monotonic()
            if end is not None and now >= end:
                return
            wait = 0.05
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
            plant, t_ns, t0 = self.plant, self.t_ns, self._t0
            self._boot()
            # the handle does not move because the drive rebooted, nor does time restart
            self.plant, self.t_ns, self._t0 = plant, t_ns, t0
            if plant is not None:
                plant.write(0.0)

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
        entry = self.od.get((co.OD.CYCLE_PERIOD, 0))
        us = entry.value if entry is not None else 0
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
            # Enabled once, for good: the handle at rest at x = 0 at this first SYNC. A
            # drive's power stage switched off leaves the handle where it is, moving as
            # it moves: re-enabling the plant would put it back at 0 and its time at 0
            # (a jump of the handle, and one step over the whole time since).
            self.plant.enable()
            self.t_ns = 0
        elif self.clock == "sync":
            self.t_ns += self._period_ns()
        if self.clock == "wall":
            now = time.monotonic_ns()
            if self._t0 is None:
                self._t0 = now
            self.t_ns = now - self._t0
        self.sync_count += 1
        if self._enabled_ns is None and self.state == "OPERATION ENABLED":
            self._enabled_ns = self.t_ns  # the fault clock starts with the first cycle
        if self.fault != "none" and self._enabled_ns is not None and not self.injected \
                and self.t_ns - self._enabled_ns >= self.fault_at_ns:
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
            entry = self.od.get((co.OD.MAX_TORQUE, 0))
            limit = entry.value if entry is not None else 32767
            torque = max(-limit, min(limit, self.od[(co.OD.TARGET_TORQUE, 0)].value))
            # 0x6071 is in ‰ of the rated torque 0x6076 (mN·m); the motor's own
            # constant turns that torque into current
            newton_metres = torque / 1000.0 * self.od[(co.OD.RATED_TORQUE, 0)].value / 1000.0
            plant.write(newton_metres / self.torque_constant)
        else:  # the power stage off: no current; the plant goes on
            plant.write(0.0)
        self.od[(co.OD.TORQUE_ACTUAL, 0)].value = torque
        if self.nmt == co.HB_OPERATIONAL:
            cob = self.od[(co.OD.TPDO1_COMM, 1)].value
            kind = self.od[(co.OD.TPDO1_COMM, 2)].value
            if not cob & co.PDO_INVALID and 1 <= kind <= 240 and \
                    self.sync_count % kind == 0:
                self._send(cob & 0x7FF, self._tpdo_data())
        if self.clock == "sync" and not self._serving:
            period = self._hb_period_ns()
            if period and self.t_ns >= self._next_hb_ns:
                self._heartbeat()
                self._next_hb_ns = self.t_ns + period

    def _tpdo_data(self) -> bytes:
        out = b""
        for index, sub, _ in self._mapping(co.OD.TPDO1_MAP):
            out += struct.pack(self.od[(index, sub)].fmt, self[index, sub])
        return out
