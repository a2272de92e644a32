"""A fake of NI's ``nidaqmx`` package (the parts hapticd's driver uses), over simulated
devices (:mod:`nidaqmx._sim`). Names, signatures, enum values, error classes and error
codes are nidaqmx 1.x's (checked against nidaqmx 1.7.0 and NI-DAQmx's documented
behaviour); the hardware is hapticd's sim plant. Test hooks live in ``nidaqmx._sim``."""

from nidaqmx.errors import DaqError, DaqReadError, DaqWarning, DaqWriteError
from nidaqmx.task import Task

__version__ = "1.7.0+fake"

__all__ = ["DaqError", "DaqReadError", "DaqWarning", "DaqWriteError", "Task"]
