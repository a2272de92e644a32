"""The live line of a watched session (``hapticd session watch``, ``session start
--wait``): what the loop does now, from the daemon's status."""

from __future__ import annotations

import math
import sys
import time

import click

from hapticd.control.flags import PC_ON

__all__ = ["LiveLine"]


class LiveLine:
    """The session as it runs, on stderr: state, tick, x, f_e, E and whether the PC is
    correcting. On a terminal one line rewritten in place ~10 times a second; else (a
    pipe, a log) a line a second."""

    def __init__(self, every: float = 1.0):
        self.tty = sys.stderr.isatty()
        self.every = every
        self.clock = time.monotonic
        self.last = -math.inf
        self.open = False

    @staticmethod
    def text(r: dict) -> str | None:
        p = (r.get("session") or {}).get("progress") or {}
        if "tick" not in p:
            return None
        pc = "PC off" if not int(p.get("flags", 0)) & PC_ON else \
            "PC active" if p.get("v_c") else "PC idle"
        return (f"{r['state']}: tick {p['tick']}, x {p['x'] * 1e3:+.3f} mm, f "
                f"{p['f_e']:.3f} N, E {p['E'] * 1e3:+.3f} mJ, {pc}")

    def show(self, r: dict) -> None:
        text = self.text(r)
        if text is None or (not self.tty and self.clock() - self.last < self.every):
            return
        self.last = self.clock()
        if self.tty:
            click.echo(f"\r{text}\x1b[K", nl=False, err=True)
            self.open = True
        else:
            click.echo(text, err=True)

    def say(self, text: str) -> None:
        self.end()
        click.echo(text, err=True)

    def end(self) -> None:
        if self.open:
            click.echo("", err=True)
            self.open = False
