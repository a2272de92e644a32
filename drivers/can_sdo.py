"""A CiA 301 SDO client on one python-can bus, in the caller's thread (set-up only).

Expedited and segmented transfers both ways, as CiA 301 (§7.2.4.3) defines them:

* **upload** (read): the server may answer expedited with or without a size indication
  (without one, the object's own size, known to the caller, is taken from the 4 data
  bytes), or segmented, announcing the size or not — of any length, 4 bytes or less
  included;
* **download** (write): expedited for 1-4 bytes, segmented above;
* an **abort** from the server ends the transfer whatever index it names (a server
  may abort with 0:0 or the index of the segment in progress); a response to another
  index is a late answer to an earlier, timed-out request and is skipped;
* a **timeout** sends the server an abort (0x05040000, "SDO protocol timed out"), so
  that it does not keep a segmented transfer open, then raises.

Frames that are not SDO answers are handed to ``on_other`` (EMCYs, TPDOs during the
enable sequence…). ``tick`` is called while waiting, so the master's SYNC keeps running.
"""

from __future__ import annotations

import struct
import time
from typing import Any, Callable

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import DriverError

__all__ = ["SdoClient", "SdoAborted", "ABSENT", "READ_ONLY"]

_HEAD = struct.Struct("<BHB")  # command, index, subindex
TIMED_OUT = 0x05040000
#: Abort codes meaning "this object is not there".
ABSENT = frozenset({0x06020000, 0x06090011})
#: Abort codes meaning "this object cannot be written".
READ_ONLY = frozenset({0x06010002, 0x06010000})


class SdoAborted(DriverError):
    """The drive aborted an SDO transfer; ``code`` is the CiA 301 abort code."""

    def __init__(self, message: str, index: int, sub: int, code: int):
        super().__init__(message)
        self.index, self.sub, self.code = index, sub, code


class SdoClient:
    """SDO client of the drive at ``node`` (see the module). ``recv(timeout)`` returns the
    next frame or None; ``send(can_id, data, what)`` sends one frame."""

    def __init__(self, node: int, send: Callable[[int, bytes, str], None],
                 recv: Callable[[float], Any], timeout: float, who: str,
                 where: str = "", on_other: Callable[[Any], None] | None = None,
                 tick: Callable[[], None] | None = None):
        self.rx, self.tx = co.sdo_rx_id(node), co.sdo_tx_id(node)
        self._send, self._recv = send, recv
        self.timeout, self.who, self.where = timeout, who, where
        self.on_other = on_other or (lambda msg: None)
        self.tick = tick or (lambda: None)

    # -- the two services ------------------------------------------------------------
    def upload(self, index: int, sub: int, size: int = 0) -> bytes:
        """Read an object. ``size``: its length in bytes if known (0: any), used when
        an expedited answer does not say how many of its 4 bytes are data."""
        what = f"read of 0x{index:04X}:{sub:02X}"
        command, data = self._request(_HEAD.pack(0x40, index, sub) + bytes(4), index, sub,
                                      what, 2)
        if command & 0x02:  # expedited
            if command & 0x01:
                return bytes(data[4:8 - ((command >> 2) & 0x3)])
            return bytes(data[4:4 + size]) if 0 < size <= 4 else bytes(data[4:8])
        total = struct.unpack_from("<I", data, 4)[0] if command & 0x01 else None
        out = bytearray()
        toggle = 0
        while True:
            command, seg = self._request(bytes((0x60 | toggle,)) + bytes(7), index, sub,
                                         what, 0, segment=True)
            if command & 0x10 != toggle:
                self._abort(index, sub, 0x05030000)
                raise DriverError(f"{self.who}: SDO {what}: toggle bit not alternated")
            out += seg[1:8 - ((command >> 1) & 0x7)]
            if command & 0x01:
                break
            toggle ^= 0x10
        if total is not None and len(out) != total:
            raise DriverError(f"{self.who}: SDO {what}: the drive announced {total} bytes "
                              f"and sent {len(out)}")
        return bytes(out)

    def download(self, index: int, sub: int, data: bytes, shown: str = "") -> None:
        """Write an object (``shown``: the value as the message should name it)."""
        what = f"write {shown or data.hex()} to 0x{index:04X}:{sub:02X}"
        n = len(data)
        if 1 <= n <= 4:
            request = _HEAD.pack(0x23 | ((4 - n) << 2), index, sub) + data.ljust(4, b"\0")
            self._request(request, index, sub, what, 3)
            return
        self._request(_HEAD.pack(0x21, index, sub) + struct.pack("<I", n), index, sub,
                      what, 3)
        toggle = 0
        for start in range(0, max(n, 1), 7):
            chunk = data[start:start + 7]
            last = start + 7 >= n
            command = toggle | ((7 - len(chunk)) << 1) | (1 if last else 0)
            answer, _ = self._request(bytes((command,)) + chunk.ljust(7, b"\0"), index,
                                      sub, what, 1, segment=True)
            if answer & 0x10 != toggle:
                self._abort(index, sub, 0x05030000)
                raise DriverError(f"{self.who}: SDO {what}: toggle bit not alternated")
            toggle ^= 0x10

    # -- one request, one answer -------------------------------------------------------
    def _request(self, request: bytes, index: int, sub: int, what: str, scs: int,
                 segment: bool = False) -> tuple[int, bytes]:
        self._send(self.rx, request, f"SDO {what}")
        deadline = time.monotonic() + self.timeout
        while True:
            self.tick()
            msg = self._recv(min(deadline - time.monotonic(), 0.001))
            if msg is None:
                if time.monotonic() < deadline:
                    continue
                self._abort(index, sub, TIMED_OUT)
                raise DriverError(
                    f"{self.who}: no SDO answer to {what} within {self.timeout:g} s"
                    f"{self.where}")
            if msg.arbitration_id != self.tx or msg.is_error_frame or \
                    msg.is_extended_id or msg.is_remote_frame:
                self.on_other(msg)
                continue
            data = bytes(msg.data)
            if len(data) != 8:
                raise DriverError(f"{self.who}: bad SDO answer to {what}: {len(data)} "
                                  f"bytes, CiA 301 says 8")
            command = data[0]
            if command >> 5 == 4:  # abort: it ends this transfer, whatever index it names
                _, i, s = _HEAD.unpack(data[:4])
                code = struct.unpack_from("<I", data, 4)[0]
                where = "" if (i, s) == (index, sub) else \
                    f" (the abort names 0x{i:04X}:{s:02X})"
                raise SdoAborted(f"{self.who}: SDO {what} refused: "
                                 f"{co.SdoAbort(index, sub, code).reason}{where}",
                                 index, sub, code)
            if not segment and _HEAD.unpack(data[:4])[1:] != (index, sub):
                continue  # a late answer to an earlier request
            if command >> 5 != scs:
                self._abort(index, sub, 0x05040001)
                raise DriverError(f"{self.who}: bad SDO answer to {what}: server command "
                                  f"0x{command:02X}")
            return command, data

    def _abort(self, index: int, sub: int, code: int) -> None:
        try:
            self._send(self.rx, struct.pack("<BHBI", 0x80, index, sub, code), "SDO abort")
        except DriverError:
            pass  # the bus is what failed; the caller's error says so
