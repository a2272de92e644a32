"""The keys of the person at the device: a second e-stop path in the terminal that
follows a session (``hapticd session watch``, and any command that waits for a session
to end, such as ``session start --wait``).

    SPACE, e, E, Enter   e-stop: the device goes to the safe state at the next tick
                         (zero current, amplifier disabled; no ramp), the fault latched
    s                    stop: the wall ramps out (protocol.ramp_out), then the session ends
    q                    stop watching; the session goes on

A terminal is put in cbreak mode (each key arrives at once, without Enter, and Ctrl-C
still interrupts) and restored on the way out; a pipe works too, a byte at a time, which
is how the tests press keys. Ctrl-C while watching is an e-stop as well: it is the key a
startled person reaches for. The key help (:func:`key_help`) is shown on a terminal only;
with no terminal on stdin (a script, ``</dev/null``) it says how to stop the session
from outside instead.

Use it as a context manager and poll it from a waiting loop::

    with SessionKeys(sys.stdin) as keys:
        while session_runs():
            action = keys.poll(0.1)   # "estop", "stop", "quit" or None
"""

from __future__ import annotations

import os
import select
import sys
from typing import IO, Any

__all__ = ["SessionKeys", "ESTOP_KEYS", "STOP_KEYS", "QUIT_KEYS", "KEY_HELP",
           "NO_KEYS_HELP", "key_help"]

ESTOP_KEYS = frozenset(" eE\n\r")
STOP_KEYS = frozenset("s")
QUIT_KEYS = frozenset("q")
KEY_HELP = "keys: SPACE/e/Enter e-stop, s stop (ramp out), q stop watching, Ctrl-C e-stop"
#: What a waiting command says when its stdin is no terminal (a script, ``</dev/null``):
#: nobody can press a key there, so how to stop the session from outside instead.
NO_KEYS_HELP = ("stdin is no terminal to press keys in: `hapticd session stop` stops it "
                "(ramp out); `hapticd estop`, or Ctrl-C here, e-stops it")


def key_help(stream: IO[Any] | None = None) -> str:
    """:data:`KEY_HELP` when ``stream`` (default: stdin) is a terminal, where a person can
    press them; else :data:`NO_KEYS_HELP`."""
    stream = sys.stdin if stream is None else stream
    try:
        return KEY_HELP if os.isatty(stream.fileno()) else NO_KEYS_HELP
    except (AttributeError, OSError, ValueError):  # closed, or no file behind it
        return NO_KEYS_HELP


class SessionKeys:
    """Non-blocking reading of single keys from ``stream`` (a tty or a pipe)."""

    def __init__(self, stream: IO[Any] | None = None):
        self.stream = sys.stdin if stream is None else stream
        self._fd: int | None = None
        self._saved: Any = None
        self.closed = False  # the stream ended: no more keys will come

    def __enter__(self) -> "SessionKeys":
        try:
            self._fd = self.stream.fileno()
        except (AttributeError, OSError, ValueError):  # no file behind it: no keys
            self._fd = None
            self.closed = True
            return self
        if os.isatty(self._fd):
            import termios
            import tty
            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._saved is not None:
            import termios
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def poll(self, timeout: float) -> str | None:
        """Wait up to ``timeout`` s for a key: ``"estop"``, ``"stop"``, ``"quit"`` or None."""
        if self.closed or self._fd is None:
            if timeout > 0:
                select.select([], [], [], timeout)
            return None
        ready, _, _ = select.select([self._fd], [], [], timeout)
        if not ready:
            return None
        data = os.read(self._fd, 1)
        if not data:  # end of the input (a pipe closed): watch on without keys
            self.closed = True
            return None
        key = data.decode("latin-1")
        if key in ESTOP_KEYS:
            return "estop"
        if key in STOP_KEYS:
            return "stop"
        if key in QUIT_KEYS:
            return "quit"
        return None
