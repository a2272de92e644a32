"""What scripts use: --json output, export to .mat and Parquet, Log.to_pandas(), the
shell completion of config names and --set keys."""

import json
import sys

import numpy as np
import pytest

from hapticd.logs.reader import LogError, read_log


@pytest.fixture(scope="module")
def one_log(tmp_path_factory):
    from hapticd.config import load_config
    from hapticd.runs.offline import run_wall_hit

    out = tmp_path_factory.mktemp("logs")
    return run_wall_hit(load_config(None, ["protocol.duration=0.05"]), True, out).log_path


def test_run_json_is_one_document_with_every_run(cli, tmp_path):
    p = cli("run", "--duration", "0.02", "--out", str(tmp_path), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)  # stdout holds the JSON and nothing else
    assert [r["pc"] for r in doc["runs"]] == [False, True]
    for r in doc["runs"]:
        assert r["ticks"] == 200 and r["fault"] is None
        assert read_log(r["log_path"]).pc == r["pc"]
        assert isinstance(r["metrics"]["first_contact"], float)
    assert "wall hit on sim" in p.stderr


def test_info_json_holds_the_facts_and_the_metadata(cli, one_log):
    p = cli("info", str(one_log), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["samples"]["count"] == 500 and doc["samples"]["missing"] == 0
    assert doc["pc"] is True and doc["rate_hz"] == 10000.0 and doc["finished"]
    assert doc["metadata"]["hapticd.config"]["estimator.alpha"] == "12.0"
    assert {e["kind"] for e in doc["events"]} == {"start", "stop"}
    assert "/hapticd/state" in doc["channels"]


def test_replay_json_says_identical_for_the_log_s_own_settings(cli, one_log, tmp_path):
    out = tmp_path / "r.mcap"
    p = cli("replay", str(one_log), "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["identical"] is True and doc["out"] == str(out)
    assert {d["name"] for d in doc["differences"]} >= {"v_e", "E"}


@pytest.mark.parametrize("fmt", ["mat", "parquet"])
def test_export_mat_and_parquet_hold_every_signal_bit_for_bit(cli, one_log, tmp_path, fmt):
    out = tmp_path / f"x.{fmt}"
    p = cli("export", str(one_log), "--format", fmt, "-o", str(out))
    assert p.returncode == 0, p.stderr
    log = read_log(one_log)
    if fmt == "mat":
        import scipy.io
        got = scipy.io.loadmat(out)
        meta = json.loads(str(got["metadata_json"][0]))
        cols = {n: got[n].ravel() for n in log.signals}
        assert got["x"].shape == (len(log), 1)  # column vectors, as MATLAB expects
    else:
        import pyarrow.parquet as pq
        table = pq.read_table(out)
        meta = json.loads(table.schema.metadata[b"hapticd"])
        cols = {n: table.column(n).to_numpy() for n in log.signals}
    assert meta == log.metadata
    for name, values in log.signals.items():
        assert cols[name].dtype == values.dtype, name
        np.testing.assert_array_equal(cols[name], values)


def test_an_export_without_its_optional_library_names_the_extra(one_log, tmp_path,
                                                                 monkeypatch):
    from hapticd.logs import export

    monkeypatch.setitem(sys.modules, "pyarrow", None)
    with pytest.raises(LogError, match=r"pip install pyarrow .*'\.\[parquet\]'"):
        export.export_parquet(read_log(one_log), tmp_path / "x.parquet")
    assert not list(tmp_path.iterdir())


def test_pandas_dataframe_of_a_log_is_its_table_of_signals(one_log):
    import pandas as pd

    log = read_log(one_log)
    df = pd.DataFrame(log)
    assert list(df.columns) == log.names and len(df) == len(log)
    for name in log.names:
        np.testing.assert_array_equal(df[name].to_numpy(), log[name])
        assert df[name].dtype == log[name].dtype
    assert list(log.keys()) == log.names and dict(log.items())["x"] is log["x"]
    assert len(log) == len(log["x"]) != len(log.names)  # len: ticks, as ever
    few = read_log(one_log, signals=["t", "x"])
    assert list(pd.DataFrame(few, columns=["x"]).columns) == ["x"]


def test_to_pandas_is_indexed_by_time_with_a_column_per_flag(one_log, monkeypatch):
    log = read_log(one_log)
    df = log.to_pandas()
    assert len(df) == len(log) and df.index.name == "t"
    np.testing.assert_array_equal(df.index.to_numpy(), log["t"])
    np.testing.assert_array_equal(df["x"].to_numpy(), log["x"])
    assert df["contact"].dtype == bool and df["contact"].sum() == np.count_nonzero(
        log["flags"] & 4)
    assert df.attrs["metadata"]["hapticd"]["pc"] == "on"
    assert list(log.to_pandas(["x", "E"], flags=False).columns) == ["x", "E"]
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"pip install pandas .*'\.\[pandas\]'"):
        log.to_pandas()


def _complete(cli, words: str) -> list[str]:
    n = len(words.split()) - (0 if words.endswith(" ") else 1)
    p = cli(env={"_HAPTICD_COMPLETE": "bash_complete", "COMP_WORDS": words,
                 "COMP_CWORD": str(n)})
    assert p.returncode == 0, p.stderr
    return [line.split(",", 1)[1] for line in p.stdout.splitlines()]


def test_completion_offers_config_names_and_set_keys(cli):
    assert "sim" in _complete(cli, "hapticd run s")
    assert "can-sim" in _complete(cli, "hapticd serve c")
    keys = _complete(cli, "hapticd run --set estimator.")
    assert "estimator.alpha=" in keys and "estimator.lambda=" in keys
    assert _complete(cli, "hapticd run --set estimator.alpha=") == ["estimator.alpha=12.0"]
    # the keys of the config named on the command line: the CAN driver's here
    assert "driver.node_id=" in _complete(cli, "hapticd run can-sim --set driver.no")
    assert "live.port=" in _complete(cli, "hapticd serve --set live.")


def test_plain_makes_dataclasses_paths_numpy_and_nan_json_able():
    from dataclasses import dataclass
    from pathlib import Path

    from hapticd.cli.common import plain

    @dataclass
    class R:
        p: Path
        x: float
        n: object

    doc = plain({"r": R(Path("/a/b"), float("nan"), np.float64(1.5)), "a": np.arange(3),
                 "i": np.int64(7), "t": (1, float("inf"))})
    assert doc == {"r": {"p": "/a/b", "x": None, "n": 1.5}, "a": [0, 1, 2], "i": 7,
                   "t": [1, None]}
    json.dumps(doc, allow_nan=False)


def test_zwidth_json_gives_the_summary_and_the_files(cli, tmp_path):
    out = tmp_path / "zw"
    args = ("zwidth", "--axis", "wall.stiffness=1000,20000", "--axis", "wall.damping=0,5",
            "--duration", "0.02", "--out", str(out), "--engine", "python", "--workers", "1",
            "--no-figure", "--json")
    p = cli(*args)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["points"] == 4 and doc["ran"] == 4 and doc["figure"] is None
    assert doc["summary"][0]["points"] == 4
    assert json.loads(open(doc["sweep_json"]).read())["complete"] is True
    p = cli(*args, "--rerun", "3")
    assert p.returncode == 0, p.stderr
    rerun = json.loads(p.stdout)
    assert rerun["point"] == 3 and rerun["command"].startswith("hapticd run")
