"""Eqs. 31-33 from Table III, and the flybar-aware structure against the simulator's stands."""
import numpy as np
import pytest

from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.sim import hover_trim, simulate
from heli_sitl.state import S
from heli_sitl.sysid.convert import c2d
from heli_sitl.sysid.arx import forced_response
from heli_sitl.sysid.physical import cyclic_axis, heave_k3, inertia_from_flybar_tf, yaw_tf


@pytest.fixture(scope="module")
def p():
    return load_params()


def test_eq32_and_flybar_structure_numbers(p):
    roll, pitch = cyclic_axis(p, "roll"), cyclic_axis(p, "pitch")
    assert roll.m_delta == pytest.approx(170.1, abs=0.05)
    assert roll.damping == pytest.approx(0.937, abs=0.001)
    assert roll.tau == pytest.approx(0.0824, abs=1e-4)
    r, q = roll.tf_paper(), pitch.tf_paper()
    assert r.num[0] == pytest.approx(1241, abs=1) and r.den[1] == pytest.approx(6.84, abs=0.005)
    assert q.num[0] == pytest.approx(770, abs=1) and q.den[1] == pytest.approx(4.24, abs=0.005)
    pr = roll.tf_flybar().poles
    pq = pitch.tf_flybar().poles
    assert np.sort_complex(pr[np.abs(pr) > 0]) == pytest.approx([-7.13 - 5.67j, -7.13 + 5.67j], abs=0.01)
    assert np.sort_complex(pq[np.abs(pq) > 0]) == pytest.approx([-6.73 - 2.49j, -6.73 + 2.49j], abs=0.01)
    # steady rate gain unchanged by the lag: K/a = 181.5 rad/s per m
    for ax in (roll, pitch):
        fb = ax.tf_flybar()
        assert fb.num[-1] / fb.den[-2] == pytest.approx(181.45, abs=0.05)
    y = yaw_tf(p)
    assert y.den[1] == pytest.approx(0.400 / 0.0323, rel=1e-12)
    assert heave_k3(p) == pytest.approx(453.2, abs=0.1)


def test_inversion_round_trip(p):
    ax = cyclic_axis(p, "roll")
    tf = ax.tf_flybar(inertia=0.151)
    est = inertia_from_flybar_tf(ax, tf.num[0], tf.den[1], tf.den[2])
    for k in ("from_gain", "from_a0", "from_a1"):
        assert est[k] == pytest.approx(0.151, rel=1e-12)


@pytest.mark.parametrize("flybar", ["averaged", "rotating"])
def test_flybar_structure_matches_the_roll_stand(p, flybar):
    """Cross-check: the third-order TF against the nonlinear sim on the roll stand (small doublet), for the
    averaged flybar and for the rotating-frame flybar; eq. 32's second order misses by several times more."""
    opts = SimOptions(flybar=flybar, stand="roll", dt=0.004 if flybar == "averaged" else 0.001)
    steps = int(round(0.02 / opts.step_s))
    trim = hover_trim(p, opts)
    n = 150
    u = np.zeros(n)
    u[10:25], u[25:40] = 1e-3, -1e-3
    d = np.tile(trim.delta, (n * steps, 1))
    d[:, 1] += np.repeat(u, steps)
    X, _ = simulate(p, opts, trim.state, d, every=steps)
    phi = X[:n, S["phi"]] - trim.state[S["phi"]]
    ax = cyclic_axis(p, "roll")
    lin3 = forced_response(c2d(ax.tf_flybar(), 0.02), u)
    lin2 = forced_response(c2d(ax.tf_paper(), 0.02), u)
    e3 = np.sqrt(np.mean((phi - lin3) ** 2)) / np.sqrt(np.mean(phi ** 2))
    e2 = np.sqrt(np.mean((phi - lin2) ** 2)) / np.sqrt(np.mean(phi ** 2))
    assert e3 < (0.01 if flybar == "averaged" else 0.05), e3
    assert e2 > 3 * e3


def test_paper_identified_tfs_give_other_inertias_than_printed(p):
    """Section 4.1's own identified TFs, inverted through eq. 32 with Table III's alpha, do not give the
    printed I_xx = 0.137, I_yy = 0.221 (docs/model.md reports the difference): roll 0.110 (from K) and 0.097
    (from a), pitch 0.279 and 0.247. Yaw, 30.1/(s(s + 12.3)) per N m, gives the printed 0.0332 and 0.408."""
    from heli_sitl.sysid.physical import inertia_from_paper_tf
    r = inertia_from_paper_tf(cyclic_axis(p, "roll"), 1540.0, 9.65)
    q = inertia_from_paper_tf(cyclic_axis(p, "pitch"), 610.0, 3.80)
    assert (r["from_gain"], r["from_pole"]) == pytest.approx((0.1104, 0.0971), abs=2e-4)
    assert (q["from_gain"], q["from_pole"]) == pytest.approx((0.2788, 0.2467), abs=2e-4)
    assert abs(r["mean"] - 0.137) > 0.03 and abs(q["mean"] - 0.221) > 0.04
    izz = 1.0 / 30.1
    assert izz == pytest.approx(0.0332, abs=1e-4) and 12.3 * izz == pytest.approx(0.408, abs=1e-3)
