"""What every ``hapticd`` command shares: the error line and its exit status, and loading
a config by path or by the name of a bundled one."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:  # the config (yaml, the driver table) loads only for commands that need it
    from hapticd.config import Config

__all__ = ["fail", "load", "CONFIG_ARG", "SET_OPT"]


def fail(message: str, code: int = 2) -> None:
    click.echo(f"hapticd: error: {message}".replace("\n", "\n  "), err=True)
    sys.exit(code)


def load(config: str | None, overrides: tuple[str, ...]) -> Config:
    """A config by path, or by the name of a bundled one (``sim``); validated."""
    from hapticd.config import ConfigError, bundled_configs, load_config

    path = config
    try:
        exists = config is None or Path(config).exists()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        fail(f"{config[:200]}: cannot read config: {getattr(exc, 'strerror', None) or exc}"
             f"\nnothing was run")
    if not exists:
        bundled = bundled_configs()
        if config in bundled:
            path = str(bundled[config])
        else:
            fail(f"{config}: no such config file (bundled configs: "
                  f"{', '.join(bundled)})")
    try:
        return load_config(path, overrides)
    except ConfigError as exc:
        fail(str(exc) + "\nnothing was run")
    raise AssertionError  # unreachable


CONFIG_ARG = click.argument("config", required=False, metavar="[CONFIG]")
SET_OPT = click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                       help="Override a config value (repeatable), e.g. "
                            "--set estimator.alpha=13.")
