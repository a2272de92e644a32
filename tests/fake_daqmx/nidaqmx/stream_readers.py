"""``nidaqmx.stream_readers.CounterReader`` (one-sample reads)."""

__all__ = ["CounterReader"]


class CounterReader:
    def __init__(self, task_in_stream):
        self._in_stream = task_in_stream
        self._task = task_in_stream._task

    def read_one_sample_double(self, timeout=10):
        return self._task._read_counter_scalar(timeout)
