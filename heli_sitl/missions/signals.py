"""Named signals of a run: states, outputs, the command in force, and derived ones (package docstring)."""
from __future__ import annotations

import math

import numpy as np

from heli_sitl.missions.schema import CHANNELS
from heli_sitl.state import O, S


def signal(run: Run, name: str) -> np.ndarray:
    """A named signal of a run (module docstring)."""
    if name == "alt_m":
        return -run.x[:, S["z"]]
    if name == "speed_m_s":
        return np.hypot(run.x[:, S["vx"]], run.x[:, S["vy"]])
    if name == "dist_xy_m":
        return np.hypot(run.x[:, S["x"]] - run.x[0, S["x"]], run.x[:, S["y"]] - run.x[0, S["y"]])
    scale = 1.0
    base = name
    for suf, f in (("_deg_s", math.degrees(1.0)), ("_deg", math.degrees(1.0)), ("_mm", 1000.0)):
        if name.endswith(suf):
            base, scale = name[: -len(suf)], f
            break
    if base in CHANNELS:
        return run.delta[:, CHANNELS.index(base)] * scale
    if base in S:
        return run.x[:, S[base]] * scale
    if base in O:
        return run.y[:, O[base]] * scale
    raise KeyError(name)


