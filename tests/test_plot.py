"""`hapticd plot`: the paper's position and energy figures, as PNG, SVG and PDF."""

import struct

import numpy as np
import pytest

from hapticd.logs.reader import read_log
from hapticd.logs.plot import envelope, plot_logs
from hapticd.runs.offline import run_wall_hit
from hapticd.config import load_config


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    out = tmp_path_factory.mktemp("plot")
    cfg = load_config(None, ["protocol.duration=0.3"])
    return [run_wall_hit(cfg, pc, out, stamp="p").log_path for pc in (False, True)]


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_plot_writes_png_svg_and_pdf(cli, pair, tmp_path):
    for suffix, magic in ((".png", b"\x89PNG"), (".svg", b"<?xml"), (".pdf", b"%PDF")):
        out = tmp_path / f"fig{suffix}"
        p = cli("plot", *map(str, pair), "-o", str(out))
        assert p.returncode == 0, p.stderr
        assert out.read_bytes()[:len(magic)] == magic
        assert out.stat().st_size > 20_000
    w, h = png_size(tmp_path / "fig.png")
    assert w >= 1500 and h >= 1200
    svg = (tmp_path / "fig.svg").read_text()
    for text in ("position x (mm)", "ΔP-PC energy E (mJ)", "time (s)", "PC off", "PC on",
                 "in contact", "wall x_w = 2 mm"):
        assert text in svg, text


def test_plot_default_name_and_bad_output(cli, pair, tmp_path):
    p = cli("plot", str(pair[0]))
    assert p.returncode == 0, p.stderr
    assert pair[0].with_suffix(".png").exists()
    p = cli("plot", str(pair[0]), "-o", str(tmp_path / "fig.jpg"))
    assert p.returncode == 2
    assert "unknown figure format '.jpg'; allowed: .png, .svg, .pdf" in p.stderr
    p = cli("plot", str(pair[0]), str(pair[1]), "-o", str(pair[1]))
    assert p.returncode == 2 and "is an input log" in p.stderr


def test_faults_and_replays_are_drawn(pair, tmp_path):
    from hapticd.logs.replay import replay, write_replay
    log = read_log(pair[1])
    log.signals["flags"][-1] |= 8
    log.events.append({"kind": "fault", "message": "encoder jump"})
    rep = tmp_path / "rep.mcap"
    write_replay(replay(pair[0], ["estimator.alpha=30"]), rep)
    out = plot_logs([log, read_log(rep)], tmp_path / "f.svg")
    svg = out.read_text()
    assert "fault: encoder jump" in svg
    assert "replayed (estimator.alpha=30.0)" in svg


def test_the_envelope_keeps_every_extreme():
    t = np.arange(1_000_003) * 1e-4
    y = np.sin(t * 300.0)
    y[123_457] = 5.0
    tt, yy = envelope(t, y, 1000)
    assert len(yy) < 3000
    assert yy.max() == 5.0 and yy.min() == y.min()
    assert np.all(np.diff(tt) >= 0)


def test_the_wall_is_named_in_the_legend_not_written_over_the_traces(pair, tmp_path, monkeypatch):
    """A settled run rests just past the wall: a label on the wall's line was struck
    through by its trace."""
    import matplotlib.figure
    figs = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda fig, *a, **k: (figs.append(fig), save(fig, *a, **k))[1])
    plot_logs([read_log(p) for p in pair], tmp_path / "f.png")
    ax_x = figs[0].axes[0]
    assert "wall x_w = 2 mm" in [t.get_text() for t in ax_x.get_legend().get_texts()]
    assert not [t for t in ax_x.texts if "wall" in t.get_text()]
