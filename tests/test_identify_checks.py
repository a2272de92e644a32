"""`hapticd identify` on logs it cannot fit well: a poor fit (its delay at the end of the
scan, R² low, its residual not white) is said and not written, exit 1, unless --force;
settings no fit can use (--smooth, --min-speed of nan, inf, 1e-300, narrower than a
sample, a filter longer than the log) are one line, exit 2, before anything is
allocated."""

from __future__ import annotations

import pytest

from hapticd.config import bundled_config, load_config
from hapticd.logs import identify as idf
from hapticd.logs.log import LogError
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit

CHIRP = ["protocol.kind=chirp", "protocol.duration=6"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A clean log of the paper-hardware model; the issue's noisy one (1 µm noise, a
    1.5 kHz amplifier); the ideal sim plant with 5 µm of noise."""
    out = tmp_path_factory.mktemp("id")
    hw = load_config(bundled_config("paper-hardware-sim"), CHIRP)
    noisy = load_config(bundled_config("paper-hardware-sim"),
                        CHIRP + ["driver.noise=1e-6", "driver.amp_bandwidth=1500"])
    sim = load_config(None, ["protocol.kind=chirp", "protocol.force=0.5",
                             "protocol.duration=4", "driver.noise=5e-6"])
    return {name: run_wall_hit(cfg, False, out, stamp=name).log_path
            for name, cfg in (("clean", hw), ("noisy", noisy), ("sim", sim))}


def test_a_good_fit_has_no_problems_and_a_white_residual(logs, cli, tmp_path):
    r = idf.identify(read_log(logs["clean"]))
    assert r.problems == [] and abs(r.residual_correlation) < 0.1 and r.r2 > 0.999
    p = cli("identify", str(logs["clean"]), "-o", str(tmp_path / "m.yaml"))
    assert p.returncode == 0 and (tmp_path / "m.yaml").exists()
    assert "POOR FIT" not in p.stdout + (tmp_path / "m.yaml").read_text()


def test_the_issues_poor_fit_is_said_and_not_written(logs, cli, tmp_path):
    """--smooth 0.2 on the noisy log: M off by ~98 %, the delay at the top of its scan."""
    r = idf.identify(read_log(logs["noisy"]), smooth=0.2e-3)
    assert r.delay == r.max_delay == 20 and r.residual_correlation > 0.3
    assert any("end of its scan" in p for p in r.problems)
    assert any("not white" in p for p in r.problems)
    out = tmp_path / "m.yaml"
    p = cli("identify", str(logs["noisy"]), "--smooth", "0.2", "-o", str(out))
    assert p.returncode == 1 and not out.exists()
    assert "POOR FIT" in p.stdout and "--force" in p.stderr and "not written" in p.stderr
    p = cli("identify", str(logs["noisy"]), "--smooth", "0.2", "-o", str(out), "--force")
    assert p.returncode == 0 and "POOR FIT" in out.read_text()
    load_config(out)  # still a config hapticd runs


def test_a_low_r2_is_a_poor_fit(logs):
    r = idf.identify(read_log(logs["sim"]), smooth=0.5e-3)
    assert r.r2 < idf.MIN_R2 and any("R²" in p for p in r.problems)


@pytest.mark.parametrize("option,value,words", [
    ("--smooth", "nan", "finite"), ("--smooth", "inf", "finite"),
    ("--smooth", "1e-300", "narrower than one sample"),
    ("--smooth", "0.05", "narrower than one sample"), ("--smooth", "0", "above 0"),
    ("--smooth", "1e7", "longer than the log"), ("--smooth", "30", "too few"),
    ("--min-speed", "nan", "finite"), ("--min-speed", "inf", "finite"),
    ("--min-speed", "1e-300", "one encoder count per second"),
    ("--min-speed", "-1", "0 or more"),
])
def test_bad_settings_are_one_line_exit_2(logs, cli, tmp_path, option, value, words):
    out = tmp_path / "m.yaml"
    p = cli("identify", str(logs["clean"]), option, value, "-o", str(out))
    assert p.returncode == 2 and words in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    assert not out.exists()


def test_a_filter_longer_than_the_log_is_refused_before_it_is_made(logs, monkeypatch):
    def no(*a, **k):
        raise AssertionError("the kernels were made")

    monkeypatch.setattr(idf, "gaussian_kernels", no)
    with pytest.raises(LogError, match="longer than the log"):
        idf.identify(read_log(logs["clean"]), smooth=1e4)


def test_when_the_filter_not_the_speed_leaves_too_few_samples_it_says_so(logs):
    with pytest.raises(LogError, match="filter's reach") as info:
        idf.identify(read_log(logs["clean"]), smooth=8e-3)
    assert "narrow --smooth" in str(info.value)
