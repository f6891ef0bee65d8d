"""Missions: scenario files (missions/*.toml) -> initial state, scripted inputs, pilot, disturbances -> a run
through the model -> PASS/FAIL checks. docs/replay_missions.md describes the format with examples.

File layout (every table and key is checked; an unknown one is a MissionError naming the file, the key and,
where it can be found, the line):

    [mission]        name, description, duration_s (required), seed (int), params (path), command_rate_hz
    [params]         HeliParams overrides: key = value
    [options]        SimOptions fields: flybar, beta_max_method, inflow, stand, rotor, ground, dt
    [initial]        from = "trim" | "ground" | "zero"; z_m, psi_rad (trim); [initial.state] name = value
    [base]           delta = "trim" | "zero" | [4 numbers]: the command the scripted inputs add to (no pilot)
    [pilot]          rate_hz, delay_s, stick_noise, [pilot.gains] (design_gains keywords / PilotGains limits),
                     [[pilot.targets]] t_s + pos_ned / alt_m / psi / attitude, waypoints = [...]
    [[inputs]]       channel = delta_o | delta_phi | delta_theta | delta_psi; type = step | pulse | hold |
                     doublet | 3211 | chirp | random; t_s, amplitude, duration_s, pulse_s, f0_hz, f1_hz, tau_s,
                     value (hold: absolute), seed
    [[disturbances]] type = moment | force | wind; value = [x, y, z] (body N m / body N / NED m/s); t_s,
                     duration_s (omitted: to the end)
    [[checks]]       name, signal, op, t_s / window = [t0, t1], approx + tol | above | below, band, target,
                     reference (ratio ops)
    [variants.NAME]  options = {...}, params = {...}: the mission runs once per variant; check signals name one
                     as "NAME:signal"

Inputs are sampled at ``command_rate_hz`` (default: 50 Hz, an RC radio's frame rate and the paper's data
rate) and held in between (zero-order hold), the pilot too; disturbances act per model step. So a run logged
at the command rate replays exactly (heli_sitl.replay).

Signals: any state or output field (heli_sitl/state.py), with ``_deg`` (angles) or ``_deg_s`` (rates) for
degrees; ``alt_m`` (-z), ``speed_m_s`` (horizontal), ``dist_xy_m`` (from the start point), ``delta_o``,
``delta_phi``, ``delta_theta``, ``delta_psi`` (the command in force), ``delta_*_deg`` / ``_mm``.
Check ops: at (t_s, or the first sample where signal ``when`` is below ``when_below`` / above
``when_above``), final, max, min, max_abs, mean, rms, std, settle_time, time_of_max_abs, ratio_max_abs,
ratio_final.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from heli_sitl.basics import is_finite_number
from heli_sitl.state import COMMANDS, N_STATE, O, OUT_FIELDS, S, STATE_FIELDS

CHANNELS = COMMANDS
INPUT_TYPES = ("step", "pulse", "hold", "doublet", "3211", "chirp", "random")
DIST_TYPES = ("moment", "force", "wind")
CHECK_OPS = ("at", "final", "max", "min", "max_abs", "mean", "rms", "std", "settle_time", "time_of_max_abs",
             "ratio_max_abs", "ratio_final")
ANGLE_FIELDS = {"phi", "theta", "psi", "beta", "xi", "fb_a", "fb_c", "theta_o", "fb_a_used", "fb_c_used",
                "theta_o_used", "beta_max", "xi_max",
                "beta_max_rev", "xi_max_rev", "beta_max_demod", "xi_max_demod", "delta_o", "delta_psi"}
RATE_FIELDS = {"p", "q", "r", "beta_dot", "theta_o_dot", "omega_rotor"}

SCHEMA = {
    "mission": {"name", "description", "duration_s", "seed", "params", "command_rate_hz"},
    "initial": {"from", "z_m", "psi_rad", "state"},
    "base": {"delta"},
    "pilot": {"rate_hz", "delay_s", "stick_noise", "gains", "targets", "waypoints"},
}
INPUT_KEYS = {"channel", "type", "t_s", "amplitude", "duration_s", "pulse_s", "f0_hz", "f1_hz", "tau_s", "value",
              "seed"}
DIST_KEYS = {"type", "value", "t_s", "duration_s"}
CHECK_KEYS = {"name", "signal", "op", "t_s", "window", "approx", "tol", "above", "below", "band", "target",
              "reference", "when", "when_below", "when_above"}
TARGET_KEYS = {"t_s", "pos_ned", "alt_m", "psi", "attitude"}
VARIANT_KEYS = {"options", "params"}
TOP = {"mission", "params", "options", "initial", "base", "pilot", "inputs", "disturbances", "checks", "variants"}


class MissionError(ValueError):
    """A mission file that cannot be run; the message names the file, the key and the line where known."""


# ------------------------------------------------------------------------------------------------ parsing
def _line_of(text: str, key: str, after: int = 0) -> int | None:
    """1-based line of the first ``key =`` (or ``[key]``) at or after line ``after``."""
    leaf = key.split(".")[-1].split("[")[0]
    pat = re.compile(rf"^\s*(\[\[?\s*[\w.]*{re.escape(leaf)}\s*\]\]?|{re.escape(leaf)}\s*=)")
    for i, line in enumerate(text.splitlines()[after:], start=after + 1):
        if pat.search(line):
            return i
    return None


@dataclass
class Mission:
    path: Path
    text: str
    data: dict
    name: str
    duration_s: float
    seed: int
    command_rate_hz: float

    def where(self, key: str) -> str:
        """'file:line: key 'k'' (the line where the key is found)."""
        line = _line_of(self.text, key)
        return f"{self.path}:{line}: key '{key}'" if line else f"{self.path}: key '{key}'"

    def err(self, key: str, msg: str) -> MissionError:
        return MissionError(f"{self.where(key)}: {msg}")


def _num(m: Mission, key: str, v, positive=False, nonneg=False) -> float:
    if not is_finite_number(v):
        raise m.err(key, f"must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise m.err(key, f"must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise m.err(key, f"must be >= 0, got {v!r}")
    return float(v)


def _vec(m: Mission, key: str, v, n: int) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n:
        raise m.err(key, f"must be a list of {n} numbers, got {v!r}")
    return np.array([_num(m, f"{key}[{i}]", x) for i, x in enumerate(v)])


def _check_keys(m: Mission, where: str, table, allowed: set) -> None:
    if not isinstance(table, dict):
        raise m.err(where, f"must be a table, got {table!r}")
    for k in table:
        if k not in allowed:
            key = f"{where}.{k}" if where else k
            raise m.err(key, f"unknown key (known here: {', '.join(sorted(allowed))})")


def load_mission(path) -> Mission:
    """Parse and validate a mission file (no simulation yet)."""
    path = Path(path)
    from heli_sitl.safeio import read_toml
    text, data = read_toml(path, "mission", MissionError)
    m = Mission(path, text, data, path.stem, 0.0, 0, 50.0)
    _check_keys(m, "", data, TOP)
    if "mission" not in data:
        raise MissionError(f"{path}: missing table [mission] (with at least duration_s)")
    for t in ("mission", "initial", "base", "pilot"):
        if t in data:
            _check_keys(m, t, data[t], SCHEMA[t])
    mi = data["mission"]
    if "duration_s" not in mi:
        raise m.err("mission.duration_s", "missing (the run length in seconds)")
    m.duration_s = _num(m, "mission.duration_s", mi["duration_s"], positive=True)
    m.name = mi.get("name", path.stem)
    if not isinstance(m.name, str):
        raise m.err("mission.name", f"must be a string, got {m.name!r}")
    seed = mi.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise m.err("mission.seed", f"must be a non-negative integer, got {seed!r}")
    m.seed = seed
    m.command_rate_hz = _num(m, "mission.command_rate_hz", mi.get("command_rate_hz", 50.0), positive=True)
    for t in ("inputs", "disturbances", "checks"):
        if not isinstance(data.get(t, []), list):
            raise m.err(t, f"must be an array of tables ([[{t}]]), got {data[t]!r}")
    for i, inp in enumerate(data.get("inputs", [])):
        _check_keys(m, f"inputs[{i}]", inp, INPUT_KEYS)
        seed = inp.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise m.err(f"inputs[{i}].seed", f"must be a non-negative integer, got {seed!r}")
        if inp.get("channel") not in CHANNELS:
            raise m.err(f"inputs[{i}].channel", f"must be one of {', '.join(CHANNELS)}, got {inp.get('channel')!r}")
        if inp.get("type") not in INPUT_TYPES:
            raise m.err(f"inputs[{i}].type", f"must be one of {', '.join(INPUT_TYPES)}, got {inp.get('type')!r}")
        for k in ("t_s", "amplitude", "duration_s", "pulse_s", "f0_hz", "f1_hz", "tau_s", "value"):
            if k in inp:
                _num(m, f"inputs[{i}].{k}", inp[k])
    for i, d in enumerate(data.get("disturbances", [])):
        _check_keys(m, f"disturbances[{i}]", d, DIST_KEYS)
        if d.get("type") not in DIST_TYPES:
            raise m.err(f"disturbances[{i}].type", f"must be one of {', '.join(DIST_TYPES)}, got {d.get('type')!r}")
        _vec(m, f"disturbances[{i}].value", d.get("value"), 3)
    for i, c in enumerate(data.get("checks", [])):
        _check_keys(m, f"checks[{i}]", c, CHECK_KEYS)
        if c.get("op") not in CHECK_OPS:
            raise m.err(f"checks[{i}].op", f"must be one of {', '.join(CHECK_OPS)}, got {c.get('op')!r}")
        if "signal" not in c:
            raise m.err(f"checks[{i}].signal", "missing")
        if not any(k in c for k in ("approx", "above", "below")):
            raise m.err(f"checks[{i}]", "needs approx (+ tol), above or below")
        if "approx" in c and "tol" not in c:
            raise m.err(f"checks[{i}].tol", "missing (approx needs a tolerance)")
        for k in ("t_s", "approx", "above", "below", "target", "when_below", "when_above"):
            if k in c:
                _num(m, f"checks[{i}].{k}", c[k])
        for k in ("tol", "band"):
            if k in c:
                _num(m, f"checks[{i}].{k}", c[k], nonneg=True)
        for k in ("name", "signal", "when", "reference"):
            if k in c and not isinstance(c[k], str):
                raise m.err(f"checks[{i}].{k}", f"must be a string, got {c[k]!r}")
        if "window" in c:
            _vec(m, f"checks[{i}].window", c["window"], 2)
    if "pilot" in data:
        for i, tg in enumerate(data["pilot"].get("targets", [])):
            _check_keys(m, f"pilot.targets[{i}]", tg, TARGET_KEYS)
    if not isinstance(data.get("variants", {}), dict):
        raise m.err("variants", f"must be a table of [variants.NAME], got {data['variants']!r}")
    for name, v in data.get("variants", {}).items():
        _check_keys(m, f"variants.{name}", v, VARIANT_KEYS)
        for k in ("options", "params"):
            if k in v and not isinstance(v[k], dict):
                raise m.err(f"variants.{name}.{k}", f"must be a table, got {v[k]!r}")
    # build everything once so that bad values fail now, with their key
    for vname in variant_names(m):
        options, params = _options_params(m, vname)
        _initial(m, params, options)
        _script(m, params, options, _base(m, params, options, None), 1e-3, 2)
    return m


def variant_names(m: Mission) -> list[str]:
    return list(m.data.get("variants", {})) or ["main"]


def _resolve(m: Mission, p: str) -> Path:
    from heli_sitl.resources import find
    return find(p, m.path.parent)


def _options_params(m: Mission, variant: str):
    from heli_sitl.model import SimOptions
    from heli_sitl.params import ParamsError, load_params
    opts = dict(m.data.get("options", {}))
    pover = dict(m.data.get("params", {}))
    if variant != "main":
        v = m.data["variants"][variant]
        opts.update(v.get("options", {}))
        pover.update(v.get("params", {}))
    allowed = set(SimOptions.__dataclass_fields__)
    where = "options" if variant == "main" else f"variants.{variant}.options"
    for k in opts:
        if k not in allowed:
            raise m.err(f"{where}.{k}", f"unknown option (known: {', '.join(sorted(allowed))})")
    try:
        options = SimOptions(**opts)
    except (ValueError, TypeError) as exc:
        raise m.err(where, str(exc)) from None
    ppath = m.data["mission"].get("params")
    try:
        params = load_params(_resolve(m, ppath) if ppath else None)
        if pover:
            params = params.replace(**pover)
    except ParamsError as exc:
        key = "params" if variant == "main" else f"variants.{variant}.params"
        raise m.err(key, str(exc)) from None
    return options, params


def _initial(m: Mission, params, options):
    from heli_sitl.sim import ground_state, hover_trim
    ini = m.data.get("initial", {})
    how = ini.get("from", "trim")
    trim = None
    if how == "trim":
        z = _num(m, "initial.z_m", ini.get("z_m", -2.0))
        psi = _num(m, "initial.psi_rad", ini.get("psi_rad", 0.0))
        try:
            trim = hover_trim(params, options, psi=psi, z=z)
        except ValueError as exc:
            raise m.err("initial.z_m", str(exc)) from None
        x0 = np.array(trim.state)
    elif how == "ground":
        x0 = ground_state(params, options, psi=_num(m, "initial.psi_rad", ini.get("psi_rad", 0.0)))
    elif how == "zero":
        from heli_sitl.state import zero_state
        x0 = zero_state(params.omega_rad_s)
        x0[S["z"]] = _num(m, "initial.z_m", ini.get("z_m", -2.0))
    else:
        raise m.err("initial.from", f"must be trim, ground or zero, got {how!r}")
    st = ini.get("state", {})
    if not isinstance(st, dict):
        raise m.err("initial.state", "must be a table of state name = value")
    for k, v in st.items():
        if k not in S:
            raise m.err(f"initial.state.{k}", f"unknown state (known: {', '.join(STATE_FIELDS)})")
        x0[S[k]] = _num(m, f"initial.state.{k}", v)
    return x0, trim


def _base(m: Mission, params, options, trim) -> np.ndarray:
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


def _script(m: Mission, params, options, base: np.ndarray, dt_cmd: float, n_cmd: int):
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
        on = (tau >= -1e-9) & (tau < dur - 1e-9)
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
                seg = (tau >= j * w - 1e-9) & (tau < (j + 1) * w - 1e-9)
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


def _disturbances(m: Mission, dt: float, n: int):
    t = dt * np.arange(n)
    f = np.zeros((n, 3))
    mo = np.zeros((n, 3))
    w = np.zeros((n, 3))
    for i, d in enumerate(m.data.get("disturbances", [])):
        v = _vec(m, f"disturbances[{i}].value", d["value"], 3)
        t0 = _num(m, f"disturbances[{i}].t_s", d.get("t_s", 0.0))
        dur = _num(m, f"disturbances[{i}].duration_s", d.get("duration_s", math.inf), positive=True) \
            if "duration_s" in d else math.inf
        on = (t >= t0 - 1e-9) & (t < t0 + dur - 1e-9)
        {"force": f, "moment": mo, "wind": w}[d["type"]][on] += v
    return f, mo, w


def _pilot(m: Mission, params, options, trim, x0):
    from heli_sitl.pilot import Pilot, PilotGains, design_gains
    pc = m.data["pilot"]
    delay = _num(m, "pilot.delay_s", pc.get("delay_s", 0.0), nonneg=True)
    noise = _num(m, "pilot.stick_noise", pc.get("stick_noise", 0.0), nonneg=True)
    gk = pc.get("gains", {})
    design_keys = {"att_wn", "att_zeta", "yaw_wn", "yaw_zeta", "alt_wn", "pos_wn"}
    limit_keys = set(PilotGains.__dataclass_fields__)
    _check_keys(m, "pilot.gains", gk, design_keys | limit_keys)
    if trim is None:
        from heli_sitl.sim import hover_trim
        trim = hover_trim(params, options)
    gk = {k: _num(m, f"pilot.gains.{k}", v) for k, v in gk.items()}
    try:
        gains = design_gains(params, options, delay_s=delay, trim=trim, **gk)
    except (ValueError, OverflowError, ZeroDivisionError, TypeError) as exc:
        raise m.err("pilot.gains", f"no pilot can be designed from {gk}: {exc}") from None
    pilot = Pilot(params, options, gains=gains, delay_s=delay, stick_noise=noise,
                  rng=np.random.default_rng([m.seed, 7]), trim=trim)
    targets = []
    for i, tg in enumerate(pc.get("targets", [])):
        kw = {k: v for k, v in tg.items() if k != "t_s"}
        targets.append((_num(m, f"pilot.targets[{i}].t_s", tg.get("t_s", 0.0)), kw, i))
    targets.sort(key=lambda s: s[0])
    if "waypoints" in pc:
        try:
            pilot.waypoints(pc["waypoints"])
        except (ValueError, TypeError) as exc:
            raise m.err("pilot.waypoints", str(exc)) from None
    elif not targets:
        # hold where it starts
        pilot.set_target(pos_ned=x0[[S["x"], S["y"], S["z"]]], psi=float(x0[S["psi"]]))
    return pilot, targets


# ------------------------------------------------------------------------------------------------ running
@dataclass
class Run:
    variant: str
    t: np.ndarray            # (n+1,)
    x: np.ndarray            # (n+1, N_STATE)
    y: np.ndarray            # (n+1, N_OUT)
    delta: np.ndarray        # (n+1, 4): command in force from t[k] (the last row repeats)
    options: object
    params: object
    wind: np.ndarray | None = None
    pilot: object | None = None


@dataclass
class CheckResult:
    name: str
    passed: bool
    value: float
    text: str


@dataclass
class MissionResult:
    mission: Mission
    runs: dict[str, Run]
    checks: list[CheckResult] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)


# bytes held per model step of a run: state, outputs, command, three disturbance vectors, time, masks
_BYTES_PER_STEP = 8 * (N_STATE + len(OUT_FIELDS) + 4 + 9 + 2)


def _check_size(m: Mission, variants: list[str]) -> None:
    """Refuse (MissionError at mission.duration_s) a run whose arrays would not fit in the available memory."""
    from heli_sitl.safeio import check_memory
    total, steps = 0.0, []
    for v in variants:
        options, _ = _options_params(m, v)
        n = m.duration_s / options.step_s
        total += (n + 1) * _BYTES_PER_STEP
        steps.append(f"{n:.3g} steps of {options.step_s:g} s")
    check_memory(total, f"{m.where('mission.duration_s')}: {m.duration_s:g} s ({', '.join(sorted(set(steps)))} "
                 f"x {len(variants)} run(s))", "shorten mission.duration_s or raise options.dt", MissionError)


def _command_limits(m: Mission, cmd: np.ndarray, t: float) -> None:
    """A command outside the physical range (heli_sitl.logs.flightlog.DELTA_LIMITS) is a MissionError naming
    the inputs on that channel (or base.delta): the model is never given it."""
    from heli_sitl.logs.flightlog import DELTA_COLS, DELTA_LIMITS
    for ch, col in enumerate(DELTA_COLS):
        lo, hi, unit = DELTA_LIMITS[col]
        if not lo <= cmd[ch] <= hi:
            keys = [f"inputs[{i}]" for i, inp in enumerate(m.data.get("inputs", [])) if inp["channel"] == CHANNELS[ch]]
            raise m.err(keys[0] if keys else "base.delta",
                        f"the command {CHANNELS[ch]} = {cmd[ch]:.6g} at t = {t:.3f} s is not physical (allowed "
                        f"{lo:.4g}..{hi:.4g} {unit})")


def _diverged(m: Mission, x: np.ndarray, k0: int, dt: float) -> MissionError:
    """The error for a trajectory block whose state turned non-finite (first bad row of x, x[0] at step k0)."""
    r = int(np.nonzero(~np.all(np.isfinite(x), axis=1))[0][0])
    t = (k0 + r) * dt
    name = STATE_FIELDS[int(np.nonzero(~np.isfinite(x[r]))[0][0])]
    active = [i for i, d in enumerate(m.data.get("disturbances", []))
              if float(d.get("t_s", 0.0)) <= t + 1e-9 < float(d.get("t_s", 0.0)) + float(d.get("duration_s", math.inf))]
    if active:
        i = active[0]
        return m.err(f"disturbances[{i}].value", f"the simulation diverged at t = {t:.4g} s (state {name} is not "
                                                 f"finite) under this {m.data['disturbances'][i]['type']} of "
                                                 f"{m.data['disturbances'][i]['value']}")
    return m.err("mission", f"the simulation diverged at t = {t:.4g} s (state {name} is not finite)")


def run_variant(m: Mission, variant: str = "main", progress: Callable | None = None) -> Run:
    from heli_sitl.sim import Simulator
    _check_size(m, [variant])
    options, params = _options_params(m, variant)
    sim = Simulator(params, options)
    dt = sim.dt
    n = int(round(m.duration_s / dt))
    steps_per_cmd = max(1, int(round(1.0 / (m.command_rate_hz * dt))))
    n_cmd = int(math.ceil(n / steps_per_cmd))
    x0, trim = _initial(m, params, options)
    base = _base(m, params, options, trim)
    add, hold = _script(m, params, options, base, steps_per_cmd * dt, n_cmd)
    fb, mb, wn = _disturbances(m, dt, n)
    for arr, kind in ((fb, "force"), (mb, "moment"), (wn, "wind")):
        if not np.all(np.isfinite(arr)):
            i = next(i for i, d in enumerate(m.data["disturbances"]) if d["type"] == kind)
            raise m.err(f"disturbances[{i}].value", f"the {kind} disturbances add up to a non-finite value")
    if "pilot" not in m.data:
        full = np.where(np.isnan(hold), base + add, hold)
        from heli_sitl.logs.flightlog import DELTA_COLS, DELTA_LIMITS
        lo = np.array([DELTA_LIMITS[c][0] for c in DELTA_COLS])
        hi = np.array([DELTA_LIMITS[c][1] for c in DELTA_COLS])
        out = np.nonzero(np.any((full < lo) | (full > hi), axis=1))[0]
        if out.size:
            _command_limits(m, full[out[0]], out[0] * steps_per_cmd * dt)
    pilot, targets = (None, [])
    if "pilot" in m.data:
        pilot, targets = _pilot(m, params, options, trim, x0)
        pilot_every = max(1, int(round(m.command_rate_hz / _num(m, "pilot.rate_hz",
                                                                   m.data["pilot"].get("rate_hz", m.command_rate_hz),
                                                                   positive=True))))
    sim.reset(x0)
    X = np.empty((n + 1, N_STATE))
    Y = np.empty((n + 1, len(OUT_FIELDS)))
    D = np.empty((n + 1, 4))
    X[0] = x0
    k = 0
    j = 0
    d_pilot = None
    next_report = 0.0
    while k < n:
        m_steps = min(steps_per_cmd, n - k)
        t = k * dt
        if pilot is not None:
            while targets and targets[0][0] <= t + 1e-9:
                _, kw, i = targets.pop(0)
                try:
                    pilot.set_target(**kw)
                except (ValueError, TypeError) as exc:
                    raise m.err(f"pilot.targets[{i}]", str(exc)) from None
            if j % pilot_every == 0 or d_pilot is None:
                d_pilot = pilot.command(t, X[k])
            cmd = d_pilot + add[j]
        else:
            cmd = base + add[j]
        cmd = np.where(np.isnan(hold[j]), cmd, hold[j])
        if pilot is not None:
            _command_limits(m, cmd, t)
        seq = np.tile(cmd, (m_steps, 1))
        sl = slice(k, k + m_steps)
        traj = sim.run(seq, force_b=fb[sl], moment_b=mb[sl], wind_ned=wn[sl])
        if not np.all(np.isfinite(traj.x[-1])):
            raise _diverged(m, traj.x, k, dt)
        if k == 0:
            Y[0] = traj.y[0]
        X[k + 1:k + m_steps + 1] = traj.x[1:]
        Y[k + 1:k + m_steps + 1] = traj.y[1:]
        D[k:k + m_steps] = cmd
        k += m_steps
        j += 1
        if progress is not None and (k * dt >= next_report or k == n):
            progress(k * dt, n * dt)
            next_report = k * dt + 0.1
    D[n] = D[n - 1]
    return Run(variant, dt * np.arange(n + 1), X, Y, D, options, params, wn, pilot)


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


def _eval_check(m: Mission, i: int, c: dict, runs: dict[str, Run]) -> CheckResult:
    key = f"checks[{i}]"
    name = str(c.get("name", f"{c['op']} {c['signal']}"))

    def get(sig_key: str):
        spec = c[sig_key]
        if ":" in spec:
            vname, sname = spec.split(":", 1)
        else:
            if len(runs) != 1:
                raise m.err(f"{key}.{sig_key}", f"name a variant ('{next(iter(runs))}:{spec}'): the mission has "
                                                f"variants {', '.join(runs)}")
            vname, sname = next(iter(runs)), spec
        if vname not in runs:
            raise m.err(f"{key}.{sig_key}", f"unknown variant {vname!r} (variants: {', '.join(runs)})")
        try:
            return runs[vname], signal(runs[vname], sname)
        except KeyError:
            raise m.err(f"{key}.{sig_key}", f"unknown signal {sname!r}") from None

    run, s = get("signal")
    t = run.t
    win = c.get("window", [0.0, t[-1]])
    if not (isinstance(win, list) and len(win) == 2):
        raise m.err(f"{key}.window", f"must be [t0, t1], got {win!r}")
    w = (t >= float(win[0]) - 1e-9) & (t <= float(win[1]) + 1e-9)
    if not np.any(w):
        raise m.err(f"{key}.window", f"{win} holds no sample of the {t[-1]:.3g} s run")
    op = c["op"]
    if op == "at" and "when" in c:
        # the value at the first sample in the window where another signal crosses a level
        _, ws = get("when")
        if "when_below" in c:
            hit = w & (ws < float(c["when_below"]))
        elif "when_above" in c:
            hit = w & (ws > float(c["when_above"]))
        else:
            raise m.err(f"{key}.when", "needs when_below or when_above")
        if not np.any(hit):
            return CheckResult(name, False, math.nan, f"at({c['signal']}) when {c['when']} crosses: never happened")
        v = float(s[np.nonzero(hit)[0][0]])
    elif op == "at":
        if "t_s" not in c:
            raise m.err(f"{key}.t_s", "op 'at' needs t_s (or when + when_below/when_above)")
        v = float(np.interp(float(c["t_s"]), t, s))
    elif op == "final":
        v = float(s[-1])
    elif op == "max":
        v = float(np.max(s[w]))
    elif op == "min":
        v = float(np.min(s[w]))
    elif op == "max_abs":
        v = float(np.max(np.abs(s[w])))
    elif op == "mean":
        v = float(np.mean(s[w]))
    elif op == "rms":
        v = float(np.sqrt(np.mean(s[w] ** 2)))
    elif op == "std":
        v = float(np.std(s[w]))
    elif op == "time_of_max_abs":
        v = float(t[w][np.argmax(np.abs(s[w]))])
    elif op == "settle_time":
        if "band" not in c:
            raise m.err(f"{key}.band", "op 'settle_time' needs band (and target, default the final value)")
        target = float(c.get("target", s[-1]))
        out = w & (np.abs(s - target) > float(c["band"]))
        v = float(t[np.nonzero(out)[0][-1]] - float(win[0])) if np.any(out) else 0.0
    else:  # ratios
        if "reference" not in c:
            raise m.err(f"{key}.reference", f"op '{op}' needs reference (a signal)")
        rrun, r = get("reference")
        wr = (rrun.t >= float(win[0]) - 1e-9) & (rrun.t <= float(win[1]) + 1e-9)
        num, den = (np.max(np.abs(s[w])), np.max(np.abs(r[wr]))) if op == "ratio_max_abs" else (s[-1], r[-1])
        v = float(num / den) if den != 0 else math.inf
    ok = True
    parts = []
    if "approx" in c:
        a, tol = float(c["approx"]), float(c["tol"])
        ok &= abs(v - a) <= tol
        parts.append(f"{a:g} +- {tol:g}")
    if "above" in c:
        ok &= v > float(c["above"])
        parts.append(f"> {float(c['above']):g}")
    if "below" in c:
        ok &= v < float(c["below"])
        parts.append(f"< {float(c['below']):g}")
    return CheckResult(name, bool(ok), v, f"{op}({c['signal']}) = {v:.6g}, expected {' and '.join(parts)}")


def evaluate_checks(m: Mission, runs: dict[str, Run]) -> list[CheckResult]:
    return [_eval_check(m, i, c, runs) for i, c in enumerate(m.data.get("checks", []))]


def run_mission(path_or_mission, progress: Callable | None = None) -> MissionResult:
    """Load (if a path), run every variant, evaluate the checks."""
    m = path_or_mission if isinstance(path_or_mission, Mission) else load_mission(path_or_mission)
    names = variant_names(m)
    _check_size(m, names)
    runs = {}
    for i, v in enumerate(names):
        cb = None
        if progress is not None:
            def cb(done, total, i=i):
                progress(i * total + done, len(names) * total)
        runs[v] = run_variant(m, v, cb)
    return MissionResult(m, runs, evaluate_checks(m, runs))


# ------------------------------------------------------------------------------------------------ QGC plans
def load_plan(path) -> dict:
    """Read a QGroundControl .plan (JSON, fileType "Plan"); errors name the file and the item."""
    import json
    path = Path(path)
    from heli_sitl.safeio import read_text
    try:
        data = json.loads(read_text(path, "plan", MissionError))
    except json.JSONDecodeError as exc:
        raise MissionError(f"{path}:{exc.lineno}: invalid JSON: {exc.msg}") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionError(f"{path}: not a QGroundControl plan (fileType must be 'Plan')")
    mission = data.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionError(f"{path}: key 'mission.items' missing")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3 and all(is_finite_number(v) for v in home)):
        raise MissionError(f"{path}: key 'mission.plannedHomePosition' must be [lat, lon, alt] (finite numbers), "
                           f"got {home!r}")
    for i, it in enumerate(mission["items"]):
        prm = it.get("params") if isinstance(it, dict) else None
        if not (isinstance(prm, list) and len(prm) == 7):
            raise MissionError(f"{path}: key 'mission.items[{i}].params' must hold 7 values, got {prm!r}")
        for j, v in enumerate(prm):
            if v is not None and not is_finite_number(v):     # QGC writes null for an unused (NaN) parameter
                raise MissionError(f"{path}: key 'mission.items[{i}].params[{j}]' must be a finite number or null, "
                                   f"got {v!r}")
        if it.get("command") in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF) and prm[6] is None:
            raise MissionError(f"{path}: key 'mission.items[{i}].params[6]' (altitude) is null")
        if it.get("command") == MAV_CMD_NAV_WAYPOINT and (prm[4] is None or prm[5] is None):
            raise MissionError(f"{path}: key 'mission.items[{i}].params[4:6]' (latitude, longitude) is null")
    return data



# MAV_CMD ids used in plans
MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF = 16, 21, 22


def plan_waypoints(path, home=None) -> list[dict]:
    """The plan's flight path as built-in-pilot waypoints (NED about ``home``, default the plan's planned home):
    takeoff -> (0, 0, -alt) above home, waypoints, land -> on the ground (alt 0) below the last point."""
    from heli_sitl.frames import geodetic_to_ned
    data = load_plan(path)
    mission = data["mission"]
    lat0, lon0, alt0 = home if home is not None else mission["plannedHomePosition"]
    wps = []
    last = np.zeros(3)
    for i, it in enumerate(mission["items"]):
        if it.get("type") != "SimpleItem":
            raise MissionError(f"{path}: mission.items[{i}]: only SimpleItem is supported, got {it.get('type')!r}")
        cmd = it.get("command")
        prm = it.get("params")
        frame = it.get("frame")
        if not (isinstance(prm, list) and len(prm) == 7):
            raise MissionError(f"{path}: mission.items[{i}].params must hold 7 values")
        if frame not in (3, 6):    # MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)
            raise MissionError(f"{path}: mission.items[{i}].frame {frame!r}: only relative altitude (3) is supported")
        lat, lon, alt = prm[4], prm[5], prm[6]
        if cmd == MAV_CMD_NAV_TAKEOFF:
            last = np.array([last[0], last[1], -float(alt)])
        elif cmd == MAV_CMD_NAV_WAYPOINT:
            n, e, _ = geodetic_to_ned(float(lat), float(lon), float(alt0), float(lat0), float(lon0), float(alt0))
            last = np.array([n, e, -float(alt)])
        elif cmd == MAV_CMD_NAV_LAND:
            if lat not in (None, 0) and lon not in (None, 0):
                n, e, _ = geodetic_to_ned(float(lat), float(lon), float(alt0), float(lat0), float(lon0), float(alt0))
                wps.append({"pos_ned": (float(n), float(e), last[2]), "hold_s": 0.5})
                last = np.array([n, e, 0.0])
            else:
                last = np.array([last[0], last[1], 0.0])
        else:
            raise MissionError(f"{path}: mission.items[{i}].command {cmd}: supported are 16 (waypoint), 21 (land), "
                               "22 (takeoff)")
        hold = float(prm[0]) if cmd == MAV_CMD_NAV_WAYPOINT and prm[0] else 0.0
        wps.append({"pos_ned": tuple(float(v) for v in last), "hold_s": hold})
    if not wps:
        raise MissionError(f"{path}: the plan has no mission items")
    return wps


def plan_mission(path, flybar: str = "averaged", home=None) -> Mission:
    """A QGroundControl .plan as a mission: from the ground, the built-in pilot flies the plan's waypoints; the
    duration is estimated from the path (0.8 m/s horizontally, 0.3 m/s vertically, holds, 10 s margin)."""
    path = Path(path)
    wps = plan_waypoints(path, home)
    pts = np.array([[0.0, 0.0, 0.0]] + [w["pos_ned"] for w in wps])
    horiz = float(np.sum(np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))))
    vert = float(np.sum(np.abs(np.diff(pts[:, 2]))))
    dur = horiz / 0.8 + vert / 0.3 + sum(w["hold_s"] for w in wps) + 10.0
    data = {"mission": {"name": f"QGC plan {path.name}", "duration_s": round(dur, 1), "command_rate_hz": 50.0},
            "options": {"flybar": flybar}, "initial": {"from": "ground"},
            "pilot": {"waypoints": [{"pos_ned": list(w["pos_ned"]), "hold_s": w["hold_s"]} for w in wps]},
            "checks": [{"name": "back on the ground", "signal": "vz", "op": "max_abs", "window": [dur - 1.0, dur],
                        "below": 0.02}]}
    from heli_sitl.safeio import read_text
    return Mission(path, read_text(path, "plan", MissionError), data, data["mission"]["name"], dur, 0, 50.0)


def run_plan(path, flybar: str = "averaged", progress: Callable | None = None) -> MissionResult:
    """Fly a .plan with the built-in pilot; checks: every waypoint reached, the end on the ground at rest."""
    m = plan_mission(path, flybar)
    res = run_mission(m, progress)
    run = res.runs["main"]
    wps = m.data["pilot"]["waypoints"]
    done = bool(run.pilot is not None and run.pilot.done)
    res.checks.insert(0, CheckResult("every waypoint reached", done, float(run.pilot.waypoint_index + 1),
                                     f"reached {run.pilot.waypoint_index + (1 if done else 0)} of {len(wps)} "
                                     "waypoints"))
    last = np.array(wps[-1]["pos_ned"][:2])
    err = float(np.hypot(*(run.x[-1, [S["x"], S["y"]]] - last)))
    res.checks.append(CheckResult("lands on the plan's landing point", err < 0.3, err,
                                  f"horizontal error {err:.3g} m, expected < 0.3"))
    return res


def write_run_csv(path, m: Mission, run: Run) -> Path:
    """The run as a flight log v1 at the command rate (inputs are held over each command period, so the file
    replays exactly when the mission has no disturbance); sidecar holds the stand, params and mission."""
    from heli_sitl.logs.flightlog import DELTA_COLS, OUTPUT_COLS, OUTPUT_TO_STATE, write_flight_log
    dt = run.t[1] - run.t[0]
    every = max(1, int(round(1.0 / (m.command_rate_hz * dt))))
    sl = slice(0, len(run.t), every)
    inputs = {c: run.delta[sl, i] for i, c in enumerate(DELTA_COLS)}
    outputs = {c: run.x[sl, S[OUTPUT_TO_STATE[c]]] for c in OUTPUT_COLS}
    extra = {n: run.y[sl, O[n]] for n in ("beta_max", "xi_max", "fb_a_used", "fb_c_used", "thrust", "theta_o_used")}
    src = getattr(run.params, "source", None)
    meta = {"stand": run.options.stand, "mission": str(m.path), "variant": run.variant,
            "flybar": run.options.flybar, "disturbed": bool(m.data.get("disturbances"))}
    if src and not str(src).startswith("<"):
        meta["params"] = str(src)
    return write_flight_log(path, run.t[sl], inputs, outputs, meta=meta, extra=extra)
