"""Shared fixtures: configs, a CLI runner that starts the real ``hapticd`` executable."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from serial_board import build, toolchain_missing

from hapticd.config import load_config

# The console script installed next to this interpreter, as a user would run it.
HAPTICD = Path(sys.executable).with_name("hapticd")
# The command that starts it (the module, where no console script is installed).
EXE = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]

# Device locks (hapticd.drivers.device_lock) of this test session's own, for it and the
# processes it starts: two test runs on one machine must not lock each other's fake
# boards.
_LOCKS = Path(tempfile.mkdtemp(prefix="hapticd-test-locks-"))
os.environ.setdefault("HAPTICD_LOCK_DIR", str(_LOCKS))


@pytest.fixture
def sim_config():
    """The bundled paper-simulation config."""
    return load_config()


def run_cli(*args: str, cwd: Path | str | None = None, timeout: float = 120,
            env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``hapticd ARGS`` as a separate process; returns the completed process."""
    exe = [str(HAPTICD)] if HAPTICD.exists() else [sys.executable, "-m", "hapticd"]
    full_env = dict(os.environ, **(env or {}))
    return subprocess.run(exe + list(args), cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=full_env)


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The board firmware and its simavr harness (tests/serial_board.py), built once per
    test module: skipped without the AVR toolchain, failed instead under
    ``HAPTICD_REQUIRE_FIRMWARE=1`` (CI must run these)."""
    from serial_board import build, toolchain_missing

    missing = toolchain_missing()
    if missing:
        if os.environ.get("HAPTICD_REQUIRE_FIRMWARE") == "1":
            pytest.fail(f"{missing} (HAPTICD_REQUIRE_FIRMWARE=1: CI must run these)")
        pytest.skip(missing)
    return build(tmp_path_factory.mktemp("firmware"))
