"""The daemon's control socket: a Unix stream socket speaking versioned JSON lines.

One request per line, one response per request, in order::

    → {"v": 1, "id": 7, "cmd": "session.start", "args": {"pc": "on"}}
    ← {"v": 1, "id": 7, "ok": true, "result": {"session": "...", "log": "..."}}
    ← {"v": 1, "id": 8, "ok": false, "error": {"code": "faulted", "message": "..."}}

The server is single-threaded and never blocks: the daemon's control plane calls
:meth:`ControlServer.poll` from its own loop. Each client's credentials are read with
``SO_PEERCRED`` when it connects and checked against the allowed users and groups; the
socket file is created with mode 0660. A malformed, oversized, too deeply nested or unknown
request gets an error response (``bad_request``, ``too_large``, ``unknown_command``) and
the server carries on; what a command's ``args`` may hold is declared in
:mod:`hapticd.daemon.arguments`.

Memory is bounded per client and in all: a request line is at most :data:`MAX_REQUEST`
bytes and :data:`MAX_DEPTH` levels of JSON nesting (checked before parsing), a client whose
unread replies pass :data:`MAX_PENDING` bytes is disconnected, and at most
:data:`MAX_CLIENTS` are connected at once (one more is told so and closed; a client silent
for :data:`IDLE_TIMEOUT` s is dropped, so idle ones cannot hold every place). The listen
queue holds :data:`BACKLOG` connections; the client (:func:`hapticd.daemon.client.call`)
retries a full one for a few seconds.
"""

from __future__ import annotations

import grp
import json
import os
import pwd
import re
import selectors
import socket
import stat
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from hapticd.daemon.wire import PROTOCOL, ControlError, encode_line  # noqa: F401 (re-exported)

__all__ = ["PROTOCOL", "MAX_REQUEST", "MAX_DEPTH", "MAX_PENDING", "MAX_CLIENTS", "BACKLOG",
           "ControlError", "Peer", "ControlServer", "parse_request", "json_depth"]

MAX_REQUEST = 64 * 1024  # bytes in one request line
MAX_DEPTH = 8  # levels of JSON nesting in one request (a request needs 3)
MAX_PENDING = 1 << 20  # bytes of replies a client may leave unread before it is dropped
MAX_CLIENTS = 64  # connected at once
IDLE_TIMEOUT = 30.0  # s a client may stay connected without sending anything
BACKLOG = 128  # connections the kernel queues before accept()


@dataclass(frozen=True)
class Peer:
    pid: int
    uid: int
    gid: int

    @property
    def user(self) -> str:
        try:
            return pwd.getpwuid(self.uid).pw_name
        except KeyError:
            return str(self.uid)


def _peer(sock: socket.socket) -> Peer:
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return Peer(*struct.unpack("3i", raw))


def _groups_of(uid: int, gid: int) -> set[int]:
    try:
        return set(os.getgrouplist(pwd.getpwuid(uid).pw_name, gid))
    except KeyError:
        return {gid}


_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def json_depth(line: bytes) -> int:
    """The deepest nesting of ``[``/``{`` in JSON text, brackets inside strings left out
    (linear time, no recursion: checked before ``json.loads`` ever sees the line)."""
    depth = deepest = 0
    for ch in _STRING.sub(b"", line).translate(None, _NOT_BRACKETS):
        if ch in b"[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def parse_request(line: bytes) -> tuple[Any, str, dict]:
    """One request line -> (id, cmd, args), or ControlError naming what is wrong. The id
    is returned where it could be read, for the error reply (``ControlError.rid``)."""
    if json_depth(line) > MAX_DEPTH:
        raise ControlError("bad_request", f"JSON nested deeper than {MAX_DEPTH} levels; a "
                           f"request is {{\"v\", \"id\", \"cmd\", \"args\": {{...}}}}")
    try:
        req = json.loads(line)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise ControlError("bad_request", f"not JSON: {str(exc)[:200]}") from None
    if not isinstance(req, dict):
        raise ControlError("bad_request", "a request is a JSON object")
    rid = req.get("id")
    if not isinstance(rid, (int, str, type(None))) or isinstance(rid, bool) or \
            (isinstance(rid, int) and abs(rid) >= 1 << 63) or \
            (isinstance(rid, str) and len(rid) > 128):
        rid = None
    if req.get("v") != PROTOCOL:
        raise ControlError("unsupported_version", f"protocol version "
                           f"{str(req.get('v'))[:40]!r}; this daemon speaks {PROTOCOL}", rid)
    cmd, args = req.get("cmd"), req.get("args", {})
    if args is None:
        args = {}
    if not isinstance(cmd, str) or not isinstance(args, dict):
        raise ControlError("bad_request", "'cmd' must be a string and 'args' an object", rid)
    return rid, cmd, args


class _Client:
    def __init__(self, sock: socket.socket, peer: Peer):
        self.sock = sock
        self.peer = peer
        self.inbox = bytearray()
        self.outbox = bytearray()
        self.closing = False
        self.active = time.monotonic()  # when it last sent or was answered


class ControlServer:
    """Serve ``handler(cmd, args, peer) -> result dict`` on a Unix socket at ``path``.

    ``handler`` raises :class:`ControlError` to refuse a request. Root and the daemon's
    own user are always allowed; so are ``users`` and members of ``groups`` (names).
    """

    def __init__(self, path: str | Path, handler: Callable[[str, dict, Peer], dict],
                 users: tuple[str, ...] = (), groups: tuple[str, ...] = (),
                 socket_group: str | None = None):
        self.path = Path(path)
        self.handler = handler
        self.socket_group = socket_group
        self._uids = {0, os.geteuid()} | {_uid(u) for u in users}
        self._gids = {_gid(g) for g in groups}
        self._sel = selectors.DefaultSelector()
        self._listener: socket.socket | None = None
        self._clients: dict[int, _Client] = {}
        self._swept = time.monotonic()

    # -- life cycle ----------------------------------------------------------------
    def open(self) -> None:
        """Create the socket file (mode 0660), replacing a stale one nobody serves."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(os.lstat(self.path).st_mode):
                raise ControlError("bad_path", f"{self.path} exists and is not a socket")
            self.path.unlink()  # stale: the caller holds the device lock
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o117)
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        if self.socket_group:
            os.chown(self.path, -1, _gid(self.socket_group))
        sock.listen(BACKLOG)
        sock.setblocking(False)
        self._listener = sock
        self._sel.register(sock, selectors.EVENT_READ, None)

    def close(self) -> None:
        for client in list(self._clients.values()):
            self._drop(client)
        if self._listener is not None:
            self._sel.unregister(self._listener)
            self._listener.close()
            self._listener = None
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
        self._sel.close()

    def fileno(self) -> int:
        return self._sel.fileno()

    # -- serving -------------------------------------------------------------------
    def allowed(self, peer: Peer) -> bool:
        return peer.uid in self._uids or bool(self._gids & _groups_of(peer.uid, peer.gid))

    def poll(self, timeout: float = 0.0) -> None:
        """Accept, read, answer and write whatever is ready within ``timeout`` s; drop
        the clients idle for :data:`IDLE_TIMEOUT` s (they would hold a place)."""
        now = time.monotonic()
        if now - self._swept > 1.0:
            self._swept = now
            for client in [c for c in self._clients.values()
                           if now - c.active > IDLE_TIMEOUT]:
                self._drop(client)
        for key, events in self._sel.select(timeout):
            if key.data is None:
                self._accept()
                continue
            client: _Client = key.data
            if events & selectors.EVENT_READ:
                self._read(client)
            if events & selectors.EVENT_WRITE and client.sock.fileno() >= 0:
                self._write(client)

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        peer = _peer(sock)
        client = _Client(sock, peer)
        self._clients[sock.fileno()] = client
        self._sel.register(sock, selectors.EVENT_READ, client)
        if len(self._clients) > MAX_CLIENTS:
            self._reply(client, None, error=("busy", f"{MAX_CLIENTS} clients are connected "
                                             f"already; try again"))
            client.closing = True
        elif not self.allowed(peer):
            self._reply(client, None, error=("forbidden",
                        f"user {peer.user} (uid {peer.uid}) may not control this daemon; "
                        f"allowed: root, the daemon's user and the users/groups in "
                        f"daemon.allowed_users/allowed_groups"))
            client.closing = True

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        if client.closing:
            return
        client.active = time.monotonic()
        client.inbox += data
        while True:
            end = client.inbox.find(b"\n")
            if end < 0:
                if len(client.inbox) > MAX_REQUEST:
                    client.inbox.clear()
                    self._reply(client, None, error=(
                        "too_large", f"request longer than {MAX_REQUEST} bytes"))
                    client.closing = True
                return
            line = bytes(client.inbox[:end])
            del client.inbox[:end + 1]
            if len(line) > MAX_REQUEST:
                self._reply(client, None, error=(
                    "too_large", f"request longer than {MAX_REQUEST} bytes"))
            elif line.strip():
                self._handle(client, line)
            if client.sock.fileno() < 0 or client.closing:
                return  # dropped (too many replies unread) or refused

    def _handle(self, client: _Client, line: bytes) -> None:
        try:
            rid, cmd, args = parse_request(line)
        except ControlError as exc:
            self._reply(client, exc.rid, error=(exc.code, exc.message))
            return
        try:
            result = self.handler(cmd, args, client.peer)
        except ControlError as exc:
            self._reply(client, rid, error=(exc.code, exc.message))
        except Exception as exc:  # a bug in a handler must not take the daemon down
            self._reply(client, rid, error=("internal", f"{type(exc).__name__}: "
                                                        f"{str(exc)[:500]}"))
        else:
            self._reply(client, rid, result=result)

    def _reply(self, client: _Client, rid: Any, result: dict | None = None,
               error: tuple[str, str] | None = None) -> None:
        msg: dict[str, Any] = {"v": PROTOCOL, "id": rid, "ok": error is None}
        if error is None:
            msg["result"] = result if result is not None else {}
        else:
            msg["error"] = {"code": error[0], "message": error[1]}
        try:
            data = encode_line(msg)
        except (TypeError, ValueError) as exc:  # a result that is not plain data: a bug
            data = encode_line({"v": PROTOCOL, "id": rid, "ok": False, "error": {
                "code": "internal", "message": f"reply not JSON: {str(exc)[:200]}"}})
        client.outbox += data
        if len(client.outbox) > MAX_PENDING:  # it sends but does not read: cut it off
            client.outbox.clear()
            self._drop(client)
            return
        self._write(client)

    def _write(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outbox)
            del client.outbox[:sent]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(client)
            return
        if client.outbox:
            self._sel.modify(client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, client)
        else:
            if client.closing:
                self._drop(client)
                return
            self._sel.modify(client.sock, selectors.EVENT_READ, client)

    def _drop(self, client: _Client) -> None:
        fd = client.sock.fileno()
        if fd < 0:
            return
        self._clients.pop(fd, None)
        try:
            self._sel.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()


def _uid(user: str) -> int:
    try:
        return pwd.getpwnam(user).pw_uid
    except KeyError:
        raise ControlError("bad_config", f"no such user {user!r}") from None


def _gid(group: str) -> int:
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise ControlError("bad_config", f"no such group {group!r}") from None
