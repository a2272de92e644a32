"""A Quanser HIL board: encoder in, analog voltage out to a current amplifier.

``driver: {kind: quanser, board: q4, identifier: "0", encoder_channel: 0,
analog_channel: 0, amp_gain: 0.5, ...}``

The paper's set-up: the handle's encoder on one of the board's encoder inputs (4X
quadrature), one analog output commanding a PWM amplifier in current mode. Coded
against Quanser's Python HIL API, ``quanser.hardware.HIL``, which ships with the Quanser
SDK (not on PyPI) and is imported only when the driver opens.

* **Scales.** The device section's ``counts_per_m`` is counts of the 4X-decoded encoder
  per metre of handle travel (transmission included), ``force_per_amp`` the handle
  force per ampere of motor current. Here: volts = amperes / ``amp_gain`` (A/V),
  clipped to ± ``voltage_limit``; ``encoder_sign``/``output_sign`` flip directions so
  that x and the force point towards the wall.
* **Start.** The encoder counter is zeroed (``set_encoder_counts``) and 0 V written at
  ``open()``; the watchdog's analog expiration state is 0 V, and on the Q8-series
  (q4, q8, q8_usb) every digital line's is tristate: Quanser documents that these boards
  put 0 V on the analog outputs at expiry only if the digital outputs go tristate too.
* **Watchdog.** Started at ``enable()`` with ``watchdog`` s timeout and reloaded every
  ``read``: if the process dies or stalls, the board itself drops the output to 0 V. A
  reload that finds it expired is a fault; ``safe()`` then clears the expiry (the card
  refuses output until ``watchdog_clear``) before it writes 0 V and stops the task.
* **Pacing.** ``pacing: board``: a one-sample encoder reader task on hardware clock
  ``clock`` at the loop rate; ``read`` returns the next sample, blocking until the board
  takes it, so the board's clock paces the loop (``paces_loop``: the real-time loop then
  runs on a :class:`hapticd.realtime.clock.BoardClock`, which never sleeps to a host
  deadline and times each tick from the board's sample to this read's return; a read
  that comes late gets the buffered sample at once, up to the task's 10 ms of backlog,
  beyond which the task overflows: a fault). ``pacing: host``:
  immediate reads; the loop's clock paces. The rate is checked against what the board
  supports (the Q8-USB's clock: 1 kHz, 8 kHz with ``card_options: "update_rate=fast;"``).
* Errors are ``HILError``; in ``read``/``write`` they become
  :class:`~hapticd.drivers.base.DriverFault` with Quanser's message; ``safe()`` writes 0 V.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from array import array
from typing import Any

from hapticd.drivers.analog import amplifier_scale
from hapticd.drivers.base import Driver, DriverError, DriverFault, DriverUnavailable, spec

__all__ = ["QuanserDriver", "BOARD_RATES", "INSTALL_HINT", "hil_api"]

log = logging.getLogger("hapticd.drivers.quanser")

INSTALL_HINT = (
    "Quanser's HIL API (the Python package 'quanser') is not installed in this Python "
    "environment. It is not on PyPI: it ships with the Quanser SDK. Install the SDK "
    "(Windows: install_quanser_sdk.exe from https://github.com/quanser/quanser_sdk_win64, "
    "or QUARC; Linux: add Quanser's apt repository as https://github.com/quanser/"
    "quanser_sdk_linux describes, then 'sudo apt-get install quanser-sdk'), then install "
    "its Python wheel into the environment that runs hapticd: python -m pip install "
    "--upgrade --find-links \"<SDK>/python\" \"<SDK>/python/quanser_api-<version>-py2.py3-"
    "none-any.whl\" (on Windows <SDK> is %QSDK_DIR%). Check that the SDK for your OS "
    "supports your board: Q4 and Q8 boards need QUARC.")

#: Highest loop rate (Hz) each board's hardware timebase supports, where Quanser documents
#: one: board -> {card-option text that raises it, or "": rate}. Boards not listed have no
#: documented limit here (PCI/PCIe boards such as the Q4, Q8 and QPIDe run from a 40 MHz
#: or similar counter; the host's real-time performance is the limit, and the paper ran a
#: Q4 at 10 kHz).
BOARD_RATES: dict[str, dict[str, float]] = {
    # docs.quanser.com/hil_sdk/documentation/q8_usb.html: HARDWARE_CLOCK_0 "may be used to
    # generate timebases up to 1 kHz when the normal update rate is selected in the
    # board-specific options, or up to 8 kHz when the fast update rate is selected".
    # Assumed, not documented there: immediate I/O goes through the same USB update
    # cycle, so host pacing is held to the same limits.
    "q8_usb": {"": 1000.0, "update_rate=fast": 8000.0},
}

_ENCODER_4X = 4  # EncoderQuadratureMode.X4
_TRISTATE = 2  # DigitalState.TRISTATE

#: Q8-series boards: digital lines, all of which must be set to go tristate on watchdog
#: expiry for the analog outputs to go to 0 V (Quanser's watchdog documentation, HIL API).
Q8_SERIES_DIGITAL_LINES: dict[str, int] = {"q4": 16, "q8": 32, "q8_usb": 8}


def hil_api() -> Any:
    """The ``quanser.hardware`` module, or :class:`DriverUnavailable` saying how to get it."""
    try:
        import quanser.hardware as hardware
    except ImportError as exc:
        raise DriverUnavailable(f"quanser driver: {INSTALL_HINT} (import error: {exc})") \
            from exc
    return hardware


def _board_limit(board: str, card_options: str) -> tuple[float, str] | None:
    rates = BOARD_RATES.get(board)
    if rates is None:
        return None
    options = card_options.replace(" ", "").lower()
    best, why = rates[""], "the normal update rate"
    for option, rate in rates.items():
        if option and option in options and rate > best:
            best, why = rate, f"card option {option}"
    return best, why


def _u32(values: list[int]) -> array:
    buf = array("I", values)
    if buf.itemsize != 4:  # 'I' is 4 bytes on every platform Quanser supports
        buf = array("L", values)
    return buf


class QuanserDriver(Driver):
    """A Quanser HIL board driving a current amplifier (see the module)."""

    kind = "quanser"

    @dataclasses.dataclass(frozen=True)
    class Params:
        board: str = spec("q4", doc="HIL board type: q4, q8, q8_usb, qpid_e, q2_usb, …")
        identifier: str = spec("0", doc="which board of that type: \"0\" is the first")
        encoder_channel: int = spec(0, ge=0, le=255, doc="encoder input of the handle's encoder")
        analog_channel: int = spec(0, ge=0, le=255, doc="analog output to the amplifier")
        amp_gain: float = spec(1.0, unit="A/V", gt=0.0, le=1000.0,
                               doc="amplifier transconductance: motor amperes per volt")
        voltage_limit: float = spec(10.0, unit="V", gt=0.0, le=100.0,
                                    doc="largest |voltage| ever written")
        encoder_sign: int = spec(1, choices=(1, -1),
                                 doc="-1 if the encoder counts down towards the wall")
        output_sign: int = spec(1, choices=(1, -1),
                                doc="-1 if a positive voltage pushes away from the wall")
        pacing: str = spec("board", choices=("board", "host"),
                           doc="board: the board's hardware clock paces the loop; "
                               "host: the loop's clock does")
        clock: int = spec(0, ge=0, le=19, doc="hardware clock for board pacing "
                                              "(HARDWARE_CLOCK_n)")
        watchdog: float = spec(0.01, unit="s", gt=0.0, le=60.0,
                               doc="board watchdog timeout: output to 0 V if not reloaded")
        card_options: str = spec("", doc="board-specific options, e.g. "
                                         "\"update_rate=fast;\" on a Q8-USB")
        digital_lines: int = spec(-1, ge=-1, le=1024, doc="Q8-series: digital lines set to go "
                                                 "tristate on watchdog expiry (-1: all "
                                                 "the board has)")

    @classmethod
    def check_rate(cls, params: Any, rate_hz: float) -> str | None:
        limit = _board_limit(params.board, params.card_options)
        if limit is not None and rate_hz > limit[0]:
            rate, why = limit
            hint = ""
            if params.board == "q8_usb" and rate < 8000.0:
                hint = "; driver.card_options: \"update_rate=fast;\" raises it to 8000 Hz"
            return (f"{rate_hz:g} Hz is above what a {params.board} supports: its hardware "
                    f"clock makes timebases up to {rate:g} Hz with {why}{hint}")
        period = 1.0 / rate_hz
        if params.watchdog < 2.0 * period:
            return (f"the board watchdog (driver.watchdog = {params.watchdog:g} s) must "
                    f"last at least two loop periods ({2.0 * period:g} s at {rate_hz:g} Hz)")
        return None

    def __init__(self, device: Any, params: Any = None, rate_hz: float = 1000.0):
        super().__init__(device, params, rate_hz)
        p = self.params
        self.card: Any = None
        self._task: Any = None
        self._watchdog_on = False
        self._task_running = False
        self._who = f"quanser driver, {p.board} board {p.identifier!r}"
        #: The board's clock paces the loop when ``pacing`` is "board".
        self.paces_loop = p.pacing == "board"

    def resource(self) -> str:
        """The board: its type and identifier (one process opens it at a time)."""
        return f"quanser-{self.params.board}-{self.params.identifier}"

    # -- lifecycle hooks ---------------------------------------------------------------
    def _open(self) -> None:
        hw = hil_api()
        p = self.params
        self._hw = hw
        self._HILError = hw.HILError
        self._v_per_amp, self._vmax = amplifier_scale(self._who, self.device, p)
        self._enc_ch = _u32([p.encoder_channel])
        self._ao_ch = _u32([p.analog_channel])
        self._counts = array("i", [0])
        self._volts = array("d", [0.0])
        self._zero = array("d", [0.0])
        self._enc_sign = p.encoder_sign
        card = hw.HIL()
        try:
            card.open(p.board, p.identifier)
        except self._HILError as exc:
            raise DriverUnavailable(f"{self._who}: cannot open the board: "
                                    f"{self._message(exc)}") from exc
        self.card = card
        try:
            if p.card_options:
                card.set_card_specific_options(p.card_options,
                                               getattr(hw, "MAX_STRING_LENGTH", 1024))
            card.set_encoder_quadrature_mode(self._enc_ch, 1, array("i", [_ENCODER_4X]))
            card.set_encoder_counts(self._enc_ch, 1, array("i", [0]))
            card.write_analog(self._ao_ch, 1, self._zero)
            card.watchdog_set_analog_expiration_state(self._ao_ch, 1, self._zero)
            self._set_digital_expiry(card, hw)
            if p.pacing == "board":
                buffered = max(2, math.ceil(0.01 * self.rate_hz))  # 10 ms of backlog
                self._task = card.task_create_encoder_reader(buffered, self._enc_ch, 1)
        except self._HILError as exc:
            self._release()
            raise DriverError(f"{self._who}: set-up failed: {self._message(exc)}") from exc

    def _set_digital_expiry(self, card: Any, hw: Any) -> None:
        """Q8-series: every digital line tristate on expiry, or the analog outputs keep
        their last voltage when the watchdog expires."""
        lines = Q8_SERIES_DIGITAL_LINES.get(self.params.board)
        if lines is None:
            return
        if self.params.digital_lines >= 0:
            lines = self.params.digital_lines
        state = getattr(getattr(hw, "DigitalState", None), "TRISTATE", _TRISTATE)
        card.watchdog_set_digital_expiration_state(_u32(list(range(lines))), lines,
                                                   array("i", [state] * lines))

    def _enable(self) -> None:
        p = self.params
        card = self.card
        try:
            if self._task_running:  # a safe() that could not stop it
                card.task_stop(self._task)
                self._task_running = False
            if card.watchdog_is_expired():
                card.watchdog_clear()
            card.watchdog_start(p.watchdog)
            self._watchdog_on = True
            if self._task is not None:
                samples = getattr(self._hw.HIL, "INFINITE", 2**31 - 1)  # until stopped
                card.task_start(self._task, p.clock, self.rate_hz, samples)
        except self._HILError as exc:
            raise DriverError(f"{self._who}: cannot start: {self._message(exc)}") from exc
        self._task_running = self._task is not None

    def _safe(self) -> None:
        """0 V on the amplifier command, the watchdog and the task stopped; after an
        expiry the card is cleared first (it refuses output until then). Each step
        alone; the watchdog is stopped only once 0 V is written (else it stays armed,
        to drop the output itself)."""
        card = self.card
        if card is None:
            return
        try:
            if card.watchdog_is_expired():
                # the board has put the expiration states (0 V); allow output again
                card.watchdog_clear()
        except self._HILError as exc:
            log.warning("%s: safe(): clearing the expired watchdog failed: %s", self._who,
                        self._message(exc))
        zeroed = True
        try:
            card.write_analog(self._ao_ch, 1, self._zero)
        except self._HILError as exc:
            zeroed = False
            log.warning("%s: safe(): writing 0 V failed: %s", self._who, self._message(exc))
        if self._watchdog_on and zeroed:
            try:
                card.watchdog_stop()
                self._watchdog_on = False
            except self._HILError as exc:
                log.warning("%s: safe(): stopping the watchdog failed: %s", self._who,
                            self._message(exc))
        if self._task_running:
            try:
                card.task_stop(self._task)
                self._task_running = False
            except self._HILError as exc:
                log.warning("%s: safe(): stopping the encoder task failed: %s", self._who,
                            self._message(exc))

    def _close(self) -> None:
        self._release()

    def _release(self) -> None:
        card, self.card = self.card, None
        if card is None:
            return
        try:
            if self._task is not None:
                card.task_delete(self._task)
                self._task = None
        except self._HILError as exc:
            log.warning("%s: deleting the encoder task failed: %s", self._who,
                        self._message(exc))
        try:
            card.close()
        except self._HILError as exc:
            log.warning("%s: closing the board failed: %s", self._who, self._message(exc))

    @staticmethod
    def _message(exc: Any) -> str:
        try:
            return f"{exc.get_error_message()} (HIL error {exc.error_code})"
        except Exception:
            return f"HIL error {getattr(exc, 'error_code', exc)!r}"

    # -- the per-tick path -------------------------------------------------------------
    def read(self, t_ns: int) -> int:
        card = self.card
        counts = self._counts
        try:
            if self._task is not None:
                # blocks until the board takes the sample; 0 samples: the task stopped
                if card.task_read_encoder(self._task, 1, counts) != 1:
                    raise DriverFault(f"{self._who}: the encoder reader task returned no "
                                      f"sample (it has stopped)")
            else:
                card.read_encoder(self._enc_ch, 1, counts)
            alive = card.watchdog_reload()
        except self._HILError as exc:
            raise DriverFault(f"{self._who}: encoder read failed: {self._message(exc)}") \
                from exc
        if not alive:
            raise DriverFault(f"{self._who}: the board watchdog had expired (more than "
                              f"{self.params.watchdog:g} s without a reload): the board put "
                              f"0 V on the output")
        return counts[0] * self._enc_sign

    def write(self, current: float) -> None:
        v = current * self._v_per_amp
        vmax = self._vmax
        if v > vmax:
            v = vmax
        elif v < -vmax:
            v = -vmax
        self._volts[0] = v
        try:
            self.card.write_analog(self._ao_ch, 1, self._volts)
        except self._HILError as exc:
            raise DriverFault(f"{self._who}: analog write failed: {self._message(exc)}") \
                from exc
