"""The client side of the control socket: one request, one answer (:func:`call`), as
every ``hapticd`` client command sends it. The wire format is
:mod:`hapticd.daemon.protocol`'s."""

from __future__ import annotations

import errno
import json
import socket
import time
from pathlib import Path

from hapticd.daemon.wire import PROTOCOL, ControlError, encode_line

__all__ = ["call"]


def _connect(path: str | Path, timeout: float, retry: float) -> socket.socket:
    """A socket connected to ``path``; a full listen queue (EAGAIN) or a refusal (a
    daemon restarting: at most half a second) is retried for ``retry`` s, with a growing
    pause."""
    start = time.monotonic()
    pause = 0.005
    while True:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        sock.settimeout(timeout)
        try:
            sock.connect(str(path))
            return sock
        except FileNotFoundError:
            sock.close()
            raise ControlError("not_running", f"no hapticd daemon is listening at {path} "
                               f"(start one with `hapticd serve`)") from None
        except PermissionError:
            sock.close()
            raise ControlError("forbidden", f"{path}: permission denied (ask for the "
                               f"daemon's group, see the README)") from None
        except (BlockingIOError, ConnectionRefusedError, socket.timeout) as exc:
            sock.close()
            window = min(retry, 0.5) if isinstance(exc, ConnectionRefusedError) else retry
            if time.monotonic() + pause > start + window:
                if isinstance(exc, ConnectionRefusedError):
                    raise ControlError("not_running", f"no hapticd daemon is listening at "
                                       f"{path} (start one with `hapticd serve`)") from None
                raise ControlError("unreachable", f"the daemon at {path} is not accepting "
                                   f"connections: its queue stayed full for {retry:g} s "
                                   f"(too many clients at once); try again") from None
            time.sleep(pause)
            pause = min(pause * 2, 0.1)
        except OSError as exc:  # e.g. a path longer than AF_UNIX allows
            sock.close()
            raise ControlError("bad_socket", f"{str(path)[:200]}: cannot connect: "
                               f"{exc.strerror or exc}") from None


def call(path: str | Path, cmd: str, args: dict | None = None,
         timeout: float = 10.0, connect_retry: float = 3.0) -> dict:
    """Send one request to the daemon at ``path`` and return its result.

    Raises :class:`ControlError` with the daemon's code and message, or ``not_running``,
    ``forbidden``, ``unreachable`` (its listen queue stayed full for ``connect_retry`` s)
    and ``timeout`` when the daemon can't be reached.
    """
    sock = _connect(path, timeout, connect_retry)
    try:
        sock.sendall(encode_line({"v": PROTOCOL, "id": 1, "cmd": cmd, "args": args or {}}))
        buf = bytearray()
        while b"\n" not in buf:
            try:
                chunk = sock.recv(65536)
            except socket.timeout:
                raise ControlError("timeout", f"no answer from {path} in {timeout:g} s") \
                    from None
            except OSError as exc:
                if exc.errno == errno.ECONNRESET:
                    chunk = b""
                else:
                    raise
            if not chunk:
                raise ControlError("disconnected", f"{path} closed the connection")
            buf += chunk
    finally:
        sock.close()
    try:
        reply = json.loads(buf[:buf.index(b"\n")])
    except ValueError:
        raise ControlError("disconnected", f"{path} answered with something that is not "
                           f"JSON") from None
    if not isinstance(reply, dict):
        raise ControlError("disconnected", f"{path} answered with something that is not "
                           f"a reply")
    if not reply.get("ok"):
        err = reply.get("error") or {}
        raise ControlError(err.get("code", "error"), err.get("message", "request failed"))
    return reply.get("result", {})
