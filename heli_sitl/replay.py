"""Replay: an RC or actuator log through the same model and step function as the live loop.

Offline data flow (ARCHITECTURE.md): flight log -> input schedule (delta per log row) -> zero-order hold onto
the loop's steps -> ``Simulator.run`` (the compiled RK4 the live loop steps) -> trajectory -> .rrd and
flight-log CSV.

Inputs, by file suffix:

* ``.csv``  flight log v1 (heli_sitl.logs.flightlog): the four delta columns, or rc1_us..rc16_us with an RC map;
* ``.tlog`` MAVLink (heli_sitl.logs.tlog): RC_CHANNELS, RC_CHANNELS_OVERRIDE, HIL_ACTUATOR_CONTROLS,
  SERVO_OUTPUT_RAW;
* ``.bin``  ArduPilot DataFlash (heli_sitl.logs.dataflash): RCIN, RCOU;
* ``.ulg``  PX4 ULog (heli_sitl.logs.ulog): input_rc, actuator_outputs.

RC pulse widths become delta through an RC map (heli_sitl.rc); actuator outputs (normalised -1..1 or servo
pulse widths) through an :class:`ActuatorMap`, a linear inverse of the swashplate mixing. ``source="auto"``
takes actuator outputs when the log holds them (they are what drove the vehicle), else RC.

Timing: a row's inputs are in force from its time until the next row. Step k covers [k dt, (k+1) dt) and uses
the last row with t_row <= k dt (a tolerance of 1e-6 dt absorbs microsecond rounding). The replay starts at the
first input row (t = 0) and ends at the last row's time.

Deterministic: the same log, params and options give the same trajectory bit for bit, paced or not: real-time
pacing runs the same steps in blocks and sleeps on an injected clock between them.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from heli_sitl.logs.flightlog import (DELTA_COLS, OUTPUT_COLS, OUTPUT_TO_STATE, RC_COLS, THROTTLE_COL,
                                      FlightLogError, read_flight_log, write_flight_log)
from heli_sitl.logs.streams import InputStream, LogFormatError
from heli_sitl.state import N_STATE, O, S

SOURCES = ("auto", "delta", "rc", "actuators")
PACINGS = ("afap", "realtime")


class ReplayError(ValueError):
    """A log or option replay cannot use; the message names the file and what is wrong."""


# ------------------------------------------------------------------------------------------------ actuators
@dataclass(frozen=True)
class ActuatorMap:
    """delta = matrix @ u + offset, throttle = u[throttle_index] (or 1.0), with u the actuator vector.

    ``pwm``: the actuator values are pulse widths (us) and are normalised first: u = (pwm - 1500)/500, except
    the throttle channel: (pwm - 1000)/1000. matrix (4, n_inputs); channels the matrix does not use may be
    absent (NaN). Use :meth:`swashplate` to invert a swashplate mix, or :meth:`from_toml`.
    """

    matrix: np.ndarray
    offset: np.ndarray
    throttle_index: int | None = None
    pwm: bool = False
    name: str = "linear"

    def __post_init__(self):
        m = np.asarray(self.matrix, dtype=float)
        o = np.asarray(self.offset, dtype=float).reshape(-1)
        if m.ndim != 2 or m.shape[0] != 4 or o.shape != (4,):
            raise ReplayError(f"ActuatorMap {self.name}: matrix must be (4, n) and offset (4,), got {m.shape}, "
                              f"{o.shape}")
        object.__setattr__(self, "matrix", m)
        object.__setattr__(self, "offset", o)

    @classmethod
    def swashplate(cls, angles_deg=(0.0, 140.0, 220.0), servo_index=(2, 3, 4), tail_index=1, throttle_index=0,
                   collective_rad_per_unit=0.2, collective_offset_rad=0.0, cyclic_m_per_unit=0.01,
                   tail_rad_per_unit=0.4, tail_offset_rad=0.0, pwm=False, name="swashplate") -> "ActuatorMap":
        """Invert servo_i = collective + pitch cos(a_i) - roll sin(a_i) (PX4's CA_SP0 mix, PROTOCOLS.md) by least
        squares, then scale: delta_o = collective_rad_per_unit collective + offset, delta_phi = cyclic roll,
        delta_theta = cyclic pitch (m per unit), delta_psi = tail_rad_per_unit tail + offset."""
        a = np.radians(np.asarray(angles_deg, dtype=float))
        mix = np.column_stack([np.ones_like(a), np.cos(a), -np.sin(a)])      # servo = mix @ (coll, pitch, roll)
        inv = np.linalg.pinv(mix)                                             # (3, n_servo)
        n = max(max(servo_index), tail_index, -1 if throttle_index is None else throttle_index) + 1
        m = np.zeros((4, n))
        m[0, list(servo_index)] = collective_rad_per_unit * inv[0]
        m[2, list(servo_index)] = cyclic_m_per_unit * inv[1]
        m[1, list(servo_index)] = cyclic_m_per_unit * inv[2]
        m[3, tail_index] = tail_rad_per_unit
        return cls(m, np.array([collective_offset_rad, 0.0, 0.0, tail_offset_rad]), throttle_index, pwm, name)

    @classmethod
    def px4_default(cls) -> "ActuatorMap":
        """PX4 helicopter (CA_AIRFRAME 11): output 1 main motor, 2 tail servo, 3-5 swashplate at 0/140/220 deg."""
        return cls.swashplate(name="px4_default")

    @classmethod
    def ardupilot_default(cls) -> "ActuatorMap":
        """ArduPilot H3-120 style: servos 1-3 swashplate at -60/60/180 deg, servo 4 tail, servo 8 motor (PWM)."""
        return cls.swashplate(angles_deg=(-60.0, 60.0, 180.0), servo_index=(0, 1, 2), tail_index=3,
                              throttle_index=7, pwm=True, name="ardupilot_default")

    @classmethod
    def from_toml(cls, path) -> "ActuatorMap":
        """``[actuator_map]`` with either ``matrix`` (4 rows) + ``offset`` (4) or the :meth:`swashplate`
        arguments; plus ``throttle_index``, ``pwm``. Unknown keys are errors naming the file and key."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except OSError as exc:
            raise ReplayError(f"{path}: cannot read actuator map ({exc.strerror})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ReplayError(f"{path}: not valid TOML ({exc})") from None
        t = data.get("actuator_map")
        if not isinstance(t, dict) or set(data) - {"actuator_map", "meta"}:
            raise ReplayError(f"{path}: expected one table [actuator_map] (got {', '.join(data) or 'nothing'})")
        swash_keys = {"angles_deg", "servo_index", "tail_index", "collective_rad_per_unit", "collective_offset_rad",
                      "cyclic_m_per_unit", "tail_rad_per_unit", "tail_offset_rad"}
        allowed = swash_keys | {"matrix", "offset", "throttle_index", "pwm"}
        for k in t:
            if k not in allowed:
                raise ReplayError(f"{path}: unknown key 'actuator_map.{k}' (known: {', '.join(sorted(allowed))})")
        try:
            if "matrix" in t:
                if set(t) & swash_keys:
                    raise ReplayError(f"{path}: give either 'matrix' or the swashplate keys, not both")
                return cls(np.array(t["matrix"], dtype=float), np.array(t.get("offset", [0.0] * 4), dtype=float),
                           t.get("throttle_index"), bool(t.get("pwm", False)), str(path))
            kw = {k: t[k] for k in t}
            return cls.swashplate(**kw, name=str(path))
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ReplayError):
                raise
            raise ReplayError(f"{path}: bad actuator map value ({exc})") from None

    def __call__(self, u) -> tuple[np.ndarray, float]:
        u = np.asarray(u, dtype=float).reshape(-1)
        n = self.matrix.shape[1]
        v = np.full(n, np.nan)
        k = min(n, u.size)
        v[:k] = u[:k]
        thr = 1.0
        if self.pwm:
            norm = (v - 1500.0) / 500.0
            if self.throttle_index is not None and self.throttle_index < n:
                norm[self.throttle_index] = (v[self.throttle_index] - 1000.0) / 1000.0
            v = norm
        if self.throttle_index is not None and self.throttle_index < n and math.isfinite(v[self.throttle_index]):
            thr = float(min(max(v[self.throttle_index], 0.0), 1.0))
        used = np.any(self.matrix != 0.0, axis=0)
        vv = np.where(used, v, 0.0)
        if np.any(~np.isfinite(vv)):
            raise ReplayError(f"ActuatorMap {self.name}: channel(s) {np.nonzero(~np.isfinite(vv))[0].tolist()} "
                              "used by the map are missing from the log")
        return self.matrix @ vv + self.offset, thr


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
                          actuator_map: Callable | None = None) -> InputSchedule:
    """Pick the input stream (module docstring) and convert it to delta."""
    if source not in SOURCES:
        raise ReplayError(f"replay: source must be one of {', '.join(SOURCES)}, got {source!r}")
    act = streams.get("actuator_norm") or streams.get("servo_us")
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
        amap = actuator_map
        if amap is None:
            amap = ActuatorMap.ardupilot_default() if act.kind == "servo_us" else ActuatorMap.px4_default()
        if isinstance(amap, ActuatorMap) and amap.pwm != (act.kind == "servo_us"):
            amap = ActuatorMap(amap.matrix, amap.offset, amap.throttle_index, act.kind == "servo_us", amap.name)
        delta = np.empty((len(act), 4))
        thr = np.empty(len(act))
        for i in range(len(act)):
            delta[i], thr[i] = amap(act.values[i])
        return InputSchedule(act.t_s, delta, thr, f"{act.source} via {getattr(amap, 'name', 'actuator map')}",
                             Path(path), None, act.rejected, list(act.notes))
    if rc is None:
        raise ReplayError(f"{path}: no RC input in the log (RC_CHANNELS, RC_CHANNELS_OVERRIDE, RCIN, input_rc, "
                          "rc*_us columns)")
    return _rc_schedule(rc.t_s, rc.values, rc_map, rc.source, path, rc.notes, rc.rejected)


def load_schedule(path, source: str = "auto", rc_map=None, actuator_map=None) -> InputSchedule:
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
            sched = schedule_from_streams(streams, path, source, rc_map, actuator_map)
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
    return schedule_from_streams(streams, path, source, rc_map, actuator_map)


def zoh_index(t_rows: np.ndarray, t_steps: np.ndarray, dt: float) -> np.ndarray:
    """Row in force at each step start: the last row with t_row <= t_step (+ 1e-6 dt)."""
    idx = np.searchsorted(t_rows, t_steps + 1e-6 * dt, side="right") - 1
    return np.clip(idx, 0, len(t_rows) - 1)


def resample(sched: InputSchedule, dt: float, duration_s: float | None = None):
    """(t_steps (n,), delta (n, 4), throttle (n,), row index (n,)): one entry per step, zero-order hold."""
    dur = sched.duration_s if duration_s is None else float(duration_s)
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
    """Run the schedule through ``heli_sitl.sim.Simulator``. pacing "afap" (one compiled call per block) or
    "realtime" (sim time follows ``clock`` x speed; clock: an object with now() and sleep_until(t), default
    heli_sitl.loop.MonotonicClock). rrd: a .rrd path or a Recorder; csv_out: a flight-log path to write.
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
    if pacing == "realtime" and clock is None:
        from heli_sitl.loop import MonotonicClock
        clock = MonotonicClock()
    wall0 = clock.now() if clock is not None else None
    recorder, own_rec = None, False
    if rrd is not None:
        if hasattr(rrd, "log_block"):
            recorder = rrd
        else:
            from heli_sitl.recording import Recorder
            recorder, own_rec = Recorder(rrd, params=params), True
    X = np.empty((n + 1, N_STATE))
    Y = np.empty((n + 1, len(O)))
    X[0] = x0
    per_block = n if pacing == "afap" and recorder is None and progress is None else max(1, int(round(block_s / dt)))
    k = 0
    try:
        while k < n:
            m = min(per_block, n - k)
            traj = sim.run(dseq[k:k + m], throttle=thr[k:k + m])
            if k == 0:
                Y[0] = traj.y[0]
            X[k + 1:k + m + 1] = traj.x[1:]
            Y[k + 1:k + m + 1] = traj.y[1:]
            if recorder is not None:
                sl = slice(k, k + m)
                d_rows = dseq[sl]
                extra = {"commands/throttle": thr[sl]}
                if sched.rc_us is not None:
                    rows = zoh_index(sched.t_s, t_steps[sl], dt)
                    for ch in range(16):
                        col = sched.rc_us[rows, ch]
                        if np.any(np.isfinite(col)):
                            extra[f"rc/ch{ch + 1}_us"] = col
                recorder.log_block(t_steps[sl] - t_steps[0], X[sl], Y[sl], d_rows, extra)
            k += m
            if progress is not None:
                progress(k * dt, n * dt)
            if pacing == "realtime":
                clock.sleep_until(wall0 + k * dt / speed)
    finally:
        if own_rec:
            recorder.close()
    t = dt * np.arange(n + 1)
    delta = np.vstack([dseq, dseq[-1:]])
    throttle = np.concatenate([thr, thr[-1:]])
    res = ReplayResult(t, X, Y, delta, throttle, sched, (clock.now() - wall0) if clock is not None else 0.0)
    if csv_out is not None:
        write_result_csv(csv_out, res, params_path=getattr(params, "source", None), stand=options.stand)
    return res


def write_result_csv(path, res: ReplayResult, params_path=None, stand: str = "free", every: int = 1) -> Path:
    """The simulated run as a flight log v1: inputs (delta, throttle) in force from each row, the 12 measured
    outputs from the state, and beta_max, xi_max, thrust, theta_o as extra columns. ``every`` > 1 decimates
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
    extra = {n: res.y[sl, O[n]] for n in ("beta_max", "xi_max", "thrust", "theta_o")}
    meta = {"stand": stand, "source": str(res.schedule.path), "replayed_from": res.schedule.source}
    if params_path and not str(params_path).startswith("<"):
        meta["params"] = str(params_path)
    return write_flight_log(path, res.t[sl], inputs, outputs, meta=meta, extra=extra)
