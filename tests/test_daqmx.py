"""The NI-DAQmx driver against a faithful fake of NI's nidaqmx package (tests/fake_daqmx),
and against the real nidaqmx package where it is installed (without NI's runtime)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hapticd.config import ConfigError, config_from_dict
from hapticd.control.controller import WallHitController
from hapticd.control.safety import Safety
from hapticd.drivers.base import (Device, DriverError, DriverFault, DriverUnavailable,
                                  load_driver)
from hapticd.drivers.sim import SimDriver
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop

FAKE = Path(__file__).parent / "fake_daqmx"


def _forget_nidaqmx(monkeypatch):
    for name in list(sys.modules):
        if name == "nidaqmx" or name.startswith("nidaqmx."):
            monkeypatch.delitem(sys.modules, name)


@pytest.fixture
def daq(monkeypatch):
    """The fake ``nidaqmx`` first on sys.path; its device table, empty."""
    monkeypatch.syspath_prepend(str(FAKE))
    _forget_nidaqmx(monkeypatch)
    from nidaqmx import _sim
    _sim.DEVICES.clear()
    _sim.RUNTIME = True
    yield _sim
    _sim.DEVICES.clear()


class Plant:
    """The sim plant wired to the fake device: amplifier A/V on ao0, encoder on ctr0."""

    def __init__(self, amp_gain, device, rate_hz):
        self.sim = SimDriver(device, SimDriver.Params(), rate_hz)
        self.sim.open()
        self.sim.enable()
        self.gain, self.t_ns, self.last = amp_gain, 0, 0

    def sample(self, t):
        t_ns = round(t * 1e9)
        if t_ns > self.t_ns:
            self.last = self.sim.read(t_ns)
            self.t_ns = t_ns
        return {0: self.last}

    def output(self, channel, volts, t):
        if channel == 0:
            self.sample(t)
            self.sim.write(volts * self.gain)


def make(daq, rate=1000.0, **params):
    from hapticd.drivers.daqmx import NidaqmxDriver
    dev = daq.install_device("Dev1")
    params.setdefault("amp_gain", 0.5)
    device = Device(counts_per_m=1e6, force_per_amp=1.0, current_limit=4.0)
    return NidaqmxDriver(device, NidaqmxDriver.Params(**params), rate), dev


def test_registered_as_a_builtin_and_an_entry_point():
    from hapticd.drivers.daqmx import NidaqmxDriver
    assert load_driver("nidaqmx") is NidaqmxDriver
    text = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    assert 'nidaqmx = "hapticd.drivers.daqmx:NidaqmxDriver"' in text
    assert 'nidaqmx = ["nidaqmx>=1.0"]' in text


def test_missing_package_says_how_to_install(monkeypatch):
    from hapticd.drivers.daqmx import NidaqmxDriver
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    drv = NidaqmxDriver(Device(), NidaqmxDriver.Params(), 1000.0)
    with pytest.raises(DriverUnavailable) as err:
        drv.open()
    text = str(err.value)
    assert text.startswith("nidaqmx driver: NI's Python API")
    assert "pip install nidaqmx" in text and "'.[nidaqmx]'" in text and "installdriver" in text


def test_missing_runtime_is_driver_unavailable_with_nothing_energised(daq):
    drv, dev = make(daq)
    daq.RUNTIME = False
    with pytest.raises(DriverUnavailable, match="the NI-DAQmx driver is not installed "
                                                "\\(Could not find an installation"):
        drv.open()
    assert dev.writes == [] and dev.tasks == []
    drv.close()


def test_the_real_package_without_nis_runtime_is_driver_unavailable(monkeypatch):
    """nidaqmx from PyPI, where installed, raises DaqNotFoundError without NI-DAQmx: the
    driver turns it into DriverUnavailable (this machine has no NI runtime)."""
    _forget_nidaqmx(monkeypatch)
    pytest.importorskip("nidaqmx")
    from hapticd.drivers.daqmx import NidaqmxDriver
    drv = NidaqmxDriver(Device(current_limit=4.0), NidaqmxDriver.Params(amp_gain=0.5), 1e3)
    with pytest.raises(DriverUnavailable, match="NI-DAQmx driver is not installed"):
        drv.open()


@pytest.mark.parametrize("key, value, message", [
    ("device", "Dev9", "driver.analog_output = 'ao0' (Dev9/ao0): no such device or "
                       "channel: Device identifier is invalid."),
    ("counter", "ctr7", "driver.counter = 'ctr7' (Dev1/ctr7): no such device or channel: "
                        "Physical channel specified does not exist on this device."),
    ("analog_output", "ao5", "driver.analog_output = 'ao5' (Dev1/ao5): no such device or "
                             "channel"),
])
def test_a_wrong_name_is_named_with_its_key_and_nothing_is_energised(daq, key, value,
                                                                      message):
    drv, dev = make(daq, **{key: value})
    with pytest.raises(DriverError, match=message.replace("(", "\\(").replace(")", "\\)")):
        drv.open()
    assert dev.writes == [] and dev.tasks == []
    drv.close()


def test_open_writes_0_V_arms_the_watchdog_and_board_pacing_waits_on_the_clock(daq):
    drv, dev = make(daq)
    dev.ao[0] = 3.0  # left by an earlier session
    drv.open()
    assert dev.ao[0] == 0.0 and dev.writes == [(0.0, 0, 0.0)]
    assert drv.paces_loop and drv.drops_late_samples and dev.tasks == []  # nothing runs until enable
    drv.enable()
    (wd,) = dev.watchdogs
    assert wd.running and wd.ao_states == {0: 0.0} and wd.timeout == 0.01
    ticks = []
    for k in range(5):
        dev.counts[0] = 100.0 * k
        ticks.append((drv.read(0), dev.time))
        drv.write(1.0)
    # each read returns at the next sample clock edge: the board's clock paces
    assert [t for _, t in ticks] == pytest.approx([0.001 * (k + 1) for k in range(5)])
    # a value written goes out at the next edge (volts = amps / 0.5 A/V); enable()'s
    # 0 V at the first
    assert dev.writes[1] == (pytest.approx(0.001), 0, 0.0)
    assert dev.writes[2:6] == [(pytest.approx(0.001 * (k + 2)), 0, 2.0) for k in range(4)]
    assert wd.resets == 5
    drv.safe()
    assert dev.ao[0] == 0.0 and dev.writes[-1][1:] == (0, 0.0)
    assert dev.tasks == [] and not wd.running
    drv.close()


def test_a_missed_clock_is_counted_late_and_many_in_a_row_fault(daq):
    """DAQmx reports a HWTSP read that missed its clock (-209800): counted and flagged,
    the next sample read instead; max_late stalled ticks in a row are a fault."""
    drv, dev = make(daq, watchdog=0.0, max_late=2)
    drv.open()
    drv.enable()
    drv.read(0)
    dev.advance(0.0035)  # the loop stalls 3.5 periods
    drv.read(1)
    assert drv.late and drv.late_samples == 1
    assert dev.time == pytest.approx(0.005)  # it waited for the clock after the stall
    drv.read(2)
    assert not drv.late and drv.late_samples == 1
    dev.advance(0.0035)
    drv.read(3)
    dev.advance(0.0035)  # two stalled ticks in a row
    with pytest.raises(DriverFault, match=r"2 sample clocks missed in a row "
                                          r"\(driver.max_late = 2\).*-209800"):
        drv.read(4)
    drv.close()


def test_host_pacing_is_on_demand_and_does_not_pace_the_loop(daq):
    drv, dev = make(daq, pacing="host")
    drv.open()
    drv.enable()
    assert not drv.paces_loop and not drv.drops_late_samples
    dev.counts[0] = 42.0
    assert drv.read(0) == 42 and dev.time == 0.0  # no waiting
    drv.write(-1.0)
    assert dev.ao[0] == -2.0  # at once
    drv.close()
    assert dev.ao[0] == 0.0


def test_usb_devices_have_no_hwtsp_and_say_so(daq):
    from hapticd.drivers.daqmx import NidaqmxDriver
    daq.install_device("Dev1", "USB-6343", hwtsp=False)
    drv = NidaqmxDriver(Device(current_limit=4.0), NidaqmxDriver.Params(amp_gain=0.5),
                        1000.0)
    drv.open()
    with pytest.raises(DriverError, match="cannot start: Hardware-timed single-point "
                                          "sample mode is not supported by this device "
                                          "\\(USB-6343\\).*-209857"):
        drv.enable()
    drv.close()


def test_a_device_without_an_analog_watchdog_needs_watchdog_0(daq):
    from hapticd.drivers.daqmx import NidaqmxDriver
    daq.install_device("Dev1", ao_watchdog=False)
    params = NidaqmxDriver.Params(amp_gain=0.5)
    drv = NidaqmxDriver(Device(current_limit=4.0), params, 1000.0)
    with pytest.raises(DriverError, match="set driver.watchdog: 0"):
        drv.open()
    drv.close()
    drv = NidaqmxDriver(Device(current_limit=4.0),
                        NidaqmxDriver.Params(amp_gain=0.5, watchdog=0.0), 1000.0)
    drv.open()
    drv.close()


def test_a_stall_lets_the_watchdog_zero_the_output_then_safe_recovers(daq):
    drv, dev = make(daq, pacing="host", watchdog=0.01)
    drv.open()
    drv.enable()
    drv.read(0)
    drv.write(1.5)
    assert dev.ao[0] == 3.0
    dev.advance(0.05)
    with pytest.raises(DriverFault, match="analog write failed: Write failed, because "
                                          "watchdog timer expired"):
        drv.write(1.0)
    assert dev.ao[0] == 0.0  # the device's own doing
    drv.safe()
    assert dev.ao[0] == 0.0 and dev.writes[-1][1:] == (0, 0.0)
    drv.enable()  # cleared: usable again
    drv.read(1)
    drv.write(0.5)
    assert dev.ao[0] == 1.0
    drv.close()


def test_config_checks_the_watchdog_against_the_rate():
    with pytest.raises(ConfigError, match="driver.watchdog = 0.001 s"):
        config_from_dict({"driver": {"kind": "nidaqmx", "watchdog": 0.001},
                          "loop": {"rate_hz": 1000}})
    config_from_dict({"driver": {"kind": "nidaqmx"}, "loop": {"rate_hz": 1000}})


def test_wall_hit_through_the_board_is_the_sim_drivers_one_cycle_later(daq):
    """Board-paced over the fake: the plant sees each command one sample clock after the
    read, as HWTSP does; the run completes without a fault and hits the wall."""
    config = config_from_dict({"device": {"current_limit": 20.0},
                               "driver": {"kind": "nidaqmx", "amp_gain": 2.0},
                               "loop": {"rate_hz": 1000.0},
                               "safety": {"workspace_min": -1.0, "workspace_max": 1.0,
                                          "velocity_limit": 20.0, "max_jump": 0.05}})
    from hapticd.drivers.daqmx import NidaqmxDriver
    dev = daq.install_device("Dev1")
    dev.plant = Plant(2.0, config.device, 1000.0)
    drv = NidaqmxDriver(config.device, config.driver.params, 1000.0)
    records = []
    with drv:
        drv.open()
        drv.enable()
        result = run_loop(drv, WallHitController(config, True), Safety.for_config(config),
                          VirtualClock(1000.0), BatchSink(500, [records.append]), 800)
    out = np.concatenate([r.copy() for r in records])
    assert result.fault is None and len(out) == 800
    assert np.any(out["current"] != 0.0)
    assert dev.ao[0] == 0.0 and drv.late_samples == 0


def test_the_cli_names_the_driver_when_the_package_is_missing(tmp_path):
    """`hapticd run` with kind nidaqmx and no nidaqmx package: a clear error, exit code
    not 0, no traceback."""
    cfg = tmp_path / "ni.yaml"
    cfg.write_text("driver: {kind: nidaqmx}\nloop: {rate_hz: 1000}\n")
    code = ("import sys; sys.modules['nidaqmx'] = None; "
            "from hapticd.cli.main import main; sys.argv = ['hapticd', 'run', "
            f"{str(cfg)!r}, '--pc', 'on', '--duration', '0.01', '--out', {str(tmp_path)!r}]; "
            "main()")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    assert proc.returncode != 0
    assert "nidaqmx driver" in proc.stderr and "Traceback" not in proc.stderr


def test_the_bundled_config_loads():
    from hapticd.config import bundled_config, load_config
    config = load_config(bundled_config("nidaqmx-x-series"))
    assert config.driver.kind == "nidaqmx" and config.driver.params.pacing == "board"
