"""What the control socket's two ends share: the protocol version, the error, and how a
message becomes a line. Kept apart from the server (:mod:`hapticd.daemon.protocol`) so
that the clients (``hapticd status`` & co.) import only this and start fast."""

from __future__ import annotations

import json
from typing import Any

__all__ = ["PROTOCOL", "ControlError", "encode_line"]

PROTOCOL = 1


class ControlError(Exception):
    """A request failed; ``code`` is machine-readable, the message is for people."""

    def __init__(self, code: str, message: str, rid: Any = None):
        self.code = code
        self.message = message
        self.rid = rid  # the request's id, when the error is about a request
        super().__init__(message)


def encode_line(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode() + b"\n"
