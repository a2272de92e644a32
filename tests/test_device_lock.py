"""One process at a time on a device: Driver.open locks the hardware the driver names,
so a second daemon or run configured for the same board is refused, naming the holder,
before anything is enabled; the lock goes with close() and with the process."""

import os
import subprocess
import sys
import textwrap

import pytest

from hapticd.drivers.base import Device, DriverError
from hapticd.drivers.can402 import Can402Driver
from hapticd.drivers.device_lock import ResourceLock
from hapticd.drivers.sim import SimDriver

from conftest import run_cli
from test_quanser import FAKE, hil, make  # noqa: F401  (the fake HIL board fixture)

DEVICE = Device(counts_per_m=1e6, force_per_amp=1.0, current_limit=4.0)


@pytest.fixture(autouse=True)
def lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HAPTICD_LOCK_DIR", str(tmp_path))
    return tmp_path


def test_a_second_open_of_one_board_is_refused_naming_the_holder(hil):  # noqa: F811
    first, _ = make(hil)
    first.open()
    second, board = make(hil)
    with pytest.raises(DriverError, match=rf"device quanser-q4-0 is in use by another "
                                          rf"process \(pid {os.getpid()}: "):
        second.open()
    assert second.state == "closed" and board.opened == 1  # the board was not touched
    other, _ = make(hil, identifier="1")  # another board of the type: free
    other.open()
    other.close()
    first.close()
    second.open()  # released with close()
    second.close()


def test_the_lock_holds_across_processes_and_dies_with_its_process(hil, lock_dir):  # noqa: F811
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(FAKE)!r})
        from hapticd.drivers.device_lock import ResourceLock
        lock = ResourceLock("quanser-q4-0"); lock.acquire()
        print("locked", flush=True); time.sleep(60)
    """)
    # (run from elsewhere: in a clone's root, `-c` would import its hapticd/, not the
    # installed package with its drivers)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                         env={**os.environ, "HAPTICD_LOCK_DIR": str(lock_dir)}, cwd=lock_dir)
    try:
        assert p.stdout.readline().strip() == "locked"
        driver, _ = make(hil)
        with pytest.raises(DriverError, match=rf"in use by another process \(pid {p.pid}: "):
            driver.open()
    finally:
        p.kill()
        p.wait()
    driver.open()  # SIGKILL freed it: no stale lock
    driver.close()


def test_a_real_time_run_on_a_board_in_use_is_refused_before_it_enables(lock_dir):
    """The device process of `run --realtime` (the daemon's, for a session) opens the
    driver: with the board locked elsewhere it stops there, naming the holder."""
    held = ResourceLock("quanser-q4-0")
    held.acquire()
    try:
        p = run_cli("run", "quanser-q4", "--realtime", "--duration", "0.2", "--pc", "off",
                    "--out", str(lock_dir / "logs"),
                    env={"PYTHONPATH": str(FAKE), "HAPTICD_LOCK_DIR": str(lock_dir)})
    finally:
        held.release()
    assert p.returncode == 1, p.stderr
    assert (f"quanser driver: device quanser-q4-0 is in use by another process (pid "
            f"{os.getpid()}: ") in p.stderr and "nothing was enabled" in p.stderr
    assert "Traceback" not in p.stderr


def test_which_drivers_lock_what():
    assert SimDriver(DEVICE).resource() is None  # nothing another process could reach
    virtual = Can402Driver(DEVICE, Can402Driver.Params(interface="virtual"))
    assert virtual.resource() is None  # python-can's virtual bus is this process's own
    real = Can402Driver(DEVICE, Can402Driver.Params(interface="socketcan", channel="can0",
                                                    node_id=5))
    assert real.resource() == "can-socketcan-can0-node5"


def test_an_unusable_lock_directory_is_a_clear_error(hil, tmp_path, monkeypatch):  # noqa: F811
    monkeypatch.setenv("HAPTICD_LOCK_DIR", str(tmp_path / "missing"))
    driver, _ = make(hil)
    with pytest.raises(DriverError, match=r"cannot lock device quanser-q4-0: .*HAPTICD_LOCK_DIR"):
        driver.open()
    assert driver.state == "closed"
