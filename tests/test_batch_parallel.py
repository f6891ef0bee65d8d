"""simulate_batch over numba's threads: bit for bit the serial loop."""
import numpy as np
import pytest

from heli_sitl.model import SimOptions
from heli_sitl.params import load_params, to_vector
from heli_sitl.sim import batch_threads, hover_trim, simulate, simulate_batch

P = load_params()


@pytest.mark.parametrize("flybar", ["rotating", "averaged"])
def test_parallel_batch_bit_for_bit_serial(flybar):
    o = SimOptions(flybar=flybar)
    tr = hover_trim(P, o, z=-20.0)
    rng = np.random.default_rng(14)
    M, n = 7, 300                           # more vehicles than threads, not a multiple of 2
    d = np.tile(tr.delta, (M, n, 1)) + rng.normal(0, 5e-4, (M, n, 4))
    pv = np.tile(to_vector(P), (M, 1))
    pv[:, 3] *= np.linspace(0.8, 1.2, M)    # a different I_yy per vehicle
    wind = np.broadcast_to(rng.normal(0, 1.0, (M, 1, 3)), (M, n, 3))
    Xs, Ys = simulate_batch(pv, o, tr.state, d, wind_ned=wind, every=3, threads=1)
    Xp, Yp = simulate_batch(pv, o, tr.state, d, wind_ned=wind, every=3, threads=2)
    assert np.array_equal(Xs, Xp) and np.array_equal(Ys, Yp)
    Xa, _ = simulate_batch(pv, o, tr.state, d, wind_ned=wind, every=3)      # every thread numba has
    assert np.array_equal(Xs, Xa)
    X1, Y1 = simulate(pv[4], o, tr.state, d[4], wind_ned=wind[4], every=3)
    assert np.array_equal(X1, Xp[4]) and np.array_equal(Y1, Yp[4])
    assert not np.array_equal(Xp[0], Xp[6])          # the vehicles really differ


def test_batch_threads_rule():
    assert batch_threads(1, 100) == 1
    assert batch_threads(8, 1) == 1                  # one vehicle: the serial loop
    with pytest.raises(ValueError, match="threads must be >= 1"):
        batch_threads(0, 10)
