"""One daemon per control socket: a lock file beside it, held for the daemon's life. (The
device itself is locked by its driver's ``open``: hapticd.drivers.device_lock.)"""

from __future__ import annotations

import os
from pathlib import Path

from hapticd.drivers.device_lock import lock_file

__all__ = ["DeviceLock", "LockError"]


class LockError(RuntimeError):
    """The lock cannot be taken; the message says why and what to do."""


class DeviceLock:
    def __init__(self, path: Path, device: str, socket_path: Path):
        self.path = path
        self.device = device
        self.socket_path = socket_path
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise LockError(
                f"{self.path}: cannot create the daemon's lock file: {exc.strerror} "
                f"(run as the hapticd service, see the README, or choose a directory you "
                f"may write with --socket PATH)") from None
        other = lock_file(fd, str(os.getpid()))
        if other is not None:
            raise LockError(
                f"device {self.device!r} is already served by hapticd (pid "
                f"{other or '?'}, socket {self.socket_path}); stop it first (`hapticd "
                f"shutdown --socket {self.socket_path}`)")
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self._fd)
        self._fd = None
