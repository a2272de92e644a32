"""An independent CiA 402 drive for tests: canopen's ``LocalNode`` serving a public EDS.

Nothing here comes from hapticd's drive simulator (``drivers/can_sim*``):

* the **object dictionary** is ros2_canopen's fake CiA 402 slave (``tests/data/
  cia402_slave.eds``, as published), read by canopen's EDS parser; :func:`cst_dictionary`
  adds what a cyclic-synchronous-torque drive has besides (0x6071, 0x6072, 0x6077,
  0x603F, optionally 0x6076 and 0x1006; 0x6502 bit 9);
* the **SDO server, NMT slave, heartbeat producer and EMCY producer** are canopen's;
* the **CiA 402 state machine** (controlword commands, transitions 2-12, 15, 16,
  statusword bits 0-6, 9, 12) and the **CiA 301 PDO rules** (mapping only while the PDO is
  invalid and its count is 0, mappable objects of the right length, 64 bits, a valid
  PDO's COB-ID fixed, synchronous RPDOs taken at the next SYNC, TPDOs of transmission
  type n sent every n-th SYNC) are written here from the public specifications
  (CiA 402 part 2 §6, CiA 301 §7.4.8 / §7.5.2.35-38).

Every frame on the channel is recorded (:meth:`Peer.frames`). The peer runs in canopen's
notifier thread; hapticd's driver, in the test's thread, never starts one.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

import can
import canopen
from canopen.objectdictionary import ODVariable, datatypes
from canopen.sdo.exceptions import SdoAbortedError

EDS = Path(__file__).parent / "data" / "cia402_slave.eds"

# statusword low bits per state (CiA 402 table 30), bit 4 "voltage enabled" where on
STATUS = {"NOT READY TO SWITCH ON": 0x00, "SWITCH ON DISABLED": 0x40,
          "READY TO SWITCH ON": 0x31, "SWITCHED ON": 0x33, "OPERATION ENABLED": 0x37,
          "QUICK STOP ACTIVE": 0x17, "FAULT REACTION ACTIVE": 0x1F, "FAULT": 0x08}


def command_of(cw: int) -> str | None:
    """The device control command of a controlword (CiA 402 table 28), bit 7 aside."""
    if cw & 0x02 == 0:
        return "disable voltage"  # xxxx xx0x
    if cw & 0x06 == 0x02:
        return "quick stop"  # xxxx x01x
    if cw & 0x07 == 0x06:
        return "shutdown"  # xxxx x110
    if cw & 0x0F == 0x07:
        return "switch on"  # xxxx 0111 (also "disable operation")
    if cw & 0x0F == 0x0F:
        return "enable operation"  # xxxx 1111
    return None


TRANSITIONS = {  # CiA 402 figure 19
    ("SWITCH ON DISABLED", "shutdown"): "READY TO SWITCH ON",  # 2
    ("READY TO SWITCH ON", "switch on"): "SWITCHED ON",  # 3
    ("READY TO SWITCH ON", "enable operation"): "OPERATION ENABLED",  # 3 + 4
    ("SWITCHED ON", "enable operation"): "OPERATION ENABLED",  # 4
    ("OPERATION ENABLED", "switch on"): "SWITCHED ON",  # 5
    ("SWITCHED ON", "shutdown"): "READY TO SWITCH ON",  # 6
    ("READY TO SWITCH ON", "disable voltage"): "SWITCH ON DISABLED",  # 7
    ("READY TO SWITCH ON", "quick stop"): "SWITCH ON DISABLED",  # 7
    ("OPERATION ENABLED", "shutdown"): "READY TO SWITCH ON",  # 8
    ("OPERATION ENABLED", "disable voltage"): "SWITCH ON DISABLED",  # 9
    ("SWITCHED ON", "disable voltage"): "SWITCH ON DISABLED",  # 10
    ("SWITCHED ON", "quick stop"): "SWITCH ON DISABLED",  # 10
    ("OPERATION ENABLED", "quick stop"): "QUICK STOP ACTIVE",  # 11
    ("QUICK STOP ACTIVE", "disable voltage"): "SWITCH ON DISABLED",  # 12
    ("QUICK STOP ACTIVE", "enable operation"): "OPERATION ENABLED",  # 16
}


def _var(index: int, name: str, dtype: int, access: str, default: int = 0,
         mappable: bool = False, sub: int = 0) -> ODVariable:
    var = ODVariable(name, index, sub)
    var.data_type, var.access_type, var.default = dtype, access, default
    var.pdo_mappable = mappable
    return var


def cst_dictionary(node_id: int = 1, *, rated_torque: int | None = 500,
                   rated_torque_access: str = "ro", cycle_period: bool = False,
                   cst: bool = True) -> canopen.ObjectDictionary:
    """The published EDS, plus a CST drive's objects: target/max/actual torque, error
    code, rated torque 0x6076 (mN·m; None: absent), 0x1006 if ``cycle_period``, and CST
    in 0x6502 if ``cst``. Without the additions (``shipped()``) it is the file as is."""
    od = canopen.import_od(str(EDS), node_id)
    od.add_object(_var(0x6071, "Target torque", datatypes.INTEGER16, "rww", 0, True))
    od.add_object(_var(0x6072, "Max torque", datatypes.UNSIGNED16, "rw", 3000))
    od.add_object(_var(0x6077, "Torque actual value", datatypes.INTEGER16, "ro", 0, True))
    od.add_object(_var(0x603F, "Error code", datatypes.UNSIGNED16, "ro", 0))
    if rated_torque is not None:
        od.add_object(_var(0x6076, "Motor rated torque", datatypes.UNSIGNED32,
                           rated_torque_access, rated_torque))
    if cycle_period:
        od.add_object(_var(0x1006, "Communication cycle period", datatypes.UNSIGNED32,
                           "rw", 0))
    if cst:
        od[0x6502].default |= 1 << 9
    od.add_object(_var(0x2000, "Test string", datatypes.VISIBLE_STRING, "rw", 0))
    od[0x2000].default = "hapticd"
    return od


def shipped(node_id: int = 1) -> canopen.ObjectDictionary:
    return canopen.import_od(str(EDS), node_id)


class Peer:
    """The drive at ``node_id`` on virtual ``channel`` (see the module)."""

    def __init__(self, channel: str, od: canopen.ObjectDictionary, node_id: int = 1, *,
                 display_lag: int = 0):
        self.node_id = node_id
        self.recorder = can.Bus(interface="virtual", channel=channel)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.02
        self.network.connect(interface="virtual", channel=channel)
        self.node = canopen.LocalNode(node_id, od)
        self.network.add_node(self.node)
        self.od = od
        self.state = "SWITCH ON DISABLED"  # NOT READY TO SWITCH ON passes at power-on
        self.mode = 0
        self.display_lag = display_lag  # 0x6061 follows 0x6060 after this many reads
        self._lag = 0
        self.syncs = 0
        self.tpdos_sent = 0
        self.position = 0
        self.torques: list[int] = []  # target torque applied at each SYNC while enabled
        self.controlwords: list[int] = []
        self._last_cw = 0
        self._pending: dict[int, bytes] = {}
        self._rpdo_ids: dict[int, int] = {}  # COB-ID -> RPDO number
        self.lock = threading.RLock()
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self.network.subscribe(0x080, self._on_sync)
        for n in range(4):
            self._track_rpdo(n, self._raw(0x1400 + n, 1, "<I"))

    def close(self) -> None:
        self.node.nmt.stop_heartbeat()  # its periodic-send thread
        self.network.disconnect()
        self.recorder.shutdown()

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.recorder.recv(0.0)) is not None:
            out.append(msg)
        return out

    # -- the object dictionary -----------------------------------------------------------
    def _raw(self, index: int, sub: int, fmt: str) -> int:
        return struct.unpack(fmt, self.node.get_data(index, sub))[0]

    def value(self, index: int, sub: int = 0, fmt: str = "<I") -> int:
        return self._raw(index, sub, fmt)

    def statusword(self) -> int:
        sw = STATUS[self.state] | 0x0200  # bit 9: remote
        if self.state == "OPERATION ENABLED" and self.mode in (8, 9, 10):
            sw |= 0x1000  # bit 12 in the cyclic synchronous modes: following the command
        return sw

    def _on_read(self, index: int, subindex: int, od: ODVariable):
        if index == 0x6041:
            return self.statusword()
        if index == 0x6061:
            if self._lag > 0:
                self._lag -= 1
                return 0
            return self.mode
        if index == 0x6064:
            return self.position
        return None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        value = od.decode_raw(data)
        if index == 0x6040:
            self._controlword(value)
        elif index == 0x6060:
            # the modes it has: 0x6502, or those of the shipped EDS if 0x6502 is gone
            supported = self._raw(0x6502, 0, "<I") if 0x6502 in self.od else 0xA5
            if value and not (0 < value <= 32 and supported & (1 << (value - 1))):
                raise SdoAbortedError(0x06090030)  # not a mode this drive has
            self.mode = value
            self._lag = self.display_lag
        elif 0x1400 <= index <= 0x1403 or 0x1800 <= index <= 0x1803:
            self._pdo_comm(index, subindex, value)
        elif 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
            self._pdo_mapping(index, subindex, value)

    # -- CiA 301 PDO rules ---------------------------------------------------------------
    def _pdo_comm(self, index: int, sub: int, value: int) -> None:
        if sub == 1:
            old = self._raw(index, 1, "<I")
            if not old >> 31 and not value >> 31 and (old ^ value) & 0x7FF:
                raise SdoAbortedError(0x06090030)  # a valid PDO's COB-ID cannot change
            if index < 0x1800:
                self._track_rpdo(index - 0x1400, value)
        elif sub == 2 and 241 <= value <= 251:
            raise SdoAbortedError(0x06090030)  # reserved transmission types

    def _track_rpdo(self, n: int, cob: int) -> None:
        self._rpdo_ids = {c: k for c, k in self._rpdo_ids.items() if k != n}
        if not cob >> 31:
            cob_id = cob & 0x7FF
            self._rpdo_ids[cob_id] = n
            self.network.subscribe(cob_id, self._on_rpdo)

    def _pdo_mapping(self, index: int, sub: int, value: int) -> None:
        comm = index - 0x200
        if not self._raw(comm, 1, "<I") >> 31:
            raise SdoAbortedError(0x08000022)  # mapping changes need the PDO invalid
        if sub != 0:
            if self._raw(index, 0, "<B") != 0:
                raise SdoAbortedError(0x08000022)  # entries change only at count 0
            return
        bits = 0
        for s in range(1, value + 1):
            entry = self._raw(index, s, "<I")
            obj = self._find(entry >> 16, (entry >> 8) & 0xFF)
            if obj is None or not obj.pdo_mappable or len(obj) != entry & 0xFF:
                raise SdoAbortedError(0x06040041)  # cannot be mapped
            bits += entry & 0xFF
        if bits > 64:
            raise SdoAbortedError(0x06040042)

    def _find(self, index: int, sub: int):
        try:
            obj = self.od[index]
        except KeyError:
            return None
        if isinstance(obj, ODVariable):
            return obj if sub == 0 else None
        return obj[sub] if sub in obj else None

    def _mapped(self, mapping: int) -> list[tuple[int, int, int]]:
        out = []
        for s in range(1, self._raw(mapping, 0, "<B") + 1):
            entry = self._raw(mapping, s, "<I")
            out.append((entry >> 16, (entry >> 8) & 0xFF, (entry & 0xFF) // 8))
        return out

    # -- the cycle -----------------------------------------------------------------------
    def _operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        n = self._rpdo_ids.get(can_id)
        if n is None or not self._operational():
            return
        with self.lock:
            if self._raw(0x1400 + n, 2, "<B") <= 240:
                self._pending[n] = bytes(data)  # synchronous: taken at the next SYNC
            else:
                self._apply(n, bytes(data))

    def _apply(self, n: int, data: bytes) -> None:
        offset = 0
        for index, sub, size in self._mapped(0x1600 + n):
            self.node.set_data(index, sub, data[offset:offset + size])
            offset += size

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self._operational():
            return
        with self.lock:
            self.syncs += 1
            for n, raw in sorted(self._pending.items()):
                self._apply(n, raw)
            self._pending.clear()
            if self.state == "OPERATION ENABLED" and self.mode == 10:
                torque = self._raw(0x6071, 0, "<h")
                self.torques.append(torque)
                self.position += torque
            for n in range(4):
                cob = self._raw(0x1800 + n, 1, "<I")
                kind = self._raw(0x1800 + n, 2, "<B")
                if cob >> 31 or not 1 <= kind <= 240 or self.syncs % kind:
                    continue
                payload = b"".join(self.node.get_data(i, s)[:size]
                                   for i, s, size in self._mapped(0x1A00 + n))
                self.network.send_message(cob & 0x7FF, payload)
                self.tpdos_sent += 1

    # -- CiA 402 -------------------------------------------------------------------------
    def _controlword(self, cw: int) -> None:
        self.controlwords.append(cw)
        rising = cw & 0x80 and not self._last_cw & 0x80
        self._last_cw = cw
        if self.state == "FAULT":
            if rising:
                self.state = "SWITCH ON DISABLED"  # 15
            return
        if cw & 0x80:
            return
        command = command_of(cw)
        self.state = TRANSITIONS.get((self.state, command), self.state)

    def fault(self, code: int, register: int = 0x01) -> None:
        """Go to FAULT (through FAULT REACTION ACTIVE) and send the EMCY."""
        with self.lock:
            self.state = "FAULT"
        self.node.emcy.send(code, register)

    def warn(self, code: int, register: int = 0x01) -> None:
        """An EMCY that changes nothing (a warning)."""
        self.node.emcy.send(code, register)


def wait_for(condition, timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.0002)
    return True
