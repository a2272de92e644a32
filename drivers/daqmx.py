"""An NI-DAQmx board: encoder on a counter, current command on an analog output.

``driver: {kind: nidaqmx, device: Dev1, counter: ctr0, analog_output: ao0, amp_gain: 0.5}``

Through NI's Python API, the ``nidaqmx`` package (``pip install nidaqmx``),
over the NI-DAQmx driver, which NI ships for Linux too (``python -m nidaqmx
installdriver``, or NI's Linux repositories), so a Linux lab with a PCIe/PXIe X-series
board runs hapticd's real-time loop on real hardware. Imported only at ``open()``.

* **Encoder**: a linear-encoder counter-input channel (``add_ci_lin_encoder_chan``),
  X4 decoding, in ticks: the 4X counts that ``device.counts_per_m`` is given in.
* **Current**: an analog-output voltage channel, volts = amperes / ``amp_gain``, clipped
  to ± ``voltage_limit``; ``encoder_sign``/``output_sign`` flip directions.
* **Pacing** (``pacing: board``): both tasks hardware-timed single point
  (``AcquisitionType.HW_TIMED_SINGLE_POINT``) at the loop rate, the analog output on the
  board's own sample clock and the counter sampled on it (``/Dev1/ao/SampleClock``): each
  ``read`` waits in DAQmx for the next sample clock and returns the count latched on it,
  so the board's clock paces the loop (``paces_loop``); the ``write`` goes out at the
  following clock. nidaqmx-python (1.x) does not wrap ``DAQmxWaitForNextSampleClock``,
  so the HWTSP read is the wait, and its "late" report is DAQmx's lateness error on a
  read that missed its clock (-209800, -209801, -209802): counted in ``late_samples``,
  flagged in ``late``; ``max_late`` in a row is a fault. ``pacing: host``: on-demand reads
  and writes, the loop's clock paces (USB X-series and C Series devices have no HWTSP).
* **Watchdog** (``watchdog`` s, 0: none): a ``WatchdogTask`` on the device with the
  analog output's expiration state 0 V, started at ``enable()`` and reset every ``read``;
  a device without analog-output expiration states is refused unless ``watchdog: 0``.
* Errors are ``DaqError`` (with NI's code); in ``read``/``write`` they become
  :class:`~hapticd.drivers.base.DriverFault`; a missing package or runtime is
  :class:`~hapticd.drivers.base.DriverUnavailable`, a wrong channel a ``DriverError``
  naming the key, with nothing energised.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

from hapticd.drivers.analog import amplifier_scale
from hapticd.drivers.base import Driver, DriverError, DriverFault, DriverUnavailable, spec
from hapticd.extras import install_hint

__all__ = ["NidaqmxDriver", "INSTALL_HINT", "LATE_CODES"]

log = logging.getLogger("hapticd.drivers.nidaqmx")

INSTALL_HINT = (
    "NI's Python API for NI-DAQmx is not installed in this Python environment: "
    f"{install_hint('nidaqmx')}, then "
    "the NI-DAQmx driver itself, on Linux from NI's repositories or with: "
    "python -m nidaqmx installdriver")

#: DAQmx errors of a hardware-timed single-point loop that fell behind its sample clock.
LATE_CODES = frozenset({-209800, -209801, -209802})  # read / write / wait missed a clock
_INVALID_NAMES = frozenset({-200220, -200170, -201237, -200430})  # device/channel unknown


def daqmx_api() -> Any:
    """The ``nidaqmx`` module and the parts of it used here, or DriverUnavailable."""
    try:
        import nidaqmx
        from nidaqmx import constants, errors, stream_readers, stream_writers
        from nidaqmx.system import watchdog
    except ImportError as exc:
        raise DriverUnavailable(f"nidaqmx driver: {INSTALL_HINT} (import error: {exc})") \
            from exc
    return nidaqmx, constants, errors, stream_readers, stream_writers, watchdog


class NidaqmxDriver(Driver):
    """An NI-DAQmx board driving a current amplifier (see the module)."""

    kind = "nidaqmx"

    @dataclasses.dataclass(frozen=True)
    class Params:
        device: str = spec("Dev1", doc="NI-DAQmx device name, as NI MAX / nidaqmx lists it")
        counter: str = spec("ctr0", doc="counter input of the handle's encoder")
        analog_output: str = spec("ao0", doc="analog output to the amplifier")
        amp_gain: float = spec(1.0, unit="A/V", gt=0.0, le=1000.0,
                               doc="amplifier transconductance: motor amperes per volt")
        voltage_limit: float = spec(10.0, unit="V", gt=0.0, le=100.0,
                                    doc="largest |voltage| ever written")
        encoder_sign: int = spec(1, choices=(1, -1),
                                 doc="-1 if the encoder counts down towards the wall")
        output_sign: int = spec(1, choices=(1, -1),
                                doc="-1 if a positive voltage pushes away from the wall")
        pacing: str = spec("board", choices=("board", "host"),
                           doc="board: hardware-timed single point on the board's sample "
                               "clock; host: on-demand I/O, the loop's clock paces")
        watchdog: float = spec(0.01, unit="s", ge=0.0, le=60.0,
                               doc="device watchdog: output to 0 V if not reset (0: none)")
        max_late: int = spec(3, ge=1, le=1_000_000, doc="sample clocks missed in a row before a fault")
        timeout: float = spec(1.0, unit="s", gt=0.0, le=60.0,
                              doc="wait for a sample or a write at most this long")

    @classmethod
    def check_rate(cls, params: Any, rate_hz: float) -> str | None:
        if params.watchdog and params.watchdog < 2.0 / rate_hz:
            return (f"the device watchdog (driver.watchdog = {params.watchdog:g} s) must "
                    f"last at least two loop periods ({2.0 / rate_hz:g} s at {rate_hz:g} Hz)")
        return None

    def __init__(self, device: Any, params: Any = None, rate_hz: float = 1000.0):
        super().__init__(device, params, rate_hz)
        p = self.params
        self._who = f"nidaqmx driver, device {p.device!r}"
        self._ci: Any = None
        self._ao: Any = None
        self._wd: Any = None
        self._running = False
        self.paces_loop = p.pacing == "board"
        self.drops_late_samples = self.paces_loop  # HWTSP keeps no backlog
        #: samples whose clock the loop missed (DAQmx's lateness errors), and whether the
        #: last ``read`` was one
        self.late_samples = 0
        self.late = False
        self._late_run = 0

    def resource(self) -> str:
        """The DAQ device, by its NI-DAQmx name."""
        return f"nidaqmx-{self.params.device}"

    # -- lifecycle hooks ---------------------------------------------------------------
    def _open(self) -> None:
        nidaqmx, c, errors, readers, writers, watchdog = daqmx_api()
        p = self.params
        self._DaqError = errors.DaqError
        self._v_per_amp, self._vmax = amplifier_scale(self._who, self.device, p)
        self._enc_sign = p.encoder_sign
        try:
            self._ao = nidaqmx.Task()
            self._ci = nidaqmx.Task()
        except errors.DaqNotFoundError as exc:
            self._release()
            raise DriverUnavailable(f"{self._who}: the NI-DAQmx driver is not installed "
                                    f"({exc}); {INSTALL_HINT}") from exc
        try:
            self._channel("analog_output", p.analog_output, lambda name: (
                self._ao.ao_channels.add_ao_voltage_chan(
                    name, min_val=-p.voltage_limit, max_val=p.voltage_limit)))
            self._channel("counter", p.counter, lambda name: (
                self._ci.ci_channels.add_ci_lin_encoder_chan(
                    name, decoding_type=c.EncoderType.X_4, units=c.LengthUnits.TICKS,
                    initial_pos=0.0)))
            self._reader = readers.CounterReader(self._ci.in_stream)
            self._writer = writers.AnalogSingleChannelWriter(self._ao.out_stream,
                                                            auto_start=False)
            self._ao.start()  # on demand: 0 V goes out now, whatever was there before,
            self._ao_zero()
            self._ao.stop()  # and the output holds it
            if p.pacing == "board":
                hwtsp = c.AcquisitionType.HW_TIMED_SINGLE_POINT
                self._ao.timing.cfg_samp_clk_timing(self.rate_hz, sample_mode=hwtsp)
                self._ci.timing.cfg_samp_clk_timing(
                    self.rate_hz, source=f"/{p.device}/ao/SampleClock", sample_mode=hwtsp)
            if p.watchdog:
                self._watchdog(watchdog, c)
        except self._DaqError as exc:
            self._release()
            raise DriverError(f"{self._who}: set-up failed: {_message(exc)}") from exc
        except BaseException:
            self._release()
            raise

    def _channel(self, key: str, channel: str, add: Any) -> None:
        name = f"{self.params.device}/{channel}"
        try:
            add(name)
        except self._DaqError as exc:
            why = "no such device or channel" if exc.error_code in _INVALID_NAMES else \
                "refused"
            raise DriverError(f"{self._who}: driver.{key} = {channel!r} ({name}): {why}: "
                              f"{_message(exc)}") from exc

    def _watchdog(self, watchdog: Any, c: Any) -> None:
        p = self.params
        try:
            self._wd = watchdog.WatchdogTask(p.device, timeout=p.watchdog)
            self._wd.cfg_watchdog_ao_expir_states([watchdog.AOExpirationState(
                physical_channel=f"{p.device}/{p.analog_output}", expiration_state=0.0,
                output_type=c.WatchdogAOExpirState.VOLTAGE)])
        except self._DaqError as exc:
            raise DriverError(
                f"{self._who}: cannot arm a watchdog that puts 0 V on "
                f"{p.device}/{p.analog_output} ({_message(exc)}); if the device has none, "
                f"set driver.watchdog: 0 (the amplifier then keeps its last command if "
                f"hapticd stalls)") from exc

    def _ao_zero(self) -> None:
        self._writer.write_one_sample(0.0, self.params.timeout)

    def _enable(self) -> None:
        try:
            if self._wd is not None:
                self._wd.start()
            self._ci.start()  # board pacing: armed on the analog output's sample clock
            self._ao.start()  # board pacing: the sample clock runs from here
            self._ao_zero()
        except self._DaqError as exc:
            self._running = True  # whatever started is stopped by safe()
            raise DriverError(f"{self._who}: cannot start: {_message(exc)}") from exc
        self._running = True
        self._late_run = 0

    def _safe(self) -> None:
        """0 V on the amplifier command, the tasks and the watchdog stopped; each step on
        its own. With board pacing 0 V goes out at the next sample clock, so the tasks
        stop only after it."""
        if self._ao is None:
            return
        try:
            if self._wd is not None and self._wd.expired:
                self._wd.clear_expiration()  # the device put 0 V; allow writes again
        except self._DaqError as exc:
            log.warning("%s: safe(): clearing the watchdog expiry failed: %s", self._who,
                        _message(exc))
        try:
            self._ao_zero()
            if self._running and self.params.pacing == "board":
                self._await_clock()
        except self._DaqError as exc:
            log.warning("%s: safe(): writing 0 V failed: %s", self._who, _message(exc))
        for task, what in ((self._ao, "analog output"), (self._ci, "counter"),
                           (self._wd, "watchdog")):
            if task is None or not self._running:
                continue
            try:
                task.stop()
            except self._DaqError as exc:
                log.warning("%s: safe(): stopping the %s task failed: %s", self._who, what,
                            _message(exc))
        self._running = False

    def _await_clock(self) -> None:
        """HWTSP: a value written goes out at the next sample clock; wait for it (a read
        returns there) before the task may stop. A missed clock: the one after."""
        for _ in range(2):
            try:
                self._reader.read_one_sample_double(self.params.timeout)
                return
            except self._DaqError as exc:
                if exc.error_code not in LATE_CODES:
                    break
        time.sleep(2.0 / self.rate_hz)  # no clock to wait on: give it two periods

    def _close(self) -> None:
        self._release()

    def _release(self) -> None:
        for name in ("_ao", "_ci", "_wd"):
            task = getattr(self, name)
            setattr(self, name, None)
            if task is None:
                continue
            try:
                task.close()
            except Exception as exc:
                log.warning("%s: closing a task failed: %s", self._who, exc)

    # -- the per-tick path -------------------------------------------------------------
    def read(self, t_ns: int) -> int:
        try:
            ticks = self._reader.read_one_sample_double(self.params.timeout)
            self.late = False
            self._late_run = 0
        except self._DaqError as exc:
            if exc.error_code not in LATE_CODES:
                raise DriverFault(f"{self._who}: encoder read failed: {_message(exc)}") \
                    from exc
            ticks = self._late_read(exc)
        if self._wd is not None:
            try:
                self._wd.reset_timer()
            except self._DaqError as exc:
                raise DriverFault(f"{self._who}: the watchdog could not be reset (expired? "
                                  f"the device put 0 V on the output): {_message(exc)}") \
                    from exc
        return int(ticks) * self._enc_sign

    def _late_read(self, exc: Any) -> float:
        """The read missed its sample clock: counted; the next sample is read instead."""
        self.late = True
        self.late_samples += 1
        self._late_run += 1
        if self._late_run >= self.params.max_late:
            raise DriverFault(f"{self._who}: {self._late_run} sample clocks missed in a row "
                              f"(driver.max_late = {self.params.max_late}): "
                              f"{_message(exc)}") from exc
        try:
            return self._reader.read_one_sample_double(self.params.timeout)
        except self._DaqError as again:
            raise DriverFault(f"{self._who}: encoder read failed after a missed sample "
                              f"clock: {_message(again)}") from again

    def write(self, current: float) -> None:
        v = current * self._v_per_amp
        vmax = self._vmax
        if v > vmax:
            v = vmax
        elif v < -vmax:
            v = -vmax
        try:
            self._writer.write_one_sample(v, self.params.timeout)
        except self._DaqError as exc:
            if exc.error_code in LATE_CODES:
                self.late = True
                self.late_samples += 1
                return  # the value goes out at the next clock
            raise DriverFault(f"{self._who}: analog write failed: {_message(exc)}") from exc


def _message(exc: Any) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else type(exc).__name__
    return f"{first} (DAQmx error {getattr(exc, 'error_code', '?')})"
