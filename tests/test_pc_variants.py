"""passivity.variant: the paper's eq. 8-13 and 've' (the correction from the energy error of
v_e), their period-two mode or its absence, the PC diagnostics, and the issue's two
"must show" results on the simulated wall hit."""

import numpy as np
import pytest

from hapticd.config import load_config
from hapticd.control.passivity import DeltaPPC
from hapticd.control import params
from hapticd.control.passivity_variants import PC_VARIANTS, EstimateEnergyPC, make_pc
from hapticd.logs.reader import read_log
from hapticd.runs.offline import run_wall_hit

T = 1e-4
# The FDM run: f_h = 4 N from 2 cm, δv = 0.5 m/s, 2 s.
FDM_HARD = ["estimator.kind=fdm", "protocol.force=4", "protocol.start_distance=0.02",
            "passivity.dv=0.5", "protocol.duration=2"]


def wall_hit(tmp_path, sets, pc):
    return run_wall_hit(load_config(None, sets), pc, tmp_path)


# -- the PC alone, open loop --------------------------------------------------------------

def drive(pc, d, n=40, f=1.0):
    """A handle moving at 0.1 m/s under a constant wall force f, estimated with a constant
    error d: returns the ΔE and v_m of each tick."""
    dE, v_m = [], []
    for k in range(n):
        x = 0.1 * k * T
        v_m.append(pc.velocity(x, 0.1 + d))
        pc.force(f)
        dE.append(pc.dE)
    return np.array(dE), np.array(v_m)


def test_ve_removes_a_steady_estimator_leak_that_the_paper_only_halves():
    d = 0.01
    dE_p, vm_p = drive(DeltaPPC(T, 1.0), d)
    dE_v, vm_v = drive(EstimateEnergyPC(T, 1.0), d)
    # 've': from the third tick v_m is the true velocity and no energy leaks.
    np.testing.assert_allclose(vm_v[3:], 0.1, atol=1e-12)
    np.testing.assert_allclose(dE_v[3:], 0.0, atol=1e-16)
    # the paper: v_m alternates around the true velocity + d/2, the leak is halved.
    alt = vm_p[3:] - 0.1
    assert np.allclose(alt[::2], alt[0]) and np.allclose(alt[1::2], alt[1])
    assert alt[0] == pytest.approx(-alt[1] + d, abs=1e-12)  # the sum holds, not each
    leak = -T * 1.0 * d  # per tick, uncorrected
    assert np.mean(dE_p[4:]) == pytest.approx(leak / 2, rel=1e-6)


def test_ve_has_no_state_of_its_own_to_alternate():
    # Kick v_m once with a wrong estimate: the paper's PC carries the kick on, sign
    # alternating, forever; 've' forgets it after two ticks.
    for cls, lasting in ((DeltaPPC, True), (EstimateEnergyPC, False)):
        pc = cls(T, 1.0)
        v = []
        for k in range(30):
            v.append(pc.velocity(0.1 * k * T, 0.1 + (0.05 if k == 5 else 0.0)))
            pc.force(1.0)
        tail = np.abs(np.array(v[10:]) - 0.1)
        assert (tail.min() > 0.04) if lasting else (tail.max() < 1e-12)


def test_make_pc_knows_the_variants():
    assert tuple(PC_VARIANTS) == params.PC_VARIANTS
    assert type(make_pc("paper", T, 0.1)) is DeltaPPC
    pc = make_pc("ve", T, 0.1, enabled=False)
    assert isinstance(pc, EstimateEnergyPC) and not pc.enabled
    with pytest.raises(ValueError, match="unknown passivity variant 'damped'"):
        make_pc("damped", T, 0.1)


# -- must show, on the closed-loop wall hit ------------------------------------------------

@pytest.mark.parametrize("sets", [FDM_HARD, ["estimator.kind=fdm"]],
                         ids=["fdm-4N-2cm-dv0.5", "fdm-default"])
def test_must_show_fdm_ve_pc_on_generates_no_more_energy_than_pc_off(tmp_path, sets):
    off = wall_hit(tmp_path, sets + ["passivity.variant=ve"], False).metrics
    on = wall_hit(tmp_path, sets + ["passivity.variant=ve"], True).metrics
    paper = wall_hit(tmp_path, sets, True).metrics
    assert on.E_final >= off.E_final - 0.1 * abs(off.E_final)
    assert paper.E_final < off.E_final - 0.1 * abs(off.E_final)  # the paper's does not
    # the period-two mode: the paper's v_m alternates at tens of mm/s; 've' has none, only
    # the encoder's steps through v_m = 2 w(k) - w(k-1) (with FDM), whose gain at half the
    # sample rate is 3
    assert on.vm_alt_rms < 3.5 * off.vm_alt_rms
    assert on.vm_alt_rms < 0.1 * paper.vm_alt_rms
    assert paper.vm_alt_rms > 10 * off.vm_alt_rms
    assert paper.pc_injected > 0.9 * (off.E_final - paper.E_final)  # what drained E


@pytest.mark.parametrize("variant", ["paper", "ve"])
def test_must_show_levant_at_the_paper_gains_pc_on_settles_within_0_3_s(tmp_path, variant):
    m = wall_hit(tmp_path, [f"passivity.variant={variant}"], True).metrics
    assert m.first_contact is not None
    assert m.settling_time is not None and m.settling_time <= 0.3


# -- the diagnostics are the log's ------------------------------------------------------------

def test_diagnostics_are_in_the_summary_and_measure_the_log(tmp_path):
    report = wall_hit(tmp_path, ["estimator.kind=fdm"], True)
    log = read_log(report.log_path)
    m = report.metrics
    v_m = log["v_m"]
    alt = 0.5 * np.diff(v_m, prepend=0.0)
    assert m.vm_alt_rms == pytest.approx(np.sqrt(np.mean(alt ** 2)), rel=1e-12)
    assert m.pc_injected == pytest.approx(1e-4 * np.sum(log["f_e"] * log["v_c"]), rel=1e-9)
    assert float(log.summary["vm_alt_rms"]) == m.vm_alt_rms
    assert float(log.summary["pc_injected"]) == m.pc_injected
    assert log.config().passivity.variant == "paper"


def test_run_prints_the_diagnostics_and_takes_the_variant(cli, tmp_path):
    res = cli("run", "--pc", "on", "--duration", "0.2", "--out", str(tmp_path),
              "--set", "passivity.variant=ve", "--set", "estimator.kind=hgo")
    assert res.returncode == 0, res.stderr
    assert "v_m alternating, RMS" in res.stdout and "energy the PC injected" in res.stdout
    bad = cli("run", "--set", "passivity.variant=damped", "--out", str(tmp_path))
    assert bad.returncode == 2 and "passivity.variant" in bad.stderr


def test_ve_leaks_per_sample_only_the_change_of_the_estimator_error(tmp_path):
    # On a closed-loop log: wherever v_c(k) was not clipped and f_e(k-1) != 0,
    # ΔE(k+1) = T f_e(k) (d(k+1) - d(k)) with d(k) = Δx(k)/T - v_e(k-1).
    report = wall_hit(tmp_path, ["passivity.variant=ve", "estimator.kind=hgo"], True)
    log = read_log(report.log_path)
    x, v_e, f, dE = log["x"], log["v_e"], log["f_e"], log["dE"]
    d = np.empty_like(x)
    d[0] = 0.0
    d[1:] = (x[1:] - x[:-1]) / T - v_e[:-1]
    k = np.arange(1, len(x) - 1)
    free = (f[k - 1] != 0.0) & (np.abs(log["v_c"][k]) < 0.1)
    assert free.sum() > 5000  # most of the run is in contact
    want = T * f[k] * (d[k + 1] - d[k])
    np.testing.assert_allclose(dE[k + 1][free], want[free], rtol=1e-6, atol=1e-12)
    assert np.abs(dE[k + 1][free]).max() <= np.abs(T * f[k] * d[k + 1])[free].max()
