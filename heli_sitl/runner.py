"""The closed loop in one place (first part): a command source, held over each frame, steps the Simulator.

A *frame* is the period over which a command is held (a log row, a pilot's sample, an autopilot's answer);
it spans ``steps_per_frame`` RK4 steps of the model. Every loop over time in the package has this shape; the
ones that use this module so far are listed in docs/redesign.md with those still to move.

* :class:`CommandSource`: what flies the model: ``command(k, t_s, x) -> delta`` for frame k, given the state
  at its start (a pilot, a scripted input, a log schedule, a loop participant).
* :func:`fly`: the runner: per frame, ask the source, hold its command for the frame's steps, stop with
  :class:`Diverged` at the first non-finite state.
* :func:`zoh_index`: the zero-order-hold rule that maps model step times onto command rows, written once.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from heli_sitl.state import N_COMMANDS

# A step time that lands on a row time up to this fraction of a step later still belongs to that row: step
# times are k * dt in floating point, row times come from logs or k / rate, and both can differ from the exact
# value by a few ulps; 1e-6 of a step is far above that and far below any real sample offset.
ZOH_TOLERANCE = 1e-6


def zoh_index(t_rows: np.ndarray, t_steps: np.ndarray, dt: float) -> np.ndarray:
    """Row in force at each step start: the last row with t_row <= t_step (+ ZOH_TOLERANCE dt).

    >>> zoh_index(np.array([0.0, 0.02, 0.04]), np.arange(6) * 0.01, 0.01).tolist()
    [0, 0, 1, 1, 2, 2]
    """
    idx = np.searchsorted(t_rows, t_steps + ZOH_TOLERANCE * dt, side="right") - 1
    return np.clip(idx, 0, len(t_rows) - 1)


class CommandSource(Protocol):
    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        """delta (4,) in force during frame k, which starts at t_s in state x."""


class Diverged(RuntimeError):
    """The state turned non-finite at the end of frame ``k``."""

    def __init__(self, k: int):
        super().__init__(f"the state is not finite after frame {k}")
        self.k = k


def fly(sim, source: CommandSource, n_frames: int, steps_per_frame: int) -> np.ndarray:
    """Fly ``n_frames`` frames of ``steps_per_frame`` RK4 steps each from the simulator's state; returns the
    commands (n_frames, 4). The simulator is left at the end state."""
    delta = np.empty((n_frames, N_COMMANDS))
    x = sim.state
    t0 = sim.t
    for k in range(n_frames):
        delta[k] = source.command(k, t0 + k * steps_per_frame * sim.dt, x)
        x = sim.step(delta[k], n=steps_per_frame).state
        if not np.all(np.isfinite(x)):
            raise Diverged(k)
    return delta
