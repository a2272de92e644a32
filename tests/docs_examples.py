"""The documentation's examples as data: every fenced ``sh`` and ``python`` block of
README.md and docs/**/*.md, with what the page says about it.

The convention (docs/reference/examples.md says it for writers):

* a ```` ```sh ```` block is commands a user types, run by bash (``set -eo pipefail``)
  from a temporary directory that holds a copy of the repository's ``configs/``,
  ``benchmarks/``, ``docs/`` and ``systemd/``, with hapticd and every extra installed;
  a ```` ```python ```` block runs there too, the page's Python blocks in one namespace,
  in order, after the sh blocks above them;
* ``<!-- norun: REASON -->`` on the line before a block: not run (real hardware, a second
  terminal, minutes long); the reason is said;
* ``<!-- exit: N -->`` before an sh block: it must end with exit status N (a refusal);
* ``<!-- output -->`` before a ```` ```text ```` block: the output (stdout and stderr) of
  the nearest runnable block above it, where ``...`` stands for any text and a run of
  blanks for one blank (blanks at line ends do not count);
* the set-up steps of a clone (``python3 -m venv``, ``. .venv/bin/activate``, ``pip install
  .`` or ``'.[extra]'``) are skipped: the test environment is that already.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNNABLE = ("sh", "python")
_FENCE = re.compile(r"^(?P<indent>\s*)(?P<ticks>`{3,})(?P<lang>[\w+-]*)\s*$")
_MARK = re.compile(r"^\s*<!--\s*(?P<key>norun|exit|output)\s*(?::\s*(?P<value>.*?))?\s*-->\s*$")
# Clone set-up a test environment has done already (a part of an `&&` chain, or a line).
_SETUP = re.compile(r"^(python3? -m venv \S+|\. \S*/bin/activate|source \S*/bin/activate|"
                    r"(python3? -m )?pip install (--quiet )?(\.|'\.\[[\w,]+\]'|\"\.\[[\w,]+\]\"))$")


@dataclasses.dataclass
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    norun: str | None = None  # the reason, when not run
    exit: int = 0
    output: str | None = None  # the shown output to check, if any
    output_line: int = 0

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    @property
    def runnable(self) -> bool:
        return self.lang in RUNNABLE and self.norun is None


class PageError(ValueError):
    """A page breaks the convention (a marker that marks nothing, a norun without reason)."""


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def parse(page: Path) -> list[Block]:
    """The fenced blocks of a page with their markers; raise PageError on a stray marker."""
    lines = page.read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    pending: dict[str, tuple[str | None, int]] = {}
    i = 0
    while i < len(lines):
        mark = _MARK.match(lines[i])
        fence = _FENCE.match(lines[i])
        if mark:
            key, value = mark["key"], mark["value"]
            if key == "norun" and not value:
                raise PageError(f"{page}:{i + 1}: <!-- norun: --> needs a reason")
            pending[key] = (value, i + 1)
            i += 1
            continue
        if fence:
            indent, ticks = fence["indent"], fence["ticks"]
            body, j = [], i + 1
            while j < len(lines) and not re.match(rf"^\s*{ticks}\s*$", lines[j]):
                body.append(lines[j][len(indent):] if lines[j].startswith(indent) else lines[j])
                j += 1
            block = Block(page, i + 1, fence["lang"], "\n".join(body) + "\n")
            if "norun" in pending:
                block.norun = pending.pop("norun")[0]
            if "exit" in pending:
                value, at = pending.pop("exit")
                if block.lang != "sh" or not (value or "").strip().isdigit():
                    raise PageError(f"{page}:{at}: <!-- exit: N --> goes before an sh block")
                block.exit = int(value)
            if "output" in pending:
                _, at = pending.pop("output")
                shown = [b for b in blocks if b.runnable]
                if block.lang != "text" or not shown:
                    raise PageError(f"{page}:{at}: <!-- output --> goes before a text block "
                                    f"that follows a runnable block")
                shown[-1].output, shown[-1].output_line = block.code, block.line
            blocks.append(block)
            i = j + 1
            continue
        if lines[i].strip() and pending:
            key, (_, at) = next(iter(pending.items()))
            raise PageError(f"{page}:{at}: <!-- {key} --> is not right before a fenced block")
        i += 1
    if pending:
        key, (_, at) = next(iter(pending.items()))
        raise PageError(f"{page}:{at}: <!-- {key} --> marks no block")
    return blocks


def shell_script(code: str) -> str:
    """An sh block as bash runs it: the clone's set-up steps left out."""
    out = []
    for line in code.splitlines():
        parts = [p for p in line.split(" && ") if not _SETUP.match(p.strip())]
        out.append(" && ".join(parts))
    return "\n".join(out) + "\n"


def matches(shown: str, actual: str) -> bool:
    """Does ``actual`` output match the shown one? ``...`` is any text; a run of blanks is
    one blank (a table's columns widen with its widest cell); blanks at line ends and
    blank lines around the output do not count."""
    def norm(text: str) -> str:
        lines = (re.sub(r"[ \t]+", " ", line).rstrip() for line in text.strip("\n").splitlines())
        return "\n".join(lines).strip("\n")
    pattern = ".*?".join(re.escape(part) for part in norm(shown).split("..."))
    return re.fullmatch(pattern, norm(actual), re.DOTALL) is not None
