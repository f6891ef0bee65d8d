"""The report's SVG plots (heli_sitl.gap.svgplot): decimation keeps every pixel column's extremes, data map onto
the plot box, ticks are round, NaN breaks a line, and the document is well-formed XML."""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np

from heli_sitl.gap.svgplot import Figure, decimate, nice_ticks

NS = "{http://www.w3.org/2000/svg}"


def test_decimate_keeps_each_columns_min_and_max():
    rng = np.random.default_rng(3)
    x = np.linspace(0.0, 10.0, 20001)
    y = np.sin(x) + rng.standard_normal(x.size)
    y[12345] = 40.0                                   # a spike must survive
    xs, ys = decimate(x, y, 300)
    assert len(xs) <= 600 and np.all(np.diff(xs) > 0)
    assert 40.0 in ys and ys.max() == y.max() and ys.min() == y.min()
    cols = ((x - x[0]) * (299 / (x[-1] - x[0]))).astype(int)
    for c in (0, 57, 299):
        k = cols == c
        sel = ((xs - x[0]) * (299 / (x[-1] - x[0]))).astype(int) == c
        assert set(ys[sel]) == {y[k].min(), y[k].max()}
    short = np.arange(10.0)
    assert decimate(short, short, 300)[0] is short


def test_nice_ticks_are_round_and_inside():
    assert np.allclose(nice_ticks(0.0, 1.0), [0.0, 0.5, 1.0])
    assert np.allclose(nice_ticks(3.0, 47.0), [10.0, 20.0, 30.0, 40.0])
    t = nice_ticks(-0.037, 0.081)
    assert np.allclose(t, [-0.02, 0.0, 0.02, 0.04, 0.06, 0.08])
    assert all(-0.037 <= v <= 0.081 for v in t)


def test_a_line_maps_onto_the_plot_box_and_nan_breaks_it(tmp_path):
    fig = Figure(1, 1, panel_w=400.0, panel_h=100.0)
    ax = fig[0, 0]
    ax.xlim, ax.ylim = (0.0, 4.0), (0.0, 2.0)
    ax.line([0.0, 1.0, np.nan, 3.0, 4.0], [0.0, 2.0, 1.0, 0.0, 2.0], "red", label="a")
    fig.save(tmp_path / "f.svg")
    root = ET.parse(tmp_path / "f.svg").getroot()
    box = [r for r in root.iter(NS + "rect") if r.get("stroke")][0]
    x0, y0, w, h = (float(box.get(k)) for k in ("x", "y", "width", "height"))
    path = [p for p in root.iter(NS + "path") if p.get("stroke") == "#d62728"][0].get("d")
    runs = [[tuple(map(float, m)) for m in re.findall(r"([-\d.]+) ([-\d.]+)", run)] for run in path.split("M")[1:]]
    assert len(runs) == 2                              # the NaN split the line in two
    assert runs[0][0] == (x0, y0 + h) and runs[0][1] == (x0 + w / 4, y0)
    assert runs[1][0] == (x0 + 3 * w / 4, y0 + h) and runs[1][1] == (x0 + w, y0)
    assert any(t.text == "a" for t in root.iter(NS + "text"))


def test_log_axes_ticks_are_decades(tmp_path):
    fig = Figure(1, 1)
    ax = fig[0, 0]
    ax.xlog = ax.ylog = True
    ax.line(np.logspace(-1, 1, 50), np.logspace(-3, 2, 50))
    root = ET.fromstring(fig.text())
    labels = {t.text for t in root.iter(NS + "text")}
    assert {"1e-1", "1e0", "1e1"} <= labels and "1e-3" in labels
