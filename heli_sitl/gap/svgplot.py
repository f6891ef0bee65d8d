"""Small SVG line plots for the gap report, written as text (no plotting library).

Why not matplotlib: laying out and rasterising six figures took 2-5 s of a gap run whose diagnosis can take 2 s
(an effect-free stand log), most of it in tick and text artists; a report must cost little beside the diagnosis.
An SVG of polylines costs milliseconds, stays sharp at any zoom and opens in every browser and Markdown viewer.

What it draws: a grid of panels (axes), each with lines (NaN breaks a line), dots, bars, horizontal/vertical
rules, linear or log axes with a few round ticks, a title, axis labels and a legend. Series longer than the
panel is wide are decimated to the pixel count with their minimum and maximum per pixel column kept, so spikes
and the envelope survive (`decimate`).
"""
from __future__ import annotations

import html
import math

import numpy as np

COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
          "#17becf")
NAMED = {"red": "#d62728", "green": "#2ca02c", "blue": "#1f77b4", "grey": "#666666", "black": "#000000"}
FONT = "font-family='sans-serif'"


def color(c) -> str:
    if isinstance(c, int):
        return COLORS[c % len(COLORS)]
    return NAMED.get(c, c)


def decimate(x: np.ndarray, y: np.ndarray, n_px: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ~2 n_px points of (x, y) (finite, x increasing): per pixel column of equal x width, the samples
    with the smallest and the largest y, in x order. Shorter series are returned as they are."""
    if len(x) <= 2 * n_px or n_px < 1:
        return x, y
    span = x[-1] - x[0]
    b = np.zeros(len(x), dtype=np.int64) if span <= 0 else ((x - x[0]) * ((n_px - 1) / span)).astype(np.int64)
    order = np.lexsort((y, b))                        # by column, then by y within the column
    bs = b[order]
    first = np.r_[True, bs[1:] != bs[:-1]]
    last = np.r_[bs[1:] != bs[:-1], True]
    keep = np.unique(np.concatenate([order[first], order[last]]))   # index order = x order
    return x[keep], y[keep]


def nice_ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    """Round tick values (1, 2, 5 x 10^k steps) inside [lo, hi], about n of them."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return [lo] if np.isfinite(lo) else []
    mag = 10.0 ** math.floor(math.log10((hi - lo) / max(n, 1)))

    def grid(step):
        return range(math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9) + 1)

    # the step whose tick count is closest to n (more ticks on a tie)
    step = min((s * mag for s in (0.5, 1.0, 2.0, 5.0, 10.0)), key=lambda st: (abs(len(grid(st)) - n), -len(grid(st))))
    return [k * step for k in grid(step)]


def _label(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-")
    return f"{v:.4g}"


def _axis_values(v, log: bool) -> np.ndarray:
    """Data values as drawn along an axis: log10 on a log axis (NaN where not positive)."""
    v = np.asarray(v, float)
    if not log:
        return v
    pos = v > 0
    return np.where(pos, np.log10(np.where(pos, v, 1.0)), np.nan)


class Panel:
    """One axes. Add series, then Figure lays the panels out and writes the SVG."""

    def __init__(self, title: str = "", xlabel: str = "", ylabel: str = "", xlog: bool = False,
                 ylog: bool = False, ylim: tuple | None = None, xlim: tuple | None = None):
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel
        self.xlog, self.ylog = xlog, ylog
        self.ylim, self.xlim = ylim, xlim
        self.items: list = []          # (kind, x, y, color, width, label)
        self.rules: list = []          # ("h"|"v", value, color, width)
        self.xtick_labels: list | None = None

    def line(self, x, y, c="blue", width: float = 1.0, label: str | None = None) -> None:
        self.items.append(("line", np.asarray(x, float), np.asarray(y, float), color(c), width, label))

    def dots(self, x, y, c="grey", width: float = 1.6, label: str | None = None) -> None:
        self.items.append(("dots", np.asarray(x, float), np.asarray(y, float), color(c), width, label))

    def bars(self, x, h, c=0, width: float = 0.8, label: str | None = None) -> None:
        self.items.append(("bars", np.asarray(x, float), np.asarray(h, float), color(c), width, label))

    def hline(self, y: float, c="black", width: float = 0.5) -> None:
        self.rules.append(("h", float(y), color(c), width))

    def vline(self, x: float, c="#b0b0b0", width: float = 0.5) -> None:
        self.rules.append(("v", float(x), color(c), width))

    def set_xticks(self, positions, labels) -> None:
        self.xtick_labels = list(zip(positions, labels))

    # ------------------------------------------------------------------------------------------------
    def _tx(self, v):
        return _axis_values(v, self.xlog)

    def _ty(self, v):
        return _axis_values(v, self.ylog)

    def _range(self, axis: str):
        lim = self.xlim if axis == "x" else self.ylim
        tf = self._tx if axis == "x" else self._ty
        if lim is not None:
            return float(tf(lim[0])), float(tf(lim[1]))
        vals = []
        for kind, x, y, *_ in self.items:
            v = tf(x if axis == "x" else y)
            v = v[np.isfinite(v)]
            if v.size:
                vals += [v.min(), v.max()]
            if kind == "bars" and axis == "y":
                vals.append(0.0)
            if kind == "bars" and axis == "x" and v.size:
                vals += [v.min() - 0.5, v.max() + 0.5]
        for kind, val, *_ in self.rules:
            if (kind == "h") == (axis == "y"):
                v = float(tf(val))
                if np.isfinite(v):
                    vals.append(v)
        if not vals:
            return 0.0, 1.0
        lo, hi = min(vals), max(vals)
        if hi <= lo:
            lo, hi = lo - 0.5 * (abs(lo) or 1.0), hi + 0.5 * (abs(hi) or 1.0)
        pad = 0.0 if (axis == "x" and not any(k == "bars" for k, *_ in self.items)) else 0.04 * (hi - lo)
        return lo - pad, hi + pad

    def svg(self, x0: float, y0: float, w: float, h: float, clip_id: str) -> list[str]:
        """SVG elements of this panel in the box (x0, y0, w, h) (the plot area; labels outside it)."""
        xa, xb = self._range("x")
        ya, yb = self._range("y")
        sx = w / (xb - xa)
        sy = h / (yb - ya)

        def px(v):
            return x0 + (v - xa) * sx

        def py(v):
            return y0 + h - (v - ya) * sy

        out = [f"<defs><clipPath id='{clip_id}'><rect x='{x0:.1f}' y='{y0:.1f}' width='{w:.1f}' "
               f"height='{h:.1f}'/></clipPath></defs>",
               f"<rect x='{x0:.1f}' y='{y0:.1f}' width='{w:.1f}' height='{h:.1f}' fill='white' stroke='#444' "
               f"stroke-width='0.8'/>"]
        # ticks
        for axis, (a, b), log in (("x", (xa, xb), self.xlog), ("y", (ya, yb), self.ylog)):
            if axis == "x" and self.xtick_labels is not None:
                ticks = [(float(p), str(lb)) for p, lb in self.xtick_labels]
            elif log:
                ticks = [(float(k), f"1e{k}") for k in range(math.ceil(a), math.floor(b) + 1)]
                if len(ticks) > 5:
                    step = math.ceil(len(ticks) / 5)
                    ticks = ticks[::step]
            else:
                ticks = [(v, _label(v)) for v in nice_ticks(a, b)]
            for v, lb in ticks:
                if axis == "x":
                    X = px(v)
                    out.append(f"<line x1='{X:.1f}' y1='{y0 + h:.1f}' x2='{X:.1f}' y2='{y0 + h + 3:.1f}' "
                               f"stroke='#444' stroke-width='0.8'/>")
                    out.append(f"<text x='{X:.1f}' y='{y0 + h + 13:.1f}' font-size='9' text-anchor='middle' "
                               f"{FONT}>{html.escape(lb)}</text>")
                else:
                    Y = py(v)
                    out.append(f"<line x1='{x0 - 3:.1f}' y1='{Y:.1f}' x2='{x0:.1f}' y2='{Y:.1f}' stroke='#444' "
                               f"stroke-width='0.8'/>")
                    out.append(f"<text x='{x0 - 5:.1f}' y='{Y + 3:.1f}' font-size='9' text-anchor='end' "
                               f"{FONT}>{html.escape(lb)}</text>")
        body = []
        for kind, val, c, width in self.rules:
            if kind == "h":
                Y = py(float(self._ty(val)))
                if np.isfinite(Y):
                    body.append(f"<line x1='{x0:.1f}' y1='{Y:.1f}' x2='{x0 + w:.1f}' y2='{Y:.1f}' stroke='{c}' "
                                f"stroke-width='{width}'/>")
            else:
                X = px(float(self._tx(val)))
                if np.isfinite(X):
                    body.append(f"<line x1='{X:.1f}' y1='{y0:.1f}' x2='{X:.1f}' y2='{y0 + h:.1f}' stroke='{c}' "
                                f"stroke-width='{width}'/>")
        n_px = max(int(w), 1)
        for kind, x, y, c, width, _ in self.items:
            X, Y = self._tx(x), self._ty(y)
            if kind == "bars":
                bw = width * sx
                for xi, yi in zip(X, Y):
                    if np.isfinite(xi) and np.isfinite(yi):
                        top, base = py(max(yi, 0.0)), py(min(yi, 0.0))
                        body.append(f"<rect x='{px(xi) - bw / 2:.1f}' y='{top:.1f}' width='{bw:.1f}' "
                                    f"height='{max(base - top, 0.0):.1f}' fill='{c}'/>")
                continue
            ok = np.isfinite(X) & np.isfinite(Y)
            # runs of finite points (a NaN breaks a line), each decimated to the pixel count
            edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
            d = []
            for a, b in zip(edges[::2], edges[1::2]):
                xs, ys = decimate(X[a:b], Y[a:b], n_px)
                P = np.column_stack([px(xs), py(ys)])
                if kind == "line":
                    if len(P) < 2:
                        continue
                    d.append("M" + " L".join(f"{u:.1f} {v:.1f}" for u, v in P))
                else:
                    d.append(" ".join(f"M{u:.1f} {v:.1f}h0" for u, v in P))
            if not d:
                continue
            if kind == "line":
                body.append(f"<path d='{' '.join(d)}' fill='none' stroke='{c}' stroke-width='{width}' "
                            f"stroke-linejoin='round'/>")
            else:
                body.append(f"<path d='{' '.join(d)}' fill='none' stroke='{c}' stroke-width='{width}' "
                            f"stroke-linecap='round'/>")
        out.append(f"<g clip-path='url(#{clip_id})'>" + "".join(body) + "</g>")
        if self.title:
            out.append(f"<text x='{x0 + w / 2:.1f}' y='{y0 - 5:.1f}' font-size='10' text-anchor='middle' "
                       f"{FONT}>{html.escape(self.title)}</text>")
        if self.xlabel:
            out.append(f"<text x='{x0 + w / 2:.1f}' y='{y0 + h + 26:.1f}' font-size='9' text-anchor='middle' "
                       f"{FONT}>{html.escape(self.xlabel)}</text>")
        if self.ylabel:
            out.append(f"<text transform='translate({x0 - 42:.1f},{y0 + h / 2:.1f}) rotate(-90)' font-size='9' "
                       f"text-anchor='middle' {FONT}>{html.escape(self.ylabel)}</text>")
        labels = [(c, lb) for _, _, _, c, _, lb in self.items if lb]
        for k, (c, lb) in enumerate(labels):
            Y = y0 + 11 + 11 * k
            out.append(f"<line x1='{x0 + w - 112:.1f}' y1='{Y - 3:.1f}' x2='{x0 + w - 100:.1f}' y2='{Y - 3:.1f}' "
                       f"stroke='{c}' stroke-width='2'/><text x='{x0 + w - 96:.1f}' y='{Y:.1f}' font-size='8' "
                       f"{FONT}>{html.escape(lb)}</text>")
        return out


class Figure:
    """Panels on a grid, written as one SVG document."""

    def __init__(self, nrow: int, ncol: int, panel_w: float = 420.0, panel_h: float = 150.0, title: str = ""):
        self.nrow, self.ncol = nrow, ncol
        self.pw, self.ph = panel_w, panel_h
        self.title = title
        self.panels = [[Panel() for _ in range(ncol)] for _ in range(nrow)]

    def __getitem__(self, rc) -> Panel:
        r, c = rc
        return self.panels[r][c]

    def text(self) -> str:
        ml, mr, mt, mb = 58.0, 12.0, 22.0 + (18.0 if self.title else 0.0), 34.0
        gx, gy = 60.0, 40.0
        W = ml + self.ncol * self.pw + (self.ncol - 1) * gx + mr
        H = mt + self.nrow * self.ph + (self.nrow - 1) * gy + mb
        out = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{W:.0f}' height='{H:.0f}' "
               f"viewBox='0 0 {W:.0f} {H:.0f}'>", f"<rect width='{W:.0f}' height='{H:.0f}' fill='white'/>"]
        if self.title:
            out.append(f"<text x='{W / 2:.1f}' y='16' font-size='12' text-anchor='middle' {FONT}>"
                       f"{html.escape(self.title)}</text>")
        for r in range(self.nrow):
            for c in range(self.ncol):
                p = self.panels[r][c]
                if not p.items and not p.rules:
                    continue
                x0 = ml + c * (self.pw + gx)
                y0 = mt + r * (self.ph + gy)
                out += p.svg(x0, y0, self.pw, self.ph, f"clip{r}_{c}")
        out.append("</svg>")
        return "\n".join(out)

    def save(self, path) -> None:
        with open(path, "w", encoding="utf-8") as f:
            f.write(self.text())
