"""heli_sitl.runner: a command source held over frames equals the same commands as a held array, bit for bit;
divergence stops the run at the frame it happens; the one ZOH rule; the one window rule."""
from __future__ import annotations

import numpy as np
import pytest

from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.loop import ManualClock
from heli_sitl.runner import (WINDOW_EDGE_S, Diverged, Schedule, StepDisturbances, fly, in_window, window_rows,
                              zoh_index)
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
    delta = fly(sim, src, 40, 5).delta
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


class AsSource:
    """A Schedule's rows through the generic (frame by frame) path."""

    def __init__(self, sched):
        self.sched = sched

    def command(self, k, t_s, x):
        return self.sched.delta[k]


def _doublet_rows(n):
    d = np.tile(TRIM.delta, (n, 1))
    d[:, 1] += np.where((np.arange(n) // 25) % 2 == 0, 5e-4, -5e-4)
    return d


def test_an_open_loop_schedule_in_blocks_equals_frame_by_frame_and_simulate():
    rows = _doublet_rows(130)
    runs = []
    for src, kw in ((Schedule(rows), {}), (Schedule(rows), {"block_steps": 7}), (AsSource(Schedule(rows)), {})):
        sim = Simulator(P, OPT)
        sim.reset(TRIM.state)
        runs.append(fly(sim, src, n_steps=128 * 3 - 2, steps_per_frame=3, record=True, **kw))
    steps = np.repeat(rows, 3, axis=0)[:382]
    x, y = simulate(P, OPT, TRIM.state, steps)
    # y[i] is the outputs at state i under the command of the step that starts there, except at the end of a
    # block or frame (the command of the step that ended there): the rows where the command changes
    change = np.r_[False, np.any(steps[1:] != steps[:-1], axis=1), False]
    assert change.sum() == 5
    for f in runs:
        assert np.array_equal(f.x, x) and np.array_equal(f.y[~change], y[~change])
        assert f.delta.shape == (128, 4) and len(f.t) == 383
        assert np.array_equal(f.step_delta()[:-1], np.repeat(rows, 3, axis=0)[:382])


def test_per_step_disturbances_and_a_feedback_disturbance():
    n = 60
    rng = np.random.default_rng(3)
    force = rng.normal(0.0, 0.5, (n, 3))
    wind = rng.normal(0.0, 1.0, (n, 3))
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    f = fly(sim, Schedule(np.tile(TRIM.delta, (12, 1))), 12, 5, disturbance=StepDisturbances(force, None, wind),
            record=True)
    x, _ = simulate(P, OPT, TRIM.state, np.tile(TRIM.delta, (n, 1)), force_b=force, wind_ned=wind)
    assert np.array_equal(f.x, x)

    seen = []

    def damper(k, step0, m, x, last):          # a force from the last step's output, one step late
        seen.append(last is None)
        return (None if last is None else -0.1 * last.force_b), None, None

    sim.reset(TRIM.state)
    fly(sim, AsSource(Schedule(np.tile(TRIM.delta, (n, 1)))), n, 1, disturbance=damper)
    ref = Simulator(P, OPT)
    ref.reset(TRIM.state)
    out = None
    for _ in range(n):
        out = ref.step(TRIM.delta, 1, force_b=None if out is None else -0.1 * out.force_b)
    assert np.array_equal(sim.state, out.state) and seen[0] and not any(seen[1:])


def test_divergence_names_the_first_bad_step():
    rows = np.tile(TRIM.delta, (20, 1))
    rows[9:, 0] = 1e300
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    with pytest.raises(Diverged) as info:
        fly(sim, Schedule(rows), 20, 4, record=True)
    assert info.value.k == 9 and info.value.step == 36 and not np.all(np.isfinite(info.value.state))


def test_pacing_on_the_clock():
    clock = ManualClock(100.0)
    sleeps = []
    orig = clock.sleep_until

    def sleep_until(t):
        sleeps.append(t)
        orig(t)

    clock.sleep_until = sleep_until
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    f = fly(sim, Schedule(np.tile(TRIM.delta, (50, 1))), 50, 5, clock=clock, speed=2.0, block_steps=25)
    assert sleeps == pytest.approx([100.0 + 25 * (i + 1) * OPT.step_s / 2.0 for i in range(10)], rel=0, abs=1e-12)
    assert f.wall_s == pytest.approx(250 * OPT.step_s / 2.0)


def test_the_window_rule_takes_a_sample_on_a_bound_up_to_one_nanosecond():
    t = np.arange(11) * 0.1                      # 0.1 * 3 is 0.30000000000000004, 0.1 * 7 is 0.7000000000000001
    e = WINDOW_EDGE_S
    # closed: both bounds' samples are in, also when the float sample time lies a few ulps outside
    assert in_window(t, 0.3, 0.7).tolist() == [False] * 3 + [True] * 5 + [False] * 3
    assert window_rows(t, 0.3, 0.7) == (3, 8)
    # a sample within the edge of a bound is on it; one twice the edge away is not
    for lo, hi, rows in ((0.3 + 0.5 * e, 0.7 - 0.5 * e, (3, 8)), (0.3 + 2 * e, 0.7 - 2 * e, (4, 7))):
        assert window_rows(t, lo, hi) == rows
        assert np.nonzero(in_window(t, lo, hi))[0].tolist() == list(range(*rows))
    # open below: the rows after lo; a sample within the edge of lo is on lo, so out
    assert window_rows(t, 0.3, 0.7, open_lo=True) == (4, 8)
    assert window_rows(t, 0.3 - 0.5 * e, 0.7, open_lo=True) == (4, 8)
    assert window_rows(t, 0.3 - 2 * e, 0.7, open_lo=True) == (3, 8)
    # one window per bound pair (arrays), the same rows as one at a time
    lo, hi = np.array([0.0, 0.25, 0.3]), np.array([0.2, 0.5, 1.0])
    a, b = window_rows(t, lo, hi, open_lo=True)
    assert [window_rows(t, lo[i], hi[i], open_lo=True) for i in range(3)] == list(zip(a.tolist(), b.tolist()))
    # an empty window: no rows
    assert window_rows(t, 0.31, 0.39) == (4, 4) and not in_window(t, 0.31, 0.39).any()

