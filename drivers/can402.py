"""A current amplifier on CAN: a CiA 402 drive in cyclic synchronous torque mode.

``driver: {kind: can, interface: socketcan, channel: can0, bitrate: 1000000, node_id: 1}``

Any python-can backend works; the driver speaks CANopen itself so that **no thread but
the caller's ever runs** (canopen's ``Network`` would start a notifier thread).

Set-up (``open``: objects and PDOs, the drive pre-operational; ``enable``: NMT start,
the cycle kept running through the 402 enable sequence) is :mod:`~hapticd.drivers.can_setup`.
Per tick, raw frames only, never waiting: ``read(t_ns)`` drains the receive queue with
``bus.recv(timeout=0)`` (the TPDO answering the previous tick's SYNC — statusword,
position, so the position is one cycle old — EMCY, heartbeat, error frames);
``write(amps)`` sends the RPDO (controlword, target torque 0x6071 in ‰ of the rated
torque 0x6076: amps × ``torque_constant`` / rated torque), SYNC, and the master's
heartbeat when due.

Faults, raised as :class:`~hapticd.drivers.base.DriverFault` from ``read``/``write``,
latched in ``fault``: no TPDO for ``silent_cycles`` cycles *and* as long in time (a loop
catching up after a stall is not a silent drive); an EMCY not in ``emcy_warnings``
(warnings are counted in ``stats`` and logged at ``safe()``); the fault bit, any state
but OPERATION ENABLED, or bit 12 clear (target torque ignored); heartbeat missing or not
OPERATIONAL; bus-off (error frame, ``bus.state`` ERROR, a failed send); more than
``max_error_frames`` error frames. Other nodes' frames, remote, extended and malformed
frames are counted and ignored. ``safe()``: zero torque, *disable voltage* by PDO and SDO.
Bus load: SYNC + RPDO + TPDO, 265 bit times per cycle at worst, plus two heartbeats;
``check_rate`` refuses what exceeds ``max_bus_load`` (1881 Hz at 1 Mbit/s and 50 %).
"""

from __future__ import annotations

import logging
import math
import struct
import time
from typing import Any

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import Driver, DriverError, DriverFault, DriverUnavailable
from hapticd.drivers.can_link import (CAN_ERR_BUSOFF, ERROR_CLASSES, CanParams, bus_kwargs,
                                      bus_load, check_params, error_class, import_can,
                                      parse_emcy_codes)
from hapticd.drivers.can_setup import DriveSetup

__all__ = ["Can402Driver", "ERROR_CLASSES", "bus_kwargs", "import_can"]

log = logging.getLogger("hapticd.drivers.can")

_TPDO = struct.Struct("<Hi")  # statusword, position actual value
_RPDO = struct.Struct("<Hh")  # controlword, target torque

_MAX_FRAMES_PER_TICK = 256  # so that a flooded bus cannot keep ``read`` from returning
class Can402Driver(Driver):
    """A CiA 402 drive over CANopen in cyclic synchronous torque mode (see the module)."""

    kind = "can"
    Params = CanParams

    @classmethod
    def bus_load(cls, params: Any) -> co.CycleLoad:
        """The bus traffic of one cycle with these params."""
        return bus_load(params)

    @classmethod
    def check_rate(cls, params: Any, rate_hz: float) -> str | None:
        return check_params(params, rate_hz)

    def __init__(self, device: Any, params: Any = None, rate_hz: float = 1000.0):
        super().__init__(device, params, rate_hz)
        p = self.params
        node = p.node_id
        self.bus: Any = None
        self.fault: str | None = None
        self._fault_logged = False
        self._who = f"can driver, node {node}"
        self._tpdo_id = co.tpdo_id(node)
        self._rpdo_id = co.rpdo_id(node)
        self._emcy_id = co.emcy_id(node)
        self._hb_id = co.heartbeat_id(node)
        self._mhb_id = co.heartbeat_id(p.master_node_id)
        self._powered = False  # the drive was enabled since the last safe()
        self._cw = co.CW.DISABLE_VOLTAGE
        try:
            self._emcy_warn, self._emcy_warn_class = parse_emcy_codes(p.emcy_warnings)
        except ValueError as exc:
            raise DriverError(f"{self._who}: {exc}") from None
        #: the last EMCY taken as a warning (code, error register), or None
        self.last_warning: tuple[int, int] | None = None
        self.stats = dict.fromkeys(
            ("frames", "tpdo", "foreign", "malformed", "error_frames", "missed_tpdo",
             "max_silent", "emcy_warnings"), 0)

    def resource(self) -> str | None:
        """The drive: bus and node-id (None on the ``virtual`` bus: this process's own)."""
        p = self.params
        return None if p.interface == "virtual" else \
            f"can-{p.interface}-{p.channel}-node{p.node_id}"

    def clear_fault(self) -> None:
        """Acknowledge a latched fault; the next ``enable()`` resets the drive's fault."""
        self.fault = None
        self._fault_logged = False

    # -- lifecycle hooks ---------------------------------------------------------------
    def _open(self) -> None:
        can = import_can()
        p = self.params
        if p.heartbeat_ms and p.heartbeat_timeout * 1000.0 <= p.heartbeat_ms:
            raise DriverError(
                f"{self._who}: driver.heartbeat_timeout ({p.heartbeat_timeout:g} s) must be "
                f"longer than the heartbeat period driver.heartbeat_ms ({p.heartbeat_ms} ms)")
        self._can = can
        self._BusState = can.BusState
        self._CanError = can.CanError
        try:
            self.bus = self._make_bus(**bus_kwargs(p))
        except Exception as exc:
            raise DriverUnavailable(
                f"{self._who}: cannot open python-can bus interface={p.interface!r} "
                f"channel={p.channel!r}: {type(exc).__name__}: {exc}") from exc
        self._make_frames()
        try:
            self._setup = DriveSetup(
                self, self._send_raw, self._recv_setup, self._setup_cycle,
                self._setup_now_ns, f" on {p.interface} {p.channel!r}: is the drive powered, "
                f"on this bus, at node-id {p.node_id} and {p.bitrate} bit/s?")
            self._drain_setup()
            rated = self._setup.configure_objects()
            self._permille_per_amp = p.torque_constant * 1000.0 / rated
            self._tq_max = min(math.floor(self.device.current_limit *
                                          self._permille_per_amp), 32767)
            self._setup.configure_rest()
        except BaseException:
            self._shutdown_bus()
            raise

    def _make_bus(self, **kwargs: Any) -> Any:
        return self._can.Bus(**kwargs)

    def _make_frames(self) -> None:
        """The frames the loop sends, built once; ``write`` only rewrites their bytes."""
        Message = self._can.Message
        fd = self.params.fd
        self._rpdo_data = bytearray(_RPDO.size)
        self._rpdo_msg = Message(arbitration_id=self._rpdo_id, is_extended_id=False,
                                 data=self._rpdo_data, is_fd=fd, bitrate_switch=fd)
        self._sync_msg = Message(arbitration_id=co.SYNC_ID, is_extended_id=False,
                                 data=bytearray())
        self._mhb_msg = Message(arbitration_id=self._mhb_id, is_extended_id=False,
                                data=bytearray((co.HB_OPERATIONAL,)))
        self._mhb_ticks = (max(round(self.params.master_heartbeat_ms * self.rate_hz / 1000.0),
                               1) if self.params.master_heartbeat_ms else 0)
        self._mhb_in = 1
        self._mhb_next_ns = 0

    def _enable(self) -> None:
        if self.fault:
            raise DriverError(f"{self._who}: fault latched ({self.fault}); acknowledge it "
                              f"with clear_fault() before enabling again")
        if self.bus.state is self._BusState.ERROR:
            raise DriverError(f"{self._who}: the CAN controller is bus-off")
        self._drain_setup()
        self._powered = True
        self._cw = co.CW.DISABLE_VOLTAGE
        self._setup.start()
        self._setup.power_up()
        self._prime()

    def _prime(self) -> None:
        """Cycles until the drive answers OPERATION ENABLED and following the command
        (bit 12): that TPDO gives the position origin, so the first tick reads a real
        sample (x is zeroed where the handle rests, as everywhere)."""
        self._cw = co.CW.ENABLE_OPERATION
        self._origin = self._setup.prime()
        self._pos = 0
        self._silent = -1  # the first tick reads the primed sample: not a silent cycle
        self._last_tpdo_ns = self._now_ns()
        self._hb_ticks = 0
        self._hb_limit = (max(math.ceil(self.params.heartbeat_timeout * self.rate_hz), 1)
                          if self.params.heartbeat_ms else -1)
        self._silent_ns = self.params.silent_cycles * round(1e9 / self.rate_hz)
        self._error_frames = 0
        self._poll_in = self.params.bus_state_poll
        self._mhb_in = self._mhb_ticks

    def _safe(self) -> None:
        """Zero torque and *disable voltage*, by PDO (applied at the SYNC sent with it)
        and, if the drive was on, confirmed by SDO; the drive's watch on the master
        ended and its PDOs stopped (NMT pre-operational). Every step may fail alone."""
        if self.bus is None:
            return
        self._cw = co.CW.DISABLE_VOLTAGE
        _RPDO.pack_into(self._rpdo_data, 0, co.CW.DISABLE_VOLTAGE, 0)
        for msg, what in ((self._rpdo_msg, "RPDO"), (self._sync_msg, "SYNC")):
            try:
                self.bus.send(msg, 0.0)
            except Exception as exc:
                log.warning("%s: safe(): sending the zero-torque %s failed: %s",
                            self._who, what, exc)
        if self.fault and not self._fault_logged:
            self._fault_logged = True
            log.error("%s: fault: %s", self._who, self.fault)
        if self.last_warning is not None:
            code, register = self.last_warning
            log.warning("%s: %d EMCY warning(s) during the run, the last 0x%04X (%s), "
                        "error register 0x%02X", self._who, self.stats["emcy_warnings"],
                        code, co.emcy_text(code), register)
            self.last_warning = None
        if not self._powered:
            return
        self._powered = False
        self._setup.power_down()

    def _close(self) -> None:
        try:
            self._setup.nmt(co.NMT_PRE_OPERATIONAL)  # stop the PDOs
        except Exception as exc:
            log.warning("%s: close(): NMT pre-operational failed: %s", self._who, exc)
        self._shutdown_bus()

    def _shutdown_bus(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            finally:
                self.bus = None

    # -- the per-tick path -------------------------------------------------------------
    def _fail(self, reason: str) -> DriverFault:
        if self.fault is None:
            self.fault = reason
            self._fault_logged = False
        return DriverFault(f"{self._who}: {reason}")

    def read(self, t_ns: int) -> int:
        recv = self.bus.recv
        tpdo_id = self._tpdo_id
        got = False
        stats = self.stats
        n = 0
        while n < _MAX_FRAMES_PER_TICK:
            try:
                msg = recv(0.0)
            except (self._CanError, OSError) as exc:
                raise self._fail(f"bus: receiving failed ({type(exc).__name__}: {exc})") \
                    from exc
            if msg is None:
                break
            n += 1
            if msg.is_error_frame:
                self._on_error_frame(msg)
                continue
            can_id = msg.arbitration_id
            if msg.is_extended_id or msg.is_remote_frame:
                stats["foreign"] += 1
                continue
            data = msg.data
            if can_id == tpdo_id:
                if len(data) != 6:
                    stats["malformed"] += 1
                    continue
                sw, pos = _TPDO.unpack_from(data)
                if sw & 0x106F != 0x1027:
                    if sw & co.SW_FAULT:
                        raise self._fail(f"the drive reports FAULT (statusword 0x{sw:04X})")
                    if sw & 0x6F == 0x27:
                        raise self._fail(f"the drive ignores the target torque: statusword "
                                         f"0x{sw:04X} has bit 12 clear")
                    raise self._fail(f"the drive left OPERATION ENABLED: it reports "
                                     f"{co.state_of(sw)} (statusword 0x{sw:04X})")
                self._pos = ((pos - self._origin + 0x80000000) & 0xFFFFFFFF) - 0x80000000
                got = True
                stats["tpdo"] += 1
            elif can_id == self._emcy_id:
                if len(data) != 8:
                    stats["malformed"] += 1
                    continue
                code, register, _ = co.EMCY.unpack_from(data)
                if not code:  # 0x0000: error reset / no error
                    continue
                if code in self._emcy_warn or code & 0xFF00 in self._emcy_warn_class:
                    stats["emcy_warnings"] += 1
                    self.last_warning = (code, register)
                else:
                    raise self._fail(f"EMCY 0x{code:04X} ({co.emcy_text(code)}), error "
                                     f"register 0x{register:02X} (not listed in "
                                     f"driver.emcy_warnings)")
            elif can_id == self._hb_id:
                if len(data) != 1:
                    stats["malformed"] += 1
                    continue
                if data[0] != co.HB_OPERATIONAL:
                    state = co.NMT_STATE_NAMES.get(data[0], f"0x{data[0]:02X}")
                    raise self._fail(f"the drive's heartbeat reports NMT state {state}, "
                                     f"not OPERATIONAL")
                self._hb_ticks = 0
            else:
                stats["foreign"] += 1
        stats["frames"] += n
        if got:
            self._silent = 0
            self._last_tpdo_ns = self._now_ns()
        else:
            silent = self._silent + 1
            self._silent = silent
            if silent > 0:
                stats["missed_tpdo"] += 1
                if silent > stats["max_silent"]:
                    stats["max_silent"] = silent
                if silent >= self.params.silent_cycles:
                    quiet = self._now_ns() - self._last_tpdo_ns
                    if quiet >= self._silent_ns:  # counted and timed: not a loop stall
                        raise self._fail(f"the drive is silent: no TPDO 0x{tpdo_id:03X} "
                                         f"for {silent} cycles ({quiet / 1e6:.1f} ms)")
        hb = self._hb_ticks + 1
        self._hb_ticks = hb
        if hb == self._hb_limit:
            raise self._fail(f"no heartbeat 0x{self._hb_id:03X} for "
                             f"{self.params.heartbeat_timeout:g} s")
        poll = self._poll_in - 1
        self._poll_in = poll
        if poll == 0:
            self._poll_in = self.params.bus_state_poll
            if self.bus.state is self._BusState.ERROR:
                raise self._fail("bus-off (the CAN controller reports bus state ERROR)")
        return self._pos

    def _on_error_frame(self, msg: Any) -> None:
        can_id = msg.arbitration_id
        self.stats["error_frames"] += 1
        if can_id & CAN_ERR_BUSOFF:
            raise self._fail(f"bus-off (error frame: {error_class(can_id)})")
        self._error_frames += 1
        if self._error_frames > self.params.max_error_frames:
            raise self._fail(f"{self._error_frames} error frame(s) on the bus, more than "
                             f"driver.max_error_frames = {self.params.max_error_frames} "
                             f"(last: {error_class(can_id)})")

    def write(self, current: float) -> None:
        tq = round(current * self._permille_per_amp)
        tq_max = self._tq_max
        if tq > tq_max:
            tq = tq_max
        elif tq < -tq_max:
            tq = -tq_max
        _RPDO.pack_into(self._rpdo_data, 0, self._cw, tq)
        try:
            self.bus.send(self._rpdo_msg, 0.0)
            self.bus.send(self._sync_msg, 0.0)
            hb = self._mhb_in - 1
            if hb == 0:
                hb = self._mhb_ticks
                self.bus.send(self._mhb_msg, 0.0)
            self._mhb_in = hb
        except (self._CanError, OSError) as exc:
            raise self._fail(f"bus: sending the RPDO/SYNC/heartbeat failed ({type(exc).__name__}: "
                             f"{exc}); bus-off or no other node acknowledging?") from exc

    # -- set-up I/O (may block) --------------------------------------------------------
    def _recv_setup(self, timeout: float) -> Any:
        """The next frame within ``timeout`` s, or None."""
        return self.bus.recv(timeout=max(timeout, 0.0))

    def _drain_setup(self) -> None:
        while self.bus.recv(timeout=0.0) is not None:
            pass

    def _send_setup(self, msg: Any, what: str) -> None:
        try:
            self.bus.send(msg, self.params.sdo_timeout)
        except self._CanError as exc:
            raise DriverError(f"{self._who}: sending {what} failed: {exc}") from exc

    def _send_raw(self, can_id: int, data: bytes, what: str) -> None:
        self._send_setup(self._can.Message(arbitration_id=can_id, is_extended_id=False,
                                           data=data), what)

    def _setup_cycle(self) -> None:
        """One cycle during set-up: RPDO (present controlword, zero torque), SYNC, and
        the master's heartbeat when due (on the set-up clock)."""
        _RPDO.pack_into(self._rpdo_data, 0, self._cw, 0)
        self._send_setup(self._rpdo_msg, "RPDO")
        self._send_setup(self._sync_msg, "SYNC")
        ms = self.params.master_heartbeat_ms
        now = self._setup_now_ns()
        if ms and now >= self._mhb_next_ns:
            self._send_setup(self._mhb_msg, "master heartbeat")
            self._mhb_next_ns = now + ms * 1_000_000

    def _setup_now_ns(self) -> int:
        """The set-up clock, for the cycle run during waits."""
        return time.monotonic_ns()

    def _now_ns(self) -> int:
        """The clock the silence check times with (the simulator's runs on its SYNCs)."""
        return time.monotonic_ns()

    def _can_wait(self) -> bool:
        """Whether waiting can change anything (False for a peer stepped in-process)."""
        return True
