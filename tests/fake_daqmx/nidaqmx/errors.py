"""``nidaqmx.errors`` as nidaqmx 1.x defines them (message handling included)."""

import warnings

from nidaqmx.error_codes import DAQmxErrors

__all__ = ["DaqError", "DaqReadError", "DaqWriteError", "DaqWarning", "DaqNotFoundError",
           "DaqNotSupportedError", "DaqFunctionNotSupportedError"]


class Error(Exception):
    """Base error class for module."""


class DaqNotFoundError(Error):
    """Error raised when NI-DAQmx driver is not installed."""


class DaqNotSupportedError(Error):
    """Error raised when DAQmx is not supported on this platform."""


class DaqFunctionNotSupportedError(Error):
    """Error raised when a specific function isn't supported by the installed driver."""


class DaqError(Error):
    """Error raised by any DAQmx method."""

    def __init__(self, message, error_code, task_name=""):
        self._error_code = int(error_code)
        try:
            self._error_type = DAQmxErrors(self._error_code)
        except ValueError:
            self._error_type = DAQmxErrors.UNKNOWN
        if not message:
            message = ("Description could not be found for the status code.\n\n"
                       f"Status Code: {self._error_code}")
        if task_name:
            message = f"{message}\n\nTask Name: {task_name}"
        if str(self._error_code) not in message:
            message = f"{message}\n\nStatus Code: {self._error_code}"
        super().__init__(message)

    @property
    def error_code(self):
        return self._error_code

    @property
    def error_type(self):
        return self._error_type


class DaqReadError(DaqError):
    def __init__(self, message, error_code, samps_per_chan_read, task_name=""):
        super().__init__(message, error_code, task_name)
        self._samps_per_chan_read = samps_per_chan_read

    @property
    def samps_per_chan_read(self):
        return self._samps_per_chan_read


class DaqWriteError(DaqError):
    def __init__(self, message, error_code, samps_per_chan_written, task_name=""):
        super().__init__(message, error_code, task_name)
        self._samps_per_chan_written = samps_per_chan_written

    @property
    def samps_per_chan_written(self):
        return self._samps_per_chan_written


class DaqWarning(Warning):
    def __init__(self, message, error_code):
        super().__init__(f"\nWarning {error_code} occurred.\n\n{message}")
        self._error_code = int(error_code)

    @property
    def error_code(self):
        return self._error_code


warnings.filterwarnings("always", category=DaqWarning)
