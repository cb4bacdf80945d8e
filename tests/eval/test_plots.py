"""torchcap.eval.plots: OpenCV charts put the data where the axes say."""

import cv2
import numpy as np
import pytest

from torchcap.eval.plots import (
    BLUE,
    RED,
    bar_chart,
    line_chart,
    nice_ticks,
    save_png,
    stack_panels,
    write_report_plots,
)
from torchcap.eval.sequence import EvalReport


def colour_mask(img, colour):
    return (img == np.array(colour, dtype=np.uint8)).all(axis=-1)


@pytest.mark.parametrize(("lo", "hi", "expected"), [
    (0.0, 5.3, [0, 1, 2, 3, 4, 5, 6]),
    (0.0, 0.873, [0, 0.2, 0.4, 0.6, 0.8, 1.0]),
    (0.0, 137.0, [0, 25, 50, 75, 100, 125, 150]),
    (-3.0, 3.0, [-3, -2, -1, 0, 1, 2, 3]),
    (2.0, 2.0, [1.0, 1.5, 2.0, 2.5, 3.0]),
])
def test_nice_ticks(lo, hi, expected):
    assert nice_ticks(lo, hi).tolist() == pytest.approx(expected)


def test_nice_ticks_integer_and_bounded():
    ticks = nice_ticks(0, 49, max_ticks=6, integer=True)
    assert ticks.tolist() == [0, 10, 20, 30, 40, 50]
    assert nice_ticks(0, 3, max_ticks=10, integer=True).tolist() == [0, 1, 2, 3]
    for hi in np.geomspace(1e-3, 1e4, 37):
        t = nice_ticks(0.0, float(hi), max_ticks=6)
        assert 2 <= len(t) <= 6 and t[0] <= 0 and t[-1] >= hi


def test_constant_series_draws_at_its_height():
    chart = line_chart(np.full(40, 5.0), title="err (mm)", size=(600, 240))
    img, ax = chart.image, chart.axes
    assert img.shape == (240, 600, 3)
    _, row = ax.to_pixel(0.0, 5.0)
    blue = colour_mask(img, BLUE)
    rows = np.flatnonzero(blue.any(axis=1))
    assert rows.min() >= round(float(row)) - 1 and rows.max() <= round(float(row)) + 1
    cols = np.flatnonzero(blue.any(axis=0))
    assert cols.min() <= ax.left + 1 and cols.max() >= ax.right - 1
    assert ax.y_range[0] == 0.0 and ax.y_range[1] >= 5.0


def test_step_series_and_nan_gap():
    y = np.r_[np.full(10, 2.0), np.full(10, np.nan), np.full(10, 8.0)]
    chart = line_chart(y)
    blue = colour_mask(chart.image, BLUE)
    ax = chart.axes
    (c2, c8), (r2, r8) = ax.to_pixel(np.array([4.0, 25.0]), np.array([2.0, 8.0]))
    assert blue[int(round(r2)) - 1: int(round(r2)) + 2, int(c2)].any()
    assert blue[int(round(r8)) - 1: int(round(r8)) + 2, int(c8)].any()
    gap0, gap1 = ax.to_pixel(np.array([10.5, 18.5]), np.zeros(2))[0]
    assert not blue[:, int(gap0): int(gap1)].any()


def test_mean_is_a_dashed_red_line():
    chart = line_chart(np.linspace(0.0, 10.0, 30), hline=5.0)
    _, row = chart.axes.to_pixel(0.0, 5.0)
    red_row = colour_mask(chart.image, RED)[int(round(float(row)))]
    cols = red_row[chart.axes.left: chart.axes.right]
    assert 0.4 < cols.mean() < 0.9  # dashes and gaps


def test_chart_has_frame_and_labels():
    chart = line_chart(np.arange(10.0), title="title", xlabel="frame", ylabel="mm")
    img, ax = chart.image, chart.axes
    dark = img.max(axis=-1) < 120
    assert dark[: ax.top].any()  # title
    assert dark[:, : ax.left - 2].any()  # y tick labels
    assert dark[ax.bottom + 2:].any()  # x tick labels
    assert dark[ax.top: ax.bottom, ax.left].all()  # axis line


def test_bar_chart_lengths():
    values = np.array([10.0, 20.0, np.nan, 5.0])
    chart = bar_chart(values, ["a", "bb", "ccc", "d"], title="t", xlabel="mm", size=(500, 300))
    img, ax = chart.image, chart.axes
    assert img.shape == (300, 500, 3)
    blue = colour_mask(img, BLUE)
    zero, _ = ax.to_pixel(0.0, 0.0)
    for k, v in enumerate(values):
        end, row = ax.to_pixel(np.nan_to_num(v), float(k))
        bar = np.flatnonzero(blue[int(round(float(row)))])
        if np.isnan(v):
            assert len(bar) == 0
        else:
            assert abs(bar.min() - zero) <= 1 and abs(bar.max() - end) <= 1
    with pytest.raises(ValueError, match="labels"):
        bar_chart(values, ["a"])


def test_stack_and_save_png(tmp_path):
    a = np.zeros((10, 20, 3), np.uint8)
    b = np.zeros((5, 30, 3), np.uint8)
    assert stack_panels([a, b]).shape == (20, 30, 3)
    assert stack_panels([a, b, a], columns=2).shape == (20, 60, 3)
    path = save_png(tmp_path / "sub" / "x.png", line_chart(np.arange(5.0)).image)
    img = cv2.imread(str(path))
    assert img.shape == (260, 900, 3) and img.std() > 10
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["x.png"]


def test_write_report_plots(tmp_path):
    rep = EvalReport(num_frames=8, per_frame={"mpjpe": np.full(8, 3.0), "iou": np.full(8, 0.5)},
                     per_joint={"mpjpe": np.full(16, 3.0)})
    paths = write_report_plots(rep, tmp_path / "plots")
    assert [p.name for p in paths] == ["per_frame.png", "per_joint.png"]
    frames = cv2.imread(str(paths[0]))
    assert frames.shape == (520, 900, 3)
    top = line_chart(rep.per_frame["mpjpe"], title="mpjpe (mm)", xlabel="frame", hline=3.0)
    _, row = top.axes.to_pixel(0.0, 3.0)
    blue = colour_mask(frames[:260], BLUE)  # the mean dash covers part of the line
    assert blue[int(round(float(row))) - 1: int(round(float(row))) + 2].any(axis=0).sum() > 100
    assert cv2.imread(str(paths[1])).shape == (420, 560, 3)


def test_fixed_y_limits_clip():
    chart = line_chart(np.array([0.5, 0.5, 2.0]), y_limits=(0.0, 1.0))
    ax = chart.axes
    assert ax.y_range == (0.0, 1.0)
    rows = np.flatnonzero(colour_mask(chart.image, BLUE).any(axis=1))
    assert rows.min() >= ax.top - 1


def test_empty_and_all_nan_series_draw_axes_only():
    for y in (np.full(5, np.nan), np.array([])):
        chart = line_chart(y, hline=float("nan"))
        assert not colour_mask(chart.image, BLUE).any()
        assert not colour_mask(chart.image, RED).any()
    assert not colour_mask(bar_chart(np.full(3, np.nan), ["a", "b", "c"]).image, BLUE).any()
