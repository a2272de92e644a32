"""The live view: a Foxglove WebSocket server in the logger process, fed what it logs.

Never in the real-time process: the logger (:mod:`hapticd.realtime.logger`) starts it
after pinning itself to the CPUs the loop does not use, so the server's threads (the
foxglove-sdk's, in Rust) inherit that affinity. The loop only ever sees the ring; a
slow or greedy client costs the logger, at worst, and the foxglove-sdk drops the oldest
data for a client whose queue is full (``message_backlog_size``) rather than block.

Channels, the same as in the log so one Foxglove layout serves both:

* ``/hapticd/state``: ``hapticd.State`` (protobuf, :mod:`hapticd.logs.state`), one message
  per sample at ``live.rate`` (x, v_e, v_m, f_e, f_c, E, current, flags, a bool per flag);
  encoded only while a client subscribes;
* ``/hapticd/scene``: ``hapticd.Scene`` (protobuf, :mod:`hapticd.logs.scene_topic`), each
  scene object's force, for a run with a ``scene:`` (as the log has it, at ``live.rate``);
* ``/hapticd/events``: ``foxglove.Log`` (JSON): start, warnings, gaps, faults, stop, for
  the Log panel. A client that subscribes late gets the events so far, to itself only.

:class:`LiveLog` is a :class:`~hapticd.logs.writer.LogWriter` that also publishes, so the
logger's code is the same with and without a live view. The foxglove-sdk is imported
only when a live view is asked for; without it, or when the port is taken, the run goes
on without one and says why (a warning event in the log, a line on stderr).
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

import numpy as np

from hapticd.extras import install_hint
from hapticd.logs.format import EVENTS_TOPIC, LOG_SCHEMA, event_message
from hapticd.logs.scene_topic import SCENE_SCHEMA, SCENE_SCHEMA_DATA, SCENE_TOPIC
from hapticd.logs.state import (MESSAGE_BYTES, STATE_SCHEMA, STATE_SCHEMA_DATA, STATE_TOPIC,
                                encode_states, state_every)
from hapticd.logs.writer import LogWriter

__all__ = ["LiveServer", "LiveLog", "start_live"]


class LiveServer:
    """A running Foxglove WebSocket server with hapticd's two channels."""

    def __init__(self, host: str, port: int, rate: float, loop_rate_hz: float,
                 name: str = "hapticd"):
        import foxglove
        from foxglove.websocket import ServerListener

        self._history: list[tuple[int, bytes]] = []  # events so far, for late subscribers
        self._lock = threading.Lock()
        live = self

        class _Listener(ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                if channel.topic == EVENTS_TOPIC:
                    live._replay_events(client.id)

        self._context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port,
                                            context=self._context,
                                            server_listener=_Listener())
        self.every = state_every(loop_rate_hz, rate)
        self.state = foxglove.Channel(
            STATE_TOPIC, message_encoding="protobuf", context=self._context,
            schema=foxglove.Schema(name=STATE_SCHEMA, encoding="protobuf",
                                   data=STATE_SCHEMA_DATA))
        self.events = foxglove.Channel(
            EVENTS_TOPIC, message_encoding="json", context=self._context,
            schema=foxglove.Schema(name="foxglove.Log", encoding="jsonschema", data=LOG_SCHEMA))
        self.scene = foxglove.Channel(
            SCENE_TOPIC, message_encoding="protobuf", context=self._context,
            schema=foxglove.Schema(name=SCENE_SCHEMA, encoding="protobuf",
                                   data=SCENE_SCHEMA_DATA))
        self.host = host
        self.port = self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def publish(self, records: np.ndarray, start_ns: int) -> None:
        """Send the state of ``records`` (every ``every``-th tick), if anyone listens."""
        if not self.state.has_sinks():
            return
        t_ns, data = encode_states(records, self.every)
        size, log = MESSAGE_BYTES, self.state.log
        for k, t in enumerate(t_ns.tolist()):
            log(data[k * size:(k + 1) * size], log_time=start_ns + t)

    def publish_scene(self, t_ns: np.ndarray, messages: np.ndarray, start_ns: int) -> None:
        """Send the scene messages the log writer made (every ``every``-th tick of
        them), if anyone listens."""
        if not self.scene.has_sinks():
            return
        keep = messages["tick"] % self.every == 0
        for t, msg in zip(t_ns[keep].tolist(), messages[keep]):
            self.scene.log(msg.tobytes(), log_time=start_ns + t)

    def event(self, t: int, message: bytes) -> None:
        """Send an event (epoch ns ``t``, a ``foxglove.Log`` JSON message) and keep it."""
        with self._lock:
            self._history.append((t, message))
        self.events.log(message, log_time=t)

    def _replay_events(self, sink_id: int) -> None:
        with self._lock:
            history = list(self._history)
        for t, message in history:
            self.events.log(message, log_time=t, sink_id=sink_id)

    def stop(self) -> None:
        if self.events.has_sinks():
            time.sleep(0.2)  # let the last events (the stop, a fault) reach the clients
        self.server.stop()


def start_live(host: str, port: int, rate: float, loop_rate_hz: float
               ) -> tuple[LiveServer | None, str]:
    """A live server, or None and why not (the foxglove-sdk missing, the port taken)."""
    try:
        server = LiveServer(host, port, rate, loop_rate_hz)
    except ImportError:
        why = f"no live view: the foxglove-sdk is not installed: {install_hint('live')}"
    except Exception as exc:  # the SDK raises RuntimeError when it cannot bind
        why = f"no live view on {host}:{port}: {exc}"
    else:
        why = ""
    if why:
        print(f"hapticd: warning: {why}", file=sys.stderr, flush=True)
        return None, why
    print(f"hapticd: live view on {server.url} (Foxglove: Open connection, "
          f"Foxglove WebSocket)", file=sys.stderr, flush=True)
    return server, ""


class LiveLog(LogWriter):
    """A log writer that also publishes what it logs on a :class:`LiveServer`."""

    def __init__(self, live: LiveServer, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.live = live

    def start(self, *args: Any, **kwargs: Any) -> None:
        super().start(*args, **kwargs)
        if self._scene is not None:  # keep the scene's messages for publish_scene
            self._scene.keep = True

    def add_batch(self, records: np.ndarray, channel: int | None = None) -> None:
        super().add_batch(records, channel)
        if channel is None and len(records):
            self.live.publish(records, self.start_ns)
            if self._scene is not None:  # a scene: each object's force, as logged
                self.live.publish_scene(*self._scene.take(), self.start_ns)

    def add_event(self, t_ns: int, level: str, kind: str, message: str,
                  tick: int | None = None) -> None:
        super().add_event(t_ns, level, kind, message, tick)
        t = self.start_ns + int(t_ns)
        self.live.event(t, event_message(t, level, kind, message, tick))

    def finish(self) -> None:
        try:
            super().finish()
        finally:
            self.live.stop()
