"""heli_sitl.runner: a command source held over frames equals the same commands as a held array, bit for bit;
divergence stops the run at the frame it happens; the one ZOH rule."""
from __future__ import annotations

import numpy as np
import pytest

from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.runner import Diverged, fly, zoh_index
from heli_sitl.sim import Simulator, hover_trim, simulate

P = load_params()
OPT = SimOptions(flybar="averaged")
TRIM = hover_trim(P, OPT)


class Doublet:
    """delta_phi +-0.5 mm about trim, switching every 10 frames; records the states it saw."""

    def __init__(self):
        self.seen = []

    def command(self, k, t_s, x):
        self.seen.append((k, t_s, x.copy()))
        d = TRIM.delta.copy()
        d[1] += 5e-4 if (k // 10) % 2 == 0 else -5e-4
        return d


def test_fly_equals_the_held_array_bit_for_bit():
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    src = Doublet()
    delta = fly(sim, src, 40, 5)
    x, _ = simulate(P, OPT, TRIM.state, np.repeat(delta, 5, axis=0))
    assert np.array_equal(sim.state, x[-1])
    # the source saw the state at each frame start, at the frame's time
    k, t_s, xk = src.seen[7]
    assert k == 7 and t_s == pytest.approx(7 * 5 * OPT.step_s) and np.array_equal(xk, x[35])


def test_fly_stops_at_the_diverging_frame():
    class Blowup:
        def command(self, k, t_s, x):
            return np.array([1e300, 0, 0, 0]) if k == 3 else TRIM.delta      # finite, but the state overflows

    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    with pytest.raises(Diverged) as info:
        fly(sim, Blowup(), 10, 2)
    assert info.value.k == 3


def test_zoh_index_takes_the_row_in_force_at_each_step_start():
    dt = 0.004
    t_rows = np.array([0.0, 0.02, 0.04])           # 50 Hz rows
    t_steps = np.arange(16) * dt                    # 250 Hz steps: float times a few ulps off k * 0.004
    idx = zoh_index(t_rows, t_steps, dt)
    assert idx.tolist() == [0] * 5 + [1] * 5 + [2] * 6
    assert zoh_index(t_rows, np.array([-1.0, 9.0]), dt).tolist() == [0, 2]   # clamped outside
