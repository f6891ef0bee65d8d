"""Each reduced sub-model (heli_sitl.submodels) equals the complete model (heli_sitl.model.derivative, and the
compiled integrator through heli_sitl.sim.simulate) with the other states held."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from heli_sitl import submodels as sm
from heli_sitl.dynamics.rigid_body import euler_rates
from heli_sitl.model import SimOptions, derivative
from heli_sitl.params import load_params, to_vector
from heli_sitl.sim import simulate
from heli_sitl.state import O, S, zero_state

P = load_params()
PV = to_vector(P)


def _random_state(rng, omega):
    x = zero_state(omega)
    for name, s in (("phi", 0.3), ("theta", 0.3), ("psi", 3.0), ("p", 2.0), ("q", 2.0), ("r", 2.0),
                    ("vx", 3.0), ("vy", 3.0), ("vz", 1.0), ("fb_a", 0.05), ("fb_c", 0.05), ("theta_o", 0.1),
                    ("theta_o_dot", 2.0)):
        x[S[name]] = s * rng.standard_normal()
    x[S["z"]] = -5.0
    return x


def test_collective_rates_equal_the_full_model():
    rng = np.random.default_rng(1)
    A, B = sm.collective_matrices(PV)
    opt = SimOptions(flybar="averaged")
    for _ in range(20):
        x = _random_state(rng, P.omega_rad_s)
        delta = rng.uniform(-0.2, 0.2, 4) * np.array([1.0, 0.01, 0.01, 1.0])
        xdot, _ = derivative(P, opt, x, delta)
        sub = A @ x[[S["theta_o"], S["theta_o_dot"]]] + B * delta[0]
        full = xdot[[S["theta_o"], S["theta_o_dot"]]]
        np.testing.assert_allclose(sub, full, rtol=1e-12, atol=1e-12 * np.max(np.abs(full)))


def test_collective_history_is_the_exact_solution_under_held_commands():
    h = 0.01
    rng = np.random.default_rng(2)
    d = np.repeat(rng.uniform(-0.1, 0.15, 40), 7)
    th, thd = sm.collective_history(d, PV, h)
    A, B = sm.collective_matrices(PV)
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = expm(M * h)
    x = np.array([th[0], thd[0]])
    assert th[0] == pytest.approx(P.k4_per_s2 / P.k6_per_s2 * d[0], rel=1e-14) and thd[0] == 0.0
    for k in range(len(d) - 1):
        x = E[:2, :2] @ x + E[:2, 2] * d[k]
        assert abs(x[0] - th[k + 1]) < 1e-12 and abs(x[1] - thd[k + 1]) < 1e-10


def test_governor_rate_equals_the_full_model_and_history_is_exact():
    p = P.replace(tau_spool_s=0.7, droop_rad_s_per_n_m=35.0)
    pv = to_vector(p)
    opt = SimOptions(flybar="averaged", rotor="governor")
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = _random_state(rng, p.omega_rad_s * rng.uniform(0.8, 1.1))
        delta = np.array([rng.uniform(0.0, 0.2), 0.0, 0.0, 0.0])
        thr = rng.uniform(0.7, 1.0)
        xdot, _ = derivative(p, opt, x, delta, throttle=thr)
        from heli_sitl.dynamics.rotor_speed import governor_accel
        sub = governor_accel(x[S["omega_rotor"]], thr, pv[sm.PV["omega_nom"]], pv[sm.PV["tau_spool"]],
                             pv[sm.PV["droop"]], pv[sm.PV["k_m"]] * delta[0])
        assert sub == xdot[S["omega_rotor"]]
    # a step of the collective: Omega relaxes to the new target with tau_spool, exactly
    h = 0.01
    d = np.r_[np.full(50, 0.05), np.full(300, 0.12)]
    w = sm.governor_history(d, pv, h)
    target = lambda do: p.omega_rad_s - p.droop_rad_s_per_n_m * p.k_m_n_m_per_rad * do     # noqa: E731
    assert w[0] == pytest.approx(target(0.05), rel=1e-14)
    k = np.arange(300)
    expect = target(0.12) + (w[50] - target(0.12)) * np.exp(-k * h / 0.7)
    np.testing.assert_allclose(w[50:], expect, rtol=1e-12)
    assert w[50] == pytest.approx(target(0.05), rel=1e-12)


def test_flybar_rates_equal_the_full_model():
    opt = SimOptions(flybar="averaged")
    rng = np.random.default_rng(4)
    from heli_sitl.dynamics.flybar import averaged_rates
    om, p1c, a1, a2, p2 = sm._flybar_pv(PV)
    for _ in range(20):
        x = _random_state(rng, P.omega_rad_s)
        delta = rng.uniform(-0.2, 0.2, 4) * np.array([1.0, 0.01, 0.01, 1.0])
        xdot, _ = derivative(P, opt, x, delta)
        sub = averaged_rates(x[S["fb_a"]], x[S["fb_c"]], x[S["p"]], x[S["q"]], x[S["r"]], xdot[S["p"]],
                             xdot[S["q"]], delta[1], delta[2], om, p1c, a1, a2, p2)
        assert sub == (xdot[S["fb_a"]], xdot[S["fb_c"]])


# the Table III airframe has alpha1 = 0 (no cyclic input to the flybar): a flybar with one, so that the commands
# move it where the stands hold the body rates
P_A1 = P.replace(alpha1=0.6)
PV_A1 = to_vector(P_A1)


def test_flybar_quasi_steady_zeroes_the_full_models_rates():
    """On the yaw stand (p, q held at 0, so p', q' = 0) with a yaw rate and cyclic commands."""
    opt = SimOptions(flybar="averaged", stand="yaw")
    rng = np.random.default_rng(5)
    for _ in range(10):
        x = zero_state(P.omega_rad_s)
        x[S["r"]] = rng.uniform(-3.0, 3.0)
        delta = np.array([0.08, *rng.uniform(-0.004, 0.004, 2), 0.0])
        a, c = sm.flybar_quasi_steady(PV_A1, (0.0, 0.0, x[S["r"]]), (0.0, 0.0), delta[1:3])
        x[S["fb_a"]], x[S["fb_c"]] = a, c
        xdot, _ = derivative(P_A1, opt, x, delta)
        # the residual rate against the size of its terms (the tilt's own decay rate times the tilt)
        scale = 0.5 * P_A1.alpha2 * P_A1.p1_coef * P_A1.omega_rad_s * (abs(a) + abs(c))
        assert abs(a) + abs(c) > 1e-4
        assert abs(xdot[S["fb_a"]]) < 1e-12 * scale and abs(xdot[S["fb_c"]]) < 1e-12 * scale


def test_flybar_history_equals_the_full_model_bit_for_bit_on_the_heave_stand():
    """Body rates held at zero (heave stand), cyclic commands changing: the full model's RK4 and the sub-model's
    give the same flybar tilt bit for bit (same function, same stages; h = 2^-8 s is exact in binary)."""
    h = 2.0 ** -8
    opt = SimOptions(flybar="averaged", stand="heave", dt=h)
    rng = np.random.default_rng(6)
    n = 600
    d = np.zeros((n, 4))
    d[:, 0] = 0.08
    d[:, 1:3] = np.repeat(rng.uniform(-0.004, 0.004, (n // 50, 2)), 50, axis=0)
    a0, c0 = sm.flybar_quasi_steady(PV_A1, (0.0, 0.0, 0.0), (0.0, 0.0), d[0, 1:3])
    x0 = zero_state(P.omega_rad_s)
    x0[S["fb_a"]], x0[S["fb_c"]] = a0, c0
    x0[S["theta_o"]] = P.k4_per_s2 / P.k6_per_s2 * 0.08
    X, _ = simulate(P_A1, opt, x0, d)
    t = np.arange(n + 1) * h
    sub = sm.flybar_history(t, np.zeros((n + 1, 3)), np.zeros((n + 1, 2)), np.vstack([d[:, 1:3], d[-1:, 1:3]]),
                            PV_A1, n_sub=1)
    assert np.array_equal(sub[:, 0], X[:, S["fb_a"]]) and np.array_equal(sub[:, 1], X[:, S["fb_c"]])
    assert np.ptp(sub[:, 0]) > 1e-3                         # it moved: the test compares a response


def test_body_rates_invert_the_models_euler_rates():
    rng = np.random.default_rng(7)
    phi, theta = rng.uniform(-1.2, 1.2, 50), rng.uniform(-1.2, 1.2, 50)
    e = rng.standard_normal((3, 50))
    p, q, r = sm.body_rates(phi, theta, *e)
    for k in range(50):
        back = euler_rates(phi[k], theta[k], p[k], q[k], r[k])
        np.testing.assert_allclose(back, e[:, k], rtol=1e-12, atol=1e-12 / math.cos(theta[k]) ** 2)


def test_the_cyclic_plant_is_the_full_models_moment_at_the_quasi_steady_flybar():
    """eq. 31 from cyclic_plant: with the averaged flybar at its quasi-steady tilt (where the full model's flybar
    rates vanish), the full model's roll and pitch moments (outputs m_phi, m_theta of heli_sitl.model.derivative)
    are m_delta delta - damping rate, for random cyclic commands and body rates in hover."""
    c = sm.cyclic_plant(PV)
    opt = SimOptions(flybar="averaged")
    rng = np.random.default_rng(11)
    for _ in range(10):
        cyc, rate = rng.uniform(-0.004, 0.004), rng.uniform(-1.0, 1.0)
        for rates, d_cyc, out in (((rate, 0.0, 0.0), (cyc, 0.0), "m_phi"), ((0.0, rate, 0.0), (0.0, cyc), "m_theta")):
            x = zero_state(P.omega_rad_s)
            x[S["z"]] = -5.0
            x[S["p"]], x[S["q"]] = rates[:2]
            x[S["fb_a"]], x[S["fb_c"]] = sm.flybar_quasi_steady(PV, rates, (0.0, 0.0), d_cyc)
            _, y = derivative(P, opt, x, np.array([0.0, *d_cyc, 0.0]))
            expect = c.m_delta() * cyc - c.damping() * rate
            assert y[O[out]] == pytest.approx(expect, rel=1e-12, abs=1e-15)


def test_the_pilot_and_the_identification_use_the_models_eq32_and_thrust_slope():
    """One definition: the pilot's gains (heli_sitl.pilot), the identification's eq. 31/32 (heli_sitl.sysid) and
    the generator's inflow slope are cyclic_plant and thrust_slopes; against the closed forms the code wrote
    beside the model before (here in the test, in the same floating-point order), the numbers are the same bit
    for bit except the flybar lag tau = 2 Omega/(alpha2 P1), which the model computes as 2/(alpha2 p1_coef
    Omega) (1 ulp apart here: 1.7e-16), and what depends on it (the damping a, the pilot's kd)."""
    from heli_sitl.pilot import eq32_roll_pitch, thrust_slope
    from heli_sitl.sysid.physical import cyclic_axis, heave_k3
    p = P
    c = sm.cyclic_plant(PV)
    # the closed forms as the pilot, sysid and generator wrote them
    om, p3 = p.omega_rad_s, p.p3_n_m
    gain_old = p.alpha3 * p3 * p.l3_m * p.l8_m / p.l9_m
    gain_old += p.alpha1 * p.alpha3 / p.alpha2 * p.p2_per_m * p3 * p.l2_m * p.l4_m
    m_delta_old = (p.alpha3 * p3 * p.l3_m * p.l8_m / p.l9_m
                   + (p.alpha1 * p.alpha3 / p.alpha2) * p.p2_per_m * p3 * p.l2_m * p.l4_m)
    m_beta_old = p.alpha3 * p3 * p.l2_m * p.l4_m
    d_rotor_old = p.alpha4 * p3 * p.l1_m * (p.l2_m + p.l3_m) / om
    tau_old = 2.0 * om / (p.alpha2 * p.p1_per_s2)
    slope_old = p.thrust_coef * p.omega_rad_s ** 2 * p.b_tip_loss ** 3 / 3.0 * (p.k4_per_s2 / p.k6_per_s2)
    k3_old = (p.n_blades * p.a_per_rad * p.c_m * p.rho_kg_m3 * np.pi * p.r_m ** 3 * p.omega_rad_s ** 2
              * p.b_tip_loss ** 3 / (6.0 * p.m_kg))
    c_old = p.thrust_coef * p.omega_rad_s ** 2 * p.b_tip_loss ** 2 / 2.0 / (p.omega_rad_s * p.r_m)
    assert (c.m_delta(), c.m_beta, c.d_rotor, c.m_delta(False)) == (m_delta_old, m_beta_old, d_rotor_old,
                                                                    p.alpha3 * p3 * p.l3_m * p.l8_m / p.l9_m)
    assert c.m_delta() == gain_old
    assert c.tau == pytest.approx(tau_old, rel=4e-16) and c.tau == pytest.approx(p.flybar_tau_s, rel=4e-16)
    assert thrust_slope(p) == slope_old and heave_k3(p) == k3_old
    assert sm.thrust_slopes(PV)[1] / (p.omega_rad_s * p.r_m) == c_old
    # the users take exactly these numbers
    e = eq32_roll_pitch(p, "averaged")
    for axis, inertia in (("roll", p.i_xx_kg_m2), ("pitch", p.i_yy_kg_m2)):
        ax = cyclic_axis(p, axis)
        assert (ax.m_delta, ax.m_beta, ax.d_rotor, ax.tau, ax.damping) == (c.m_delta(), c.m_beta, c.d_rotor, c.tau,
                                                                        c.damping())
        tf = ax.tf_paper()
        assert (e[f"{axis}_k"], e[f"{axis}_a"]) == (tf.num[0], tf.den[1]) == (c.m_delta() / inertia,
                                                                           c.damping() / inertia)
    n = eq32_roll_pitch(p, "none")
    assert (n["roll_k"], n["roll_a"]) == (c.m_direct / p.i_xx_kg_m2, c.d_rotor / p.i_xx_kg_m2)
