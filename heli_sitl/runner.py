"""The closed loop in one place: a command source, held over each frame, steps the Simulator.

A *frame* is the period over which a command is held (a log row, a pilot's sample, an autopilot's answer);
it spans ``steps_per_frame`` RK4 steps of the model (the last frame may be shorter). Every offline flow flies
through :func:`fly` (missions, replay, the stand sessions, the gap benchmark's generator); the live loop
(``heli_sitl.loop.SitlLoop``) steps the same ``Simulator.step`` once per frame with its own lockstep logic.

* :class:`CommandSource`: what flies the model: ``command(k, t_s, x) -> delta`` for frame k, given the state
  at its start (a pilot, a scripted input, a log schedule, a loop participant). :class:`Schedule` is the
  open-loop one (commands known in advance, one row per frame): ``fly`` runs it in long compiled blocks.
* :class:`Disturbance`: the external force, moment and wind of a frame (constant, or one row per step), given
  the state at the frame's start and the last step's output; :class:`StepDisturbances` holds per-step arrays.
* :func:`fly`: the runner: per frame, ask the source, hold its command for the frame's steps, stop with
  :class:`Diverged` at the first non-finite state; optionally record every step, pace on a clock
  (``heli_sitl.loop.MonotonicClock``) and report progress.
* :func:`zoh_index`: the zero-order-hold rule that maps model step times onto command rows, written once.
* :func:`in_window`, :func:`window_rows`: the window rule (a check's window, a scored segment of a log):
  bounds, not holds; a sample on a bound is inside, up to WINDOW_EDGE_S.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from heli_sitl.state import N_COMMANDS, N_OUT, N_STATE

# A step time that lands on a row time up to this fraction of a step later still belongs to that row: step
# times are k * dt in floating point, row times come from logs or k / rate, and both can differ from the exact
# value by a few ulps; 1e-6 of a step is far above that and far below any real sample offset.
ZOH_TOLERANCE = 1e-6

# an open-loop block at most this many steps (its trajectory is a second copy of the block's states)
BLOCK_STEPS = 250_000


def zoh_index(t_rows: np.ndarray, t_steps: np.ndarray, dt: float) -> np.ndarray:
    """Row in force at each step start: the last row with t_row <= t_step (+ ZOH_TOLERANCE dt).

    >>> zoh_index(np.array([0.0, 0.02, 0.04]), np.arange(6) * 0.01, 0.01).tolist()
    [0, 0, 1, 1, 2, 2]
    """
    idx = np.searchsorted(t_rows, np.asarray(t_steps) + ZOH_TOLERANCE * dt, side="right") - 1
    return np.clip(idx, 0, len(t_rows) - 1)


def zoh_due(t_event: float, t_step: float, dt: float) -> bool:
    """An event at t_event (a target, a row) is in force at the step starting at t_step: the same rule as
    :func:`zoh_index`.

    >>> zoh_due(0.3, 0.1 + 0.2, 0.02), zoh_due(0.3, 0.28, 0.02)        # 0.1 + 0.2 is 0.30000000000000004
    (True, False)
    """
    return t_step + ZOH_TOLERANCE * dt >= t_event


def zoh_active(t_steps, t_start: float, t_end: float, dt: float):
    """Where an input held from t_start until t_end is in force at the steps starting at t_steps (the
    :func:`zoh_index` rule at both edges); a bool or a bool array.

    >>> zoh_active(np.arange(5) * 0.1, 0.1, 0.3, 0.1).tolist()
    [False, True, True, False, False]
    """
    t = np.asarray(t_steps) + ZOH_TOLERANCE * dt
    return (t >= t_start) & (t < t_end)


# A window (a check's [t0, t1], a log segment's rows) is a pair of bounds, not a hold: a sample whose time lies
# on a bound belongs to the window at a closed bound and not at an open one, and a sample time within
# WINDOW_EDGE_S of a bound counts as on it. Sample times are k * dt or a log's times in floating point, a few ulps
# from the exact value; 1 ns is far above that and far below any sample interval (>= 0.1 ms here). A bound is in
# seconds, so the edge is too (unlike ZOH_TOLERANCE, a fraction of the model step).
WINDOW_EDGE_S = 1e-9


def in_window(t, lo: float, hi: float):
    """Where the sample times t lie in the closed window lo <= t <= hi (each bound up to WINDOW_EDGE_S).

    >>> t = np.arange(5) * 0.1                  # t[3] is 0.30000000000000004: on the bound 0.3, so inside
    >>> in_window(t, 0.1, 0.3).tolist()
    [False, True, True, True, False]
    >>> in_window(np.array([0.1 - 2e-9, 0.1, 0.3 + 2e-9]), 0.1, 0.3).tolist()
    [False, True, False]
    """
    t = np.asarray(t)
    return (t >= lo - WINDOW_EDGE_S) & (t <= hi + WINDOW_EDGE_S)


def window_rows(t, lo, hi, *, open_lo: bool = False):
    """Row range ``(a, b)`` (a slice a:b) of the sorted sample times t in the window from lo to hi: closed
    (lo <= t <= hi), or open below (lo < t <= hi: the rows after lo) with ``open_lo``; each bound up to
    WINDOW_EDGE_S. lo and hi may be arrays (one window each).

    >>> t = np.arange(6) * 0.1
    >>> window_rows(t, 0.1, 0.3), window_rows(t, 0.1, 0.3, open_lo=True)
    ((1, 4), (2, 4))
    """
    if open_lo:
        a = np.searchsorted(t, lo + WINDOW_EDGE_S, side="right")
    else:
        a = np.searchsorted(t, lo - WINDOW_EDGE_S)
    b = np.searchsorted(t, hi + WINDOW_EDGE_S, side="right")
    if np.ndim(a) == 0:
        return int(a), int(b)
    return a, b


class CommandSource(Protocol):
    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        """delta (4,) in force during frame k, which starts at t_s in state x."""


class Schedule:
    """Open-loop commands, one row per frame (delta (n, 4), throttle (n,) or None): a CommandSource whose
    answers do not depend on the state, so ``fly`` may take many frames in one compiled call (same numbers)."""

    def __init__(self, delta, throttle=None):
        self.delta = np.asarray(delta, dtype=float)
        if self.delta.ndim != 2 or self.delta.shape[1] != N_COMMANDS:
            raise ValueError(f"Schedule: delta must have shape (n, {N_COMMANDS}), got {self.delta.shape}")
        self.throttle = None if throttle is None else np.asarray(throttle, dtype=float)

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        return self.delta[k]


class Disturbance(Protocol):
    def __call__(self, k: int, step0: int, n: int, x: np.ndarray, last) -> tuple:
        """(force_b, moment_b, wind_ned) for frame k, steps step0 .. step0 + n - 1: each None, (3,) held over the
        frame or (n, 3) one row per step. x: the state at the frame's start; last: the last step's StepOutput
        (None before the first step)."""


@dataclass
class StepDisturbances:
    """Per-step arrays (n_steps, 3) of body force N, body moment N m and NED wind m/s (each may be None)."""
    force_b: np.ndarray | None = None
    moment_b: np.ndarray | None = None
    wind_ned: np.ndarray | None = None

    def __call__(self, k, step0, n, x, last):
        sl = slice(step0, step0 + n)
        return tuple(None if a is None else a[sl] for a in (self.force_b, self.moment_b, self.wind_ned))


class Diverged(RuntimeError):
    """The state turned non-finite in frame ``k``; ``step`` is the first step whose end state is not finite
    (the frame's last step when the frame was not recorded), ``state`` that state."""

    def __init__(self, k: int, step: int | None = None, state: np.ndarray | None = None):
        super().__init__(f"the state is not finite after frame {k}")
        self.k = k
        self.step = step
        self.state = state


@dataclass
class Flight:
    """What :func:`fly` flew. ``delta``: the command of each frame (n_frames, 4). Recorded runs also have
    ``t`` (n_steps + 1,), ``x`` (n_steps + 1, N_STATE) and ``y`` (n_steps + 1, N_OUT): row 0 the start, row i
    the state after step i. y[i] is the outputs at state i under the command of the step starting there, but
    at the end of a block or frame under the command of the step that ended there (the compiled run's rule).
    ``wall_s``: the clock's time over the run."""
    delta: np.ndarray
    steps_per_frame: int
    n_steps: int
    t: np.ndarray | None = None
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    wall_s: float = 0.0

    def step_delta(self) -> np.ndarray:
        """The command in force over each step (n_steps + 1, 4), the last row repeating the final command."""
        d = np.repeat(self.delta, self.steps_per_frame, axis=0)[:self.n_steps]
        return np.vstack([d, d[-1:]])


def _frames(n_frames, n_steps, spf):
    if spf < 1:
        raise ValueError(f"steps_per_frame must be >= 1, got {spf}")
    if (n_frames is None) == (n_steps is None):
        raise ValueError("give n_frames or n_steps (not both)")
    if n_steps is None:
        return int(n_frames), int(n_frames) * spf
    return int(math.ceil(n_steps / spf)), int(n_steps)


def fly(sim, source: CommandSource, n_frames: int | None = None, steps_per_frame: int = 1, *,
        n_steps: int | None = None, disturbance: Disturbance | None = None, record: bool = False,
        clock=None, speed: float = 1.0, block_steps: int | None = None,
        on_block: Callable[[slice, Flight], None] | None = None) -> Flight:
    """Fly from the simulator's state: ``n_frames`` frames of ``steps_per_frame`` RK4 steps, or ``n_steps``
    steps (the last frame shorter). Returns the :class:`Flight`; the simulator is left at the end state.

    disturbance: per-frame external inputs (:class:`Disturbance`). record: keep every step's state and outputs.
    clock: pace the run (``now()``, ``sleep_until(t)``: after each block, wall time = start + sim time / speed).
    A :class:`Schedule` without a disturbance runs in blocks of ``block_steps`` steps (default: everything up
    to BLOCK_STEPS at once), any other source frame by frame; ``on_block(steps, flight)`` is called after each
    block or frame (a recorder, a progress line) with the steps it covered."""
    from heli_sitl.sim import StepOutput
    n_fr, n = _frames(n_frames, n_steps, int(steps_per_frame))
    spf = int(steps_per_frame)
    dt = sim.dt
    t0 = sim.t
    flight = Flight(np.empty((n_fr, N_COMMANDS)), spf, n)
    if record:
        flight.t = t0 + dt * np.arange(n + 1)
        flight.x = np.empty((n + 1, N_STATE))
        flight.y = np.empty((n + 1, N_OUT))
        flight.x[0] = sim.state
    x = sim.state
    last = None
    wall0 = clock.now() if clock is not None else None
    open_loop = isinstance(source, Schedule) and disturbance is None
    frames_per_block = 1
    if open_loop:
        frames_per_block = max(1, min(n_fr, (block_steps or BLOCK_STEPS) // spf))
    k = 0
    while k < n_fr:
        kb = min(frames_per_block, n_fr - k)
        step0 = k * spf
        m = min(kb * spf, n - step0)
        if open_loop:
            cmds = source.delta[k:k + kb]
            flight.delta[k:k + kb] = cmds
            seq = np.repeat(cmds, spf, axis=0)[:m] if spf > 1 else cmds[:m]
            thr = None
            if source.throttle is not None:
                thr = np.repeat(source.throttle[k:k + kb], spf)[:m]
            f = mo = w = None
        else:
            cmd = source.command(k, t0 + step0 * dt, x)
            flight.delta[k] = cmd
            f, mo, w = (None, None, None) if disturbance is None else disturbance(k, step0, m, x, last)
            thr = None
        per_step = any(a is not None and np.ndim(a) == 2 for a in (f, mo, w))
        if record or open_loop or per_step:
            if not open_loop:
                seq = np.broadcast_to(flight.delta[k], (m, N_COMMANDS))
            traj = sim.run(seq, force_b=f, moment_b=mo, wind_ned=w, throttle=thr)
            x = traj.x[-1]
            bad = not np.all(np.isfinite(x))
            if bad:
                r = int(np.nonzero(~np.all(np.isfinite(traj.x), axis=1))[0][0])
                raise Diverged(k + (r - 1) // spf if open_loop else k, step0 + r - 1, traj.x[r].copy())
            if record:
                if step0 == 0:
                    flight.y[0] = traj.y[0]
                flight.x[step0 + 1:step0 + m + 1] = traj.x[1:]
                flight.y[step0 + 1:step0 + m + 1] = traj.y[1:]
            last = StepOutput(sim.t, x, traj.y[-1])
        else:
            last = sim.step(flight.delta[k], n=m, force_b=f, moment_b=mo, wind_ned=w)
            x = last.state
            if not np.all(np.isfinite(x)):
                raise Diverged(k, step0 + m - 1, x)
        k += kb
        if on_block is not None:
            on_block(slice(step0, step0 + m), flight)
        if clock is not None:
            clock.sleep_until(wall0 + (step0 + m) * dt / speed)
    if clock is not None:
        flight.wall_s = clock.now() - wall0
    return flight
