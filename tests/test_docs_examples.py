"""Every example of the documentation runs as shown (tests/docs_examples.py has the
convention): each page's ``sh`` and ``python`` blocks in order, from a temporary directory
of its own, their shown output checked where the page marks it."""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import traceback
from pathlib import Path

import pytest

from docs_examples import ROOT, PageError, matches, pages, parse, shell_script

BLOCK_TIMEOUT = 120  # s; an example is meant to take a few
COPIED = ("configs", "benchmarks", "docs", "systemd")


def _page_id(page: Path) -> str:
    return str(page.relative_to(ROOT))


def _pages_with_examples() -> list[Path]:
    """The pages with a runnable block (and any the parser refuses, to say why)."""
    out = []
    for page in pages():
        try:
            if any(b.runnable for b in parse(page)):
                out.append(page)
        except PageError:
            out.append(page)
    return out


def _workdir(tmp_path: Path) -> Path:
    """A directory that looks like a clone to the examples, and writes nothing into it."""
    work = tmp_path / "clone"
    work.mkdir()
    for name in COPIED:
        shutil.copytree(ROOT / name, work / name, ignore=shutil.ignore_patterns("__pycache__"))
    return work


def _run_sh(block, work: Path, env: dict) -> tuple[int, str]:
    script = "set -eo pipefail\n" + shell_script(block.code)
    proc = subprocess.Popen(["bash", "-c", script], cwd=work, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=BLOCK_TIMEOUT)
    except subprocess.TimeoutExpired:
        out = f"(timed out after {BLOCK_TIMEOUT} s)"
        proc.returncode = -1
    finally:  # whatever the block left in the background
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    return proc.returncode, out


def _run_python(block, namespace: dict) -> tuple[int, str]:
    out = io.StringIO()
    status = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        try:
            exec(compile(block.code, block.where, "exec"), namespace)
        except Exception:
            traceback.print_exc(file=out)
            status = 1
    return status, out.getvalue()


@pytest.mark.parametrize("page", _pages_with_examples(), ids=_page_id)
def test_page_examples_run(page, tmp_path, monkeypatch):
    blocks = [b for b in parse(page) if b.runnable]
    work = _workdir(tmp_path)
    bindir = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get("PATH", ""),
               MPLBACKEND="Agg", COLUMNS="100")
    env.pop("HAPTICD_SOCKET", None)
    monkeypatch.chdir(work)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": "__main__"}
    for block in blocks:
        if block.lang == "sh":
            status, out = _run_sh(block, work, env)
        else:
            status, out = _run_python(block, namespace)
        assert status == block.exit, (
            f"{block.where}: exit status {status}, the page expects {block.exit}:\n"
            f"{block.code}\n--- output ---\n{out}")
        if block.output is not None:
            assert matches(block.output, out), (
                f"{block.where}: output differs from the one shown at line "
                f"{block.output_line}:\n--- shown ---\n{block.output}\n--- actual ---\n{out}")
    if "matplotlib.pyplot" in sys.modules:  # the page's figures, in this process
        sys.modules["matplotlib.pyplot"].close("all")


def test_pages_follow_the_convention():
    """Markers mark blocks, a norun says why, and each page's examples are counted."""
    run = norun = 0
    for page in pages():
        try:
            blocks = parse(page)
        except PageError as exc:
            pytest.fail(str(exc))
        run += sum(b.runnable for b in blocks)
        norun += sum(b.lang in ("sh", "python") and b.norun is not None for b in blocks)
    print(f"documentation examples: {run} run, {norun} not run (norun)")
    assert run > 0


def test_readme_commands_are_what_ci_runs():
    """The README's two commands are the ones `.ci/run` runs in a fresh clone."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "pip install . && hapticd run" in readme
    assert "pip install '.[test]' && pytest" in readme
    for line in ("pip install .", "hapticd run", "pip install '.[test]'", "pytest"):
        assert any(l.strip().startswith(line) or f"&& {line})" in l
                   for l in ci.splitlines()), line


def test_the_runner_checks_output():
    """`...` stands for any text, and a different figure is a mismatch."""
    assert matches("wall time ...\nfault none", "wall time 0.02 s (44x)\nfault none  \n")
    assert not matches("E final -239 mJ", "E final -238 mJ")
    assert shell_script("python3 -m venv .venv && . .venv/bin/activate && pip install . "
                        "&& hapticd run\npip install '.[fast]'\n") == "hapticd run\n\n"


def test_markers_that_mark_nothing_are_refused(tmp_path):
    """A norun without a reason, or a marker not right before a block, is an error of
    the page, not a silently skipped (or silently run) example."""
    cases = {
        "<!-- norun: -->\n```sh\nhapticd run\n```\n": "needs a reason",
        "<!-- norun: hardware -->\nsome text\n```sh\nhapticd run\n```\n": "not right before",
        "```sh\nhapticd run\n```\n<!-- output -->\n```sh\nls\n```\n": "goes before a text block",
        "<!-- exit: 2 -->\n```python\nprint(1)\n```\n": "goes before an sh block",
        "text\n<!-- norun: at the end -->\n": "marks no block",
    }
    for text, why in cases.items():
        page = tmp_path / "page.md"
        page.write_text(text, encoding="utf-8")
        with pytest.raises(PageError, match=why):
            parse(page)


def test_blocks_carry_their_markers(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("<!-- norun: a second terminal -->\n```sh\nhapticd serve\n```\n\n"
                    "<!-- exit: 2 -->\n```sh\nhapticd run --set x=1\n```\n\n"
                    "<!-- output -->\n```text\nhapticd: error: ...\n```\n\n"
                    "* in a list:\n\n    ```python\n    print(2)\n    ```\n",
                    encoding="utf-8")
    serve, bad, shown, listed = parse(page)
    assert serve.norun == "a second terminal" and not serve.runnable
    assert bad.exit == 2 and bad.output == "hapticd: error: ...\n" and bad.runnable
    assert shown.lang == "text" and not shown.runnable
    assert listed.code == "print(2)\n" and listed.runnable


_SHELL_OPERATORS = {"&&", "||", "|", ";", "&", ">", ">>", "<", "2>&1"}


def _hapticd_lines(code: str):
    """Each `hapticd ...` command of an sh block, as its arguments (continuation lines
    joined, shell operators and what follows them cut off)."""
    import shlex

    text = code.replace("\\\n", " ")
    for line in text.splitlines():
        line = line.split(" #")[0].strip()
        if not line or "$(" in line or "<" in line.replace("<SDK>", "").replace("<version>", ""):
            continue
        try:
            words = shlex.split(line)
        except ValueError:
            continue
        segment: list[str] = []
        for word in [*words, ";"]:
            if word not in _SHELL_OPERATORS:
                segment.append(word)
                continue
            while segment and re.fullmatch(r"\w+=\S*", segment[0]):  # VAR=value cmd
                segment = segment[1:]
            if len(segment) > 1 and segment[0] == "hapticd":
                yield segment[1:]
            segment = []


def _cli_problem(args: list[str]) -> str | None:
    """Why click would refuse ``hapticd ARGS`` before running anything, or None."""
    import click

    from hapticd.cli.main import main

    cmd, rest, name = main, list(args), "hapticd"
    while isinstance(cmd, click.Group) and rest and not rest[0].startswith("-"):
        sub = cmd.get_command(click.Context(cmd), rest[0])
        if sub is None:
            return f"{name} has no command {rest[0]!r}"
        cmd, name, rest = sub, f"{name} {rest[0]}", rest[1:]
    try:
        cmd.make_context(name, rest)
    except click.exceptions.Exit:
        pass  # --help, --version
    except click.UsageError as exc:
        return f"{name} {' '.join(rest)}: {exc}"
    return None


def test_every_hapticd_command_shown_parses():
    """Run or not, every `hapticd ...` line of an sh block names a real command with
    options it takes (click parses it without running it), so a norun example cannot
    drift from the CLI either."""
    assert _cli_problem(["run", "--no-such-option"]) and _cli_problem(["sesion", "start"])
    assert _cli_problem(["session", "start", "--pc", "on", "--wait"]) is None
    bad = []
    for page in pages():
        for block in parse(page):
            if block.lang == "sh":
                bad += [f"{block.where}: {why}" for args in _hapticd_lines(block.code)
                        if (why := _cli_problem(args))]
    assert not bad, "\n".join(bad)
