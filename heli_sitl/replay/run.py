"""A schedule on the model's steps (zero-order hold, runner.zoh_index), flown by heli_sitl.runner.fly as an
open-loop Schedule, recorded, optionally paced in real time; the result as a flight log v1."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from heli_sitl.logs.flightlog import (DELTA_COLS, OUTPUT_COLS, OUTPUT_TO_STATE, RC_COLS, THROTTLE_COL,
                                      write_flight_log)
from heli_sitl.replay.schedule import InputSchedule, ReplayError
from heli_sitl.runner import Diverged, Schedule, fly, zoh_index
from heli_sitl.state import N_STATE, O, S

PACINGS = ("afap", "realtime")
Pacing = Literal["afap", "realtime"]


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


def replay(sched: InputSchedule, params, options, x0=None, *, pacing: Pacing = "afap", speed: float = 1.0,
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
