"""The driver interface, its errors, and the plug-in table.

Lifecycle (as in ros2_control's hardware components)::

    CLOSED --open()--> OPEN --enable()--> ENABLED
       ^                 ^  <--safe()----   |
       +----close()------+------------------+

* **OPEN**: communication is up and ``read`` works; the output is held at zero current
  with the amplifier disabled. ``write`` is refused.
* **ENABLED**: the amplifier is on and ``write`` sets the current command.
* ``safe()`` puts zero current on the device and disables the amplifier, from any state.
  It never raises and may be called any number of times; ``close()`` calls it first.

``read`` and ``write`` are the per-tick path: they are not guarded by state checks and
must not allocate, log, wait for other threads or do I/O beyond the device itself. They
report a device fault by raising :class:`DriverFault`; the loop then calls ``safe()``.

A driver's configuration is the ``driver:`` section of the YAML config. The class names
its keys in ``Params``, a dataclass whose fields are declared with :func:`spec` (from
:mod:`hapticd.control.params`, re-exported here for driver authors), and
``hapticd.config`` validates the section against it before anything is opened.
"""

from __future__ import annotations

import dataclasses
import importlib
import warnings
from abc import ABC, abstractmethod
from typing import Any, ClassVar

from hapticd.control.params import Device, spec
from hapticd.drivers.device_lock import ResourceBusy, ResourceLock

__all__ = [
    "Device",
    "Driver",
    "DriverError",
    "DriverFault",
    "DriverUnavailable",
    "spec",
    "load_driver",
    "available_drivers",
    "ENTRY_POINT_GROUP",
]

ENTRY_POINT_GROUP = "hapticd.drivers"

# Built-in drivers: name -> (module, class). Imported only when asked for, so a missing
# vendor SDK breaks only its own driver. Others come from the entry-point group.
BUILTIN_DRIVERS: dict[str, tuple[str, str]] = {
    "sim": ("hapticd.drivers.sim", "SimDriver"),
    "quanser": ("hapticd.drivers.quanser", "QuanserDriver"),
    "can": ("hapticd.drivers.can402", "Can402Driver"),
    "can_sim": ("hapticd.drivers.can_sim", "CanSimDriver"),
    "nidaqmx": ("hapticd.drivers.daqmx", "NidaqmxDriver"),
    "serial": ("hapticd.drivers.serial", "SerialDriver"),
}


class DriverError(Exception):
    """A driver could not do what was asked. The message names the driver and the cause."""

    reason = "driver"  # the Fault's reason when one ends a tick (hapticd.control.fault)


class DriverUnavailable(DriverError):
    """The driver's library or device is missing (e.g. a vendor SDK is not installed)."""


class DriverFault(DriverError):
    """The device reported a fault during ``read`` or ``write``; the loop goes safe."""


class Driver(ABC):
    """Base class of every driver. Subclasses implement ``read`` and ``write`` and may
    override the ``_open``, ``_enable``, ``_safe`` and ``_close`` hooks (no-ops here)."""

    #: Name in the config's ``driver.kind``; set by each subclass.
    kind: ClassVar[str] = ""
    #: True when ``read`` itself waits for the device's clock (a board-paced DAQ): the
    #: loop's clock must then not wait as well, and a tick's lateness is measured from
    #: the device's sample to ``read``'s return (hapticd.realtime.clock.BoardClock).
    #: May be set per instance.
    paces_loop: bool = False
    #: For a driver that paces the loop: True when a late ``read`` returns the next
    #: sample to come, the ones it was late for lost (no backlog, as NI's hardware-timed
    #: single point), rather than the oldest buffered one (a Quanser task's buffer).
    #: The loop's clock then counts the lost samples as missed periods.
    drops_late_samples: bool = False
    #: For a driver that paces the loop: True when each ``read`` sets ``backlog``, how
    #: many of the device's samples were already waiting behind the one it returned
    #: (a serial board's STATEs in the port's buffer). The loop's clock then measures a
    #: tick's lateness in the device's own time, ``backlog`` periods, not on the host's
    #: clock, which a board's slower clock would drift from.
    knows_backlog: bool = False
    backlog: int = 0

    @dataclasses.dataclass(frozen=True)
    class Params:
        """Keys of the ``driver:`` config section besides ``kind``. None by default."""

    def __init__(self, device: Device, params: Any = None, rate_hz: float = 1000.0):
        self.device = device
        self.params = params if params is not None else self.Params()
        self.rate_hz = float(rate_hz)
        self.state = "closed"
        self._lock: ResourceLock | None = None  # the device's, from open() to close()
        self._is_shutdown = False  # set last, as python-can does

    def resource(self) -> str | None:
        """The hardware this driver drives, named so that every process configured for
        it names it alike (e.g. ``quanser-q8_usb-0``): ``open`` locks it, so one process
        at a time drives it (:mod:`hapticd.drivers.device_lock`). None (the default): a
        simulated device no other process can reach."""
        return None

    @classmethod
    def check_rate(cls, params: Any, rate_hz: float) -> str | None:
        """Return why ``rate_hz`` cannot work with these params, or None if it can."""
        return None

    # -- lifecycle -------------------------------------------------------------------
    def open(self) -> None:
        """Bring up communication; afterwards ``read`` works and the output is safe."""
        if self.state != "closed":
            raise DriverError(f"{self.kind} driver: open() called while {self.state}")
        self._lock_device()
        try:
            self._open()
        except BaseException:
            self._unlock_device()
            raise
        self.state = "open"

    def _lock_device(self) -> None:
        resource = self.resource()
        if resource is None:
            return
        lock = ResourceLock(resource)
        try:
            lock.acquire()
        except ResourceBusy as exc:
            raise DriverError(f"{self.kind} driver: {exc}") from None
        except OSError as exc:
            raise DriverError(f"{self.kind} driver: {lock.path}: cannot lock device "
                              f"{resource}: {exc.strerror} (set HAPTICD_LOCK_DIR to a "
                              f"directory every user of the device may write)") from None
        self._lock = lock

    def _unlock_device(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def enable(self) -> None:
        """Turn the amplifier on; afterwards ``write`` sets the current."""
        if self.state != "open":
            raise DriverError(f"{self.kind} driver: enable() called while {self.state}")
        self._enable()
        self.state = "enabled"

    def safe(self) -> None:
        """Zero current, amplifier disabled. Never raises; safe to repeat."""
        if self.state == "closed":
            return
        try:
            self._safe()
        except Exception as exc:  # the safe state must not throw on its way down
            warnings.warn(f"{self.kind} driver: safe() failed: {exc!r}", RuntimeWarning)
        self.state = "open"

    def close(self) -> None:
        """Go safe, then release the device. Safe to repeat."""
        if self._is_shutdown:
            return
        self._is_shutdown = True
        self.safe()
        if self.state != "closed":
            try:
                self._close()
            finally:
                self.state = "closed"
                self._unlock_device()

    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "state", "closed") != "closed" and not self._is_shutdown:
            warnings.warn(f"{type(self).__name__} was not properly closed", ResourceWarning)
            self.close()

    # -- the per-tick path -----------------------------------------------------------
    @abstractmethod
    def read(self, t_ns: int) -> int:
        """Encoder counts at loop time ``t_ns`` (ns since the run started)."""

    @abstractmethod
    def write(self, current: float) -> None:
        """Set the current command (A), held until the next ``write``."""

    # -- hooks -----------------------------------------------------------------------
    def _open(self) -> None:
        pass

    def _enable(self) -> None:
        pass

    def _safe(self) -> None:
        pass

    def _close(self) -> None:
        pass


_PLUGINS: dict[str, tuple[str, str]] | None = None  # the entry points, read once


def available_drivers() -> dict[str, tuple[str, str]]:
    """Every driver name known here: built-ins, then the ``hapticd.drivers`` entry points
    (read once per process: the scan of the installed packages takes milliseconds, and
    a config is validated for each value of a sweep's axis)."""
    global _PLUGINS
    if _PLUGINS is None:
        from importlib.metadata import entry_points  # stdlib, but slow to import: only here

        _PLUGINS = {}
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            module, _, attr = ep.value.partition(":")
            _PLUGINS.setdefault(ep.name, (module, attr))
    return {**_PLUGINS, **BUILTIN_DRIVERS}


def load_driver(kind: str) -> type[Driver]:
    """The driver class registered as ``kind``, imported now."""
    table = BUILTIN_DRIVERS if kind in BUILTIN_DRIVERS else available_drivers()
    if kind not in table:
        raise DriverError(
            f"unknown driver {kind!r}; available: {', '.join(sorted(table))} "
            f"(others register in the {ENTRY_POINT_GROUP!r} entry-point group)")
    module_name, class_name = table[kind]
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise DriverUnavailable(
            f"cannot import module {module_name} for driver {kind!r}: {exc}") from exc
    try:
        cls = getattr(module, class_name)
    except AttributeError:
        raise DriverUnavailable(
            f"module {module_name} has no class {class_name} for driver {kind!r}") from None
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise DriverError(f"{module_name}.{class_name} (driver {kind!r}) is not a Driver")
    return cls
