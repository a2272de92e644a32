"""CANopen (CiA 301) and the CiA 402 drive profile: the parts hapticd speaks, as data.

Shared by the CAN driver (:mod:`hapticd.drivers.can402`, the master) and the drive simulator
(:mod:`hapticd.drivers.can_sim`, the slave), so both read the same table and neither imports the
other. Nothing here touches a bus.

* **COB-IDs** of the predefined connection set: NMT 0x000, SYNC 0x080, EMCY 0x080+node,
  TPDO1 0x180+node, RPDO1 0x200+node, SDO 0x580+node (server → client) and 0x600+node
  (client → server), heartbeat 0x700+node.
* **SDO**: abort codes (the client is :mod:`hapticd.drivers.can_sdo`).
* **CiA 402**: controlword commands, statusword → state, the objects used.
* **Bus load**: frame lengths in bits, worst case with bit stuffing, classical CAN and
  CAN FD, and the load of one control cycle.

Byte order on CANopen is little-endian throughout.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

__all__ = [
    "NMT", "SYNC_ID", "emcy_id", "tpdo_id", "rpdo_id", "sdo_tx_id", "sdo_rx_id",
    "heartbeat_id", "NMT_START", "NMT_STOP", "NMT_PRE_OPERATIONAL", "NMT_RESET_NODE",
    "NMT_RESET_COMMUNICATION", "HB_BOOTUP", "HB_STOPPED", "HB_OPERATIONAL",
    "HB_PRE_OPERATIONAL", "NMT_STATE_NAMES", "SdoAbort", "ABORT_TEXT", "CW", "state_of",
    "STATES", "SW_FAULT", "SW_FOLLOWING", "EMCY_WARNINGS",
    "OD", "map_entry", "PDO_INVALID", "PDO_NO_RTR", "EMCY", "emcy_text",
    "frame_bits", "CycleLoad", "cycle_load", "DEVICE_PROFILE_402",
]

# -- COB-IDs (CiA 301 predefined connection set) ----------------------------------------
NMT = 0x000
SYNC_ID = 0x080


def emcy_id(node: int) -> int:
    return 0x080 + node


def tpdo_id(node: int, n: int = 1) -> int:
    """COB-ID of TPDO n (1-4): the drive transmits it."""
    return 0x080 + 0x100 * n + node


def rpdo_id(node: int, n: int = 1) -> int:
    """COB-ID of RPDO n (1-4): the drive receives it."""
    return 0x100 + 0x100 * n + node


def sdo_tx_id(node: int) -> int:
    """SDO server → client (the drive's answers)."""
    return 0x580 + node


def sdo_rx_id(node: int) -> int:
    """SDO client → server (requests to the drive)."""
    return 0x600 + node


def heartbeat_id(node: int) -> int:
    return 0x700 + node


# -- NMT ---------------------------------------------------------------------------------
NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82

# Heartbeat / boot-up payload: the producer's NMT state.
HB_BOOTUP = 0x00
HB_STOPPED = 0x04
HB_OPERATIONAL = 0x05
HB_PRE_OPERATIONAL = 0x7F
NMT_STATE_NAMES = {HB_BOOTUP: "BOOT-UP", HB_STOPPED: "STOPPED",
                   HB_OPERATIONAL: "OPERATIONAL", HB_PRE_OPERATIONAL: "PRE-OPERATIONAL"}

# -- SDO ----------------------------------------------------------------------------------
# Abort codes (CiA 301 table 22) the two sides use.
ABORT_TEXT = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "client/server command specifier not valid or unknown",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write only object",
    0x06010002: "attempt to write a read only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed PDO length",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000022: "data cannot be transferred or stored because of the present device state",
}


class SdoAbort(Exception):
    """The SDO server aborted a transfer."""

    def __init__(self, index: int, subindex: int, code: int):
        self.index, self.subindex, self.code = index, subindex, code
        self.reason = f"SDO abort 0x{code:08X} ({ABORT_TEXT.get(code, 'unknown abort code')})"
        super().__init__(f"{self.reason} on 0x{index:04X}:{subindex:02X}")


# -- CiA 402 -----------------------------------------------------------------------------
DEVICE_PROFILE_402 = 402  # low 16 bits of 0x1000 device type


class OD:
    """Object dictionary indices used by hapticd."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    COB_ID_SYNC = 0x1005
    CYCLE_PERIOD = 0x1006  # µs
    CONSUMER_HEARTBEAT = 0x1016  # sub n: node-id << 16 | ms
    PRODUCER_HEARTBEAT = 0x1017  # ms
    IDENTITY = 0x1018
    RPDO1_COMM = 0x1400
    RPDO1_MAP = 0x1600
    TPDO1_COMM = 0x1800
    TPDO1_MAP = 0x1A00
    ABORT_CONNECTION = 0x6007  # i16: what the drive does when the master is lost
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040  # u16
    STATUSWORD = 0x6041  # u16
    MODES_OF_OPERATION = 0x6060  # i8
    MODES_DISPLAY = 0x6061  # i8
    POSITION_ACTUAL = 0x6064  # i32, increments
    TARGET_TORQUE = 0x6071  # i16, per thousand of rated torque
    MAX_TORQUE = 0x6072  # u16, per thousand of rated torque
    TORQUE_ACTUAL = 0x6077  # i16, per thousand of rated torque
    RATED_CURRENT = 0x6075  # u32, mA
    RATED_TORQUE = 0x6076  # u32, mN·m
    SUPPORTED_MODES = 0x6502  # u32, bit n-1 per mode n (bit 9: CST)


MODE_CST = 10  # cyclic synchronous torque

PDO_INVALID = 1 << 31  # COB-ID bit 31: PDO does not exist / is not valid
PDO_NO_RTR = 1 << 30  # COB-ID bit 30: no RTR allowed on this PDO


def map_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry: index << 16 | subindex << 8 | length in bits."""
    return (index << 16) | (subindex << 8) | bits


class CW:
    """Controlword (0x6040) commands (CiA 402 table 'device control commands')."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also "disable operation" from OPERATION ENABLED
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080  # on the rising edge of bit 7


SW_FAULT = 0x0008  # statusword bit 3
#: Statusword bit 12 in the cyclic synchronous modes: the drive follows the command value.
SW_FOLLOWING = 0x1000

# Statusword masks and values per state (CiA 402).
STATES: tuple[tuple[str, int, int], ...] = (
    ("NOT READY TO SWITCH ON", 0x4F, 0x00),
    ("SWITCH ON DISABLED", 0x4F, 0x40),
    ("READY TO SWITCH ON", 0x6F, 0x21),
    ("SWITCHED ON", 0x6F, 0x23),
    ("OPERATION ENABLED", 0x6F, 0x27),
    ("QUICK STOP ACTIVE", 0x6F, 0x07),
    ("FAULT REACTION ACTIVE", 0x4F, 0x0F),
    ("FAULT", 0x4F, 0x08),
)


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports ("UNKNOWN" if none matches)."""
    for name, mask, value in STATES:
        if statusword & mask == value:
            return name
    return "UNKNOWN"


# -- EMCY --------------------------------------------------------------------------------
EMCY = struct.Struct("<HB5s")  # error code, error register, manufacturer-specific

_EMCY_CLASSES = {
    0x00: "error reset or no error", 0x10: "generic error", 0x20: "current",
    0x21: "current, device input side", 0x22: "current inside the device",
    0x23: "current, device output side", 0x30: "voltage", 0x31: "mains voltage",
    0x32: "voltage inside the device", 0x33: "output voltage", 0x40: "temperature",
    0x41: "ambient temperature", 0x42: "device temperature", 0x50: "device hardware",
    0x60: "device software", 0x70: "additional modules", 0x80: "monitoring",
    0x81: "communication", 0x82: "protocol error", 0x90: "external error",
    0xF0: "additional functions", 0xFF: "device specific",
}
_EMCY_CODES = {
    0x2310: "continuous over-current", 0x3210: "DC link over-voltage",
    0x4210: "excess temperature, device", 0x4310: "drive temperature", 0x8110: "CAN overrun", 0x8120: "CAN in error passive",
    0x8130: "life guard or heartbeat error", 0x8140: "recovered from bus-off",
    0x8210: "PDO not processed due to length error", 0x8611: "following error",
}


#: EMCY codes that are warnings by default (``driver.emcy_warnings``): the drive goes on
#: running. A real fault shows in the statusword too, which is checked every cycle.
EMCY_WARNINGS = "0x4210 0x8110 0x8120 0x8140"


def emcy_text(code: int) -> str:
    """A readable name for an EMCY error code."""
    if code in _EMCY_CODES:
        return _EMCY_CODES[code]
    return _EMCY_CLASSES.get(code >> 8, _EMCY_CLASSES.get((code >> 12) << 4, "unknown"))


# -- bus load ----------------------------------------------------------------------------
def frame_bits(n_bytes: int, *, fd: bool = False, brs_ratio: float = 1.0,
               worst_case: bool = True) -> float:
    """Length of one data frame with an 11-bit identifier, in nominal bit times,
    including the 3-bit interframe space.

    Classical CAN: 44 + 8n bits plus IFS; the 34 + 8n bits from SOF to the CRC are
    stuffed, at worst one stuff bit per 4 after the first: an 8-byte frame is 111 bits
    without stuffing and 135 at worst.

    CAN FD (``fd``): the arbitration phase (SOF…BRS, and CRC delimiter…IFS, ~30 bits)
    runs at the nominal rate, the data phase (ESI, DLC, data, stuff count, CRC 17/21
    with its fixed stuff bits) at ``brs_ratio`` × nominal; returned in nominal bit
    times. Worst-case dynamic stuffing as for classical CAN. An upper bound, as
    ISO 11898-1's exact count depends on the bits sent.
    """
    if not fd:
        if n_bytes > 8:
            raise ValueError(f"a classical CAN frame carries at most 8 bytes, got {n_bytes}")
        stuff = (34 + 8 * n_bytes - 1) // 4 if worst_case else 0
        return 44 + 8 * n_bytes + stuff + 3
    if n_bytes > 64:
        raise ValueError(f"a CAN FD frame carries at most 64 bytes, got {n_bytes}")
    payload = n_bytes if n_bytes <= 8 else next(
        n for n in (12, 16, 20, 24, 32, 48, 64) if n >= n_bytes)
    crc = 17 if payload <= 16 else 21
    arb = 1 + 11 + 1 + 1 + 1 + 1 + 1  # SOF, ID, RRS, IDE, FDF, res, BRS
    tail = 1 + 2 + 7 + 3  # CRC delimiter, ACK, EOF, IFS
    data = 1 + 4 + 8 * payload + 4 + crc + (4 + crc + 3) // 4  # + fixed stuff bits
    if worst_case:
        arb += (arb - 1) // 4
        data += (5 + 8 * payload - 1) // 4
    return arb + tail + data / brs_ratio


@dataclass(frozen=True)
class CycleLoad:
    """The CAN traffic of one control cycle."""

    frames: tuple[tuple[str, int], ...]  # (name, data bytes)
    bits_per_cycle: float  # nominal bit times, worst case
    background_bits_per_s: float  # heartbeat and other periodic traffic
    bitrate: float

    def load(self, rate_hz: float) -> float:
        """Fraction of the bus the traffic takes at ``rate_hz`` cycles per second."""
        return (self.bits_per_cycle * rate_hz + self.background_bits_per_s) / self.bitrate

    def max_rate(self, max_load: float) -> float:
        """The highest cycle rate that keeps the load at or below ``max_load``."""
        return max(max_load * self.bitrate - self.background_bits_per_s, 0.0) / \
            self.bits_per_cycle

    def describe(self) -> str:
        parts = ", ".join(f"{name} {n} B" for name, n in self.frames)
        return f"{len(self.frames)} frames per cycle ({parts}): {self.bits_per_cycle:.0f} bits"


def cycle_load(bitrate: float, *, fd: bool = False, data_bitrate: float = 0.0,
               rpdo_bytes: int = 4, tpdo_bytes: int = 6,
               heartbeat_ms: int = 0, master_heartbeat_ms: int = 0) -> CycleLoad:
    """Bus traffic of hapticd's cycle: SYNC (0 bytes) + RPDO (controlword, target torque)
    + TPDO (statusword, position actual), plus the drive's and the master's heartbeats
    (1 byte each)."""
    ratio = (data_bitrate / bitrate) if fd and data_bitrate > 0 else 1.0
    frames = (("SYNC", 0), ("RPDO", rpdo_bytes), ("TPDO", tpdo_bytes))
    bits = sum(frame_bits(n, fd=fd and name != "SYNC", brs_ratio=ratio)
               for name, n in frames)
    background = sum(frame_bits(1) * 1000.0 / ms for ms in (heartbeat_ms, master_heartbeat_ms)
                     if ms > 0)
    return CycleLoad(frames, bits, background, float(bitrate))
