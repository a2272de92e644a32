"""Messages a user of a clone can follow: a missing optional package is named as the
package (and the extra as installed from the clone), never as ``hapticd[extra]``, which
pip cannot find where hapticd is not on an index."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from conftest import run_cli
from hapticd.logs.reader import LogFormatError, read_log
from hapticd.logs.writer import LogWriter
from test_log import some_records

ROOT = Path(__file__).resolve().parents[1]


def test_no_message_names_an_extra_of_an_indexed_hapticd():
    found = [f"{p.relative_to(ROOT)}:{n}" for d in ("hapticd", "drivers")
             for p in sorted((ROOT / d).rglob("*.py")) if p.name != "extras.py"
             for n, line in enumerate(p.read_text().splitlines(), 1)
             if re.search(r"hapticd\[\w+\]|install -U hapticd", line)]
    assert found == []


def test_a_missing_optional_package_is_named_as_the_package(tmp_path):
    log = tmp_path / "logs"
    assert run_cli("run", "--duration", "0.1", "--pc", "off", "--out", str(log)).returncode == 0
    (tmp_path / "hide" / "scipy").mkdir(parents=True)
    (tmp_path / "hide" / "scipy" / "__init__.py").write_text("raise ImportError('hidden')\n")
    res = run_cli("export", str(next(log.glob("*.mcap"))), "--format", "mat",
                  "-o", str(tmp_path / "x.mat"), env={"PYTHONPATH": str(tmp_path / "hide")})
    assert res.returncode == 2
    assert "python -m pip install scipy" in res.stderr
    assert "python -m pip install '.[mat]'" in res.stderr
    assert "hapticd[" not in res.stderr


def test_a_newer_log_format_says_how_to_upgrade_from_a_clone(tmp_path):
    path = tmp_path / "future.mcap"
    with LogWriter(path) as w:
        w.start({"hapticd": {"version": "9.0.0", "log_format": "7"}})
        w.add_batch(some_records(10))
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    assert "pip install -U hapticd" not in str(err.value)
    assert "9.0.0 or newer" in str(err.value) and "git pull" in str(err.value)
