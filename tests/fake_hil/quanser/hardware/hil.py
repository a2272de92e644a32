"""The fake ``HIL`` class and the simulated boards behind it.

Faithful to the SDK's Python wrapper where hapticd uses it: signatures; ``HILError``
carrying the negative Quanser error code (``-QERR_*``, the numbers of the SDK's
quanser_errors.h) on a negative result; ``watchdog_reload`` returning False after an
expiry; tasks as handles; ``task_read_encoder`` "blocking" until the board's next sample.

Buffers go to C as the wrapper passes them, through ``ffi.from_buffer(ctype, obj)``: any
object with the buffer protocol is taken **as it is**, its bytes read as the C type
(channels ``t_uint32[]``, counts ``t_int32[]``, voltages ``t_double[]``), so a wrong dtype
is misread, not refused; an object without the buffer protocol (a list) is a
``TypeError``, as from cffi. Where the C side would read or write past the end of a
buffer, or write into a read-only one (undefined behaviour on the real board), the fake
raises ``BufferError`` so that a driver bug shows up in tests.

The watchdog as Quanser documents it (python/hardware/Functions/Watchdog/watchdog.html,
net/html/M_Quanser_Hardware_Hil_WatchdogClear.htm): on expiry the outputs go to their
configured expiration states and the card refuses further output until
``watchdog_clear``; the timer has fired, and runs again only from ``watchdog_start``. On the **Q8-series** (here q4, q8, q8_usb) the analog outputs can only
go to 0 V, and only if the digital outputs are also configured to go tristate; with
either missing, no output is reconfigured on expiry. Write access after an expiry fails
with QERR_ANALOG_OUTPUT_LOCKED (our reading: the SDK documents the refusal, not its code).

Real time (``realtime = True`` on a board): the board's clock is CLOCK_MONOTONIC (from
when the board was installed) instead of a number the calls move on, and
``task_read_encoder`` really blocks, as the SDK's does, until the board takes the sample,
then returns at once; a read that comes after its sample returns at once with the
buffered one. Such a board keeps a ``trace`` of every task read: (sample index, the
sample's instant, when the read was called, when it returned), ns on CLOCK_MONOTONIC;
``stalls`` (sample index -> s) makes the caller late, as if descheduled before that read.
A board is installed in a fresh process (a device process started by a test) from the
environment variable ``HAPTICD_FAKE_HIL``: a JSON list of {board, identifier, realtime,
stalls, trace_path}; the trace is written to ``trace_path`` (JSON) when the card closes.

Test hooks, not part of the SDK: :func:`install_board`, :data:`BOARDS`, and on a
:class:`FakeBoard` ``advance(dt)`` (time passes without a read: a stalled process),
``fail`` (method name -> error code that method raises), ``plant`` (an object with
``sample(t) -> {channel: counts}`` and ``output(channel, volts, t)``), and the records
``writes``, ``reloads``. The messages are paraphrases; the codes are the SDK's.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from typing import Any

from .enumerations import DigitalState
from .exceptions import HILError

MAX_STRING_LENGTH = 2147483647

# -- errors: quanser_errors.h numbers; the wrapper raises HILError(-code) ------------------
QERR_OUT_OF_RANGE = 3
QERR_INVALID_CARD_HANDLE = 88
QERR_INVALID_TASK_HANDLE = 105
QERR_BOARD_NOT_FOUND = 108
QERR_BUFFER_OVERFLOW = 111
QERR_INVALID_ENCODER_INPUT_CHANNEL = 124
QERR_INVALID_ANALOG_OUTPUT_CHANNEL = 133
QERR_INVALID_DIGITAL_OUTPUT_CHANNEL = 139
QERR_CLOCK_NOT_SUPPORTED = 144
QERR_CLOCK_FREQUENCY_TOO_HIGH = 150
QERR_ANALOG_OUTPUT_LOCKED = 431
QERR_CARD_SPECIFIC_OPTION_NOT_RECOGNIZED = 573
QERR_HIL_INVALID_DIGITAL_STATE = 600
QERR_ANALOG_EXPIRATION_STATE_NOT_ZERO = 601
QERR_DIGITAL_EXPIRATION_STATE_NOT_TRISTATE = 602
QERR_INVALID_ANALOG_OUTPUT_RANGE = 398

_MESSAGES = {
    QERR_OUT_OF_RANGE: "A value is out of range.",
    QERR_INVALID_CARD_HANDLE: "An invalid card handle was passed as an argument.",
    QERR_INVALID_TASK_HANDLE: "An invalid task handle was passed as an argument.",
    QERR_BOARD_NOT_FOUND: "The specified board could not be found.",
    QERR_BUFFER_OVERFLOW: "For a read operation, the buffer has overflowed: the sampling "
                          "frequency is too fast for the rate at which data is read.",
    QERR_INVALID_ENCODER_INPUT_CHANNEL: "An invalid encoder input channel was specified.",
    QERR_INVALID_ANALOG_OUTPUT_CHANNEL: "An invalid analog output channel was specified.",
    QERR_INVALID_DIGITAL_OUTPUT_CHANNEL: "An invalid digital output channel was specified.",
    QERR_CLOCK_NOT_SUPPORTED: "The specified clock is not supported by this board.",
    QERR_CLOCK_FREQUENCY_TOO_HIGH: "The clock frequency is too high for the clock.",
    QERR_ANALOG_OUTPUT_LOCKED: "The analog outputs are locked: the watchdog expired. "
                               "Call watchdog_clear.",
    QERR_CARD_SPECIFIC_OPTION_NOT_RECOGNIZED: "A board-specific option was not recognized.",
    QERR_HIL_INVALID_DIGITAL_STATE: "An invalid digital state was specified.",
    QERR_ANALOG_EXPIRATION_STATE_NOT_ZERO: "This board can only set the analog outputs to "
                                           "0 V on watchdog expiry.",
    QERR_DIGITAL_EXPIRATION_STATE_NOT_TRISTATE: "This board can only make the digital "
                                                "outputs tristate on watchdog expiry.",
    QERR_INVALID_ANALOG_OUTPUT_RANGE: "The voltage is outside the analog output range.",
}


def error_message(code: int) -> str:
    return _MESSAGES.get(-code, f"Unknown error {code}.")


def _err(qerr: int) -> HILError:
    return HILError(-qerr)


# -- boards ------------------------------------------------------------------------------
@dataclass
class BoardModel:
    encoders: int
    analog_outputs: int
    digital_outputs: int
    voltage_range: float  # ± V
    clocks: dict[int, float]  # hardware clock -> highest frequency (Hz)
    fast_clocks: dict[int, float] = field(default_factory=dict)  # with update_rate=fast
    options: tuple[str, ...] = ()
    q8_series: bool = False  # analog expiry to 0 V needs the digital lines tristate


MODELS = {
    "q4": BoardModel(4, 4, 16, 10.0, {0: 1e6, 1: 1e6}, q8_series=True),
    "q8": BoardModel(8, 8, 32, 10.0, {0: 1e6, 1: 1e6}, q8_series=True),
    "qpid_e": BoardModel(8, 8, 56, 10.0, {0: 1e6, 1: 1e6}),
    "q8_usb": BoardModel(8, 8, 8, 10.0, {0: 1000.0}, {0: 8000.0}, ("update_rate",),
                         q8_series=True),
}


class _Task:
    def __init__(self, board: "FakeBoard", samples_in_buffer: int, channels: list[int]):
        self.board = board
        self.samples_in_buffer = samples_in_buffer
        self.channels = channels
        self.running = False
        self.deleted = False
        self.frequency = 0.0
        self.clock = None
        self.taken = 0  # samples the board has taken
        self.read = 0  # samples the caller has read
        self.t0 = 0.0


class FakeBoard:
    def __init__(self, card_type: str, identifier: str, model: BoardModel):
        self.card_type = card_type
        self.identifier = identifier
        self.model = model
        self.time = 0.0  # s, the board's clock
        self.counts = [0] * model.encoders
        self.quadrature = [0] * model.encoders
        self.analog = [0.0] * model.analog_outputs
        self.options = ""
        self.expiration: dict[int, float] = {}
        self.digital_expiration: dict[int, int] = {}
        self.watchdog_timeout: float | None = None
        self.watchdog_started = False
        self.watchdog_expired = False
        self.last_reload = 0.0
        self.reloads = 0
        self.writes: list[tuple[float, int, float]] = []  # (time, channel, volts)
        self.tasks: list[_Task] = []
        self.opened = 0
        self.plant: Any = None
        self.realtime = False  # the board's clock is CLOCK_MONOTONIC (see the module)
        self.origin_ns = time.monotonic_ns()
        self.stalls: dict[int, float] = {}
        self.trace: list[tuple[int, int, int, int]] = []
        self.trace_path: str | None = None
        self.fail: dict[str, int] = {}  # HIL method name -> error code it raises from now

    def check(self, method: str) -> None:
        code = self.fail.get(method)
        if code is not None:
            raise _err(code)

    # time ------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Let ``dt`` seconds pass (the board's clock runs, nobody calls it)."""
        self._set_time(self.time + dt)

    def _set_time(self, t: float) -> None:
        self.time = t
        if self.watchdog_started and not self.watchdog_expired and \
                t - self.last_reload > self.watchdog_timeout:
            self.watchdog_expired = True
            self.watchdog_started = False  # the timer has fired; watchdog_start re-arms it
            if self.model.q8_series and not self.q8_expiry_configured():
                return  # "the analog and digital outputs will not be reconfigured"
            for channel, volts in self.expiration.items():
                self._output(channel, volts)

    def q8_expiry_configured(self) -> bool:
        """Q8-series: analog expiry states set, and every digital line tristate."""
        return bool(self.expiration) and all(
            self.digital_expiration.get(line) == DigitalState.TRISTATE
            for line in range(self.model.digital_outputs))

    def _output(self, channel: int, volts: float) -> None:
        self.analog[channel] = volts
        self.writes.append((self.time, channel, volts))
        if self.plant is not None:
            self.plant.output(channel, volts, self.time)

    def _sample(self, channels: list[int]) -> list[int]:
        if self.plant is not None:
            for channel, counts in self.plant.sample(self.time).items():
                self.counts[channel] = _wrap32(counts)
        return [self.counts[c] for c in channels]

    def sync(self) -> None:
        """A real-time board: its clock has moved on to now."""
        if self.realtime:
            self._set_time(max(self.time, (time.monotonic_ns() - self.origin_ns) * 1e-9))

    def wait_until(self, t: float) -> None:
        """A real-time board: block until its clock reads ``t`` (s)."""
        while True:
            left = t - (time.monotonic_ns() - self.origin_ns) * 1e-9
            if left <= 0:
                break
            time.sleep(left)
        self.sync()

    def clock_limit(self, clock: int) -> float | None:
        fast = "update_rate=fast" in self.options.replace(" ", "")
        if fast and clock in self.model.fast_clocks:
            return self.model.fast_clocks[clock]
        return self.model.clocks.get(clock)


BOARDS: dict[tuple[str, str], FakeBoard] = {}


def install_board(card_type: str = "q4", identifier: str = "0") -> FakeBoard:
    """Put a simulated board of ``card_type`` in the machine; return it."""
    board = FakeBoard(card_type, identifier, MODELS[card_type])
    BOARDS[(card_type, identifier)] = board
    return board


def _install_from_env() -> None:
    for spec in json.loads(os.environ.get("HAPTICD_FAKE_HIL") or "[]"):
        board = install_board(spec.get("board", "q4"), spec.get("identifier", "0"))
        board.realtime = bool(spec.get("realtime", False))
        board.stalls = {int(k): float(v) for k, v in (spec.get("stalls") or {}).items()}
        board.trace_path = spec.get("trace_path")


def _wrap32(n: int) -> int:
    return ((int(n) + 0x80000000) & 0xFFFFFFFF) - 0x80000000


_CTYPES = {"t_uint32[]": "I", "t_uint[]": "I", "t_int32[]": "i", "t_double[]": "d",
           "t_encoder_quadrature_mode[]": "i", "t_digital_state[]": "i"}


def _buffer(obj: Any, ctype: str, n: int, writable: bool = False) -> memoryview:
    """``obj`` as the C side sees it after ``ffi.from_buffer(ctype, obj)``: its bytes as
    ``ctype`` (see the module); TypeError without the buffer protocol, BufferError where
    the C side would overrun it or write into a read-only one."""
    try:
        raw = memoryview(obj).cast("B")
    except TypeError:
        raise TypeError(f"from_buffer() cannot return the address of a "
                        f"{type(obj).__name__} object") from None
    fmt = _CTYPES[ctype]
    size = 8 if fmt == "d" else 4
    if raw.nbytes < n * size:
        raise BufferError(f"{ctype} buffer of {raw.nbytes} bytes, {n} elements of {size} "
                          f"bytes are accessed: undefined behaviour on the real board")
    if writable and raw.readonly:
        raise BufferError(f"read-only {ctype} buffer written by the board: undefined "
                          f"behaviour on the real board")
    return raw[:n * size].cast(fmt)


# -- the HIL class -----------------------------------------------------------------------
class HIL:
    """A fake of ``quanser.hardware.HIL`` (see the module)."""

    def __init__(self, card_type=None, card_identifier=None):
        self._card = None
        if card_type is not None or card_identifier is not None:
            self.open(card_type, card_identifier)

    # configuration ---------------------------------------------------------------------
    def close(self):
        if self._card is None:
            return
        if self._card.trace_path:
            with open(self._card.trace_path, "w") as f:
                json.dump(self._card.trace, f)
        self._card.opened -= 1
        for task in list(self._card.tasks):
            task.running = False
        self._card = None

    def open(self, card_type, card_identifier):
        self.close()
        card_type.encode("UTF-8"), card_identifier.encode("UTF-8")  # as the SDK does
        board = BOARDS.get((card_type, card_identifier))
        if board is None:
            raise _err(QERR_BOARD_NOT_FOUND)
        board.opened += 1
        self._card = board

    def is_valid(self):
        return self._card is not None

    def _board(self) -> FakeBoard:
        if self._card is None:
            raise _err(QERR_INVALID_CARD_HANDLE)
        return self._card

    def _channels(self, channels, num_channels, limit, invalid,
                  ctype="t_uint32[]") -> list[int]:
        view = _buffer(channels, ctype, num_channels)
        out = [view[i] for i in range(num_channels)]
        if any(c >= limit for c in out):
            raise _err(invalid)
        return out

    def _encoders(self, channels, num_channels):
        return self._channels(channels, num_channels, self._board().model.encoders,
                              QERR_INVALID_ENCODER_INPUT_CHANNEL)

    def _analog_outputs(self, channels, num_channels, ctype="t_uint32[]"):
        return self._channels(channels, num_channels, self._board().model.analog_outputs,
                              QERR_INVALID_ANALOG_OUTPUT_CHANNEL, ctype)

    def set_card_specific_options(self, options, options_size):
        board = self._board()
        options.encode("UTF-8")
        for item in filter(None, (o.strip() for o in options.split(";"))):
            name = item.split("=")[0].strip()
            if name not in board.model.options:
                raise _err(QERR_CARD_SPECIFIC_OPTION_NOT_RECOGNIZED)
        board.options = options

    def set_encoder_quadrature_mode(self, channels, num_channels, modes):
        board = self._board()
        chans = self._encoders(channels, num_channels)
        view = _buffer(modes, "t_encoder_quadrature_mode[]", num_channels)
        for i, c in enumerate(chans):
            if view[i] not in (0, 1, 2, 4):
                raise _err(QERR_OUT_OF_RANGE)
            board.quadrature[c] = view[i]

    def set_encoder_counts(self, channels, num_channels, counts):
        board = self._board()
        chans = self._encoders(channels, num_channels)
        view = _buffer(counts, "t_int32[]", num_channels)
        for i, c in enumerate(chans):
            board.counts[c] = view[i]
            if board.plant is not None and hasattr(board.plant, "set_counts"):
                board.plant.set_counts(c, view[i])

    # immediate I/O ---------------------------------------------------------------------
    def read_encoder(self, channels, num_channels, buffer):
        board = self._board()
        board.check("read_encoder")
        chans = self._encoders(channels, num_channels)
        view = _buffer(buffer, "t_int32[]", num_channels, writable=True)
        for i, value in enumerate(board._sample(chans)):
            view[i] = value

    def write_analog(self, channels, num_channels, buffer):
        board = self._board()
        board.check("write_analog")
        chans = self._analog_outputs(channels, num_channels)
        view = _buffer(buffer, "t_double[]", num_channels)
        board._set_time(board.time)
        if board.watchdog_expired:
            raise _err(QERR_ANALOG_OUTPUT_LOCKED)
        for i, c in enumerate(chans):
            if abs(view[i]) > board.model.voltage_range:
                raise _err(QERR_INVALID_ANALOG_OUTPUT_RANGE)
        for i, c in enumerate(chans):
            board._output(c, float(view[i]))

    # tasks -----------------------------------------------------------------------------
    def task_create_encoder_reader(self, samples_in_buffer, channels, num_channels):
        board = self._board()
        chans = self._encoders(channels, num_channels)
        if samples_in_buffer < 1:
            raise _err(QERR_OUT_OF_RANGE)
        task = _Task(board, samples_in_buffer, chans)
        board.tasks.append(task)
        return task

    def _task(self, task) -> _Task:
        if not isinstance(task, _Task) or task.deleted or task.board is not self._card:
            raise _err(QERR_INVALID_TASK_HANDLE)
        return task

    def task_start(self, task, clock, frequency, num_samples):
        t = self._task(task)
        t.board.sync()
        limit = t.board.clock_limit(clock)
        if limit is None:
            raise _err(QERR_CLOCK_NOT_SUPPORTED)
        if frequency > limit:
            raise _err(QERR_CLOCK_FREQUENCY_TOO_HIGH)
        t.running, t.clock, t.frequency = True, clock, float(frequency)
        t.num_samples = num_samples
        t.t0 = t.board.time
        t.taken = t.read = 0

    def task_stop(self, task):
        self._task(task).running = False

    def task_delete(self, task):
        t = self._task(task)
        t.running = False
        t.deleted = True
        t.board.tasks.remove(t)

    def task_read_encoder(self, task, num_samples, buffer):
        """Returns the next ``num_samples`` samples, "blocking" (advancing the board's
        clock) until the board has taken them; overflow if the caller fell behind."""
        t = self._task(task)
        board = t.board
        board.check("task_read_encoder")
        view = _buffer(buffer, "t_int32[]", num_samples * len(t.channels), writable=True)
        if not t.running:
            return 0
        called = time.monotonic_ns()
        stall = board.stalls.get(t.read)
        if stall:  # the caller was descheduled just before this read
            time.sleep(stall)
        board.sync()
        period = 1.0 / t.frequency
        behind = int((board.time - t.t0) / period + 1e-9) + 1 - t.read
        if behind > t.samples_in_buffer:
            raise _err(QERR_BUFFER_OVERFLOW)
        k = 0
        for _ in range(num_samples):
            sample_time = t.t0 + t.read * period
            if board.realtime:
                board.wait_until(sample_time)  # blocks until the board takes it
            elif sample_time > board.time:
                board._set_time(sample_time)  # wait for the board's clock
            saved = board.time
            board.time = sample_time
            values = board._sample(t.channels)
            board.time = saved
            for value in values:
                view[k] = value
                k += 1
            if board.realtime:
                board.trace.append((t.read, board.origin_ns + round(sample_time * 1e9),
                                    called, time.monotonic_ns()))
            t.read += 1
        return num_samples

    # watchdog --------------------------------------------------------------------------
    def watchdog_set_analog_expiration_state(self, channels, num_channels, voltages):
        board = self._board()
        chans = self._analog_outputs(channels, num_channels, "t_uint[]")
        view = _buffer(voltages, "t_double[]", num_channels)
        if board.model.q8_series and any(view[i] != 0.0 for i in range(num_channels)):
            raise _err(QERR_ANALOG_EXPIRATION_STATE_NOT_ZERO)
        for i, c in enumerate(chans):
            board.expiration[c] = float(view[i])

    def watchdog_set_digital_expiration_state(self, channels, num_channels, states):
        board = self._board()
        chans = self._channels(channels, num_channels, board.model.digital_outputs,
                               QERR_INVALID_DIGITAL_OUTPUT_CHANNEL, "t_uint[]")
        view = _buffer(states, "t_digital_state[]", num_channels)
        for i in range(num_channels):
            if view[i] not in (DigitalState.LOW, DigitalState.HIGH, DigitalState.TRISTATE,
                               DigitalState.NO_CHANGE):
                raise _err(QERR_HIL_INVALID_DIGITAL_STATE)
            if board.model.q8_series and view[i] != DigitalState.TRISTATE:
                raise _err(QERR_DIGITAL_EXPIRATION_STATE_NOT_TRISTATE)
        for i, c in enumerate(chans):
            board.digital_expiration[c] = view[i]

    def watchdog_start(self, timeout):
        board = self._board()
        board.sync()
        if timeout <= 0:
            raise _err(QERR_OUT_OF_RANGE)
        board.watchdog_timeout = float(timeout)
        board.watchdog_started = True
        board.last_reload = board.time

    def watchdog_stop(self):
        self._board().watchdog_started = False

    def watchdog_reload(self):
        board = self._board()
        board.check("watchdog_reload")
        board.sync()
        board._set_time(board.time)
        if board.watchdog_expired:
            return False
        board.last_reload = board.time
        board.reloads += 1
        return True

    def watchdog_is_expired(self):
        board = self._board()
        board._set_time(board.time)
        return board.watchdog_expired

    def watchdog_clear(self):
        self._board().watchdog_expired = False


_install_from_env()
