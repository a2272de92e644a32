"""The drive simulator's object dictionary and its SDO server (expedited transfers).

:class:`DriveDictionary` is a mixin of :class:`hapticd.drivers.can_sim_drive.DriveSimulator`:
the objects a CiA 402 drive in cyclic synchronous torque mode has (CiA 301 communication
objects, RPDO1/TPDO1, the 402 objects hapticd uses, 0x6502 listing CST only), the rules
CiA 301 sets on writing them (access, length, PDO mapping only while the PDO is invalid
and its count is 0, mappable objects only, 64 bits at most), and the abort codes. The
simulator provides ``node_id``, ``_send``, ``_controlword``, ``_set_mode`` and ``_now_ns``.
"""

from __future__ import annotations

import dataclasses
import struct
from hapticd.drivers import cia402 as co

__all__ = ["DriveDictionary"]

_CST_SUPPORTED = 1 << 9  # 0x6502 bit 9: cyclic synchronous torque


@dataclasses.dataclass
class _Entry:
    fmt: str
    value: int
    access: str  # "ro", "rw", "const"
    pdo: str = ""  # "r": mappable into an RPDO, "t": into a TPDO


class DriveDictionary:
    """Object dictionary + SDO server of the simulated drive (see the module)."""

    od: dict[tuple[int, int], _Entry]
    node_id: int

    def _reset_communication(self) -> None:
        n = self.node_id
        e = self._define
        e(co.OD.DEVICE_TYPE, 0, "<I", 0x00020000 | co.DEVICE_PROFILE_402, "const")
        e(co.OD.ERROR_REGISTER, 0, "<B", 0, "ro")
        e(co.OD.COB_ID_SYNC, 0, "<I", co.SYNC_ID, "rw")
        e(co.OD.CYCLE_PERIOD, 0, "<I", 0, "rw")
        e(co.OD.CONSUMER_HEARTBEAT, 0, "<B", 1, "const")
        e(co.OD.CONSUMER_HEARTBEAT, 1, "<I", 0, "rw")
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
        e(co.OD.ABORT_CONNECTION, 0, "<h", 1, "rw")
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
        e(co.OD.SUPPORTED_MODES, 0, "<I", _CST_SUPPORTED, "const")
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
            if value not in (0, co.MODE_CST):  # 0x6502 lists CST only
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
