"""A current amplifier on CAN: a CiA 402 drive in cyclic synchronous torque mode.

``driver: {kind: can, interface: socketcan, channel: can0, bitrate: 1000000, node_id: 1}``

Any python-can backend works (socketcan, pcan, kvaser, vector, virtual, udp_multicast…);
the driver speaks CANopen itself, by hand, so that **no thread but the caller's ever
runs** — canopen's ``Network`` would start a notifier thread, and in the real-time
process a second thread holding the GIL costs millisecond stalls.

Set-up (``open``/``enable``, outside the loop, may block on SDO answers):

1. NMT *enter pre-operational*; SDO: device type 0x1000 must be a CiA 402 device;
   controlword 0x6040 = *disable voltage*; modes of operation 0x6060 = 10 (cyclic
   synchronous torque); motor rated current 0x6075 (mA) and rated torque 0x6076
   (mN·m); max torque 0x6072 from ``device.current_limit``; communication cycle period
   0x1006; producer heartbeat 0x1017.
2. PDO mapping (disable, clear, map, count, enable — CiA 301): RPDO1 = controlword +
   target torque 0x6071 (4 bytes), taken at the next SYNC; TPDO1 = statusword +
   position actual 0x6064 (6 bytes), sent on every SYNC.
3. NMT *start*; at ``enable()`` the 402 state machine by SDO: fault reset if needed →
   *shutdown* → READY TO SWITCH ON → *switch on* → SWITCHED ON → *enable operation* →
   OPERATION ENABLED; then one priming cycle, whose TPDO fixes the position origin.

The per tick path sends and receives raw frames only, never waits:

* ``read(t_ns)`` drains the receive queue with ``bus.recv(timeout=0)``: the TPDO the
  drive sent after the previous tick's SYNC (statusword, position), EMCY, heartbeat and
  error frames. The position is therefore one cycle old, as on any CiA 402 drive run
  this way: the loop runs with one sample of delay compared with the ``sim`` driver.
* ``write(amps)`` sends the RPDO (controlword *enable operation*, target torque in ‰ of
  rated torque), then SYNC: the drive applies the torque and samples the position at
  that SYNC and answers with the TPDO that the next ``read`` picks up.

Faults, raised as :class:`~hapticd.drivers.base.DriverFault` from ``read``/``write`` and latched
in ``fault``: no TPDO for ``silent_cycles`` cycles, an EMCY, the statusword's fault bit
or any state but OPERATION ENABLED, heartbeat missing or not OPERATIONAL, bus-off (an
error frame with the bus-off class, ``bus.state`` ERROR, or a send that fails), more
than ``max_error_frames`` error frames. Frames of other nodes, remote frames, extended
identifiers and malformed frames are counted and ignored. ``safe()`` sends zero torque
with *disable voltage* by PDO and by SDO.

Bus load: SYNC + RPDO + TPDO is 265 bit times per cycle at worst with stuffing, so
1 Mbit/s carries 3.8 kHz at 100 % load and 1.9 kHz at the default 50 % limit;
``check_rate`` refuses faster loops with the load and the highest rate that fits.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
import time
from typing import Any

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import Driver, DriverError, DriverFault, DriverUnavailable, spec

__all__ = ["Can402Driver", "ERROR_CLASSES", "bus_kwargs"]

log = logging.getLogger("hapticd.drivers.can")

_TPDO = struct.Struct("<Hi")  # statusword, position actual value
_RPDO = struct.Struct("<Hh")  # controlword, target torque
_EMCY = co.EMCY
_CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bits, in an error frame's identifier

#: SocketCAN error classes (linux/can/error.h), for messages.
ERROR_CLASSES = {0x1: "TX timeout", 0x2: "lost arbitration", 0x4: "controller problem",
                 0x8: "protocol violation", 0x10: "transceiver status", 0x20: "no ACK",
                 0x40: "bus-off", 0x80: "bus error", 0x100: "controller restarted"}

# Frames read per tick at most: a flooded bus cannot keep ``read`` from returning.
_MAX_FRAMES_PER_TICK = 256


def _error_class(can_id: int) -> str:
    names = [name for bit, name in ERROR_CLASSES.items() if can_id & bit]
    return ", ".join(names) if names else f"class 0x{can_id:X}"


def _import_can() -> Any:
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


class Can402Driver(Driver):
    """A CiA 402 drive over CANopen in cyclic synchronous torque mode (see the module)."""

    kind = "can"

    @dataclasses.dataclass(frozen=True)
    class Params:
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
        rated_current: float = spec(1.0, unit="A", gt=0.0, le=1000.0,
                                    doc="motor rated current, 0x6075; the torque "
                                        "command is in ‰ of it")
        torque_constant: float = spec(0.04, unit="N·m/A", gt=0.0, le=100.0,
                                      doc="motor torque constant: 0x6076 = rated_current "
                                          "× this")
        heartbeat_ms: int = spec(100, unit="ms", ge=0, le=65535,
                                 doc="the drive's heartbeat period, 0x1017 (0: none)")
        heartbeat_timeout: float = spec(0.35, unit="s", gt=0.0, le=60.0,
                                        doc="no heartbeat for this long is a fault")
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

    # -- configuration -----------------------------------------------------------------
    @classmethod
    def bus_load(cls, params: Any) -> co.CycleLoad:
        """The bus traffic of one cycle with these params."""
        return co.cycle_load(params.bitrate, fd=params.fd,
                             data_bitrate=params.data_bitrate or params.bitrate,
                             heartbeat_ms=params.heartbeat_ms)

    @classmethod
    def check_rate(cls, params: Any, rate_hz: float) -> str | None:
        load = cls.bus_load(params)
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
        self._sdo_tx = co.sdo_tx_id(node)
        self._sdo_rx = co.sdo_rx_id(node)
        self._powered = False  # the drive was enabled since the last safe()
        self.stats = dict.fromkeys(
            ("frames", "tpdo", "foreign", "malformed", "error_frames", "missed_tpdo",
             "max_silent"), 0)

    def clear_fault(self) -> None:
        """Acknowledge a latched fault; the next ``enable()`` resets the drive's fault."""
        self.fault = None
        self._fault_logged = False

    # -- lifecycle hooks ---------------------------------------------------------------
    def _open(self) -> None:
        can = _import_can()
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
            self._configure()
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

    def _configure(self) -> None:
        """NMT pre-operational, SDO set-up, PDO mapping, NMT start (see the module)."""
        p = self.params
        self._drain_setup()
        self._nmt(co.NMT_PRE_OPERATIONAL)
        device_type = self._sdo_read(co.OD.DEVICE_TYPE, 0, "<I")
        if device_type & 0xFFFF != co.DEVICE_PROFILE_402:
            raise DriverError(
                f"{self._who}: not a CiA 402 drive: device type 0x1000 is "
                f"0x{device_type:08X} (its low 16 bits must be 402 = 0x0192)")
        self._sdo_write(co.OD.CONTROLWORD, 0, "<H", co.CW.DISABLE_VOLTAGE)
        self._sdo_write(co.OD.MODES_OF_OPERATION, 0, "<b", co.MODE_CST)
        rated_ma = round(p.rated_current * 1000.0)
        self._sdo_write(co.OD.RATED_CURRENT, 0, "<I", rated_ma)
        self._sdo_write(co.OD.RATED_TORQUE, 0, "<I",
                        round(p.rated_current * p.torque_constant * 1000.0))
        # Torque commands in ‰ of rated torque = ‰ of rated current (0x6076 is set from
        # 0x6075 above); the drive's own limit backs up device.current_limit.
        self._permille_per_amp = 1000.0 / (rated_ma / 1000.0)
        self._tq_max = min(math.floor(self.device.current_limit * self._permille_per_amp),
                           32767)
        self._sdo_write(co.OD.MAX_TORQUE, 0, "<H", min(self._tq_max, 65535))
        self._sdo_write(co.OD.CYCLE_PERIOD, 0, "<I", round(1e6 / self.rate_hz))
        self._sdo_write(co.OD.PRODUCER_HEARTBEAT, 0, "<H", p.heartbeat_ms)
        self._map_pdo(co.OD.RPDO1_COMM, co.OD.RPDO1_MAP, self._rpdo_id, 1,
                      [co.map_entry(co.OD.CONTROLWORD, 0, 16),
                       co.map_entry(co.OD.TARGET_TORQUE, 0, 16)])
        self._map_pdo(co.OD.TPDO1_COMM, co.OD.TPDO1_MAP, self._tpdo_id | co.PDO_NO_RTR, 1,
                      [co.map_entry(co.OD.STATUSWORD, 0, 16),
                       co.map_entry(co.OD.POSITION_ACTUAL, 0, 32)])
        mode = self._sdo_read(co.OD.MODES_DISPLAY, 0, "<b")
        if mode != co.MODE_CST:
            raise DriverError(
                f"{self._who}: the drive did not take cyclic synchronous torque mode: "
                f"modes of operation display 0x6061 is {mode}, expected {co.MODE_CST}")
        self._nmt(co.NMT_START)

    def _map_pdo(self, comm: int, mapping: int, cob_id: int, transmission: int,
                 entries: list[int]) -> None:
        """CiA 301 PDO mapping: invalidate, transmission type, clear, map, count, valid."""
        self._sdo_write(comm, 1, "<I", cob_id | co.PDO_INVALID)
        self._sdo_write(comm, 2, "<B", transmission)
        self._sdo_write(mapping, 0, "<B", 0)
        for sub, entry in enumerate(entries, 1):
            self._sdo_write(mapping, sub, "<I", entry)
        self._sdo_write(mapping, 0, "<B", len(entries))
        self._sdo_write(comm, 1, "<I", cob_id)

    def _enable(self) -> None:
        if self.fault:
            raise DriverError(f"{self._who}: fault latched ({self.fault}); acknowledge it "
                              f"with clear_fault() before enabling again")
        if self.bus.state is self._BusState.ERROR:
            raise DriverError(f"{self._who}: the CAN controller is bus-off")
        self._drain_setup()
        self._powered = True
        sw = self._sdo_read(co.OD.STATUSWORD, 0, "<H")
        state = co.state_of(sw)
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            code = self._sdo_read(co.OD.ERROR_CODE, 0, "<H")
            log.warning("%s: drive in FAULT (error code 0x%04X, %s); resetting it",
                        self._who, code, co.emcy_text(code))
            self._sdo_write(co.OD.CONTROLWORD, 0, "<H", co.CW.DISABLE_VOLTAGE)
            self._sdo_write(co.OD.CONTROLWORD, 0, "<H", co.CW.FAULT_RESET)
            self._await_state("SWITCH ON DISABLED", "fault reset")
        elif state not in ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON",
                           "OPERATION ENABLED"):
            self._sdo_write(co.OD.CONTROLWORD, 0, "<H", co.CW.DISABLE_VOLTAGE)
            self._await_state("SWITCH ON DISABLED", "disable voltage")
        for command, target, name in (
                (co.CW.SHUTDOWN, "READY TO SWITCH ON", "shutdown"),
                (co.CW.SWITCH_ON, "SWITCHED ON", "switch on"),
                (co.CW.ENABLE_OPERATION, "OPERATION ENABLED", "enable operation")):
            self._sdo_write(co.OD.CONTROLWORD, 0, "<H", command)
            self._await_state(target, name)
        self._prime()

    def _prime(self) -> None:
        """One cycle before the loop: its TPDO gives the position origin, so the first
        tick reads a real sample (x is zeroed where the handle rests, as everywhere)."""
        _RPDO.pack_into(self._rpdo_data, 0, co.CW.ENABLE_OPERATION, 0)
        self._send_setup(self._rpdo_msg, "priming RPDO")
        self._send_setup(self._sync_msg, "priming SYNC")
        deadline = time.monotonic() + self.params.sdo_timeout
        while True:
            msg = self._recv_setup(deadline - time.monotonic())
            if msg is None:
                raise DriverError(
                    f"{self._who}: no TPDO 0x{self._tpdo_id:03X} within "
                    f"{self.params.sdo_timeout:g} s of the priming SYNC: is the TPDO mapped "
                    f"and the drive NMT operational?")
            if msg.arbitration_id == self._tpdo_id and not msg.is_error_frame and \
                    not msg.is_remote_frame and not msg.is_extended_id and \
                    len(msg.data) == _TPDO.size:
                break
        sw, pos = _TPDO.unpack_from(msg.data)
        if sw & 0x6F != 0x27:
            raise DriverError(f"{self._who}: the priming TPDO reports {co.state_of(sw)} "
                              f"(statusword 0x{sw:04X}), not OPERATION ENABLED")
        self._origin = pos
        self._pos = 0
        self._silent = -1  # the first tick reads the primed sample: not a silent cycle
        self._hb_ticks = 0
        self._hb_limit = (max(math.ceil(self.params.heartbeat_timeout * self.rate_hz), 1)
                          if self.params.heartbeat_ms else -1)
        self._error_frames = 0
        self._poll_in = self.params.bus_state_poll
        self._cw = co.CW.ENABLE_OPERATION

    def _safe(self) -> None:
        """Zero torque and *disable voltage*, by PDO (applied at the SYNC sent with it)
        and, if the drive was on, confirmed by SDO. Every step may fail on its own."""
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
        if not self._powered:
            return
        self._powered = False
        try:
            self._sdo_write(co.OD.CONTROLWORD, 0, "<H", co.CW.DISABLE_VOLTAGE)
            sw = self._sdo_read(co.OD.STATUSWORD, 0, "<H")
            state = co.state_of(sw)
            if state in ("FAULT", "FAULT REACTION ACTIVE"):
                code = self._sdo_read(co.OD.ERROR_CODE, 0, "<H")
                log.error("%s: drive in %s, error code 0x%04X (%s)", self._who, state,
                          code, co.emcy_text(code))
            elif state != "SWITCH ON DISABLED":
                log.warning("%s: after disable voltage the drive reports %s "
                            "(statusword 0x%04X)", self._who, state, sw)
        except DriverError as exc:
            log.warning("%s: safe(): could not confirm the drive is disabled by SDO: %s",
                        self._who, exc)

    def _close(self) -> None:
        try:
            self._nmt(co.NMT_PRE_OPERATIONAL)  # stop the PDOs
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
                if sw & 0x6F != 0x27:
                    if sw & co.SW_FAULT:
                        raise self._fail(f"the drive reports FAULT (statusword 0x{sw:04X})")
                    raise self._fail(f"the drive left OPERATION ENABLED: it reports "
                                     f"{co.state_of(sw)} (statusword 0x{sw:04X})")
                self._pos = ((pos - self._origin + 0x80000000) & 0xFFFFFFFF) - 0x80000000
                got = True
                stats["tpdo"] += 1
            elif can_id == self._emcy_id:
                if len(data) != 8:
                    stats["malformed"] += 1
                    continue
                code, register, _ = _EMCY.unpack_from(data)
                if code:  # 0x0000: error reset / no error
                    raise self._fail(f"EMCY 0x{code:04X} ({co.emcy_text(code)}), error "
                                     f"register 0x{register:02X}")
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
        else:
            silent = self._silent + 1
            self._silent = silent
            if silent > 0:
                stats["missed_tpdo"] += 1
                if silent > stats["max_silent"]:
                    stats["max_silent"] = silent
                if silent >= self.params.silent_cycles:
                    raise self._fail(f"the drive is silent: no TPDO 0x{tpdo_id:03X} for "
                                     f"{silent} cycles")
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
        if can_id & _CAN_ERR_BUSOFF:
            raise self._fail(f"bus-off (error frame: {_error_class(can_id)})")
        self._error_frames += 1
        if self._error_frames > self.params.max_error_frames:
            raise self._fail(f"{self._error_frames} error frame(s) on the bus, more than "
                             f"driver.max_error_frames = {self.params.max_error_frames} "
                             f"(last: {_error_class(can_id)})")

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
        except (self._CanError, OSError) as exc:
            raise self._fail(f"bus: sending the RPDO/SYNC failed ({type(exc).__name__}: "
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

    def _nmt(self, command: int) -> None:
        self._send_raw(co.NMT, bytes((command, self.params.node_id)), "NMT")

    def _sdo(self, request: bytes, index: int, sub: int, what: str) -> tuple[str, Any]:
        self._send_raw(self._sdo_rx, request, f"SDO {what} 0x{index:04X}:{sub:02X}")
        timeout = self.params.sdo_timeout
        deadline = time.monotonic() + timeout
        while True:
            msg = self._recv_setup(deadline - time.monotonic())
            if msg is None:
                p = self.params
                raise DriverError(
                    f"{self._who}: no SDO answer to {what} 0x{index:04X}:{sub:02X} within "
                    f"{timeout:g} s on {p.interface} {p.channel!r}: is the drive powered, "
                    f"on this bus, at node-id {p.node_id} and {p.bitrate} bit/s?")
            if msg.arbitration_id != self._sdo_tx or msg.is_error_frame or \
                    msg.is_extended_id or msg.is_remote_frame:
                if msg.arbitration_id == self._emcy_id and not msg.is_error_frame and \
                        len(msg.data) == 8:
                    code, register, _ = _EMCY.unpack_from(msg.data)
                    if code:
                        log.warning("%s: EMCY during set-up: 0x%04X (%s), register 0x%02X",
                                    self._who, code, co.emcy_text(code), register)
                continue
            try:
                kind, i, s, value = co.parse_sdo_response(bytes(msg.data))
            except ValueError as exc:
                raise DriverError(f"{self._who}: bad SDO answer to {what} "
                                  f"0x{index:04X}:{sub:02X}: {exc}") from None
            if (i, s) != (index, sub):
                continue  # a late answer to an earlier request
            if kind == "abort":
                raise DriverError(f"{self._who}: SDO {what} 0x{index:04X}:{sub:02X} "
                                  f"refused: {co.SdoAbort(i, s, value).reason}")
            return kind, value

    def _sdo_write(self, index: int, sub: int, fmt: str, value: int) -> None:
        data = struct.pack(fmt, value)
        kind, _ = self._sdo(co.sdo_download(index, sub, data), index, sub,
                            f"write {value} to")
        if kind != "download":
            raise DriverError(f"{self._who}: SDO write 0x{index:04X}:{sub:02X} was answered "
                              f"with an {kind} response")

    def _sdo_read(self, index: int, sub: int, fmt: str) -> int:
        kind, data = self._sdo(co.sdo_upload(index, sub), index, sub, "read of")
        size = struct.calcsize(fmt)
        if kind != "upload" or len(data) != size:
            raise DriverError(f"{self._who}: SDO read of 0x{index:04X}:{sub:02X} gave "
                              f"{len(data) if kind == 'upload' else 0} bytes, expected {size}")
        return struct.unpack(fmt, data)[0]

    def _await_state(self, target: str, command: str) -> None:
        deadline = time.monotonic() + self.params.state_timeout
        while True:
            sw = self._sdo_read(co.OD.STATUSWORD, 0, "<H")
            state = co.state_of(sw)
            if state == target:
                return
            if time.monotonic() >= deadline or not self._can_wait():
                raise DriverError(
                    f"{self._who}: after '{command}' the drive did not reach {target} "
                    f"within {self.params.state_timeout:g} s: it reports {state} "
                    f"(statusword 0x{sw:04X})")
            time.sleep(0.002)

    def _can_wait(self) -> bool:
        """Whether waiting can change anything (False for a peer stepped in-process)."""
        return True
