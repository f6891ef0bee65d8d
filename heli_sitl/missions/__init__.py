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

The package, one file per job: ``schema`` (the file: parse, check, variants, initial state), ``inputs`` (the
scripted inputs and disturbances on the time grids), ``flight`` (the pilot and the script as command sources
flown by ``heli_sitl.runner.fly``), ``signals`` (named signals of a run), ``checks`` (the check language),
``qgc`` (QGroundControl plans), ``csvlog`` (a run as a flight log).
"""
from __future__ import annotations

from heli_sitl.missions.checks import CheckResult, MissionResult, evaluate_checks
from heli_sitl.missions.csvlog import write_run_csv
from heli_sitl.missions.flight import Run, run_mission, run_variant
from heli_sitl.missions.inputs import base_command, disturbances, scripted_inputs
from heli_sitl.missions.qgc import load_plan, plan_mission, plan_waypoints, run_plan
from heli_sitl.missions.schema import (CHANNELS, CHECK_OPS, DIST_TYPES, INPUT_TYPES, Mission, MissionError,
                                       initial_state, load_mission, options_params, variant_names)
from heli_sitl.missions.signals import signal

# the names heli_sitl.sweep used before the split (kept: sweep builds the same inputs for its batch)
_base, _disturbances, _initial, _options_params, _script = (base_command, disturbances, initial_state,
                                                            options_params, scripted_inputs)

__all__ = ["CHANNELS", "CHECK_OPS", "CheckResult", "DIST_TYPES", "INPUT_TYPES", "Mission", "MissionError",
           "MissionResult", "Run", "base_command", "disturbances", "evaluate_checks", "initial_state", "load_mission",
           "load_plan", "options_params", "plan_mission", "plan_waypoints", "run_mission", "run_plan",
           "run_variant", "scripted_inputs", "signal", "variant_names", "write_run_csv"]
