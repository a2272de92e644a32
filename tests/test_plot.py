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
    assert "fault, PC on, at 0.2999 s: encoder jump" in svg  # in the legend
    assert "replayed (estimator.alpha=30.0)" in svg


def test_a_fault_s_text_leaves_the_panels_full_width_and_the_title_whole(pair):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hapticd.logs.plot import _figure

    log = read_log(pair[1])
    log.signals["flags"][1500] |= 8
    log.events.append({"kind": "fault", "message": "SafetyFault: velocity +99.960 m/s over "
                                                   "the limit 20 m/s, a long reason " * 2})
    fig = _figure(plt, [log], ["x", "E", "contact"], None, (9.0, 7.5), None)
    fig.canvas.draw()
    box = fig.bbox
    for ax in fig.axes:
        assert ax.get_position().width > 0.75  # not squeezed into half the figure
    texts = [fig._suptitle, *fig.legends[0].get_texts()]
    for text in texts:
        ext = text.get_window_extent()
        assert ext.x0 >= box.x0 and ext.x1 <= box.x1 and ext.y1 <= box.y1, text.get_text()
    plt.close(fig)


def test_labels_sit_in_the_legend_and_the_gains_under_the_title(pair, tmp_path):
    logs = [read_log(p) for p in pair]
    from hapticd.logs.plot import gains_line

    line = gains_line(logs)
    assert line == ("estimator levant, α 12 m/s², λ 5, K_e 10000 N/m, B_e 10 N·s/m, "
                    "δv 0.1 m/s, PC variant paper, f_h 2 N, rate 10000 Hz")
    svg = plot_logs(logs, tmp_path / "g.svg").read_text()
    assert "estimator levant, α 12 m/s², λ 5, K_e 10000 N/m" in svg
    hgo = read_log(pair[0])
    hgo.metadata["hapticd.config"] = {**hgo.metadata["hapticd.config"],
                                      "estimator.kind": "hgo"}
    assert gains_line([hgo]).startswith("estimator hgo, ε 0.0005 s, K_e")  # no α, λ
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hapticd.logs.plot import _figure
    fig = _figure(plt, logs, ["x", "E", "contact"], None, (9.0, 7.5), None)
    fig.canvas.draw()
    ax_x = fig.axes[0]
    # no text drawn inside the position panel: the wall's label is a legend entry
    assert not ax_x.texts and "wall x_w = 2 mm" in [t.get_text() for t in
                                                    fig.legends[0].get_texts()]
    plt.close(fig)


def test_pdfs_embed_truetype_fonts_not_type3(pair, tmp_path):
    data = plot_logs([read_log(p) for p in pair], tmp_path / "f.pdf").read_bytes()
    assert b"/Type3" not in data and b"/FontFile2" in data  # FontFile2: TrueType


def test_size_time_range_and_signals_options(cli, pair, tmp_path):
    out = tmp_path / "s.png"
    p = cli("plot", *map(str, pair), "-o", str(out), "--size", "3.5x2.8", "--time",
            "0.01:0.1", "--signals", "x,v_e,f_e,current,contact")
    assert p.returncode == 0, p.stderr
    assert png_size(out) == (700, 560)  # 200 dpi
    svg_out = tmp_path / "s.svg"
    p = cli("plot", str(pair[0]), "-o", str(svg_out), "--signals", "f_e,current")
    svg = svg_out.read_text()
    assert "wall force f_e (N)" in svg and "current (A)" in svg and "in contact" not in svg
    for bad, why in ((["--size", "3"], "expected WxH"), (["--time", "0.2:0.1"],
                     "the end must come after the start"), (["--signals", "x,nope"],
                     "no panel nope")):
        p = cli("plot", str(pair[0]), "-o", str(tmp_path / "bad.png"), *bad)
        assert p.returncode == 2 and why in p.stderr, p.stderr
        assert not (tmp_path / "bad.png").exists()


def test_the_envelope_keeps_every_extreme():
    t = np.arange(1_000_003) * 1e-4
    y = np.sin(t * 300.0)
    y[123_457] = 5.0
    tt, yy = envelope(t, y, 1000)
    assert len(yy) < 3000
    assert yy.max() == 5.0 and yy.min() == y.min()
    assert np.all(np.diff(tt) >= 0)


def test_a_scene_without_a_wall_is_not_drawn_as_a_wall_hit(cli, tmp_path):
    """An interactive scene (a bump and a valley, no wall): its title says so, f_e is the
    rendered force, no wall line, and each object's colour is none of the runs'."""
    p = cli("run", "hapkit-bump-valley", "--pc", "on", "--duration", "0.3", "--out",
            str(tmp_path), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    log = read_log(next(tmp_path.glob("*-pc-on.mcap")))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hapticd.logs.plot import _figure
    fig = _figure(plt, [log], ["x", "f_e", "scene"], None, (9.0, 7.5), None)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert fig._suptitle.get_text().startswith("Interactive session on sim")
    assert not any(text.startswith("wall x_w") for text in legend), legend
    assert fig.axes[1].get_ylabel() == "rendered force f_e (N)"
    assert "f_h" not in fig.axes[0].get_title()  # the hand pushes, not the protocol
    run_colour = fig.axes[0].lines[0].get_color()
    assert {line.get_color() for line in fig.axes[2].lines}.isdisjoint({run_colour})
    assert len(fig.axes[2].lines) == 2
    plt.close(fig)
