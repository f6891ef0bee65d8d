"""The effects as pure array functions. Commands: (N, 4) rows of delta sampled every ``dt`` (a row per RK4 step
or per frame), acting on the command groups named (``None``: all four). Measurements: (N, m) rows sampled every
``dt``. Each builds the streaming effect of :mod:`heli_sitl.effects.core` and runs it over the rows, from rest
at the first row unless ``rest`` is given.

>>> d = np.zeros((4, 4)); d[1:, 1] = 1.0                           # a cyclic step at row 1
>>> delayed(d, 0.01, 0.02, groups=("cyclic",))[:, 1].tolist()       # two rows later
[0.0, 0.0, 0.0, 1.0]
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from heli_sitl.effects.core import Delay, LinearFilter, Offset, Output, RateLimit
from heli_sitl.state import COMMAND_GROUPS, COMMANDS, S


def command_columns(groups: Iterable[str] | None) -> tuple[int, ...] | None:
    """Column indices of the named command groups (``collective``, ``cyclic``, ``tail``); None: all four."""
    if groups is None:
        return None
    if isinstance(groups, str):
        groups = (groups,)
    cols = []
    for g in groups:
        if g not in COMMAND_GROUPS:
            raise ValueError(f"unknown command group {g!r} (known: {', '.join(COMMAND_GROUPS)})")
        cols += [COMMANDS.index(c) for c in COMMAND_GROUPS[g]]
    return tuple(sorted(set(cols)))


def state_columns(fields: Iterable[str]) -> tuple[int, ...]:
    """State vector indices of the named fields (heli_sitl.state)."""
    try:
        return tuple(S[f] for f in fields)
    except KeyError as e:
        raise ValueError(f"unknown state field {e.args[0]!r}") from None


def _samples(seconds: float, dt: float, what: str) -> float:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"the sample period must be > 0 s, got {dt}")
    if not (math.isfinite(seconds) and seconds >= 0.0):
        raise ValueError(f"{what} must be >= 0 s, got {seconds}")
    return seconds / dt


def servo_delay(delay_s: float, dt: float, groups=None) -> Delay:
    return Delay(_samples(delay_s, dt, "a servo delay"), command_columns(groups))


def servo_lag(tau_s: float, dt: float, groups=None, output: Output = "start") -> LinearFilter:
    if not (math.isfinite(tau_s) and tau_s > 0.0):
        raise ValueError(f"a servo lag's time constant must be > 0 s, got {tau_s}")
    return LinearFilter([1.0], [tau_s, 1.0], dt, command_columns(groups), output)


def servo_second_order(wn_rad_s: float, zeta: float, dt: float, groups=None,
                       output: Output = "start") -> LinearFilter:
    if not (math.isfinite(wn_rad_s) and wn_rad_s > 0.0 and math.isfinite(zeta) and zeta > 0.0):
        raise ValueError(f"a second-order servo needs wn > 0 rad/s and zeta > 0, got {wn_rad_s}, {zeta}")
    w2 = wn_rad_s * wn_rad_s
    return LinearFilter([w2], [1.0, 2.0 * zeta * wn_rad_s, w2], dt, command_columns(groups), output)


def delayed(delta, dt: float, delay_s: float, groups=None, rest=None) -> np.ndarray:
    """Commands delayed by ``delay_s`` (whole rows exactly; a fraction of a row by linear interpolation)."""
    return servo_delay(delay_s, dt, groups).apply(delta, rest)


def lagged(delta, dt: float, tau_s: float, groups=None, output: Output = "start", rest=None) -> np.ndarray:
    """Commands through a first-order servo 1 / (tau s + 1), ZOH-discretised: the value at each row's start
    (``output="start"``: a step gives exactly 1 - exp(-t/tau) at the row times) or the mean over the row."""
    return servo_lag(tau_s, dt, groups, output).apply(delta, rest)


def servo2(delta, dt: float, wn_rad_s: float, zeta: float, groups=None, output: Output = "start",
           rest=None) -> np.ndarray:
    """Commands through a second-order servo wn^2 / (s^2 + 2 zeta wn s + wn^2), ZOH-discretised."""
    return servo_second_order(wn_rad_s, zeta, dt, groups, output).apply(delta, rest)


def rate_limited(delta, dt: float, rate, groups=None, rest=None) -> np.ndarray:
    """Commands that move at most ``rate`` per second (per acted-on column, or one for all)."""
    return RateLimit(rate, dt, command_columns(groups)).apply(delta, rest)


def offset(delta, value, groups=None) -> np.ndarray:
    """Commands with a constant added (one value, or one per acted-on column)."""
    return Offset(value, command_columns(groups)).apply(delta)


def latent(meas, dt: float, latency_s: float, rest=None) -> np.ndarray:
    """Measurements (N, m) as a sensor with ``latency_s`` reports them: row n shows the value at t_n - latency
    (linear between rows; before the first row, the first row)."""
    return Delay(_samples(latency_s, dt, "a sensor latency")).apply(meas, rest)


def biased(meas, bias: Mapping[int, float] | Iterable[float]) -> np.ndarray:
    """Measurements (N, m) with a constant bias: one value per column, or {column: bias}."""
    meas = np.asarray(meas, dtype=float)
    if isinstance(bias, Mapping):
        cols = tuple(bias)
        return Offset([bias[c] for c in cols], cols).apply(meas)
    return Offset(list(bias)).apply(meas)
