"""A mission variant flown: the script (open loop) or the built-in pilot as a heli_sitl.runner CommandSource,
one answer per command frame (``mission.command_rate_hz``), the disturbances per model step, through
``heli_sitl.runner.fly``; a divergence (``runner.Diverged``) becomes a MissionError naming the disturbance in
force."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from heli_sitl.logs.flightlog import DELTA_COLS, DELTA_LIMITS
from heli_sitl.missions.checks import MissionResult, evaluate_checks
from heli_sitl.missions.inputs import base_command, disturbances, scripted_inputs
from heli_sitl.missions.schema import (CHANNELS, Mission, MissionError, _check_keys, _num, initial_state,
                                       load_mission, options_params, variant_names)
from heli_sitl.runner import Diverged, StepDisturbances, fly, zoh_active, zoh_due
from heli_sitl.state import N_STATE, OUT_FIELDS, S, STATE_FIELDS

_LO = np.array([DELTA_LIMITS[c][0] for c in DELTA_COLS])
_HI = np.array([DELTA_LIMITS[c][1] for c in DELTA_COLS])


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
# bytes held per model step of a run: state, outputs, command, three disturbance vectors, time, masks
_BYTES_PER_STEP = 8 * (N_STATE + len(OUT_FIELDS) + 4 + 9 + 2)


def _check_size(m: Mission, variants: list[str]) -> None:
    """Refuse (MissionError at mission.duration_s) a run whose arrays would not fit in the available memory."""
    from heli_sitl.safeio import check_memory
    total, steps = 0.0, []
    for v in variants:
        options, _ = options_params(m, v)
        n = m.duration_s / options.step_s
        total += (n + 1) * _BYTES_PER_STEP
        steps.append(f"{n:.3g} steps of {options.step_s:g} s")
    check_memory(total, f"{m.where('mission.duration_s')}: {m.duration_s:g} s ({', '.join(sorted(set(steps)))} "
                 f"x {len(variants)} run(s))", "shorten mission.duration_s or raise options.dt", MissionError)


def _command_limits(m: Mission, cmd: np.ndarray, t: float) -> None:
    """A command outside the physical range (heli_sitl.logs.flightlog.DELTA_LIMITS) is a MissionError naming
    the inputs on that channel (or base.delta): the model is never given it."""
    for ch, col in enumerate(DELTA_COLS):
        lo, hi, unit = DELTA_LIMITS[col]
        if not lo <= cmd[ch] <= hi:
            keys = [f"inputs[{i}]" for i, inp in enumerate(m.data.get("inputs", [])) if inp["channel"] == CHANNELS[ch]]
            raise m.err(keys[0] if keys else "base.delta",
                        f"the command {CHANNELS[ch]} = {cmd[ch]:.6g} at t = {t:.3f} s is not physical (allowed "
                        f"{lo:.4g}..{hi:.4g} {unit})")


def _diverged(m: Mission, state: np.ndarray, row: int, dt: float) -> MissionError:
    """The error for a run whose state turned non-finite at step row (``state``, x[row] of the run)."""
    t = row * dt
    name = STATE_FIELDS[int(np.nonzero(~np.isfinite(state))[0][0])]
    active = [i for i, d in enumerate(m.data.get("disturbances", []))
              if zoh_active(t, float(d.get("t_s", 0.0)), float(d.get("t_s", 0.0)) + float(d.get("duration_s", math.inf)), dt)]
    if active:
        i = active[0]
        return m.err(f"disturbances[{i}].value", f"the simulation diverged at t = {t:.4g} s (state {name} is not "
                                                 f"finite) under this {m.data['disturbances'][i]['type']} of "
                                                 f"{m.data['disturbances'][i]['value']}")
    return m.err("mission", f"the simulation diverged at t = {t:.4g} s (state {name} is not finite)")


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


class ScriptSource:
    """The scripted inputs on the base command, one row per command frame (no pilot): an open-loop schedule."""

    def __init__(self, base: np.ndarray, add: np.ndarray, hold: np.ndarray):
        self.rows = np.where(np.isnan(hold), base + add, hold)

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        return self.rows[k]


class PilotSource:
    """The built-in pilot as a command source: the [[pilot.targets]] due by the frame's start (zero-order-hold
    rule) are set, the pilot is asked every ``every`` frames (its rate), the scripted inputs are added and the
    holds applied; a command outside the physical range is a MissionError."""

    def __init__(self, m: Mission, pilot, targets: list, add: np.ndarray, hold: np.ndarray, every: int,
                 dt_cmd: float):
        self.m, self.pilot, self.targets = m, pilot, list(targets)
        self.add, self.hold, self.every, self.dt_cmd = add, hold, every, dt_cmd
        self._d = None

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        while self.targets and zoh_due(self.targets[0][0], t_s, self.dt_cmd):
            _, kw, i = self.targets.pop(0)
            try:
                self.pilot.set_target(**kw)
            except (ValueError, TypeError) as exc:
                raise self.m.err(f"pilot.targets[{i}]", str(exc)) from None
        if k % self.every == 0 or self._d is None:
            self._d = self.pilot.command(t_s, x)
        cmd = self._d + self.add[k]
        cmd = np.where(np.isnan(self.hold[k]), cmd, self.hold[k])
        _command_limits(self.m, cmd, t_s)
        return cmd


def run_variant(m: Mission, variant: str = "main", progress: Callable | None = None) -> Run:
    """Fly one variant through heli_sitl.runner.fly: the script or the pilot answers once per command frame,
    the disturbances act per model step. progress(done_s, total_s) about every 0.1 s of sim time."""
    from heli_sitl.sim import Simulator
    _check_size(m, [variant])
    options, params = options_params(m, variant)
    sim = Simulator(params, options)
    dt = sim.dt
    n = int(round(m.duration_s / dt))
    steps_per_cmd = max(1, int(round(1.0 / (m.command_rate_hz * dt))))
    n_cmd = int(math.ceil(n / steps_per_cmd))
    dt_cmd = steps_per_cmd * dt
    x0, trim = initial_state(m, params, options)
    base = base_command(m, params, options, trim)
    add, hold = scripted_inputs(m, params, options, base, dt_cmd, n_cmd)
    fb, mb, wn = disturbances(m, dt, n)
    for arr, kind in ((fb, "force"), (mb, "moment"), (wn, "wind")):
        if not np.all(np.isfinite(arr)):
            i = next(i for i, d in enumerate(m.data["disturbances"]) if d["type"] == kind)
            raise m.err(f"disturbances[{i}].value", f"the {kind} disturbances add up to a non-finite value")
    pilot = None
    if "pilot" in m.data:
        pilot, targets = _pilot(m, params, options, trim, x0)
        every = max(1, int(round(m.command_rate_hz / _num(m, "pilot.rate_hz",
                                                             m.data["pilot"].get("rate_hz", m.command_rate_hz),
                                                             positive=True))))
        source = PilotSource(m, pilot, targets, add, hold, every, dt_cmd)
    else:
        source = ScriptSource(base, add, hold)
        out = np.nonzero(np.any((source.rows < _LO) | (source.rows > _HI), axis=1))[0]
        if out.size:
            _command_limits(m, source.rows[out[0]], out[0] * dt_cmd)
    sim.reset(x0)
    report = {"next": 0.0}

    def on_block(steps, flight):
        done = steps.stop * dt
        if done >= report["next"] or steps.stop == n:
            progress(done, n * dt)
            report["next"] = done + 0.1

    try:
        flight = fly(sim, source, n_steps=n, steps_per_frame=steps_per_cmd,
                     disturbance=StepDisturbances(fb, mb, wn), record=True,
                     on_block=on_block if progress is not None else None)
    except Diverged as exc:
        raise _diverged(m, exc.state, exc.step + 1, dt) from None
    return Run(variant, dt * np.arange(n + 1), flight.x, flight.y, flight.step_delta(), options, params, wn, pilot)
