"""Writing an output file safely: every command's output goes through :func:`write_output`.

The rules (see docs/reference/outputs.md):

* a target that exists and is not a regular file (a directory, a device node, a socket)
  is refused, never replaced; a FIFO, or ``-`` for standard output, is written in place
  where the command's format can be streamed (``stream=True``), refused otherwise;
* an input is never the target (also through a link);
* a regular file is written to a hidden temporary file beside the target (``.NAME.*.tmp``)
  and renamed into place: a reader never sees half a file; a failure, SIGINT or SIGTERM
  (which the CLI turns into an exception) removes the temporary file;
* the file's mode is the umask's (``0666 & ~umask``), as ``open()`` would create it;
* a failed write is :class:`OutputError`, one line naming the path and the cause;
* a stream whose reader closed it (``-o - | head``) is no failure: :class:`ReaderGone`
  goes up to the CLI, which leaves quietly with status 141 (:func:`reader_gone`).

Outputs derived from a log (replay, resim, recover) default to ``derived/`` beside the log
(:func:`derived_path`), so that ``hapticd plot hapticd-logs/*.mcap`` sees run logs only.
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import stat
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator, NoReturn

__all__ = ["OutputError", "STDOUT", "DERIVED_DIR", "READER_GONE", "check_target",
           "write_output", "output_dir", "derived_path", "file_mode", "ReaderGone",
           "reader_gone", "stdout_closed"]

STDOUT = "-"
READER_GONE = 128 + signal.SIGPIPE  # 141: the exit status when a stream's reader left
DERIVED_DIR = "derived"
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISFIFO, "a FIFO"))


class OutputError(ValueError):
    """An output that may not, or could not, be written: one line, path and cause."""


def derived_path(log: str | Path, suffix: str) -> Path:
    """``DIR/derived/STEM{suffix}`` for the log ``DIR/STEM.mcap``: out of the way of a
    glob of the run logs (``DIR/*.mcap``)."""
    p = Path(log)
    return p.parent / DERIVED_DIR / (p.stem + suffix)


def file_mode() -> int:
    """The mode ``open()`` gives a new file: 0666 less this process's umask."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o22)  # not in /proc: read it by setting it, and set it back
    os.umask(mask)
    return 0o666 & ~mask


def _same_file(a: str | Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == b.resolve()


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def check_target(path: str | Path, inputs: Iterable[str | Path] = (), stream: bool = False,
                 make_parent: bool = False) -> Path:
    """``path`` if it may be written (see the module's rules), else OutputError.
    ``stream``: a FIFO or ``-`` is accepted, to be written in place. ``make_parent``:
    a missing parent directory will be created (a default such as ``derived/``)."""
    if str(path) == STDOUT:
        if not stream:
            raise OutputError("-: this output cannot go to standard output (it must be "
                              "a regular file): give a file name")
        return Path(STDOUT)
    path = Path(path)
    inputs = list(inputs)
    for src in inputs:
        if _same_file(src, path):
            raise OutputError(f"{path}: is {'the' if len(inputs) == 1 else 'an'} input log; "
                              f"hapticd never writes over its input (choose another output)")
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror}") from None
    if mode is not None and not stat.S_ISREG(mode):
        if stat.S_ISFIFO(mode) and stream:
            return path
        what = "a directory; the output is a file name" if stat.S_ISDIR(mode) else \
            "a FIFO; only export's csv and npz stream into one" if stat.S_ISFIFO(mode) \
            else f"{_kind(mode)}, not a regular file; hapticd replaces only regular files"
        raise OutputError(f"{path}: is {what} (choose another output)")
    parent = path.parent
    if make_parent and not parent.exists():
        return path
    if not parent.is_dir():
        raise OutputError(f"{parent}: no such directory for the output")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{parent}: cannot write there: permission denied")
    return path


def _in_place(path: Path) -> bool:
    return str(path) == STDOUT or (path.exists() and stat.S_ISFIFO(os.stat(path).st_mode))


def write_output(path: str | Path, write: Callable[[str], None],
                 inputs: Iterable[str | Path] = (), stream: bool = False,
                 make_parent: bool = False) -> Path:
    """Check ``path`` (:func:`check_target`), then call ``write(name)`` with the file
    name to write: a temporary file beside ``path``, renamed into place with the
    umask's mode; a FIFO itself (or ``/dev/stdout`` for ``-``) when ``stream``.
    OSError from ``write`` becomes OutputError; nothing is left behind."""
    path = check_target(path, inputs, stream, make_parent)
    try:
        if _in_place(path):
            try:
                write("/dev/stdout" if str(path) == STDOUT else str(path))
            except BrokenPipeError:  # the reader went away (`| head`): not a failure
                raise ReaderGone(f"{path}: the reader closed the stream") from None
            return path
        if make_parent:
            path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        try:
            write(tmp)
            os.chmod(tmp, file_mode())
            os.replace(tmp, path)
        except BaseException:
            if os.path.lexists(tmp):
                os.remove(tmp)
            raise
    except ReaderGone:
        raise
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    return path


class ReaderGone(BrokenPipeError):
    """The reader of a stream written in place (``-``, a FIFO) closed it: not a failure
    (the CLI leaves quietly, :func:`reader_gone`)."""


def stdout_closed() -> bool:
    """Standard output is a pipe or FIFO whose reader has closed it (poll: POLLERR)."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poll.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def reader_gone() -> NoReturn:
    """The reader of a stream (standard output, a FIFO) closed it before the end, as
    ``| head`` does: what it did not read is not wanted. Leave quietly, as coreutils do:
    no message, exit status :data:`READER_GONE` (128 + SIGPIPE, what a shell shows for
    ``yes | head``). Standard output goes to /dev/null first, so that Python's flush at
    exit finds no broken pipe either."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    sys.exit(READER_GONE)


@contextmanager
def output_dir(path: str | Path, inputs: Iterable[str | Path] = (),
               make_parent: bool = False) -> Iterator[Path]:
    """A hidden temporary directory beside the output ``path`` (``.hapticd-NAME-*``), for
    a writer that must name its own files (a run writing its log); removed on the way
    out, also on an exception, SIGINT or SIGTERM. Move the result with :func:`write_output`
    (``os.replace`` of the finished file in ``write``)."""
    path = check_target(path, inputs, make_parent=make_parent)
    try:
        if make_parent:
            path.parent.mkdir(parents=True, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=f".hapticd-{path.stem}-", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        yield Path(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
