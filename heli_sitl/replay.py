"""Replay: an RC or actuator log through the same model and step function as the live loop.

Offline data flow (docs/architecture.md): flight log -> input schedule (delta per log row) -> zero-order hold onto
the loop's steps -> ``Simulator.run`` (the compiled RK4 the live loop steps) -> trajectory -> .rrd and
flight-log CSV.

Inputs, by file suffix:

* ``.csv``  flight log v1 (heli_sitl.logs.flightlog): the four delta columns, or rc1_us..rc16_us with an RC map;
* ``.tlog`` MAVLink (heli_sitl.logs.tlog): RC_CHANNELS, RC_CHANNELS_OVERRIDE, HIL_ACTUATOR_CONTROLS,
  SERVO_OUTPUT_RAW;
* ``.bin``  ArduPilot DataFlash (heli_sitl.logs.dataflash): RCIN, RCOU;
* ``.ulg``  PX4 ULog (heli_sitl.logs.ulog): input_rc, actuator_outputs.

RC pulse widths become delta through an RC map (heli_sitl.rc). Actuator outputs go through the same swashplate
code as the live links (heli_sitl.swashplate, re-exported as autopilot_bridge.swashplate), so a replayed log and
the live link turn the same outputs into the same delta, bit for bit:

* PX4 (HIL_ACTUATOR_CONTROLS, actuator_outputs): ``Px4HeliMixer.actuators_to_delta`` of params/px4_heli.toml
  (or a user file); PWM actuator_outputs are first normalised with PX4's output law (1000..2000 us);
* ArduPilot (SERVO_OUTPUT_RAW, RCOU): ``ArduPilotSwash.pwm_to_delta`` (H3_120 by default, or H3_140, H1), servo
  8 the rotor speed (RSC) output with the motor interlock.

``source="auto"`` takes actuator outputs when the log holds them (they are what drove the vehicle), else RC.

Timing: a row's inputs are in force from its time until the next row. Step k covers [k dt, (k+1) dt) and uses
the last row with t_row <= k dt (a tolerance of 1e-6 dt absorbs microsecond rounding). The replay starts at the
first input row (t = 0) and ends at the last row's time.

Deterministic: the same log, params and options give the same trajectory bit for bit, paced or not: real-time
pacing runs the same steps in blocks and sleeps on an injected clock between them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from heli_sitl.logs.flightlog import (DELTA_COLS, OUTPUT_COLS, OUTPUT_TO_STATE, RC_COLS, THROTTLE_COL,
                                      FlightLogError, read_flight_log, write_flight_log)
from heli_sitl.logs.streams import InputStream, LogFormatError
from heli_sitl.runner import Diverged, Schedule, fly, zoh_index
from heli_sitl.state import N_STATE, O, S
from heli_sitl.swashplate import SWASH_KINDS, ArduPilotSwash, MixerConfigError, Px4HeliMixer, load_px4_mixer

SOURCES = ("auto", "delta", "rc", "actuators")
SERVO_PWM = ("ardupilot", "px4")
PACINGS = ("afap", "realtime")


class ReplayError(ValueError):
    """A log or option replay cannot use; the message names the file and what is wrong."""


# ------------------------------------------------------------------------------------------------ actuators
def px4_mixer(spec=None) -> Px4HeliMixer:
    """The PX4 mixer for actuator logs: None -> params/px4_heli.toml, a path -> that px4_heli.toml-style file,
    or a Px4HeliMixer as is. A bad file is a ReplayError naming the file and key."""
    if isinstance(spec, Px4HeliMixer):
        return spec
    if spec is not None and not isinstance(spec, (str, Path)):
        raise ReplayError(f"replay: actuator_map must be a px4_heli.toml-style path or a Px4HeliMixer, got "
                          f"{type(spec).__name__}")
    try:
        return load_px4_mixer(spec)
    except MixerConfigError as exc:
        raise ReplayError(str(exc)) from None


def ardupilot_swash(spec=None) -> ArduPilotSwash:
    """The ArduPilot swashplate for servo PWM logs: None -> H3_120, a kind (H3_120, H3_140, H1) with the
    bridge's default geometry, or an ArduPilotSwash as is."""
    if isinstance(spec, ArduPilotSwash):
        return spec
    kind = "H3_120" if spec is None else spec
    if kind not in SWASH_KINDS:
        raise ReplayError(f"replay: swash must be one of {', '.join(SWASH_KINDS)} or an ArduPilotSwash, got {spec!r}")
    return ArduPilotSwash(kind)


def _px4_schedule(act: InputStream, mixer: Px4HeliMixer, path, pwm: bool) -> InputSchedule:
    """PX4 outputs -> delta exactly as the live HIL link (autopilot_bridge.px4_hil) does: a row with a non-finite
    value is rejected (the previous row stays in force), controls are clipped to -1..1, mixed by
    Px4HeliMixer.actuators_to_delta, and the throttle is 0 while the row says disarmed."""
    vals = act.values
    if pwm:
        vals = np.array([mixer.pwm_to_controls(v) for v in vals]).reshape(len(act), -1)
    if vals.shape[1] < 16:
        vals = np.hstack([vals, np.full((len(act), 16 - vals.shape[1]), np.nan)])
    vals = vals[:, :16]
    # HIL_ACTUATOR_CONTROLS: the link rejects a message with any non-finite control; other logs leave unused
    # outputs absent (NaN), so only the channels the mixer reads must be finite
    used = list(range(16)) if act.source == "HIL_ACTUATOR_CONTROLS" else \
        [mixer.ch_motor1, mixer.ch_tail, *mixer.ch_swash.tolist()]
    ok = np.all(np.isfinite(vals[:, used]), axis=1)
    if not ok.any():
        raise ReplayError(f"{path}: no {act.source} row has finite values on the mixer's channels "
                          f"{[c + 1 for c in used]}")
    armed = np.ones(len(act), dtype=bool) if act.armed is None else act.armed
    idx = np.nonzero(ok)[0]
    delta = np.empty((len(idx), 4))
    thr = np.empty(len(idx))
    for j, i in enumerate(idx):
        d, t = mixer.actuators_to_delta(np.clip(vals[i], -1.0, 1.0))
        delta[j] = d
        thr[j] = min(max(float(t), 0.0), 1.0) if armed[i] else 0.0
    notes = list(act.notes)
    if (~ok).sum():
        notes.append(f"{path}: {int((~ok).sum())} {act.source} row(s) with non-finite values rejected "
                     "(previous row held)")
    what = "PX4 PWM -> " if pwm else ""
    return InputSchedule(act.t_s[idx], delta, thr, f"{act.source} via {what}PX4 mixer {mixer.source}", Path(path),
                         None, act.rejected + int((~ok).sum()), notes)


def _ardupilot_schedule(act: InputStream, swash: ArduPilotSwash, path) -> InputSchedule:
    """ArduPilot servo PWM -> delta exactly as the live JSON link (autopilot_bridge.ardupilot_json):
    ArduPilotSwash.pwm_to_delta on servos 1..16 (servo 8 the rotor speed output, interlock included)."""
    n = len(act)
    delta = np.empty((n, 4))
    thr = np.empty(n)
    rej0 = swash.rejected
    for i in range(n):
        delta[i], thr[i] = swash.pwm_to_delta(act.values[i, :16])
    notes = list(act.notes)
    if swash.rejected > rej0:
        notes.append(f"{path}: {swash.rejected - rej0} servo PWM value(s) on servos 1-4, 8 missing or non-finite "
                     "(read as neutral: 1500 us, rotor speed 1000 us)")
    return InputSchedule(act.t_s, delta, thr, f"{act.source} via ArduPilot {swash.kind} swashplate", Path(path),
                         None, act.rejected, notes)


# ------------------------------------------------------------------------------------------------ schedule
@dataclass
class InputSchedule:
    """Commands per log row: t_s (N,) from 0, delta (N, 4), throttle (N,). ``rc_us`` (N, 16) when RC-derived."""

    t_s: np.ndarray
    delta: np.ndarray
    throttle: np.ndarray
    source: str
    path: Path | None = None
    rc_us: np.ndarray | None = None
    rejected: int = 0
    notes: list[str] = field(default_factory=list)
    log: object | None = None       # the FlightLog when read from a CSV

    def __post_init__(self):
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.delta = np.asarray(self.delta, dtype=float).reshape(-1, 4)
        self.throttle = np.asarray(self.throttle, dtype=float).reshape(-1)
        if not (len(self.t_s) == len(self.delta) == len(self.throttle)) or len(self.t_s) == 0:
            raise ReplayError(f"{self.path}: schedule arrays must be non-empty and aligned")
        if np.any(np.diff(self.t_s) <= 0):
            raise ReplayError(f"{self.path}: schedule times must strictly increase")

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])


def _rc_schedule(t, pwm, rc_map, source, path, notes, rejected) -> InputSchedule:
    if rc_map is None:
        from heli_sitl.rc import load_rc_map
        rc_map = load_rc_map()
    elif isinstance(rc_map, (str, Path)):
        from heli_sitl.rc import load_rc_map
        rc_map = load_rc_map(rc_map)
    rc_map.reset()
    n = len(t)
    pwm16 = np.full((n, 16), np.nan)
    k = min(16, pwm.shape[1])
    pwm16[:, :k] = pwm[:, :k]
    delta = np.empty((n, 4))
    thr = np.empty(n)
    clamped = rej = 0
    for i in range(n):
        r = rc_map.pwm_to_delta(pwm16[i])
        delta[i], thr[i] = r.delta, r.throttle
        clamped += r.clamped
        rej += r.rejected
    notes = list(notes)
    if clamped:
        notes.append(f"{path}: {clamped} RC value(s) outside 800-2200 us clamped")
    if rej:
        notes.append(f"{path}: {rej} RC value(s) missing or non-finite (channel held)")
    return InputSchedule(t, delta, thr, f"{source} via RC map {getattr(rc_map, 'name', '?')}", Path(path),
                         pwm16, rejected, notes)


def _merge_override(rc: InputStream | None, ov: InputStream) -> InputStream:
    """RC_CHANNELS with RC_CHANNELS_OVERRIDE layered on top (NaN = keep the previous override, -1 = release)."""
    times = ov.t_s if rc is None else np.union1d(rc.t_s, ov.t_s)
    n_ch = ov.values.shape[1]
    out = np.full((len(times), n_ch), np.nan)
    cur_rc = np.full(n_ch, np.nan)
    cur_ov = np.full(n_ch, np.nan)
    i_rc = i_ov = 0
    for k, t in enumerate(times):
        while rc is not None and i_rc < len(rc.t_s) and rc.t_s[i_rc] <= t:
            cur_rc[:] = rc.values[i_rc, :n_ch]
            i_rc += 1
        while i_ov < len(ov.t_s) and ov.t_s[i_ov] <= t:
            v = ov.values[i_ov]
            set_ = ~np.isnan(v)
            cur_ov[set_] = v[set_]
            i_ov += 1
        row = np.where(np.isnan(cur_ov) | (cur_ov < 0), cur_rc, cur_ov)
        out[k] = row
    return InputStream("rc_us", times, out, source="RC_CHANNELS+OVERRIDE" if rc is not None else "RC_CHANNELS_OVERRIDE",
                       rejected=ov.rejected, notes=list(ov.notes))


def schedule_from_streams(streams: dict[str, InputStream], path, source: str = "auto", rc_map=None,
                          actuator_map=None, swash=None, servo_pwm: str = "ardupilot") -> InputSchedule:
    """Pick the input stream (module docstring) and convert it to delta.

    actuator_map: the PX4 mixer (see :func:`px4_mixer`) for HIL_ACTUATOR_CONTROLS and actuator_outputs;
    swash: the ArduPilot swashplate (see :func:`ardupilot_swash`) for SERVO_OUTPUT_RAW and RCOU;
    servo_pwm: "ardupilot" (SERVO_OUTPUT_RAW / RCOU are ArduPilot servo outputs) or "px4" (PX4 PWM outputs,
    read through the PX4 mixer)."""
    if source not in SOURCES:
        raise ReplayError(f"replay: source must be one of {', '.join(SOURCES)}, got {source!r}")
    if servo_pwm not in SERVO_PWM:
        raise ReplayError(f"replay: servo_pwm must be one of {', '.join(SERVO_PWM)}, got {servo_pwm!r}")
    act = streams.get("actuator_norm") or streams.get("px4_pwm_us") or streams.get("servo_us")
    rc = streams.get("rc_us")
    ov = streams.get("rc_override_us")
    if ov is not None:
        rc = _merge_override(rc, ov)
    if source == "auto":
        source = "delta" if "delta" in streams else ("actuators" if act is not None else "rc")
    if source == "delta":
        s = streams.get("delta")
        if s is None:
            raise ReplayError(f"{path}: no delta inputs in the log (source='delta')")
        thr = np.ones(len(s))
        return InputSchedule(s.t_s, s.values, thr, "delta columns", Path(path), None, s.rejected, list(s.notes))
    if source == "actuators":
        if act is None:
            raise ReplayError(f"{path}: no actuator outputs in the log (HIL_ACTUATOR_CONTROLS, SERVO_OUTPUT_RAW, "
                              "RCOU, actuator_outputs)")
        if act.kind == "actuator_norm":
            return _px4_schedule(act, px4_mixer(actuator_map), path, pwm=False)
        if act.kind == "px4_pwm_us" or servo_pwm == "px4":
            return _px4_schedule(act, px4_mixer(actuator_map), path, pwm=True)
        return _ardupilot_schedule(act, ardupilot_swash(swash), path)
    if rc is None:
        raise ReplayError(f"{path}: no RC input in the log (RC_CHANNELS, RC_CHANNELS_OVERRIDE, RCIN, input_rc, "
                          "rc*_us columns)")
    return _rc_schedule(rc.t_s, rc.values, rc_map, rc.source, path, rc.notes, rc.rejected)


def load_schedule(path, source: str = "auto", rc_map=None, actuator_map=None, swash=None,
                  servo_pwm: str = "ardupilot") -> InputSchedule:
    """Read any supported log (by suffix) into an InputSchedule. Errors are ReplayError naming the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            log = read_flight_log(path)
            streams = {}
            t = log.t_s - log.t_s[0]
            if log.has_delta:
                streams["delta"] = InputStream("delta", t, log.delta(), "CSV delta columns")
            if log.has_rc:
                streams["rc_us"] = InputStream("rc_us", t, log.rc_us(), "CSV rc columns")
            if rc_map is None and log.meta_path("rc_map") is not None:
                rc_map = log.meta_path("rc_map")
            sched = schedule_from_streams(streams, path, source, rc_map, actuator_map, swash, servo_pwm)
            if THROTTLE_COL in log.inputs and sched.source == "delta columns":
                sched.throttle = log.inputs[THROTTLE_COL].copy()
            sched.log = log
            return sched
        if suffix == ".tlog":
            from heli_sitl.logs.tlog import tlog_input_streams
            streams = tlog_input_streams(path)
        elif suffix == ".bin":
            from heli_sitl.logs.dataflash import dataflash_input_streams
            streams = dataflash_input_streams(path)
        elif suffix == ".ulg":
            from heli_sitl.logs.ulog import ulog_input_streams
            streams = ulog_input_streams(path)
        else:
            raise ReplayError(f"{path}: unknown log type {suffix!r} (expected .csv, .tlog, .bin or .ulg)")
    except (FlightLogError, LogFormatError) as exc:
        raise ReplayError(str(exc)) from None
    return schedule_from_streams(streams, path, source, rc_map, actuator_map, swash, servo_pwm)


# bytes a replay holds per model step: time, delta, throttle, row index, state and outputs
_BYTES_PER_STEP = 8 * (1 + 4 + 1 + 1 + N_STATE + len(O))
AFAP_BLOCK = 1 << 18    # steps per compiled call when nothing is shown between blocks (~1000 s at 4 ms, 100 MB)
GAP_NOTE_S = 0.5    # a row interval longer than the live RC failsafe timeout (heli_sitl.rc.RcInput) is noted


def longest_gap(sched: InputSchedule) -> tuple[float, int]:
    """(length s, row after which it starts) of the longest interval between input rows; (0, 0) for one row."""
    if len(sched.t_s) < 2:
        return 0.0, 0
    d = np.diff(sched.t_s)
    k = int(np.argmax(d))
    return float(d[k]), k


def _where_row(sched: InputSchedule, k: int) -> str:
    line = sched.log.line_of(k) if sched.log is not None else None
    return f"line {line}" if line is not None else f"row {k + 1}"


def resample(sched: InputSchedule, dt: float, duration_s: float | None = None):
    """(t_steps (n,), delta (n, 4), throttle (n,), row index (n,)): one entry per step, zero-order hold.
    A replay that would not fit in the available memory is a ReplayError (naming the longest time gap)."""
    from heli_sitl.safeio import check_memory
    dur = sched.duration_s if duration_s is None else float(duration_s)
    gap, k = longest_gap(sched)
    check_memory(dur / dt * _BYTES_PER_STEP,
                 f"{sched.path}: the replay of {dur:.6g} s at {dt:g} s per step ({dur / dt:.3g} steps)",
                 f"the longest time gap is {gap:.6g} s, after t = {sched.t_s[k]:.6g} s ({_where_row(sched, k)}): "
                 "split the log there, or pass --duration", ReplayError)
    n = int(math.floor(dur / dt + 1e-6))
    if n <= 0:
        raise ReplayError(f"{sched.path}: log spans {dur:.6g} s, shorter than one step ({dt} s)")
    t_steps = sched.t_s[0] + dt * np.arange(n)
    idx = zoh_index(sched.t_s, t_steps, dt)
    return t_steps, sched.delta[idx], sched.throttle[idx], idx


# ------------------------------------------------------------------------------------------------ replay
@dataclass
class ReplayResult:
    t: np.ndarray          # (n+1,) s
    x: np.ndarray          # (n+1, N_STATE)
    y: np.ndarray          # (n+1, N_OUT)
    delta: np.ndarray      # (n+1, 4): the command in force from t[k] (last row repeats the final command)
    throttle: np.ndarray   # (n+1,)
    schedule: InputSchedule
    wall_s: float = 0.0


def initial_state(sched: InputSchedule, params, options, how: str = "auto") -> np.ndarray:
    """x0 for a replay: "trim" (hover trim), "ground" (resting on the skids), "log" (the trim, overwritten by the
    first row's measured outputs of a CSV log), "auto" (log if the CSV has outputs, else trim)."""
    from heli_sitl.sim import ground_state, hover_trim
    if how not in ("auto", "trim", "ground", "log"):
        raise ReplayError(f"replay: initial must be auto, trim, ground or log, got {how!r}")
    log = sched.log
    has_out = log is not None and any(c in log.outputs and np.isfinite(log.outputs[c][0]) for c in OUTPUT_COLS)
    if how == "auto":
        how = "log" if has_out else "trim"
    if how == "ground":
        return ground_state(params, options)
    x0 = np.array(hover_trim(params, options).state)
    if how == "log":
        if not has_out:
            raise ReplayError(f"{sched.path}: initial='log' needs measured outputs in the first row")
        for c in OUTPUT_COLS:
            if c in log.outputs and np.isfinite(log.outputs[c][0]):
                x0[S[OUTPUT_TO_STATE[c]]] = log.outputs[c][0]
    return x0


def replay(sched: InputSchedule, params, options, x0=None, *, pacing: str = "afap", speed: float = 1.0,
           clock=None, block_s: float = 0.1, rrd=None, csv_out=None, progress: Callable | None = None,
           duration_s: float | None = None) -> ReplayResult:
    """Fly the schedule through ``heli_sitl.runner.fly`` (open loop: one compiled call per block). pacing "afap"
    or "realtime" (sim time follows ``clock`` x speed: fly sleeps on it after each block; clock: an object with
    now() and sleep_until(t), default heli_sitl.loop.MonotonicClock). rrd: a .rrd path or a Recorder; csv_out: a
    flight-log path to write.
    progress(done_s, total_s) is called after each block."""
    from heli_sitl.sim import Simulator
    if pacing not in PACINGS:
        raise ReplayError(f"replay: pacing must be one of {', '.join(PACINGS)}, got {pacing!r}")
    if not (speed > 0 and math.isfinite(speed)):
        raise ReplayError(f"replay: speed must be > 0, got {speed!r}")
    sim = Simulator(params, options)
    dt = sim.dt
    t_steps, dseq, thr, _ = resample(sched, dt, duration_s)
    n = len(t_steps)
    if x0 is None:
        x0 = initial_state(sched, params, options)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (N_STATE,):
        raise ReplayError(f"replay: x0 must have shape ({N_STATE},), got {x0.shape}")
    sim.reset(x0, t=0.0)
    gap, kg = longest_gap(sched)
    if gap > GAP_NOTE_S:
        n_gaps = int(np.sum(np.diff(sched.t_s) > GAP_NOTE_S))
        sched.notes.append(f"{sched.path}: {n_gaps} time gap(s) longer than {GAP_NOTE_S:g} s with no input "
                           f"(the command is held across them); the longest {gap:.6g} s after t = "
                           f"{sched.t_s[kg]:.6g} s ({_where_row(sched, kg)})")
    if pacing == "realtime" and clock is None:
        from heli_sitl.loop import MonotonicClock
        clock = MonotonicClock()
    recorder, own_rec = None, False
    if rrd is not None:
        if hasattr(rrd, "log_block"):
            recorder = rrd
        else:
            from heli_sitl.recording import Recorder
            recorder, own_rec = Recorder(rrd, params=params), True
    # afap without a recorder or progress: few long compiled calls, each at most AFAP_BLOCK steps (its own
    # trajectory is a second copy of the block: unbounded it doubled a long replay's memory)
    per_block = min(n, AFAP_BLOCK) if pacing == "afap" and recorder is None and progress is None else \
        max(1, int(round(block_s / dt)))

    def on_block(sl, flight):
        if recorder is not None:
            extra = {"commands/throttle": thr[sl]}
            if sched.rc_us is not None:
                rows = zoh_index(sched.t_s, t_steps[sl], dt)
                for ch in range(16):
                    col = sched.rc_us[rows, ch]
                    if np.any(np.isfinite(col)):
                        extra[f"rc/ch{ch + 1}_us"] = col
            recorder.log_block(t_steps[sl] - t_steps[0], flight.x[sl], flight.y[sl], dseq[sl], extra)
        if progress is not None:
            progress(sl.stop * dt, n * dt)

    try:
        flight = fly(sim, Schedule(dseq, thr), n_steps=n, record=True, block_steps=per_block,
                     clock=clock, speed=speed if pacing == "realtime" else math.inf,   # afap: the wall time only
                     on_block=on_block if recorder is not None or progress is not None else None)
    except Diverged as exc:
        k = min(exc.step + 1, n - 1)        # the step after the one that diverged (the previous replay's rule)
        row = int(zoh_index(sched.t_s, t_steps[k:k + 1], dt)[0])
        raise ReplayError(f"{sched.path}: the simulation diverged at t = {(exc.step + 1) * dt:.4g} s (the state is "
                          f"not finite) under the command of {_where_row(sched, row)}: delta = "
                          f"{np.array2string(dseq[k], precision=4)}") from None
    finally:
        if own_rec:
            recorder.close()
    X, Y = flight.x, flight.y
    t = dt * np.arange(n + 1)
    delta = np.vstack([dseq, dseq[-1:]])
    throttle = np.concatenate([thr, thr[-1:]])
    res = ReplayResult(t, X, Y, delta, throttle, sched, flight.wall_s)
    if csv_out is not None:
        write_result_csv(csv_out, res, params_path=getattr(params, "source", None), stand=options.stand)
    return res


def write_result_csv(path, res: ReplayResult, params_path=None, stand: str = "free", every: int = 1) -> Path:
    """The simulated run as a flight log v1: inputs (delta, throttle) in force from each row, the 12 measured
    outputs from the state, and beta_max, xi_max, thrust, theta_o_used as extra columns. ``every`` > 1 decimates
    (then the inputs between rows are not in the file: a replay of it is no longer exact)."""
    sl = slice(None, None, max(1, int(every)))
    inputs = {c: res.delta[sl, i] for i, c in enumerate(DELTA_COLS)}
    inputs[THROTTLE_COL] = res.throttle[sl]
    if res.schedule.rc_us is not None:
        rows = zoh_index(res.schedule.t_s, res.t, res.t[1] - res.t[0] if len(res.t) > 1 else 1.0)
        for ch in range(16):
            col = res.schedule.rc_us[rows, ch]
            if np.all(np.isfinite(col)):
                inputs[RC_COLS[ch]] = col[sl]
    outputs = {c: res.x[sl, S[OUTPUT_TO_STATE[c]]] for c in OUTPUT_COLS}
    extra = {n: res.y[sl, O[n]] for n in ("beta_max", "xi_max", "thrust", "theta_o_used")}
    meta = {"stand": stand, "source": str(res.schedule.path), "replayed_from": res.schedule.source}
    if params_path and not str(params_path).startswith("<"):
        meta["params"] = str(params_path)
    return write_flight_log(path, res.t[sl], inputs, outputs, meta=meta, extra=extra)
