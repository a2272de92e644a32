"""The ``hapticd`` command line. Thin: parses, calls the modules, prints.

This module only gathers the commands; each group of them lives in its own module
(:mod:`hapticd.cli.run`, :mod:`hapticd.cli.logs`, :mod:`hapticd.cli.daemon`), and each
command imports the heavy parts (numpy, matplotlib, a driver) only when it runs, so
that ``hapticd --help``, ``status`` and the other clients of the daemon start fast.
"""

from __future__ import annotations

import os
import signal
import sys

# One BLAS thread: numpy's worker threads would otherwise compete with the loop on a
# 2-core machine. Must be set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import click  # noqa: E402

from hapticd import __version__  # noqa: E402
from hapticd.cli.daemon import DAEMON_COMMANDS  # noqa: E402
from hapticd.cli.estimators import ESTIMATOR_COMMANDS  # noqa: E402
from hapticd.cli.identify import IDENTIFY_COMMANDS  # noqa: E402
from hapticd.cli.logs import LOG_COMMANDS  # noqa: E402
from hapticd.cli.run import RUN_COMMANDS  # noqa: E402
from hapticd.cli.sweep import SWEEP_COMMANDS  # noqa: E402
from hapticd.cli.tune import TUNE_COMMANDS  # noqa: E402
from hapticd.output import ReaderGone, reader_gone, stdout_closed  # noqa: E402

__all__ = ["main"]


class Hapticd(click.Group):
    """The command group, with one style for every error: a usage error (a bad option
    or value, which click finds) is ``hapticd: error: ...`` like hapticd's own, exit
    status 2; an interrupted command exits 128 + the signal (130 for SIGINT, 143 for
    SIGTERM), never 1 ("ended in a fault"); a closed pipe from the reader of the output
    (``| head``) exits quietly, 141 (128 + SIGPIPE), as coreutils do."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:  # here, not in main(): click's main turns EPIPE into exit status 1
            return super().invoke(ctx)
        except BrokenPipeError as exc:  # the reader of our output left (`| head`): quiet
            if isinstance(exc, ReaderGone) or stdout_closed():
                reader_gone()
            raise  # another pipe (a daemon's socket): not the reader's doing

    def main(self, *args, **kwargs):  # type: ignore[override]
        from hapticd.cli.common import fail, interrupt_on_sigterm, interrupted_by

        kwargs["standalone_mode"] = False
        interrupt_on_sigterm()
        try:
            code = super().main(*args, **kwargs)
        except click.exceptions.NoArgsIsHelpError as exc:  # a group without a command
            click.echo(exc.ctx.get_help(), err=True)
            sys.exit(2)
        except click.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "hapticd"
            message = exc.format_message().rstrip(".")
            message = message[:1].lower() + message[1:]
            fail(f"{where[len('hapticd '):] + ': ' if ' ' in where else ''}{message} "
                 f"(see: {where} --help)")
        except click.ClickException as exc:
            fail(exc.format_message(), exc.exit_code)
        except (click.Abort, KeyboardInterrupt):
            signum = interrupted_by() or signal.SIGINT
            click.echo(f"hapticd: interrupted by {signal.Signals(signum).name}", err=True)
            sys.exit(128 + signum)
        sys.exit(code if isinstance(code, int) else 0)


@click.group(cls=Hapticd, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hapticd")
def main() -> None:
    """hapticd: Levant's differentiator + ΔP passivity control for a 1-DOF haptic device.

    CONFIG is a YAML file or the name of a bundled config (default: sim, the paper's
    simulation).
    """


# run, config, sim-drive; zwidth (Z-width maps); replay, resim, plot, info, export,
# recover: the commands that work on logs; identify (a device model from a log); serve,
# and the clients of a running daemon: session, status, estop, fault, shutdown;
# estimators, the estimator bench; bringup and tune (from a new device to tuned gains).
for _command in (*RUN_COMMANDS, *SWEEP_COMMANDS, *LOG_COMMANDS, *IDENTIFY_COMMANDS,
                 *DAEMON_COMMANDS, *ESTIMATOR_COMMANDS, *TUNE_COMMANDS):
    main.add_command(_command)

if __name__ == "__main__":
    main()
