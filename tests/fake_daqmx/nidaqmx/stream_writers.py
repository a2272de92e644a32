"""``nidaqmx.stream_writers.AnalogSingleChannelWriter`` (one-sample writes)."""

__all__ = ["AnalogSingleChannelWriter", "AUTO_START_UNSET"]


class UnsetAutoStartSentinel:
    pass


AUTO_START_UNSET = UnsetAutoStartSentinel()


class AnalogSingleChannelWriter:
    def __init__(self, task_out_stream, auto_start=AUTO_START_UNSET):
        self._out_stream = task_out_stream
        self._task = task_out_stream._task
        self._auto_start = auto_start

    def write_one_sample(self, data, timeout=10):
        # as nidaqmx: one-sample writes auto-start unless told otherwise
        auto_start = self._auto_start if self._auto_start is not AUTO_START_UNSET else True
        return self._task._write_analog_scalar(float(data), auto_start, timeout)
