"""Child processes: a Python function run in a fresh interpreter, talking over a pipe.

``Child("hapticd.realtime.logger:logger_main", job)`` runs ``hapticd.realtime.child`` in a
new interpreter with one end of a socket pair, sends it ``job`` (pickled), and the child calls
``logger_main(job, conn)``. A fresh interpreter inherits no threads, locks or state of
the parent, and does not re-import the parent's ``__main__`` (which multiprocessing's
"spawn" does). The pipe doubles as the sentinel: it reads end-of-file once the child
has exited, however it died, and :attr:`Child.exitcode` then says how.

A child gets SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``; the parent is
the thread that started it, so start children from a thread that lives as long as
they should), and the real-time and logger processes take SIGTERM as "stop cleanly".
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

__all__ = ["Child", "describe_exit"]

# `python -m` would put the working directory first on sys.path, so a `hapticd/` folder
# there (a clone's root, after `pip install .`) would shadow the installed package: the
# child drops that entry ('' under -c) and imports hapticd from PYTHONPATH, set below.
_BOOT = ("import runpy, sys\n"
         "if sys.path[:1] == ['']: del sys.path[0]\n"
         "runpy.run_module('hapticd.realtime.child', run_name='__main__')")


def describe_exit(code: int | None) -> str:
    """How a process ended, from its exit code (negative: the signal that killed it)."""
    import signal
    if code is None:
        return "did not exit"
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}" if code else "exited without a report"


class Child:
    """``target`` ("module:function") called as ``function(arg, conn)`` in a new process."""

    def __init__(self, target: str, arg: Any, name: str = ""):
        self.target = target
        self.name = name or target
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        # the child imports hapticd from where this process did (a source tree too)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        # no BLAS/OpenMP worker threads: numpy would start one per CPU on import
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = "1"
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _BOOT, target, str(theirs.fileno()),
                 str(os.getpid()), self.name],
                pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, env=env)
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())
        self.conn.send(arg)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def exitcode(self) -> int | None:
        return self.proc.poll()

    def join(self, timeout: float | None = None) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()

    def close(self) -> None:
        self.conn.close()


def _main(argv: list[str]) -> None:
    target, fd, parent = argv[0], int(argv[1]), int(argv[2])
    import ctypes
    import importlib
    import signal
    ctypes.CDLL(None).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before that took effect
        raise SystemExit(f"hapticd.realtime.child: parent {parent} is gone; not starting {target}")
    module, _, function = target.partition(":")
    func = getattr(importlib.import_module(module), function)
    conn = Connection(fd)
    func(conn.recv(), conn)


if __name__ == "__main__":
    _main(sys.argv[1:])
