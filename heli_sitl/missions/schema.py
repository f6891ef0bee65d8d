"""The mission file: its schema, parsing and checks (every bad key a MissionError naming file, key and line),
variants, and the initial state. The format: docs/replay_missions.md and the package docstring."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from heli_sitl.basics import is_finite_number
from heli_sitl.state import COMMANDS, S, STATE_FIELDS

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
    from heli_sitl.missions.inputs import base_command, scripted_inputs
    for vname in variant_names(m):
        options, params = options_params(m, vname)
        initial_state(m, params, options)
        scripted_inputs(m, params, options, base_command(m, params, options, None), 1e-3, 2)
    return m


def variant_names(m: Mission) -> list[str]:
    return list(m.data.get("variants", {})) or ["main"]


def _resolve(m: Mission, p: str) -> Path:
    from heli_sitl.resources import find
    return find(p, m.path.parent)


def options_params(m: Mission, variant: str):
    """(SimOptions, HeliParams) of a variant ("main" without variants)."""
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


def initial_state(m: Mission, params, options):
    """(x0, trim or None) from [initial]."""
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


