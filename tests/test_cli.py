"""``hapticd run`` and ``hapticd config`` as a user runs them: a real process, a temp dir."""

import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from hapticd.logs.reader import read_log


def test_run_with_no_arguments_runs_the_paper_wall_hit_twice(cli, tmp_path):
    p = cli("run", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    out = p.stdout
    for label in ("PC off", "PC on", "first contact", "contact exits", "settling time",
                  "E final", "E min", "peak wall force", "ticks simulated", "wall time"):
        assert label in out
    logs = sorted((tmp_path / "hapticd-logs").glob("*.mcap"))
    assert [p.name.split("-pc-")[1] for p in logs] == ["off.mcap", "on.mcap"]
    for path in logs:
        assert str(path.relative_to(tmp_path)) in out
        with open(path, "rb") as f:  # finished files: a summary section, as mcap reads it
            assert make_reader(f).get_summary().statistics.message_count > 0
        log = read_log(path)
        assert len(log) == 10000


def test_run_options_pc_duration_set_and_out(cli, tmp_path):
    p = cli("run", "sim", "--pc", "on", "--duration", "0.25", "--set", "estimator.alpha=13",
            "--set", "device.name=bench", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    (path,) = (tmp_path / "o").glob("bench-*-pc-on.mcap")
    log = read_log(path)
    assert len(log) == 2500
    assert log.metadata["hapticd.config"]["estimator.alpha"] == "13.0"
    assert log.run["pc"] == "on"
    assert np.all(log["flags"] & 1)


def test_a_bad_config_is_refused_and_nothing_runs(cli, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("estimator:\n  alpha: -2\ndriver:\n  mass: 0\n")
    p = cli("run", str(bad), cwd=tmp_path)
    assert p.returncode == 2
    assert f"{bad}: estimator.alpha: must be a number > 0" in p.stderr
    assert f"{bad}: driver.mass: must be a number > 0 and <= 1000 (kg)" in p.stderr
    assert "nothing was run" in p.stderr
    assert not (tmp_path / "hapticd-logs").exists()
    p = cli("run", "--set", "wall.stiffnes=1", cwd=tmp_path)
    assert p.returncode == 2 and "--set wall.stiffnes=1: wall.stiffnes: unknown key" in p.stderr
    p = cli("run", "no-such.yaml", cwd=tmp_path)
    assert p.returncode == 2 and "no such config file (bundled configs: " in p.stderr
    assert "sim" in p.stderr.split("bundled configs: ")[1].rstrip(")\n").split(", ")
    assert not (tmp_path / "hapticd-logs").exists()


def test_config_prints_the_resolved_config(cli, tmp_path):
    p = cli("config", "--set", "passivity.dv=0.2", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "dv: 0.2" in p.stdout and "kind: levant" in p.stdout


@pytest.mark.parametrize("args", [["--help"], ["status"], ["session", "stop"], ["estop"],
                                  ["fault", "clear"], ["shutdown"]])
def test_light_commands_import_neither_numpy_nor_matplotlib(args, tmp_path):
    """The clients of a daemon start fast: nothing heavy is imported on their way."""
    sock = str(tmp_path / "none.sock")
    full = args + ([] if args == ["--help"] else ["--socket", sock])
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "hapticd.cli.main", *full],
                       capture_output=True, text=True, timeout=60)
    imported = {line.rsplit("|", 1)[-1].strip() for line in p.stderr.splitlines()
                if line.startswith("import time:")}
    assert "click" in imported  # the import log was read
    assert not imported & {"numpy", "matplotlib", "mcap", "yaml"}, sorted(
        imported & {"numpy", "matplotlib", "mcap", "yaml"})
