"""The bench's pictures: the table PNGs (a dot and a 95 % interval per cell, also for a cell of
0 successes; the paper's figures as marks; a title that fits) and the rollout GIFs (the tactile
image beside the camera)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tacdex.bench import report
from tacdex.bench.report import plot_table, replot
from tacdex.bench.rollout_gif import GifFrame, compose, write_rollout_gif
from tacdex.bench.stats import wilson

TASKS = ["flip", "open_box"]


def _record(label, cells):
    per_task = {t: {"successes": k, "n": n, "causes": {}} for t, (k, n) in zip(TASKS, cells)}
    return {"label": label, "per_task": per_task, "successes": sum(k for k, _ in cells), "n": sum(n for _, n in cells)}


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    """plot_table's figure, kept instead of closed."""
    figures = []
    real = report.save_figure

    def keep(fig, path, **kw):
        real(fig, path, **kw)
        fig.canvas.draw()
        figures.append(fig)

    monkeypatch.setattr(report, "save_figure", keep)
    monkeypatch.setattr("matplotlib.pyplot.close", lambda fig=None: None)
    records = [_record("ours", [(0, 20), (7, 20)]), _record("dp", [(3, 20), (0, 20)])]
    title = "Table I: success on held-out seeds (scale small, 20 episodes per cell) " * 2  # long: must wrap
    plot_table(records, TASKS, title, tmp_path / "t.png", {"ours": 78, "dp": 53})
    return figures[0], tmp_path / "t.png"


def _error_bars(ax):
    """(x, low, high) of every error bar drawn, in %."""
    out = []
    for c in ax.containers:
        if type(c).__name__ == "ErrorbarContainer":
            segs = c.lines[2][0].get_segments()
            for s in segs:
                out.append((float(s[0][0]), float(s[0][1]), float(s[1][1])))
    return sorted(out)


def test_every_cell_has_its_interval_even_at_zero(drawn):
    fig, path = drawn
    assert path.stat().st_size > 0
    ax = fig.axes[0]
    bars = _error_bars(ax)
    assert len(bars) == 2 * 3  # two methods x (two tasks + average)
    expected = []
    for k, n in [(0, 20), (7, 20), (7, 40), (3, 20), (0, 20), (3, 40)]:
        lo, hi = wilson(k, n)
        expected.append((100 * lo, 100 * hi))
    got = sorted((lo, hi) for _, lo, hi in bars)
    np.testing.assert_allclose(got, sorted(expected), atol=1e-9)
    zero = [b for b in bars if b[1] == 0.0]
    assert len(zero) == 2 and all(hi > 10 for _, _, hi in zero)  # 0/20: up to about 16 %, drawn


@pytest.mark.parametrize("k, n", [(50, 50), (46, 50), (0, 50), (1, 3)])
def test_any_count_draws(tmp_path, k, n):
    # 50/50: Wilson's upper end is 1 up to rounding, which once gave a negative error bar
    plot_table([_record("ours", [(k, n), (n, n)])], TASKS, "t", tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0


def test_paper_figures_are_marks_at_the_average(drawn):
    fig, _ = drawn
    ax = fig.axes[0]
    marks = [ln for ln in ax.lines if ln.get_marker() == "D"]
    assert sorted(float(m.get_ydata()[0]) for m in marks) == [53.0, 78.0]
    assert all(float(m.get_xdata()[0]) > 1.5 for m in marks)  # the "average" group, third on the axis
    assert "paper, real robot (avg.)" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_title_is_wrapped_inside_the_picture(drawn):
    fig, _ = drawn
    ax = fig.axes[0]
    title = ax._left_title
    assert title.get_text().count("\n") >= 2  # the long title wrapped, then the key to the marks
    box, page = title.get_window_extent(), fig.bbox
    assert box.x0 >= page.x0 and box.x1 <= page.x1 and box.y1 <= page.y1


def test_replot_from_results_json(tmp_path):
    summary = {"scale": "tiny", "tasks": TASKS, "table_I": [_record("ours", [(1, 4), (0, 4)])], "table_II": [], "table_III": []}
    (tmp_path / "results.json").write_text(json.dumps(summary))
    (tmp_path / "bench_config.json").write_text(json.dumps({"eval_episodes": 4}))
    assert [p.name for p in replot(tmp_path, tmp_path / "pics")] == ["table_I.png"]
    with pytest.raises(FileNotFoundError, match="results.json"):
        replot(tmp_path / "pics")
    assert report.main([str(tmp_path)]) == 0 and (tmp_path / "table_I.png").exists()


def _frames(n=6, size=(32, 40)):
    rng = np.random.default_rng(0)
    frames = []
    for k in range(n):
        tactile = np.zeros((120, 3))
        if k >= 3:  # contact on the thumb tip from the fourth frame
            tactile[:15, 2] = 200.0
        frames.append(GifFrame(rng.integers(0, 255, (*size, 3), dtype=np.uint8), tactile))
    return frames


def test_gif_frame_is_camera_then_touch():
    frames = _frames()
    rgb, vmax = compose(frames)
    assert vmax > 0 and len(rgb) == len(frames)
    h, w = frames[0].image.shape[:2]
    for f, out in zip(frames, rgb):
        np.testing.assert_array_equal(out[:h, :w], f.image)  # the camera, untouched, on the left
        assert out.shape[0] > h and out.shape[1] > w + 4 + 10  # a tactile panel beside it, a caption under
    touch = lambda k: rgb[k][:h, w + 4 :].astype(int)  # noqa: E731
    np.testing.assert_array_equal(touch(0), touch(1))  # no contact: the same panel
    assert np.abs(touch(4) - touch(0)).sum() > 0  # contact shows


def test_gif_written(tmp_path):
    from PIL import Image

    frames = _frames()
    write_rollout_gif(frames, tmp_path / "r.gif", scale=2)
    with Image.open(tmp_path / "r.gif") as g:
        assert g.n_frames == len(frames)
        h, w = frames[0].image.shape[:2]
        assert g.size[1] == 2 * (h + 12) and g.size[0] > 2 * (w + 4)
    with pytest.raises(ValueError, match="at least one frame"):
        write_rollout_gif([], tmp_path / "x.gif")
