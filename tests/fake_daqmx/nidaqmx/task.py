"""``nidaqmx.Task`` over simulated devices: the channel types, timing and streams hapticd
uses, with NI-DAQmx's rules and error codes (see :mod:`nidaqmx._sim`)."""

from __future__ import annotations

import itertools
from typing import Any

from nidaqmx import _sim
from nidaqmx.constants import AcquisitionType, EncoderType, LengthUnits
from nidaqmx.errors import DaqError

__all__ = ["Task"]

_numbers = itertools.count()


class _AOChannels:
    def __init__(self, task):
        self._task = task

    def add_ao_voltage_chan(self, physical_channel, name_to_assign_to_channel="",
                            min_val=-10.0, max_val=10.0, units=None, custom_scale_name=""):
        dev, index = _sim.physical(physical_channel, "ao")
        if min_val < -10.0 or max_val > 10.0 or min_val >= max_val:
            raise DaqError("Minimum and maximum values for the channel are not within "
                           "the ranges supported by the device.", -200077)
        self._task._add("ao", dev, index, (min_val, max_val))
        return physical_channel


class _CIChannels:
    def __init__(self, task):
        self._task = task

    def add_ci_lin_encoder_chan(self, counter, name_to_assign_to_channel="",
                                decoding_type=EncoderType.X_4, zidx_enable=False,
                                zidx_val=0, zidx_phase=None, units=LengthUnits.METERS,
                                dist_per_pulse=0.001, initial_pos=0.0,
                                custom_scale_name=""):
        if not isinstance(decoding_type, EncoderType) or not isinstance(units, LengthUnits):
            raise TypeError("decoding_type and units are nidaqmx.constants enums")
        dev, index = _sim.physical(counter, "ctr")
        if any(kind == "ci" for kind, *_ in self._task._channels):
            raise DaqError("Only one counter input channel per task.", -200147)
        self._task._add("ci", dev, index, (decoding_type, units, dist_per_pulse))
        dev.counts[index] = float(initial_pos)
        return counter


class _Timing:
    def __init__(self, task):
        self._task = task

    def cfg_samp_clk_timing(self, rate, source="", active_edge=None,
                            sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
        if not isinstance(sample_mode, AcquisitionType):
            raise TypeError("sample_mode is a nidaqmx.constants.AcquisitionType")
        if self._task._running:
            raise DaqError("Property cannot be set while the task is running.", -200994)
        self._task._timing = (float(rate), source, sample_mode)


class _Stream:
    def __init__(self, task):
        self._task = task


class Task:
    """A fake ``nidaqmx.Task`` (see the module)."""

    def __init__(self, new_task_name="", *, grpc_options=None):
        _sim.runtime()
        self._name = new_task_name or f"_unnamedTask<{next(_numbers)}>"
        self._channels: list[tuple[str, Any, int, Any]] = []
        self._timing: tuple[float, str, AcquisitionType] | None = None
        self._running = False
        self._closed = False
        self.ao_channels = _AOChannels(self)
        self.ci_channels = _CIChannels(self)
        self.timing = _Timing(self)
        self.in_stream = _Stream(self)
        self.out_stream = _Stream(self)
        self.pending: tuple[int, float] | None = None  # (clock edge, volts), HWTSP AO
        self.consumed = 0  # the last clock edge a HWTSP read returned

    @property
    def name(self):
        return self._name

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _add(self, kind, dev, index, options):
        if self._channels and self._channels[0][1] is not dev and kind == "ci":
            raise DaqError("Device not in task.", -200482)
        self._channels.append((kind, dev, index, options))

    def _only(self, kind):
        for k, dev, index, options in self._channels:
            if k == kind:
                return dev, index, options
        raise DaqError("Task contains no such channel.", -200478)

    @property
    def _hwtsp(self):
        return self._timing is not None and \
            self._timing[2] is AcquisitionType.HW_TIMED_SINGLE_POINT

    # state ------------------------------------------------------------------------------
    def start(self):
        if self._closed:
            raise DaqError("Task specified is invalid or does not exist.", -200088)
        if self._running:
            return
        kind, dev, index, _ = self._channels[0]
        if self._hwtsp:
            rate, source, _ = self._timing
            if not dev.hwtsp:
                raise DaqError(f"Hardware-timed single-point sample mode is not supported "
                               f"by this device ({dev.product}).", -209857)
            if rate > dev.max_rate:
                raise DaqError("Sample clock rate is greater than the maximum for the "
                               "timing source.", -200332)
            if kind == "ci" and not source:
                raise DaqError("External sample clock source must be specified for this "
                               "application.", -200303)
            if kind == "ao":
                self.rate, self.t0, self.ao_index = rate, dev.time, index
                dev.clock = self
            elif source != f"/{dev.name}/ao/SampleClock":
                raise DaqError(f"Source terminal {source!r} is not routable here.", -89125)
        self._running = True
        dev.tasks.append(self)

    def edge_time(self, edge: int) -> float:
        return self.t0 + edge / self.rate

    def stop(self):
        if not self._running:
            return
        self._running = False
        dev = self._channels[0][1]
        if dev.clock is self:
            dev.set_time(dev.time)
            dev.clock = None
        dev.tasks.remove(self)

    def close(self):
        if self._closed:
            return
        self.stop()
        self._closed = True

    # I/O -------------------------------------------------------------------------------
    def _read_counter_scalar(self, timeout):
        dev, index, _ = self._only("ci")
        if not self._running:
            code = -200833 if self._hwtsp else -200832
            raise DaqError("Read cannot be performed when the task is not running and "
                           "auto start is false.", code, self._name)
        if not self._hwtsp:
            dev.set_time(dev.time)
            return dev.sample(index)
        clock = dev.clock
        if clock is None:
            raise DaqError("Some or all of the samples requested have not yet been "
                           "acquired: the sample clock is not running.", -200284, self._name)
        now_edge = dev.edge_index(dev.time)
        wanted = self.consumed + 1
        if now_edge > wanted:  # the edge this read was for has passed, and the next too
            self.consumed = now_edge
            raise DaqError("DAQmx Read did not complete before the arrival of the next "
                           "sample clock which indicates that your program is not keeping "
                           "up with the hardware clock.", -209800, self._name)
        due = clock.edge_time(wanted)
        if due - dev.time > timeout:
            raise DaqError("Wait Until Done did not indicate that the task was done within "
                           "the specified timeout.", -200560, self._name)
        dev.set_time(due)  # "blocks" until the board's sample clock
        self.consumed = wanted
        return dev.sample(index)

    def _write_analog_scalar(self, value, auto_start, timeout):
        dev, index, (lo, hi) = self._only("ao")
        if not self._running:
            if not auto_start:
                raise DaqError("Write cannot be performed when the task is not running and "
                               "auto start is false.", -200846, self._name)
            self.start()
        if not lo <= value <= hi:
            raise DaqError(f"Attempted writing analog data that is too large or too small."
                           f"\n\nValue: {value}", -200561, self._name)
        dev.set_time(dev.time)
        if dev.locked():
            raise DaqError("Write failed, because watchdog timer expired.", -200678,
                           self._name)
        if self._hwtsp:
            self.pending = (dev.edge_index(dev.time) + 1, value)  # the next clock edge
        else:
            dev.output(index, value)
        return 1
