"""A log whose disk fails mid-run, with EROFS or EIO from the kernel (issue 22, class 1).

The filesystem is a real ext4 on a loop device, mounted here as root. The kernel is made
to fail the writer mid-run the two ways a disk dies under a log:

* EROFS: ext4 finds an error (``/sys/fs/ext4/DEV/trigger_fs_error``, the kernel's own
  hook for it) and, mounted ``errors=remount-ro``, turns read-only: the next write
  returns EROFS, what was written stays readable where it is.
* EIO: the filesystem is shut down (``EXT4_IOC_SHUTDOWN``, what xfstests' ``godown``
  does; flags 0: what was written reaches the disk first): every write, and read,
  returns EIO until it is mounted again, as with a disk that went away.

Skipped, with the reason, where that cannot be done (not root, no loop devices, no
mkfs.ext4); CI sets HAPTICD_REQUIRE_LOOP=1, and there they fail instead.
(Device-mapper's ``error`` target would be the other way to get EIO; this kernel has no
device-mapper. A ``mount -o remount,ro`` while the log is open is refused, EBUSY.)

Each case: the loop goes safe at the fault (the driver left disabled, the session ended
long before its planned end), the fault names the errno and the log's path in the
fault, ``status``, the client's reply and the exit status, the summary of what ran
prints, and the log that reached the disk reads back (``recover``) to within the bound
``docs/reference/storage.md`` gives.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import struct
import subprocess
import time
import warnings
from pathlib import Path

import pytest

from conftest import EXE, run_cli
from hapticd.logs.reader import read_log
from test_daemon import Served, last_session  # noqa: F401

EXT4_IOC_SHUTDOWN = 0x8004587D  # _IOR('X', 125, __u32)
EXT4_GOING_FLAGS_DEFAULT = 0  # sync what was written, then shut down


def unavailable(why: str) -> None:
    """Skip, with why; CI (root, HAPTICD_REQUIRE_LOOP=1 in .ci/run) fails instead."""
    if os.environ.get("HAPTICD_REQUIRE_LOOP"):
        pytest.fail(f"HAPTICD_REQUIRE_LOOP is set and {why}")
    pytest.skip(why)


def _why_not() -> str | None:
    """Why a loop-mounted ext4 cannot be made here, or None."""
    if os.geteuid() != 0:
        return "mounting a loop device needs root"
    for tool in ("mkfs.ext4", "mount", "umount", "losetup", "findmnt"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt-get install e2fsprogs mount)"
    if not os.path.exists("/dev/loop-control"):
        return "no loop devices (/dev/loop-control missing: modprobe loop)"
    return None


class Ext4:
    """A small ext4 in an image file, mounted on a loop device with errors=remount-ro."""

    def __init__(self, tmp: Path, size_mb: int = 48):
        self.image = tmp / "ext4.img"
        self.where = tmp / "ext4"
        self.where.mkdir()
        with open(self.image, "wb") as f:
            f.truncate(size_mb << 20)
        subprocess.run(["mkfs.ext4", "-q", "-F", str(self.image)], check=True,
                       capture_output=True)
        self.mounted = False
        self.mount()

    def mount(self) -> None:
        p = subprocess.run(["mount", "-o", "loop,errors=remount-ro", str(self.image),
                            str(self.where)], capture_output=True, text=True)
        if p.returncode:
            unavailable(f"cannot mount an ext4 image on a loop device here: "
                        f"{p.stderr.strip()}")
        self.mounted = True
        source = subprocess.run(["findmnt", "-no", "SOURCE", str(self.where)],
                                capture_output=True, text=True, check=True).stdout.strip()
        self.dev = Path(source).name  # loopN: its ext4 files are /sys/fs/ext4/loopN/

    def fail(self, code: int) -> None:
        """From now on the kernel returns ``code`` (EROFS or EIO) to a write."""
        if code == errno.EROFS:
            hook = Path(f"/sys/fs/ext4/{self.dev}/trigger_fs_error")
            if not hook.exists():
                unavailable(f"{hook}: this kernel has no ext4 error trigger")
            hook.write_text("hapticd test: a disk error mid-run\n")
        else:
            fd = os.open(self.where, os.O_RDONLY)
            try:
                fcntl.ioctl(fd, EXT4_IOC_SHUTDOWN, struct.pack("I", EXT4_GOING_FLAGS_DEFAULT))
            finally:
                os.close(fd)

    def umount(self) -> None:
        if self.mounted:
            subprocess.run(["umount", str(self.where)], check=True)
            self.mounted = False

    def remount(self) -> None:
        """Unmounted and mounted again: after a shutdown, what reached the disk reads."""
        self.umount()
        self.mount()

    def close(self) -> None:
        if self.mounted:
            if subprocess.run(["umount", str(self.where)]).returncode:
                subprocess.run(["umount", "-l", str(self.where)])
            self.mounted = False


@pytest.fixture
def ext4(tmp_path):
    why = _why_not()
    if why:
        unavailable(why)
    fs = Ext4(tmp_path)
    yield fs
    fs.close()


ERRNOS = [pytest.param(errno.EROFS, id="EROFS"), pytest.param(errno.EIO, id="EIO")]


def wait_for_log(where: Path, size: int, proc: subprocess.Popen | None = None) -> Path:
    give_up = time.monotonic() + 60
    while True:
        logs = [f for f in where.glob("*.mcap") if f.stat().st_size > size]
        if logs:
            return logs[0]
        assert time.monotonic() < give_up and (proc is None or proc.poll() is None)
        time.sleep(0.05)


def read_cut(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_log(path)


@pytest.mark.parametrize("code", ERRNOS)
def test_a_disk_failing_mid_session_faults_it_safe_and_names_the_errno(ext4, tmp_path, code):
    name = errno.errorcode[code]
    d = Served(tmp_path, "loop.rate_hz=1000", "realtime.ring_seconds=0.2", start=False)
    d.args[d.args.index("--set") + 1] = f"log.dir={ext4.where}"
    d.start()
    try:
        client = d.wait_session("--duration", "60", "--set", "protocol.force=0.01")
        d.wait_state("running")
        path = Path(d.status()["session"]["log"])
        wait_for_log(ext4.where, 50_000)  # chunks on the disk, first contact made
        ext4.fail(code)
        out, err = client.communicate(timeout=60)
        # the client's reply and exit status: how it ended, in a fault naming both
        assert client.returncode == 1, (out, err)
        assert f"ended: TickFault: the log cannot be written: {path}: {name}" in out, out
        s = last_session(d)
        f, ended = s["fault"], s["last_session"]
        assert s["state"] == "faulted" and f["reason"] == "storage"
        assert f"the log cannot be written: {path}: {name}" in f["message"], f
        assert f"{path}: {name}" in ended["end"]
        # safe at once: the loop ended at the fault, the driver left disabled
        assert ended["elapsed_s"] < 20 and ended["timing"]["ticks_run"] < 20_000
        assert ended["driver_state"] == "open"  # open and safe: not "enabled"
        text = d.cli("status").stdout  # the summary of what ran
        assert f"{path}: {name}" in text and "first contact" in text, text
        p = d.cli("session", "start", "--duration", "1")  # latched: nothing starts
        assert p.returncode == 1 and "nothing was started" in p.stderr
    finally:
        d.stop()
    if code == errno.EIO:
        ext4.remount()  # the disk back: what reached it before the fault
    log = read_cut(path)
    # the bound at 1 kHz (storage.md): 2 × 0.1 s + one message + the ring's look, 310
    # ticks, and the ring's 0.2 s the logger may have been behind
    lag = f["tick"] - log["tick"][-1]
    assert lag <= 310 + 200, f"the log ends {lag} ticks before the fault"
    rec = run_cli("recover", str(path), "-o", str(tmp_path / "r.mcap"))
    assert rec.returncode == 0, rec.stderr
    assert len(read_log(tmp_path / "r.mcap")) == len(log)


@pytest.mark.parametrize("code", ERRNOS)
def test_a_disk_failing_mid_offline_run_is_a_fault_and_the_summary_prints(ext4, tmp_path,
                                                                          code):
    name = errno.errorcode[code]
    # the sim's read stalls 3 s at t = 1 s (tick 10000): the disk fails meanwhile
    proc = subprocess.Popen([*EXE, "run", "--pc", "on", "--out", str(ext4.where),
                             "--duration", "2", "--set", "driver.inject=stall",
                             "--set", "driver.inject_at=1", "--set", "driver.stall_time=3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    path = wait_for_log(ext4.where, 100_000, proc)
    ext4.fail(code)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "Traceback" not in err + out, err
    (fault,) = [x for x in out.splitlines() if x.startswith("fault ")]
    assert f"StorageError: {path}: {name}" in fault, fault
    assert "first contact                14.4 ms" in out  # the summary of what ran
    (ticks,) = [x for x in out.splitlines() if x.startswith("ticks simulated")]
    fault_ticks = int(ticks.split()[2])
    assert 4000 <= fault_ticks < 20_000  # stopped at the fault, before the end
    if code == errno.EIO:
        ext4.remount()
    log = read_cut(path)
    # offline: 0.1 s of log time + one message, and the 4000 ticks handed over at a time
    assert log["tick"][-1] >= fault_ticks - 1 - 5100
    rec = run_cli("recover", str(path), "-o", str(tmp_path / "r.mcap"))
    assert rec.returncode == 0, rec.stderr
    assert len(read_log(tmp_path / "r.mcap")) == len(log)
