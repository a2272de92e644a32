"""A Foxglove WebSocket client for the tests: the protocol as Foxglove speaks it
(subprotocol foxglove.sdk.v1 / foxglove.websocket.v1, JSON control messages, binary
message data), on the `websockets` package: connect, read the advertised channels,
subscribe, collect messages. https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md
"""

from __future__ import annotations

import json
import struct
import time
from contextlib import ExitStack

from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 10.0):
        self._stack = ExitStack()
        deadline = time.monotonic() + timeout
        while True:  # the server may not be up yet
            try:
                self.ws = self._stack.enter_context(
                    connect(url, subprotocols=SUBPROTOCOLS, open_timeout=2))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.subprotocol = self.ws.subprotocol
        self.server_info: dict = {}
        self.channels: dict[int, dict] = {}  # id -> advertised channel
        self.subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self.messages: list[tuple[str, int, bytes]] = []  # (topic, log time, payload)

    def wait_for_channels(self, topics: set[str], timeout: float = 10.0) -> dict[str, dict]:
        deadline = time.monotonic() + timeout
        while not topics <= {c["topic"] for c in self.channels.values()}:
            self._receive(max(deadline - time.monotonic(), 0.01))
            if time.monotonic() > deadline:
                raise TimeoutError(f"channels {topics} not advertised: {self.channels}")
        return {c["topic"]: c for c in self.channels.values()}

    def subscribe(self, topics: set[str]) -> None:
        subs = []
        for cid, ch in self.channels.items():
            if ch["topic"] in topics:
                sid = len(self.subscriptions) + 1
                self.subscriptions[sid] = cid
                subs.append({"id": sid, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def collect(self, seconds: float) -> None:
        """Receive for ``seconds`` (or until the server closes the connection)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                self._receive(max(end - time.monotonic(), 0.01))
            except TimeoutError:
                pass
            except Exception:  # the server closed: the run is over
                return

    def _receive(self, timeout: float) -> None:
        msg = self.ws.recv(timeout=timeout)
        if isinstance(msg, str):
            doc = json.loads(msg)
            if doc["op"] == "serverInfo":
                self.server_info = doc
            elif doc["op"] == "advertise":
                for ch in doc["channels"]:
                    self.channels[ch["id"]] = ch
            return
        if msg[0] == OP_MESSAGE_DATA:
            sid, t = struct.unpack_from("<IQ", msg, 1)
            topic = self.channels[self.subscriptions[sid]]["topic"]
            self.messages.append((topic, t, bytes(msg[13:])))

    def close(self) -> None:
        self._stack.close()
