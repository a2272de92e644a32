"""What every ``hapticd`` command shares: the error line and its exit status, loading
a config by path or by the name of a bundled one, ``--json`` output, and the shell
completion of config names and ``--set`` keys."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:  # the config (yaml, the driver table) loads only for commands that need it
    from hapticd.config import Config

__all__ = ["fail", "load", "with_options", "interrupt_on_sigterm", "interrupted_by", "CONFIG_ARG", "SET_OPT", "JSON_OPT", "plain", "emit_json"]


def fail(message: str, code: int = 2) -> None:
    click.echo(f"hapticd: error: {message}".replace("\n", "\n  "), err=True)
    sys.exit(code)


_SIGNALLED: list[int] = []  # the signal that interrupted the command, if one did


def _interrupt(signum: int, _frame: object) -> None:
    _SIGNALLED.append(signum)
    raise KeyboardInterrupt


def interrupt_on_sigterm() -> None:
    """SIGTERM as KeyboardInterrupt: a command unwinds as it does for Ctrl-C, so its
    clean-up runs (no temporary file left, a pool's workers ended). Commands that stop
    in their own way (run, serve, sim-drive) install their own handler."""
    import signal

    signal.signal(signal.SIGTERM, _interrupt)


def interrupted_by() -> int | None:
    """The signal (SIGTERM) that raised the KeyboardInterrupt, None for a Ctrl-C."""
    return _SIGNALLED[0] if _SIGNALLED else None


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
        return load_config(path, expand_overlays(overrides))
    except ConfigError as exc:
        fail(str(exc) + "\nnothing was run")
    raise AssertionError  # unreachable


def expand_overlays(overrides: tuple[str, ...]) -> tuple[str, ...]:
    """``--set FILE.yaml`` (no ``=``: a YAML file of sections, e.g. what ``hapticd tune``
    writes) as one ``--set section.key=value`` per key of the file, in its order; other
    overrides as they are."""
    from hapticd.config import ConfigError
    from hapticd.schema import yaml_scalar
    from hapticd.yamlsafe import YamlRefused, load_yaml, read_config_text

    out: list[str] = []
    for text in overrides:
        if "=" in text or not text.endswith((".yaml", ".yml")):
            out.append(text)
            continue
        try:
            data = load_yaml(read_config_text(text))
        except OSError as exc:
            raise ConfigError([f"--set {text}: cannot read overlay: "
                               f"{exc.strerror or exc}"]) from None
        except YamlRefused as exc:
            raise ConfigError([f"--set {text}: {exc}"]) from None
        if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
            raise ConfigError([f"--set {text}: an overlay is a mapping of sections, each a "
                               f"mapping of keys (e.g. estimator: {{alpha: 13}})"])
        out.extend(f"{section}.{key}={yaml_scalar(value)}"
                   for section, keys in data.items() for key, value in keys.items())
    return tuple(out)


def with_options(overrides: tuple[str, ...], options: list[tuple[str, str, str | None]]
                 ) -> tuple[str, ...]:
    """``overrides`` plus the config keys the command's own options set
    (:func:`hapticd.options.with_options`): a key given both ways, differently, is one
    line naming the option that sets it, exit 2."""
    from hapticd.config import ConfigError
    from hapticd.options import with_options as merge

    try:
        return merge(overrides, options)
    except ConfigError as exc:
        fail(str(exc))
    raise AssertionError  # unreachable


# -- shell completion (docs/tutorials/wall-hit.md): config names, --set keys ----------------------
def complete_config(ctx: click.Context, param: click.Parameter, incomplete: str) -> list:
    """The bundled config names, and files (the shell completes those itself)."""
    from click.shell_completion import CompletionItem

    from hapticd.config import bundled_configs

    names = [CompletionItem(n, help=f"bundled config ({p.name})")
             for n, p in bundled_configs().items() if n.startswith(incomplete)]
    return names + [CompletionItem(incomplete, type="file")]


def complete_set(ctx: click.Context, param: click.Parameter, incomplete: str) -> list:
    """``section.key=`` for every key of the config on the command line (default: the
    bundled sim config), with its value there once the ``=`` is typed."""
    from click.shell_completion import CompletionItem

    from hapticd.config import ConfigError, bundled_configs, load_config

    config = ctx.params.get("config") or _config_word()
    try:
        path = bundled_configs().get(config, config) if config else None
        flat = load_config(path).flat()
    except (ConfigError, OSError):
        from hapticd.config import config_from_dict
        flat = config_from_dict({}).flat()
    key, eq, _ = incomplete.partition("=")
    if eq:
        return [CompletionItem(f"{key}={flat[key]}")] if key in flat else []
    return [CompletionItem(f"{k}=", help=f"now {v}") for k, v in flat.items()
            if k.startswith(incomplete)]


def _config_word() -> str | None:
    """The config named on the command line being completed. click leaves the CONFIG
    argument unparsed while an option waits for its value (``run sim --set <TAB>``), so
    look at the words: the first that names a bundled config or a YAML file."""
    import os
    import shlex

    from hapticd.config import bundled_configs

    try:
        words = shlex.split(os.environ.get("COMP_WORDS", ""))
    except ValueError:
        return None
    names = bundled_configs()
    for word in words[1:]:
        if word in names or (word.endswith((".yaml", ".yml")) and Path(word).is_file()):
            return word
    return None


CONFIG_ARG = click.argument("config", required=False, metavar="[CONFIG]",
                            shell_complete=complete_config)
SET_OPT = click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                       shell_complete=complete_set,
                       help="Override a config value (repeatable), e.g. "
                            "--set estimator.alpha=13; or every key of a YAML overlay "
                            "of sections, e.g. --set tuned.yaml (what hapticd tune "
                            "writes).")


# -- --json: one JSON document on stdout, for scripts --------------------------------
JSON_OPT = click.option("--json", "as_json", is_flag=True,
                        help="Print the result as one JSON document on stdout (for "
                             "scripts); messages and warnings still go to stderr.")


def plain(value: Any) -> Any:
    """``value`` as JSON-able data: dataclasses as dicts, paths as strings, numpy
    scalars and arrays as numbers and lists, non-finite floats as null. numpy is never
    imported here: its values are recognised by their ``item``/``tolist`` methods."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if hasattr(value, "tolist"):  # a numpy array or scalar
        return plain(value.tolist())
    return str(value)


def emit_json(doc: Any) -> None:
    """Print ``doc`` (see :func:`plain`) as one indented JSON document."""
    click.echo(json.dumps(plain(doc), indent=2, allow_nan=False))
