"""An output never replaces what is not a regular file, a failed write is one line and
exit status 2, a signal leaves no hidden temporary file, files get the umask's mode, and
outputs derived from a log stay out of a glob of the run logs (hapticd.output)."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import time
from pathlib import Path

import pytest

from conftest import HAPTICD, run_cli

ROOT_ONLY = pytest.mark.skipif(os.geteuid() != 0, reason="mknod and mount need root")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A short run's log, and a chirp's (identify's input)."""
    d = tmp_path_factory.mktemp("logs")
    assert run_cli("run", "--duration", "0.3", "--pc", "off", "--out", str(d / "a")
                   ).returncode == 0
    assert run_cli("run", "--duration", "2", "--pc", "off", "--set", "protocol.kind=chirp",
                   "--out", str(d / "chirp")).returncode == 0
    return next((d / "a").glob("*.mcap")), next((d / "chirp").glob("*.mcap"))


def commands(log: Path, chirp: Path, target: Path) -> dict[str, list[str]]:
    t = str(target)
    return {
        "export csv": ["export", str(log), "--format", "csv", "-o", t],
        "export npz": ["export", str(log), "--format", "npz", "-o", t],
        "replay": ["replay", str(log), "--out", t],
        "resim": ["resim", str(log), "--out", t],
        "recover": ["recover", str(log), "-o", t],
        "plot": ["plot", str(log), "-o", t],
        "identify": ["identify", str(chirp), "-o", t],
        "estimators": ["estimators", "--rates", "1000", "--encoders", "10", "-o", t],
    }


def one_error_line(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr
    (line,) = [x for x in res.stderr.splitlines() if x.startswith("hapticd: error:")]
    return line


@ROOT_ONLY
@pytest.mark.parametrize("name", ["export csv", "export npz", "replay", "resim", "recover",
                                  "plot", "identify", "estimators"])
def test_a_device_node_as_target_is_refused_and_left_as_it_is(logs, tmp_path, name):
    node = tmp_path / "devnode"
    os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # /dev/null's numbers
    res = run_cli(*commands(*logs, node)[name], cwd=tmp_path)
    line = one_error_line(res) if name != "recover" or res.returncode else ""
    assert "character device, not a regular file" in line
    assert stat.S_ISCHR(os.lstat(node).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["devnode"]


def test_a_fifo_is_written_in_place_by_export_csv_and_refused_by_the_others(logs, tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    copy = tmp_path.parent / f"{tmp_path.name}-read.csv"
    with open(copy, "wb") as sink:
        reader = subprocess.Popen(["cat", str(fifo)], stdout=sink)
        res = run_cli(*commands(*logs, fifo)["export csv"])
        reader.wait(60)
    assert res.returncode == 0, res.stderr
    assert copy.read_bytes().startswith(b"tick,t_ns,t,")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    for name in ("replay", "resim", "plot", "identify"):
        line = one_error_line(run_cli(*commands(*logs, fifo)[name]))
        assert "is a FIFO" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]


def test_export_to_standard_output(logs):
    res = run_cli("export", str(logs[0]), "--format", "csv", "-o", "-")
    assert res.returncode == 0 and res.stdout.startswith("tick,t_ns,t,")
    assert "wrote standard output" in res.stderr
    line = one_error_line(run_cli("replay", str(logs[0]), "--out", "-"))
    assert "cannot go to standard output" in line


def hapticd_cmd() -> list[str]:
    return [str(HAPTICD)] if HAPTICD.exists() else ["python", "-m", "hapticd"]


@pytest.mark.parametrize("fmt", ["csv", "npz"])
def test_a_reader_that_closes_the_stream_early_ends_export_quietly_with_141(logs, fmt):
    """`hapticd export LOG -o - | head`: the reader leaving is no error. As coreutils
    (`yes | head`): no message, status 141 (128 + SIGPIPE); before, "Broken pipe", 2."""
    p = subprocess.Popen([*hapticd_cmd(), "export", str(logs[0]), "--format", fmt, "-o", "-"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert len(p.stdout.read(100)) == 100  # the log is ~0.5 MB: more than a pipe holds
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(60) == 141, err
    assert err == "", err  # neither "Broken pipe" nor "Exception ignored ..."


def test_any_command_whose_standard_output_is_closed_ends_quietly_with_141():
    p = subprocess.Popen([*hapticd_cmd(), "config"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.close()  # the reader gone before the first line (before: exit 1)
    err = p.stderr.read().decode()
    assert p.wait(60) == 141 and err == "", err


def test_a_fifo_s_reader_that_leaves_early_ends_export_quietly_with_141(logs, tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    p = subprocess.Popen([*hapticd_cmd(), "export", str(logs[0]), "--format", "csv",
                          "-o", str(fifo)], stderr=subprocess.PIPE)
    with open(fifo, "rb") as f:
        assert f.read(100).startswith(b"tick,")
    err = p.stderr.read().decode()
    assert p.wait(60) == 141, err
    assert err == "" and stat.S_ISFIFO(os.lstat(fifo).st_mode)


@pytest.mark.parametrize("name", ["replay", "resim", "plot", "identify", "export csv"])
def test_a_directory_as_target_is_one_line(logs, tmp_path, name):
    (tmp_path / "d").mkdir()
    line = one_error_line(run_cli(*commands(*logs, tmp_path / "d")[name]))
    assert "directory" in line and list((tmp_path / "d").iterdir()) == []


@ROOT_ONLY
@pytest.mark.parametrize("name", ["export csv", "replay", "resim", "plot", "estimators",
                                  "identify"])
def test_a_read_only_and_a_full_filesystem_are_one_line_and_leave_nothing(
        logs, tmp_path, name):
    ro, full = tmp_path / "ro", tmp_path / "full"
    ro.mkdir()
    full.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)], check=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(full)], check=True)
    try:
        line = one_error_line(run_cli(*commands(*logs, ro / "x.out")[name]))
        assert str(ro) in line and ("Read-only file system" in line or "cannot" in line)
        with open(full / "filler", "wb", buffering=0) as f:  # the disk full, to a byte
            with pytest.raises(OSError):
                while True:
                    f.write(b"x" * 512)
        target = full / ("x.png" if name in ("plot", "estimators") else "x.out")
        line = one_error_line(run_cli(*commands(*logs, target)[name]))
        assert "No space left on device" in line or "ENOSPC" in line  # (resim: the pre-flight)
        assert list(ro.iterdir()) == [] and list(full.iterdir()) == [full / "filler"]
    finally:
        subprocess.run(["umount", str(ro)], check=True)
        subprocess.run(["umount", str(full)], check=True)


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("long")
    assert run_cli("run", "--duration", "40", "--pc", "off", "--out", str(d)).returncode == 0
    return next(d.glob("*.mcap"))


def start(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([str(HAPTICD), *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for_hidden(d: Path, timeout: float = 60) -> list[Path]:
    give_up = time.monotonic() + timeout
    while time.monotonic() < give_up:
        hidden = [p for p in d.iterdir() if p.name.startswith(".")]
        if hidden:
            return hidden
        time.sleep(0.02)
    raise AssertionError(f"no temporary output appeared in {d}")


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
@pytest.mark.parametrize("name", ["export csv", "resim"])
def test_a_signal_leaves_no_hidden_temporary_output(long_log, tmp_path, sig, status, name):
    out = tmp_path / "out"
    out.mkdir()
    args = commands(long_log, long_log, out / "x.out")[name]
    proc = start(*args, cwd=tmp_path)
    wait_for_hidden(out)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert proc.returncode != 1  # 1 is "a run ended in a fault"
    assert f"interrupted by {sig.name}" in err and "Traceback" not in err
    assert list(out.iterdir()) == []


def test_outputs_get_the_umask_s_mode(logs, tmp_path):
    for mask in (0o022, 0o027):
        for name in ("export csv", "export npz", "resim", "replay", "plot"):
            target = tmp_path / f"{name.replace(' ', '-')}-{mask:o}.out"
            if name == "plot":
                target = target.with_suffix(".png")
            res = subprocess.run(
                ["sh", "-c", f'umask {mask:03o} && exec "$@"', "sh", str(HAPTICD),
                 *commands(*logs, target)[name]], capture_output=True, text=True)
            assert res.returncode == 0, res.stderr
            assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask, name


def test_derived_logs_are_out_of_a_glob_of_the_run_logs(tmp_path):
    assert run_cli("run", "--duration", "0.2", "--out", str(tmp_path)).returncode == 0
    runs = sorted(tmp_path.glob("*.mcap"))
    assert len(runs) == 2
    for cmd in ("replay", "resim"):
        assert run_cli(cmd, str(runs[0])).returncode == 0
    assert sorted(tmp_path.glob("*.mcap")) == runs
    assert sorted(p.name for p in (tmp_path / "derived").iterdir()) == sorted(
        [runs[0].stem + "-replay.mcap", runs[0].stem + "-resim.mcap"])
    res = run_cli("plot", *map(str, sorted(tmp_path.glob("*.mcap"))))
    assert res.returncode == 0, res.stderr
