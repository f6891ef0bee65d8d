"""The mission's inputs on their time grids: the base command, the scripted inputs at the command rate and the
disturbances per model step. An input or disturbance is in force at a sample when the sample's time is in its
interval by the zero-order-hold rule of heli_sitl.runner (``runner.zoh_active``)."""
from __future__ import annotations

import math

import numpy as np

from heli_sitl.missions.schema import CHANNELS, Mission, _num, _vec
from heli_sitl.runner import zoh_active


def base_command(m: Mission, params, options, trim) -> np.ndarray:
    """[base] delta: the command the scripted inputs add to (no pilot)."""
    b = m.data.get("base", {}).get("delta", "trim")
    if isinstance(b, str):
        if b == "zero":
            return np.zeros(4)
        if b == "trim":
            if trim is None:
                from heli_sitl.sim import hover_trim
                trim = hover_trim(params, options)
            return np.array(trim.delta, dtype=float)
        raise m.err("base.delta", f"must be 'trim', 'zero' or 4 numbers, got {b!r}")
    return _vec(m, "base.delta", b, 4)


def scripted_inputs(m: Mission, params, options, base: np.ndarray, dt_cmd: float, n_cmd: int):
    """Scripted commands at the command rate: (n_cmd, 4) additive, (n_cmd, 4) absolute holds (NaN = none)."""
    t = dt_cmd * np.arange(n_cmd)
    add = np.zeros((n_cmd, 4))
    hold = np.full((n_cmd, 4), np.nan)
    for i, inp in enumerate(m.data.get("inputs", [])):
        key = f"inputs[{i}]"
        ch = CHANNELS.index(inp["channel"])
        typ = inp["type"]
        t0 = float(inp.get("t_s", 0.0))
        a = float(inp.get("amplitude", 0.0))
        dur = float(inp.get("duration_s", math.inf))
        if dur <= 0:
            raise m.err(f"{key}.duration_s", f"must be > 0, got {dur!r}")
        tau = t - t0
        on = zoh_active(tau, 0.0, dur, dt_cmd)
        if typ == "step":
            add[on, ch] += a
        elif typ == "pulse":
            if not math.isfinite(dur):
                raise m.err(f"{key}.duration_s", "a pulse needs duration_s")
            add[on, ch] += a
        elif typ == "hold":
            if "value" not in inp:
                raise m.err(f"{key}.value", "a hold needs value (the absolute command)")
            hold[on, ch] = float(inp["value"])
        elif typ in ("doublet", "3211"):
            w = float(inp.get("pulse_s", 0.5))
            if w <= 0:
                raise m.err(f"{key}.pulse_s", f"must be > 0, got {w!r}")
            pattern = [1, -1] if typ == "doublet" else [1, 1, 1, -1, -1, 1, -1]   # 3-2-1-1 in unit widths
            for j, sgn in enumerate(pattern):
                seg = zoh_active(tau, j * w, (j + 1) * w, dt_cmd)
                add[seg, ch] += sgn * a
        elif typ == "chirp":
            if not math.isfinite(dur):
                raise m.err(f"{key}.duration_s", "a chirp needs duration_s")
            f0 = float(inp.get("f0_hz", 0.2))
            f1 = float(inp.get("f1_hz", 5.0))
            if f0 <= 0 or f1 <= 0:
                raise m.err(f"{key}.f0_hz", "chirp frequencies must be > 0")
            ph = 2 * math.pi * (f0 * tau + 0.5 * (f1 - f0) / dur * tau ** 2)   # linear sweep f0 -> f1
            add[on, ch] += a * np.sin(ph[on])
        elif typ == "random":
            # pilot-like excitation: coloured Gaussian (first order, tau_s), seeded per input
            tc = float(inp.get("tau_s", 0.3))
            if tc <= 0:
                raise m.err(f"{key}.tau_s", f"must be > 0, got {tc!r}")
            r = np.random.default_rng([m.seed, int(inp.get("seed", i))])
            c = math.exp(-dt_cmd / tc)
            w = r.standard_normal(n_cmd)
            s = np.empty(n_cmd)
            acc = 0.0
            for k in range(n_cmd):
                acc = c * acc + math.sqrt(1 - c * c) * w[k]
                s[k] = acc
            add[on, ch] += a * s[on]
    return add, hold


def disturbances(m: Mission, dt: float, n: int):
    """Per-step force, moment and wind (n, 3) each."""
    t = dt * np.arange(n)
    f = np.zeros((n, 3))
    mo = np.zeros((n, 3))
    w = np.zeros((n, 3))
    for i, d in enumerate(m.data.get("disturbances", [])):
        v = _vec(m, f"disturbances[{i}].value", d["value"], 3)
        t0 = _num(m, f"disturbances[{i}].t_s", d.get("t_s", 0.0))
        dur = _num(m, f"disturbances[{i}].duration_s", d.get("duration_s", math.inf), positive=True) \
            if "duration_s" in d else math.inf
        on = zoh_active(t, t0, t0 + dur, dt)
        {"force": f, "moment": mo, "wind": w}[d["type"]][on] += v
    return f, mo, w


