"""One process at a time on a device: an advisory lock per piece of hardware.

:meth:`hapticd.drivers.base.Driver.open` takes the lock of the hardware the driver names
(:meth:`~hapticd.drivers.base.Driver.resource`: a HIL board, a DAQ device, a CAN node)
before it touches it, and ``close`` lets it go. So two daemons, or a daemon and a
``hapticd run --realtime``, configured for one board can never drive it at once, whatever
their control sockets: the second one's ``open`` fails, naming the process that has the
device, and it never enables the amplifier.

The lock is ``flock`` on a file in ``/run/lock`` (the system's lock directory; the temp
directory where that is not writable; ``$HAPTICD_LOCK_DIR`` overrides both). The kernel
drops it when its process ends, crash or SIGKILL included, so a lock is never stale; the
file is left in place (deleting it would let two processes lock two different files).
"""

from __future__ import annotations

import fcntl
import os
import re
import sys
import tempfile
from pathlib import Path

__all__ = ["ResourceLock", "ResourceBusy", "lock_dir", "lock_file"]


class ResourceBusy(Exception):
    """Another process holds the device; the message names it."""


def lock_dir() -> Path:
    """Where the device locks live (see the module's doc)."""
    chosen = os.environ.get("HAPTICD_LOCK_DIR")
    if chosen:
        return Path(chosen)
    run = Path("/run/lock")
    return run if os.access(run, os.W_OK | os.X_OK) else Path(tempfile.gettempdir())


class ResourceLock:
    """The lock of one device, named by ``resource`` (e.g. ``quanser-q8_usb-0``)."""

    __slots__ = ("resource", "path", "_fd")  # no __dict__: not part of a driver's state

    def __init__(self, resource: str):
        self.resource = resource
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", resource)
        self.path = lock_dir() / f"hapticd-device-{name}.lock"
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock, or raise :class:`ResourceBusy` (held) or OSError (no lock file)."""
        fd = self._open()
        holder = lock_file(fd, f"pid {os.getpid()}: {' '.join(sys.argv)[:200]}")
        if holder is not None:
            raise ResourceBusy(
                f"device {self.resource} is in use by another process ({holder or 'pid ?'}; "
                f"lock {self.path}): stop that one first; nothing was enabled")
        self._fd = fd

    def _open(self) -> int:
        try:  # an existing file first: a world-writable sticky directory may refuse
            return os.open(self.path, os.O_RDWR | os.O_CLOEXEC)  # O_CREAT on others' files
        except FileNotFoundError:
            pass
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            os.fchmod(fd, 0o666)  # other users' processes must be able to lock it too
        except OSError:
            pass
        return fd

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the file drops the lock


def lock_file(fd: int, holder: str) -> str | None:
    """Lock the open file ``fd`` (``flock``, exclusive, not waiting) and write ``holder``
    into it: None. If another process has it, close ``fd`` and return what that one wrote."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        other = os.pread(fd, 300, 0).decode(errors="replace").strip()
        os.close(fd)
        return other
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{holder}\n".encode(), 0)
    return None
