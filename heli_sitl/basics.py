"""Small definitions the whole package shares, each written once: the degree, the default home, the
"finite number" test every file checker uses, and the piecewise-linear curves of RC maps and PX4 mixers.

>>> round(30 * DEG, 12)
0.523598775598
>>> is_finite_number(1), is_finite_number(True), is_finite_number(float("nan")), is_finite_number("1")
(True, False, False, False)
>>> ys = [0.0, 1.0, 4.0]
>>> interpolate_n(0.75, ys), invert_curve(2.5, ys)
(2.5, 0.75)
"""
from __future__ import annotations

import math

import numpy as np

DEG = math.pi / 180.0
RPM = 2.0 * math.pi / 60.0
DEFAULT_HOME = (47.397742, 8.545594, 488.0)     # lat_deg, lon_deg, alt_m: PX4 / jMAVSim's default home (Zurich)


def is_finite_number(v) -> bool:
    """True for an int or float (not a bool) with a finite value."""
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def interpolate_n(x: float, ys) -> float:
    """PX4 math::interpolateN: len(ys) points equally spaced over [0, 1], constant outside."""
    n = len(ys) - 1
    i = min(max(int(math.floor(x * n)) if math.isfinite(x) else 0, 0), n - 1)
    x_lo, x_hi = i / n, (i + 1) / n
    xc = min(max(x, x_lo), x_hi)
    return float(ys[i] + (xc - x_lo) / (x_hi - x_lo) * (ys[i + 1] - ys[i]))


def invert_curve(y: float, ys) -> float:
    """x in [0, 1] with interpolate_n(x, ys) == y for a strictly increasing curve (clamped outside)."""
    ys = np.asarray(ys, dtype=float)
    n = len(ys) - 1
    if y <= ys[0]:
        return 0.0
    if y >= ys[-1]:
        return 1.0
    i = min(max(int(np.searchsorted(ys, y, side="right")) - 1, 0), n - 1)
    return float((i + (y - ys[i]) / (ys[i + 1] - ys[i])) / n)
