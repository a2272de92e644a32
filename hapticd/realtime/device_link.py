"""The device process (:mod:`hapticd.realtime.device`) from its supervisor's side:
start it, wait for its answers, shut it down; and the errors a session's start can end in.
:class:`hapticd.realtime.supervisor.RealtimeRun` runs sessions on it.
"""

from __future__ import annotations

import time

from hapticd.config import Config, RealtimeSection
from hapticd.control.fault import Fault
from hapticd.realtime.child import Child, describe_exit
from hapticd.realtime.device import DeviceJob
from hapticd.realtime.ring import ring_geometry

__all__ = ["DeviceProcess", "EngineError", "DeviceStartError", "SessionRefused",
           "describe_wait", "ring_description", "START_TIMEOUT", "START_LEAD_NS", "STOP_GRACE"]

START_TIMEOUT = 60.0  # s for a child to come up (a spawned Python imports numpy & co.)
START_LEAD_NS = 50_000_000  # tick 0 this long after "go": both children are waiting
STOP_GRACE = 10.0  # s a stopping loop gets before its process is killed


class EngineError(RuntimeError):
    """A real-time run could not start: the message says which process and why."""


class DeviceStartError(EngineError):
    """The device process could not open the device: ``kind`` and ``text`` of its error."""

    def __init__(self, kind: str, text: str):
        super().__init__(f"the real-time process failed to start: {kind}: {text}")
        self.kind, self.text = kind, text


class SessionRefused(EngineError):
    """The device process refused the session: a fault is latched (``fault``)."""

    def __init__(self, fault: Fault):
        super().__init__(f"the device refused: {fault.message}")
        self.fault = fault


def describe_wait(rt: RealtimeSection, board: bool = False) -> str:
    """How the loop waits for its ticks, in words (``board``: the driver paces it)."""
    if board:
        return "board: the driver's read waits for each sample of the board's clock"
    if rt.wait == "spin":
        return "spin"
    if rt.wait == "sleep":
        return f"sleep ({rt.sleep})"
    return f"hybrid: {rt.sleep} to {rt.guard_us:g} µs before the deadline, then spin"


def ring_description(config: Config) -> str:
    """The session ring's size, in words, as the log's set-up record gives it."""
    rate, rt = config.loop.rate_hz, config.realtime
    batch, slots = ring_geometry(rate, rt.ring_seconds, rt.ring_batch)
    return f"{slots} slots x {batch} samples ({slots * batch / rate:g} s)"


class DeviceProcess:
    """The device process (:func:`hapticd.realtime.device.device_main`), from this side.

    ``start()`` waits until it has opened the device; then ``setup`` (its real-time
    set-up), ``warnings`` and ``paces_loop`` (the driver's) are known. Messages read while
    waiting for another are kept in ``pending`` for whoever serves the pipe next."""

    def __init__(self, config: Config, cpu: int | None = None):
        self.config = config
        self.child = Child("hapticd.realtime.device:device_main", DeviceJob(config, cpu),
                           "real-time")
        self.pending: list[tuple] = []
        self.setup: dict[str, str] = {}
        self.warnings: list[str] = []
        self.paces_loop = False

    @property
    def conn(self):
        return self.child.conn

    @property
    def pid(self) -> int:
        return self.child.pid

    def start(self) -> None:
        """Wait for "ready"; :class:`DeviceStartError` if the device will not open."""
        msg = self.reply(START_TIMEOUT, "ready", doing="starting")
        if msg[0] == "error":
            self.child.join(5)
            self.child.close()
            raise DeviceStartError(msg[1], msg[2])
        _, self.setup, self.warnings, _state, self.paces_loop = msg

    def send(self, msg: tuple) -> None:
        self.child.conn.send(msg)

    def reply(self, timeout: float, *kinds: str, doing: str = "") -> tuple:
        """The device process's next answer of one of ``kinds`` (or "error")."""
        give_up = time.monotonic() + timeout
        while True:
            left = give_up - time.monotonic()
            if left <= 0 or not self.child.conn.poll(left):
                raise EngineError(f"the real-time process did not answer within "
                                  f"{timeout:g} s ({doing or kinds[0]})")
            try:
                msg = self.child.conn.recv()
            except (EOFError, ConnectionResetError):
                self.child.join(5)
                raise EngineError(f"the real-time process {describe_exit(self.child.exitcode)}"
                                  f" ({doing or kinds[0]})") from None
            if msg[0] in kinds or msg[0] == "error":
                return msg
            self.pending.append(msg)

    def shutdown(self, grace: float = STOP_GRACE) -> None:
        """Ask it to close the device and exit; kill it if it will not."""
        try:
            self.send(("shutdown",))
        except OSError:
            pass
        if self.child.join(grace) is None:
            self.child.kill()
            self.child.join()
        self.child.close()
