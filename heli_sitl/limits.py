"""The one range policy for every command that reaches the model (RC PWM, PX4 actuator controls, ArduPilot
servo PWM).

A finite value outside its actuator's range is clamped to the nearer end of that range and counted; a
non-finite value is counted and reported to the caller, which decides what the channel falls back to (its
last good value, its neutral, or the whole message refused). So the model never sees a command its actuator
could not produce, and a reject is never silent.

The ranges are each path's physical limits: RC receivers 800..2200 us (PWM outside it is no servo pulse a
receiver decodes); PX4 actuator controls -1..1 (PX4's own normalised output range); ArduPilot servos
SERVOn_MIN..SERVOn_MAX (ArduPilot's SRV_Channel constrains every output to them, so anything outside cannot
come from a real ArduPilot).
"""
from __future__ import annotations

from typing import Sequence


def clamp_counted(values: Sequence[float], lo, hi) -> tuple[list[float], int, int]:
    """-> (clamped values, number clamped, number non-finite).

    ``lo``/``hi``: a number for every channel, or one sequence of per-channel bounds each (as long as
    ``values``). Non-finite entries come back as NaN for the caller to replace. Plain Python floats: this runs
    on every frame of every link and costs about 0.1 us per channel.
    """
    n = len(values)
    los = [float(lo)] * n if isinstance(lo, (int, float)) else [float(v) for v in lo]
    his = [float(hi)] * n if isinstance(hi, (int, float)) else [float(v) for v in hi]
    if len(los) != n or len(his) != n:
        raise ValueError(f"clamp_counted: {n} values but {len(los)} lower and {len(his)} upper bounds")
    out = []
    clamped = bad = 0
    for v, a, b in zip(values, los, his):
        try:
            v = float(v)
        except (TypeError, ValueError):
            v = float("nan")
        if v - v != 0.0:                      # NaN or inf
            bad += 1
            out.append(float("nan"))
        elif v < a:
            clamped += 1
            out.append(a)
        elif v > b:
            clamped += 1
            out.append(b)
        else:
            out.append(v)
    return out, clamped, bad
