"""torchcap.report.svg: the charts parse, split at NaN, tick sensibly and reject bad input."""

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from torchcap.errors import ConfigError, ShapeError
from torchcap.report.svg import (
    BAND_COLOUR,
    PALETTE,
    Series,
    format_ticks,
    line_chart,
    true_runs,
)


def parse(svg: str) -> ET.Element:
    root = ET.fromstring(svg)
    assert root.tag == "svg" and root.get("role") == "img"
    return root


def texts(root: ET.Element) -> list[str]:
    return [t.text or "" for t in root.iter("text")]


def y_tick_labels(root: ET.Element) -> list[str]:
    return [t.text or "" for t in root.iter("text") if t.get("text-anchor") == "end"]


def x_tick_labels(root: ET.Element) -> list[str]:
    return [t.text or "" for t in root.iter("text")
            if t.get("text-anchor") == "middle" and re.fullmatch(r"-?\d+", t.text or "")]


def lines(root: ET.Element, colour: str) -> list[ET.Element]:
    return [e for e in root.iter() if e.tag in ("polyline", "circle")
            and colour in (e.get("stroke"), e.get("fill"))]


def points(polyline: ET.Element) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")] for p in polyline.get("points").split()])


def test_chart_parses_with_title_labels_and_size():
    rng = np.random.default_rng(0)
    svg = line_chart([Series("e2d", rng.uniform(0, 5, 30))], title="E2d <px^2>",
                     xlabel="frame", ylabel="px\u00b2", size=(500, 220))
    root = parse(svg)
    assert root.get("viewBox") == "0 0 500 220"
    assert root.find("title").text == "E2d <px^2>"
    assert {"E2d <px^2>", "frame", "px\u00b2"} <= set(texts(root))
    assert "xmlns" not in svg and "http" not in svg and "<script" not in svg
    assert len(root.findall("polyline")) == 1
    assert not [t for t in texts(root) if t == "e2d"], "one series: no legend"


def test_nan_splits_the_series():
    y = np.array([1.0, 2.0, np.nan, 3.0, 4.0, 5.0, np.nan, np.nan, 2.0, np.nan, 1.0, 1.5])
    root = parse(line_chart([Series("a", y)]))
    polys = root.findall("polyline")
    dots = root.findall("circle")
    assert [len(points(p)) for p in polys] == [2, 3, 2]  # frames 0-1, 3-5, 10-11
    assert len(dots) == 1  # frame 8 alone


def test_points_sit_where_the_axes_say():
    y = np.array([0.0, 10.0, 5.0])
    root = parse(line_chart([Series("a", y)], size=(400, 200)))
    pts = points(root.find("polyline"))
    assert pts[0, 0] < pts[1, 0] < pts[2, 0]
    assert pts[0, 1] > pts[2, 1] > pts[1, 1]  # y grows upwards
    assert pts[2, 1] == pytest.approx((pts[0, 1] + pts[1, 1]) / 2, abs=0.2 + 0.1 * 200 / 10)
    labels = y_tick_labels(root)
    assert labels[0] == "0" and float(labels[-1]) >= 10.0


def test_ticks_are_round_and_cover_the_data():
    for hi in (0.37, 4.2, 87.0, 1234.0):
        y = np.linspace(0.0, hi, 50)
        root = parse(line_chart([Series("a", y)]))
        values = [float(v) for v in y_tick_labels(root)]
        steps = np.diff(values)
        assert 3 <= len(values) <= 8
        assert np.allclose(steps, steps[0]) and values[0] <= 0 and values[-1] >= hi
        mantissa = steps[0] / 10 ** np.floor(np.log10(steps[0]))
        assert any(np.isclose(mantissa, m) for m in (1, 2, 2.5, 5))
        xs = [int(v) for v in x_tick_labels(root)]
        assert xs[0] == 0 and xs[-1] <= 49 and len(set(np.diff(xs))) == 1


def test_tiny_values_get_a_power_of_ten_note():
    root = parse(line_chart([Series("arap", np.linspace(1e-5, 9e-5, 10))], ylabel="m\u00b2"))
    assert "m\u00b2 (\u00d71e-4)" in texts(root)  # ticks 0 .. 1e-4
    assert y_tick_labels(root) == ["0.00", "0.25", "0.50", "0.75", "1.00"]
    root = parse(line_chart([Series("big", np.linspace(0, 4e6, 10))]))
    assert "\u00d71e6" in texts(root) and y_tick_labels(root)[-1] == "4"


def test_log_axis_has_decade_ticks():
    y = np.array([1e-3, 1e-1, 10.0, 0.0, 50.0])
    root = parse(line_chart([Series("e", y)], log_y=True))
    values = [float(v) for v in y_tick_labels(root)]
    assert values[0] <= 1e-3 and values[-1] >= 50.0 and len(values) >= 3
    exponents = np.log10(values)
    assert np.allclose(exponents, np.round(exponents)) and len(set(np.diff(exponents))) == 1
    assert y_tick_labels(parse(line_chart([Series("e", np.array([2.0, 300.0]))], log_y=True))) \
        == ["1", "10", "100", "1000"]
    assert len(root.findall("polyline")) == 1 and len(root.findall("circle")) == 1  # 0 is a gap


def test_several_series_get_a_legend_and_colours():
    y = np.arange(10.0)
    root = parse(line_chart([Series("refined", y), Series("batch", y + 1, dashed=True)],
                            bands=[(2, 3)], band_label="kept"))
    assert {"refined", "batch", "kept"} <= set(texts(root))
    assert len(lines(root, PALETTE[0])) == 1 and len(lines(root, PALETTE[1])) == 1
    dashed = [p for p in root.findall("polyline") if p.get("stroke-dasharray")]
    assert len(dashed) == 1 and dashed[0].get("stroke") == PALETTE[1]


def test_bands_cover_the_flagged_frames():
    y = np.arange(20.0)
    root = parse(line_chart([Series("a", y)], bands=true_runs(np.isin(np.arange(20), [0, 5, 6]))))
    bands = [r for r in root.findall("rect") if r.get("class") == "band"]
    assert len(bands) == 2 and all(b.get("fill") == BAND_COLOUR for b in bands)
    pts = points(root.find("polyline"))
    x0, w0 = float(bands[0].get("x")), float(bands[0].get("width"))
    x1, w1 = float(bands[1].get("x")), float(bands[1].get("width"))
    step = pts[1, 0] - pts[0, 0]
    assert x0 == pytest.approx(pts[0, 0], abs=0.1) and w0 == pytest.approx(step / 2, abs=0.2)
    assert x1 == pytest.approx(pts[5, 0] - step / 2, abs=0.2)
    assert w1 == pytest.approx(2 * step, abs=0.2)


@pytest.mark.parametrize("y", [np.array([]), np.full(12, np.nan)], ids=["empty", "all-nan"])
def test_no_data(y):
    root = parse(line_chart([Series("a", y)], title="nothing"))
    assert "no data" in texts(root)
    assert not root.findall("polyline") and not root.findall("circle")
    assert len(y_tick_labels(root)) >= 2


def test_single_value_is_a_dot():
    root = parse(line_chart([Series("a", np.array([3.0]))]))
    assert len(root.findall("circle")) == 1 and not root.findall("polyline")


def test_y_limits_clip_to_the_area():
    root = parse(line_chart([Series("iou", np.array([0.5, 1.7, -0.2]))], y_limits=(0.0, 1.0)))
    assert float(y_tick_labels(root)[0]) == 0.0 and float(y_tick_labels(root)[-1]) == 1.0
    box = [r for r in root.findall("rect") if r.get("fill") == "none"][0]
    top, height = float(box.get("y")), float(box.get("height"))
    pts = points(root.find("polyline"))
    assert pts[1, 1] == pytest.approx(top) and pts[2, 1] == pytest.approx(top + height)


def test_labels_are_escaped():
    svg = line_chart([Series("<a>", np.arange(3.0)), Series("b&c", np.arange(3.0))],
                     title="<script>x</script>")
    assert "<script>" not in svg and "&lt;script&gt;" in svg and "b&amp;c" in svg
    parse(svg)


def test_bad_input_raises():
    with pytest.raises(ShapeError, match="'b' has 4 values but there are 5 x positions"):
        line_chart([Series("a", np.zeros(5)), Series("b", np.zeros(4))])
    with pytest.raises(ShapeError, match="x positions"):
        line_chart([Series("a", np.zeros(5))], x=np.arange(6))
    with pytest.raises(ShapeError, match=r"shape \(2, 3\)"):
        line_chart([Series("a", np.zeros((2, 3)))])
    with pytest.raises(ConfigError, match="at least one series"):
        line_chart([])
    with pytest.raises(ConfigError, match="too small"):
        line_chart([Series("a", np.zeros(3))], size=(50, 50))
    with pytest.raises(ConfigError, match="log_y"):
        line_chart([Series("a", np.ones(3))], log_y=True, y_limits=(0.0, 1.0))
    with pytest.raises(ShapeError):
        true_runs(np.zeros((2, 2)))


def test_true_runs_and_format_ticks():
    assert true_runs(np.array([1, 1, 0, 0, 1, 0, 1, 1, 1])) == [(0, 1), (4, 4), (6, 8)]
    assert true_runs(np.zeros(4, dtype=bool)) == [] and true_runs(np.array([])) == []
    assert format_ticks(np.array([0.0, 2.5, 5.0, 7.5])) == ["0.0", "2.5", "5.0", "7.5"]
    assert format_ticks(np.array([-0.2, 0.0, 0.2])) == ["-0.2", "0.0", "0.2"]
    assert format_ticks(np.array([0.0, 5e-4, 1e-3])) == ["0", "0.0005", "0.001"]
