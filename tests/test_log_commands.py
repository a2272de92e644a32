"""resim, info, export and the bad-input cases, through the real `hapticd` executable."""

import csv
import hashlib
import json
import re

import numpy as np
import pytest
from mcap.writer import Writer

from hapticd.logs.writer import LogWriter
from hapticd.logs.reader import read_log
from hapticd.control.metrics import wall_hit_metrics
from hapticd.plan import config_settle_position as settle_position
from test_log import some_records


@pytest.fixture(scope="module")
def run_logs(tmp_path_factory):
    """`hapticd run` as a user runs it: PC off and on, 0.5 s each."""
    from conftest import run_cli
    out = tmp_path_factory.mktemp("run")
    p = run_cli("run", "--duration", "0.5", "--out", str(out), cwd=out)
    assert p.returncode == 0, p.stderr
    off, on = sorted(out.glob("*.mcap"))
    return {"off": off, "on": on, "stdout": p.stdout}


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- resim ----------------------------------------------------------------------------
def test_resim_with_the_run_s_config_reproduces_its_figures_and_signals(cli, run_logs,
                                                                       tmp_path):
    src = run_logs["on"]
    before = sha(src)
    out = tmp_path / "again.mcap"
    p = cli("resim", str(src), "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "changed: nothing" in p.stdout
    figures = ("first contact", "contact exits", "settling time", "E final", "E min",
               "E drift", "peak wall force", "v_m alternating", "energy the PC",
               "oscillation in contact", "envelope growth", "amplitude A1", "amplitude A2")
    rows = {}
    for line in p.stdout.splitlines():
        if line.startswith(figures + ("ticks",)):
            cells = line.split("  ")
            cells = [c.strip() for c in cells if c.strip()]
            assert cells[1] == cells[2], line
            rows[cells[0]] = cells[1]
    # the rows `hapticd run` printed for this log, in its order, with its figures
    ran = [[c.strip() for c in line.split("  ") if c.strip()]
           for line in run_logs["stdout"].splitlines() if line.startswith(figures)]
    assert len(ran) == len(figures) and [r[0] for r in ran] == list(rows)[:len(figures)]
    assert all(rows[r[0]] == r[2] for r in ran), (ran, rows)  # r[2]: the PC on column
    assert rows["oscillation in contact"].endswith(" Hz") and \
        rows["envelope growth"].endswith(" /s") and rows["amplitude A1, first half"]
    a, b = read_log(src), read_log(out)
    for name in ("counts", "x", "v_e", "v_m", "E", "f_e", "current", "flags"):
        assert a[name].tobytes() == b[name].tobytes(), name
    cfg = a.config()
    figs = [wall_hit_metrics(x.signals, cfg.period, settle_position(cfg), 2e-5)
            for x in (a, b)]
    assert figs[0] == figs[1]
    assert b.run["pc"] == "on" and "resim" in b.run["command"]
    assert sha(src) == before


def test_resim_with_overrides_changes_the_run(cli, run_logs, tmp_path):
    src = run_logs["off"]
    out = tmp_path / "damped.mcap"
    p = cli("resim", str(src), "--set", "estimator.kind=fdm", "--set", "driver.mass=0.2",
            "--out", str(out))
    assert p.returncode == 0, p.stderr
    assert "changed: driver.mass 0.1 → 0.2, estimator.kind levant → fdm" in p.stdout
    new = read_log(out)
    assert new.metadata["hapticd.config"]["estimator.kind"] == "fdm"
    assert not np.array_equal(new["x"], read_log(src)["x"])
    bounces = [line for line in p.stdout.splitlines() if line.startswith("contact exits")]
    assert bounces and bounces[0].split()[-2] != bounces[0].split()[-1]
    p = cli("resim", str(src), "--pc", "on", "--out", str(tmp_path / "pc.mcap"))
    assert p.returncode == 0 and "changed: PC → on" in p.stdout
    assert read_log(tmp_path / "pc.mcap").run["pc"] == "on"


def test_resim_refuses_its_input_as_output_and_bad_settings(cli, run_logs, tmp_path):
    src = run_logs["off"]
    before = sha(src)
    p = cli("resim", str(src), "--out", str(src))
    assert p.returncode == 2 and "never writes over its input" in p.stderr
    p = cli("resim", str(src), "--set", "wall.stiffnes=1", "--out", str(tmp_path / "x.mcap"))
    assert p.returncode == 2 and "--set wall.stiffnes=1: wall.stiffnes: unknown key" in p.stderr
    assert not (tmp_path / "x.mcap").exists()
    assert sha(src) == before


# -- info -----------------------------------------------------------------------------
def test_info_describes_the_run(cli, run_logs):
    p = cli("info", str(run_logs["on"]))
    assert p.returncode == 0, p.stderr
    out = p.stdout
    for text in ("device      sim: 1e+06 counts/m, 1 N/A, current limit 20 A",
                 "driver      sim (mass 0.1, damping 0.5, max_current 20.0, inject none, "
                 "inject_at 0.1, jump_size 0.01, stall_time 0.2, coulomb 0.0, "
                 "stiction 0.0, stiction_band 0.001, amp_bandwidth 0.0, delay 0, noise 0.0, "
                 "noise_seed 0, hand_mass 0.0, hand_damping 0.0, hand_stiffness 0.0, "
                 "hand_target 0.004, hand_speed 0.02, hand_at 0.2, hand_hold 1.0, "
                 "encoder_sign 1, output_sign 1)",
                 "loop        10000 Hz, offline, clock virtual",
                 "estimator   levant: α 12 m/s², λ 5, output u1",
                 "wall        K_e 10000 N/m, B_e 10 N·s/m", "passivity   PC on, δv 0.1 m/s",
                 "samples     5000 ticks, 0 … 4999, none missing; 500 ms of loop time",
                 "faults      none", "session     — (not from a daemon session)",
                 "events      2 (start, stop)", "lateness    median 0 s",
                 "compute     median ", "finished)", "log format 1"):
        assert text in out, text
    # the oscillation's figures, as `hapticd run` printed them for this log
    assert re.search(r"^in contact +oscillation [0-9.]+ Hz, envelope growth [-+][0-9.]+ /s, "
                     r"A1 [0-9.]+ µm, A2 [0-9.]+ µm$", out, re.M), out


def test_info_takes_a_glob_of_a_runs_logs_each_under_its_path(cli, run_logs, tmp_path):
    both = [str(run_logs["off"]), str(run_logs["on"])]
    p = cli("info", *both)
    assert p.returncode == 0, p.stderr
    assert [line[3:] for line in p.stdout.splitlines() if line.startswith("== ")] == both
    assert p.stdout.count("passivity   PC on") == 1 and p.stdout.count("passivity   PC off") == 1
    p = cli("info", *both, "--json")
    assert [d["path"] for d in json.loads(p.stdout)] == both
    # one unreadable log among them: exit 2, nothing printed of the others
    p = cli("info", *both, str(tmp_path / "missing.mcap"))
    assert p.returncode == 2 and p.stdout == "" and "missing.mcap" in p.stderr


def test_info_shows_the_session_id_and_faults_when_present(cli, tmp_path):
    rec = some_records(300)
    rec["flags"] = 0
    rec["flags"][-1] = 8  # FAULT
    path = tmp_path / "session.mcap"
    with LogWriter(path) as w:
        w.start({"hapticd": {"version": "0.2.0", "session_id": "s-42", "rate_hz": "10000"},
                 "hapticd.config": {"device.name": "lab", "driver.kind": "quanser"}})
        w.add_batch(rec)
        w.add_event(299 * 100_000, "error", "fault", "safe state at tick 299: encoder jump",
                    299)
    p = cli("info", str(path))
    assert p.returncode == 0, p.stderr
    assert "session     s-42" in p.stdout
    assert "driver      quanser" in p.stdout
    assert ("faults      1 tick(s) with the FAULT flag, first at tick 299: safe state at "
            "tick 299: encoder jump") in p.stdout


# -- export ---------------------------------------------------------------------------
def test_export_csv_has_a_header_and_reads_back_losslessly(cli, run_logs, tmp_path):
    src = run_logs["on"]
    out = tmp_path / "on.csv"
    p = cli("export", str(src), "--format", "csv", "-o", str(out))
    assert p.returncode == 0, p.stderr
    log = read_log(src)
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == log.names
    assert len(rows) == 1 + len(log)
    for j, name in enumerate(log.names):
        col = np.array([r[j] for r in rows[1:]], dtype=log[name].dtype)
        assert col.tobytes() == log[name].tobytes(), name
    p = cli("export", str(src), "--format", "csv", "--signals", "t,x,E", "-o",
            str(tmp_path / "few.csv"))
    assert p.returncode == 0
    assert (tmp_path / "few.csv").read_text().splitlines()[0] == "t,x,E"
    p = cli("export", str(src), "--format", "csv", "--signals", "t,nope", "-o",
            str(tmp_path / "bad.csv"))
    assert p.returncode == 2 and "no signal(s) nope; signals: tick" in p.stderr
    assert not (tmp_path / "bad.csv").exists()


def test_export_npz_arrays_equal_the_log(cli, run_logs, tmp_path):
    src = run_logs["off"]
    p = cli("export", str(src), "--format", "npz", "-o", str(tmp_path / "off.npz"))
    assert p.returncode == 0, p.stderr
    log = read_log(src)
    with np.load(tmp_path / "off.npz") as z:
        assert sorted(set(z.files) - {"metadata_json"}) == sorted(log.names)
        for name in log.names:
            assert z[name].dtype == log[name].dtype
            assert z[name].tobytes() == log[name].tobytes()
        meta = json.loads(str(z["metadata_json"]))
    assert meta["hapticd.config"]["estimator.alpha"] == "12.0"


def test_export_default_name_is_beside_the_log_and_never_the_log(cli, run_logs, tmp_path):
    src = tmp_path / "copy.mcap"
    src.write_bytes(run_logs["off"].read_bytes())
    p = cli("export", str(src), "--format", "npz")
    assert p.returncode == 0 and (tmp_path / "copy.npz").exists()
    p = cli("export", str(src), "--format", "csv", "-o", str(src))
    assert p.returncode == 2 and "never writes over its input" in p.stderr
    assert src.read_bytes() == run_logs["off"].read_bytes()


# -- bad input, for every command -----------------------------------------------------
COMMANDS = [["info"], ["export", "--format", "csv"], ["replay"], ["resim"], ["plot"]]


@pytest.fixture
def bad_files(tmp_path):
    files = {}
    files["text"] = tmp_path / "notes.mcap"
    files["text"].write_text("this is not a log\n")
    files["future"] = tmp_path / "future.mcap"
    with LogWriter(files["future"]) as w:
        w.start({"hapticd": {"version": "3.0.0", "log_format": "2"}})
        w.add_batch(some_records(10))
    files["foreign"] = tmp_path / "foreign.mcap"
    with open(files["foreign"], "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 1, b"hi", 1)
        w.finish()
    files["missing"] = tmp_path / "missing.mcap"
    return files


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0])
def test_bad_input_gives_a_clear_message_and_exit_status_2(cli, bad_files, tmp_path,
                                                           command):
    expect = {"text": "not an MCAP file: it starts with",
              "future": "log format 2 (written by hapticd 3.0.0); this hapticd",
              "foreign": "an MCAP file without hapticd's /hapticd/samples channel",
              "missing": "cannot read: No such file or directory"}
    before = {k: sha(v) for k, v in bad_files.items() if v.exists()}
    listing = sorted(p.name for p in tmp_path.iterdir())
    for kind, path in bad_files.items():
        p = cli(*command[:1], str(path), *command[1:], cwd=tmp_path)
        assert p.returncode == 2, (kind, p.stdout, p.stderr)
        assert p.stderr.startswith(f"hapticd: error: {path}: "), p.stderr
        assert expect[kind] in p.stderr, (kind, p.stderr)
        assert "Traceback" not in p.stderr
    assert {k: sha(v) for k, v in bad_files.items() if v.exists()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == listing  # nothing written


def test_a_truncated_log_is_read_with_a_warning_by_every_command(cli, run_logs, tmp_path):
    from hapticd.logs.writer import LogWriter as W
    rec = read_log(run_logs["on"]).records()
    full = tmp_path / "full.mcap"
    with W(full, flush_interval=0.0) as w:
        w.start({"hapticd": {"version": "0.1.0", "pc": "on", "rate_hz": "10000"},
                 "hapticd.config": read_log(run_logs["on"]).metadata["hapticd.config"]})
        for i in range(0, 5000, 1000):
            w.add_batch(rec[i:i + 1000])
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[:int(len(data) * 0.7)])
    before = sha(cut)
    for command in (["info"], ["export", "--format", "npz", "-o", str(tmp_path / "c.npz")],
                    ["replay", "--out", str(tmp_path / "c-replay.mcap")],
                    ["plot", "-o", str(tmp_path / "c.png")]):
        p = cli(command[0], str(cut), *command[1:], cwd=tmp_path)
        assert p.returncode == 0, (command, p.stderr)
        assert f"hapticd: warning: {cut}: cut off at byte" in p.stderr, p.stderr
        assert "hapticd recover" in p.stderr
    assert "bit for bit" in cli("replay", str(cut), "--out", str(tmp_path / "r.mcap")).stdout
    with np.load(tmp_path / "c.npz") as z:
        assert len(z["tick"]) in (1000, 2000, 3000, 4000)
        assert z["x"].tobytes() == rec["x"][:len(z["tick"])].tobytes()
    assert sha(cut) == before
