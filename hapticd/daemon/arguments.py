"""What each control-socket command accepts in ``args``, declared once and checked
before the daemon acts (:func:`check_request`).

A wrong type, an out-of-range number, an over-long text or an unknown argument is a
``bad_request`` naming the argument and what is allowed; an unknown command is
``unknown_command``. ``null`` is always allowed and means "not given" (the CLI sends it).
The numbers a session's config takes (``duration``) are also checked again, with the
rest of the session's config, by :func:`hapticd.config.config_from_dict`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from hapticd.control.params import ProtocolSection
from hapticd.daemon.protocol import ControlError

__all__ = ["Arg", "REQUESTS", "check_request"]

MAX_SET = 64  # --set items in one session.start
MAX_TEXT = 4096  # characters in one text argument


@dataclasses.dataclass(frozen=True)
class Arg:
    """One argument: ``kind`` is "text", "number", "choice" or "texts" (a list of text)."""

    kind: str
    choices: tuple[str, ...] = ()
    gt: float | None = None
    ge: float | None = None  # instead of gt, where the config's key allows its bound
    le: float | None = None
    max_len: int = MAX_TEXT
    max_items: int = MAX_SET

    def check(self, cmd: str, name: str, value: Any) -> Any:
        def refuse(allowed: str) -> ControlError:
            got = type(value).__name__ if not isinstance(value, (int, float, str)) \
                or isinstance(value, bool) else repr(value)[:60]
            return ControlError("bad_request", f"{cmd}: args.{name} must be {allowed}, "
                                f"got {got}")
        if self.kind == "choice":
            if not isinstance(value, str) or value not in self.choices:
                raise refuse("one of " + ", ".join(repr(c) for c in self.choices))
        elif self.kind == "text":
            if not isinstance(value, str) or len(value) > self.max_len:
                raise refuse(f"a string of at most {self.max_len} characters")
        elif self.kind == "texts":
            if not isinstance(value, list) or len(value) > self.max_items or not all(
                    isinstance(v, str) and len(v) <= self.max_len for v in value):
                raise refuse(f"a list of at most {self.max_items} strings "
                             f"(SECTION.KEY=VALUE) of at most {self.max_len} characters")
        elif self.kind == "number":
            low = f">= {self.ge:g}" if self.ge is not None else f"> {self.gt:g}"
            allowed = f"a number {low} and <= {self.le:g}"
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise refuse(allowed)
            try:
                number = float(value)
            except OverflowError:
                raise refuse(allowed) from None
            above = number >= self.ge if self.ge is not None else number > self.gt
            if not math.isfinite(number) or not above or not number <= self.le:
                raise refuse(allowed)
            return number
        return value


def _range_of(cls: Any, name: str) -> dict[str, float]:
    """The config's own range for a key, so the socket and the YAML agree (duration:
    0 is an interactive session until stopped; the config refuses it for the others)."""
    meta = {f.name: f.metadata for f in dataclasses.fields(cls)}[name]
    if meta["gt"] is not None:
        return {"gt": meta["gt"], "le": meta["le"]}
    return {"ge": meta["ge"], "le": meta["le"]}


def _protocols() -> tuple[str, ...]:
    """protocol.kind's choices, also spelt with '-' (``wall-hit``) as the CLI does."""
    kinds = {f.name: f.metadata for f in dataclasses.fields(ProtocolSection)}["kind"]["choices"]
    return tuple(kinds) + tuple(k.replace("_", "-") for k in kinds if "_" in k)


# command -> {argument: Arg}
REQUESTS: dict[str, dict[str, Arg]] = {
    "status": {},
    "session.start": {
        "protocol": Arg("choice", choices=_protocols()),
        "pc": Arg("choice", choices=("on", "off")),
        "duration": Arg("number", **_range_of(ProtocolSection, "duration")),
        "set": Arg("texts"),
    },
    "session.stop": {},
    "estop": {"reason": Arg("text", max_len=500)},
    "fault.clear": {},
    "shutdown": {},
}


def check_request(cmd: str, args: dict) -> dict:
    """``args`` checked against what ``cmd`` declares; the arguments given (``null``
    left out), numbers as floats. ControlError ``bad_request``/``unknown_command``."""
    declared = REQUESTS.get(cmd)
    if declared is None:
        raise ControlError("unknown_command", f"unknown command {cmd[:60]!r}; known: "
                           f"{', '.join(REQUESTS)}")
    out = {}
    for name, value in args.items():
        arg = declared.get(name)
        if arg is None:
            raise ControlError("bad_request", f"{cmd}: unknown argument {str(name)[:60]!r} "
                               f"(arguments: {', '.join(declared) or 'none'})")
        if value is not None:
            out[name] = arg.check(cmd, name, value)
    return out
