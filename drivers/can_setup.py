"""Setting up a CiA 402 drive for hapticd's cycle: objects, PDOs, the enable sequence.

Used by :class:`hapticd.drivers.can402.Can402Driver` outside the loop (everything here
may block on SDO answers). The drive's object dictionary is whatever it is: optional
CiA 301/402 objects (0x1006, 0x1016, 0x6007, 0x6072, 0x6075, 0x6076, 0x6502) are used
when present and skipped, or read instead of written, when absent or read-only; only
what the cycle cannot do without is mandatory.

``open()`` (drive NMT pre-operational, no PDO traffic; ``configure_objects`` then
``configure_rest``):

1. device type 0x1000 must name CiA 402; supported drive modes 0x6502 (if present)
   must list cyclic synchronous torque (bit 9); controlword 0x6040 = *disable voltage*;
   modes of operation 0x6060 = 10.
2. Torque scale: 0x6071 is in ‰ of the **rated torque 0x6076**. hapticd writes 0x6076 =
   ``rated_current`` × ``torque_constant`` where the drive lets it, else reads the
   drive's own value; 0x6075 (rated current) is written where it exists and is writable.
   Max torque 0x6072 from ``device.current_limit``, if present.
3. Cycle period 0x1006, producer heartbeat 0x1017, abort connection option 0x6007.
4. PDOs: RPDO1 = controlword + target torque, TPDO1 = statusword + position actual,
   both on SYNC (CiA 301 procedure: invalidate, transmission type, clear, map, count,
   valid); **every other PDO of the drive is made invalid**, so the cycle carries
   exactly the frames the bus-load check counts.

``enable()``: NMT *start*; from here on, every wait also runs the cycle (RPDO with the
present controlword and zero torque, then SYNC, once per period) and the master's
heartbeat, so a drive that watches SYNC (0x1006) or the master (0x1016) never sees
them stop. Heartbeat consumer 0x1016 set to watch the master; 0x6061 polled until it
shows mode 10; then the CiA 402 sequence by SDO (fault reset if needed → *shutdown* →
*switch on* → *enable operation*).
"""

from __future__ import annotations

import logging
import struct
import time
from typing import Any, Callable

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import DriverError
from hapticd.drivers.can_pdo import map_cycle
from hapticd.drivers.can_sdo import ABSENT, READ_ONLY, SdoAborted, SdoClient
from hapticd.extras import install_hint

__all__ = ["DriveSetup", "MODE_NAMES", "TPDO", "load_eds"]

TPDO = struct.Struct("<Hi")  # statusword, position actual value

log = logging.getLogger("hapticd.drivers.can")

#: 0x6502 bit -> mode name (CiA 402 "supported drive modes").
MODE_NAMES = {0: "PP", 1: "VL", 2: "PV", 3: "TQ", 5: "HM", 6: "IP", 7: "CSP", 8: "CSV",
              9: "CST"}
_CST_BIT = 1 << 9



def load_eds(path: str, node_id: int, who: str) -> Any:
    """The drive's object dictionary from its EDS/DCF, by the canopen package (a set-up
    only import: its parser, not its Network)."""
    try:
        import canopen
    except ImportError as exc:
        raise DriverError(f"{who}: driver.eds needs the canopen package to read "
                          f"{path}: {install_hint('can')}") from exc
    try:
        return canopen.import_od(path, node_id)
    except Exception as exc:
        raise DriverError(f"{who}: driver.eds: cannot read {path}: "
                          f"{type(exc).__name__}: {exc}") from exc


def modes_text(supported: int) -> str:
    names = [name for bit, name in MODE_NAMES.items() if supported & (1 << bit)]
    return ", ".join(names) or "none of the profile's modes"


class DriveSetup:
    """The set-up dialogue with one drive. ``send(can_id, data, what)`` and
    ``recv(timeout)`` are the driver's set-up I/O; ``cycle()`` sends one cycle's RPDO and
    SYNC (and the master heartbeat when due); ``now_ns()`` is the set-up clock."""

    def __init__(self, driver: Any, send: Callable[[int, bytes, str], None],
                 recv: Callable[[float], Any], cycle: Callable[[], None],
                 now_ns: Callable[[], int], where: str):
        self.d = driver
        p = driver.params
        self.p = p
        self.who = driver._who
        self._send, self._cycle, self._now = send, cycle, now_ns
        self.period_ns = round(1e9 / driver.rate_hz)
        self.cyclic = False  # from NMT start on, waits run the cycle
        self._next_ns = 0
        self.sdo = SdoClient(p.node_id, send, recv, p.sdo_timeout, self.who, where,
                             on_other=self._on_other, tick=self.tick)
        self.od = load_eds(p.eds, p.node_id, self.who) if p.eds else None

    # -- waiting runs the cycle --------------------------------------------------------
    def tick(self) -> None:
        if not self.cyclic:
            return
        now = self._now()
        if now >= self._next_ns:
            self._cycle()
            self._next_ns = max(self._next_ns + self.period_ns, now)

    def _on_other(self, msg: Any) -> None:
        if msg.arbitration_id == self.d._emcy_id and len(msg.data) == 8:
            code, register, _ = co.EMCY.unpack_from(bytes(msg.data))
            if code:
                log.warning("%s: EMCY during set-up: 0x%04X (%s), register 0x%02X",
                            self.who, code, co.emcy_text(code), register)

    # -- objects -----------------------------------------------------------------------
    def _known(self, index: int, sub: int) -> Any:
        """The EDS/DCF entry of an object (None: absent); ``True`` without an EDS."""
        if self.od is None:
            return True
        try:
            obj = self.od[index]
            return obj[sub] if hasattr(obj, "subindices") else (obj if sub == 0 else None)
        except KeyError:
            return None

    def _absent(self, index: int, sub: int, what: str) -> DriverError:
        return DriverError(f"{self.who}: the drive's EDS/DCF ({self.p.eds}) has no "
                           f"0x{index:04X}:{sub:02X}, which hapticd must {what}")

    def read(self, index: int, sub: int, fmt: str, optional: bool = False) -> int | None:
        """An object's value; None if ``optional`` and the drive has no such object."""
        entry = self._known(index, sub)
        if entry is None:
            if optional:
                return None
            raise self._absent(index, sub, "read")
        try:
            raw = self.sdo.upload(index, sub, struct.calcsize(fmt))
        except SdoAborted as exc:
            if optional and exc.code in ABSENT:
                return None
            raise
        size = struct.calcsize(fmt)
        if len(raw) != size:
            raise DriverError(f"{self.who}: SDO read of 0x{index:04X}:{sub:02X} gave "
                              f"{len(raw)} bytes, expected {size}")
        return struct.unpack(fmt, raw)[0]

    def write(self, index: int, sub: int, fmt: str, value: int,
              optional: bool = False) -> str:
        """Write an object: "written", or (``optional`` only) "absent" / "read-only".
        With an EDS/DCF, those are known without asking the drive."""
        entry = self._known(index, sub)
        if entry is None or (entry is not True and not entry.writable):
            outcome = "absent" if entry is None else "read-only"
            if optional:
                return outcome
            if entry is None:
                raise self._absent(index, sub, "write")
            raise DriverError(f"{self.who}: the drive's EDS/DCF ({self.p.eds}) has "
                              f"0x{index:04X}:{sub:02X} read-only; hapticd must write it")
        try:
            self.sdo.download(index, sub, struct.pack(fmt, value), str(value))
        except SdoAborted as exc:
            if optional and exc.code in ABSENT:
                return "absent"
            if optional and exc.code in READ_ONLY:
                return "read-only"
            raise
        return "written"

    def nmt(self, command: int) -> None:
        self._send(co.NMT, bytes((command, self.p.node_id)), "NMT")

    # -- open() --------------------------------------------------------------------------
    def configure_objects(self) -> float:
        """The drive pre-operational, its profile, mode and torque scale checked; returns
        the rated torque (N·m) that 0x6071's ‰ refer to."""
        self.nmt(co.NMT_PRE_OPERATIONAL)
        device_type = self.read(co.OD.DEVICE_TYPE, 0, "<I")
        if device_type & 0xFFFF != co.DEVICE_PROFILE_402:
            raise DriverError(
                f"{self.who}: not a CiA 402 drive: device type 0x1000 is "
                f"0x{device_type:08X} (its low 16 bits must be 402 = 0x0192)")
        supported = self.read(co.OD.SUPPORTED_MODES, 0, "<I", optional=True)
        if supported is not None and not supported & _CST_BIT:
            raise DriverError(
                f"{self.who}: the drive does not support cyclic synchronous torque "
                f"(mode 10): its supported drive modes 0x6502 = 0x{supported:08X} list "
                f"{modes_text(supported)}; hapticd needs CST (bit 9)")
        self.write(co.OD.CONTROLWORD, 0, "<H", co.CW.DISABLE_VOLTAGE)
        try:
            self.write(co.OD.MODES_OF_OPERATION, 0, "<b", co.MODE_CST)
        except SdoAborted as exc:
            raise DriverError(f"{exc}: the drive refuses cyclic synchronous torque "
                              f"mode (10)") from None
        return self._torque_scale()

    def configure_rest(self) -> None:
        """Limits, timing, heartbeats and the PDOs (once the torque scale is known)."""
        p, d = self.p, self.d
        if self.write(co.OD.MAX_TORQUE, 0, "<H", min(d._tq_max, 65535),
                      optional=True) != "written":
            log.info("%s: no writable max torque 0x6072: hapticd's own limit holds",
                     self.who)
        self.write(co.OD.CYCLE_PERIOD, 0, "<I", round(1e6 / d.rate_hz), optional=True)
        hb = self.write(co.OD.PRODUCER_HEARTBEAT, 0, "<H", p.heartbeat_ms,
                        optional=not p.heartbeat_ms)
        if hb != "written":
            log.info("%s: the drive has no producer heartbeat 0x1017", self.who)
        if self.write(co.OD.ABORT_CONNECTION, 0, "<h", p.abort_connection,
                      optional=True) != "written":
            log.warning("%s: the drive has no writable abort connection option code "
                        "0x6007: what it does when the master stops is its own default",
                        self.who)
        map_cycle(self, d._rpdo_id, d._tpdo_id)

    def _torque_scale(self) -> float:
        """Rated torque (N·m) of 0x6076: written from the params if the drive allows,
        else the drive's own; 0x6075 written where it can be."""
        p = self.p
        self.write(co.OD.RATED_CURRENT, 0, "<I", round(p.rated_current * 1000.0),
                   optional=True)
        wanted = round(p.rated_current * p.torque_constant * 1000.0)
        outcome = self.write(co.OD.RATED_TORQUE, 0, "<I", wanted, optional=True)
        if outcome == "written":
            return wanted / 1000.0
        if outcome == "absent":
            log.warning("%s: the drive has no rated torque 0x6076; taking "
                        "rated_current × torque_constant = %g N·m as what 0x6071's ‰ "
                        "refer to", self.who, wanted / 1000.0)
            return wanted / 1000.0
        mnm = self.read(co.OD.RATED_TORQUE, 0, "<I")
        if not mnm:
            raise DriverError(f"{self.who}: the drive's rated torque 0x6076 is 0 and "
                              f"read-only: target torques in ‰ of it mean nothing")
        if mnm != wanted:
            log.warning("%s: 0x6076 is read-only at %d mN·m (rated_current × "
                        "torque_constant would be %d): torque is scaled by the drive's",
                        self.who, mnm, wanted)
        return mnm / 1000.0

    # -- enable() ------------------------------------------------------------------------
    def start(self) -> None:
        """NMT start, the cycle running from now on, the master watched, mode 10 shown."""
        p = self.p
        self.nmt(co.NMT_START)
        self.cyclic = True
        self._next_ns = 0
        self.tick()
        if p.master_heartbeat_ms:
            ms = max(round(p.heartbeat_timeout * 1000.0), 2 * p.master_heartbeat_ms)
            if self.write(co.OD.CONSUMER_HEARTBEAT, 1, "<I",
                          (p.master_node_id << 16) | min(ms, 0xFFFF),
                          optional=True) != "written":
                log.warning("%s: the drive has no writable heartbeat consumer 0x1016:01: "
                            "it cannot notice that the master stopped", self.who)
        mode = [0]

        def shown() -> bool:
            mode[0] = self.read(co.OD.MODES_DISPLAY, 0, "<b")
            return mode[0] == co.MODE_CST

        self.wait(shown, lambda within: f"the drive did not take cyclic synchronous torque "
                                        f"mode {within}: modes of operation display "
                                        f"0x6061 is {mode[0]}, expected 10")

    def stop_watching(self) -> None:
        """The master stops cycling: the drive must not time it out (0x1016:01 = 0)."""
        if self.p.master_heartbeat_ms:
            self.write(co.OD.CONSUMER_HEARTBEAT, 1, "<I", 0, optional=True)

    def wait(self, done: Callable[[], bool], why: Callable[[str], str]) -> None:
        """Poll ``done`` (running the cycle) for up to ``state_timeout``; ``why(within)``
        says what did not happen."""
        deadline = time.monotonic() + self.p.state_timeout
        while not done():
            if time.monotonic() >= deadline or not self.d._can_wait():
                raise DriverError(f"{self.who}: "
                                  f"{why(f'within {self.p.state_timeout:g} s')}")
            end = time.monotonic() + 0.002
            while time.monotonic() < end:
                self.tick()
                time.sleep(0.0002)

    def controlword(self, cw: int) -> None:
        self.d._cw = cw  # the keep-alive RPDO carries the same command
        self.write(co.OD.CONTROLWORD, 0, "<H", cw)

    def statusword(self) -> int:
        return self.read(co.OD.STATUSWORD, 0, "<H")

    def await_state(self, target: str, command: str) -> None:
        sw = [0]

        def reached() -> bool:
            sw[0] = self.statusword()
            return co.state_of(sw[0]) == target

        self.wait(reached, lambda within: f"after '{command}' the drive did not reach "
                                          f"{target} {within}: it reports "
                                          f"{co.state_of(sw[0])} (statusword 0x{sw[0]:04X})")

    def power_up(self) -> None:
        """CiA 402: fault reset if needed, shutdown, switch on, enable operation."""
        state = co.state_of(self.statusword())
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            code = self.read(co.OD.ERROR_CODE, 0, "<H", optional=True) or 0
            log.warning("%s: drive in FAULT (error code 0x%04X, %s); resetting it",
                        self.who, code, co.emcy_text(code))
            self.controlword(co.CW.DISABLE_VOLTAGE)
            self.controlword(co.CW.FAULT_RESET)
            self.await_state("SWITCH ON DISABLED", "fault reset")
        elif state not in ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON",
                           "OPERATION ENABLED"):
            self.controlword(co.CW.DISABLE_VOLTAGE)
            self.await_state("SWITCH ON DISABLED", "disable voltage")
        for command, target, name in (
                (co.CW.SHUTDOWN, "READY TO SWITCH ON", "shutdown"),
                (co.CW.SWITCH_ON, "SWITCHED ON", "switch on"),
                (co.CW.ENABLE_OPERATION, "OPERATION ENABLED", "enable operation")):
            self.controlword(command)
            self.await_state(target, name)


    def prime(self) -> int:
        """Cycles until the drive's TPDO says OPERATION ENABLED and following the command
        (statusword bit 12); returns that TPDO's position, the origin."""
        d = self.d
        sw = [0, 0]
        d._drain_setup()  # TPDOs of the enable sequence

        def primed() -> bool:
            d._setup_cycle()
            deadline = time.monotonic() + self.p.sdo_timeout
            while True:
                msg = d._recv_setup(deadline - time.monotonic())
                if msg is None:
                    raise DriverError(
                        f"{self.who}: no TPDO 0x{d._tpdo_id:03X} within "
                        f"{self.p.sdo_timeout:g} s of a SYNC: is the TPDO mapped and "
                        f"the drive NMT operational?")
                if msg.arbitration_id == d._tpdo_id and not msg.is_error_frame and \
                        not msg.is_remote_frame and not msg.is_extended_id and \
                        len(msg.data) == TPDO.size:
                    sw[:] = TPDO.unpack_from(msg.data)
                    return sw[0] & 0x106F == 0x1027

        self.wait(primed, lambda within: (
            f"{within} of enabling, the drive's TPDO reports {co.state_of(sw[0])} (statusword 0x{sw[0]:04X})"
            + (", not following the target torque (bit 12 clear)"
               if co.state_of(sw[0]) == "OPERATION ENABLED" else
               ", not OPERATION ENABLED")))
        return sw[1]

    def power_down(self) -> None:
        """*Disable voltage* confirmed by SDO, the watch on the master ended, the PDOs
        stopped (NMT pre-operational); each step may fail alone, with a warning."""
        setup = self
        try:
            setup.controlword(co.CW.DISABLE_VOLTAGE)
            sw = setup.statusword()
            state = co.state_of(sw)
            if state in ("FAULT", "FAULT REACTION ACTIVE"):
                code = setup.read(co.OD.ERROR_CODE, 0, "<H", optional=True) or 0
                log.error("%s: drive in %s, error code 0x%04X (%s)", self.who, state,
                          code, co.emcy_text(code))
            elif state != "SWITCH ON DISABLED":
                log.warning("%s: after disable voltage the drive reports %s "
                            "(statusword 0x%04X)", self.who, state, sw)
        except DriverError as exc:
            log.warning("%s: safe(): could not confirm the drive is disabled by SDO: %s",
                        self.who, exc)
        finally:
            setup.cyclic = False
        try:
            setup.stop_watching()
            setup.nmt(co.NMT_PRE_OPERATIONAL)
        except DriverError as exc:
            log.warning("%s: safe(): ending the cycle failed: %s", self.who, exc)
