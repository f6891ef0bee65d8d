"""The model of section 3 against analytic cases, the paper's figures and itself."""
import math

import numpy as np
import pytest

from heli_sitl.dynamics.flybar import eq18_accel, flybar_accel
from heli_sitl.dynamics.main_rotor import rotor_moments, theta_cyc
from heli_sitl.linear import linearize, quasi_steady
from heli_sitl.model import SimOptions, derivative
from heli_sitl.paper import fig6, fig9, fig14
from heli_sitl.params import load_params, to_vector
from heli_sitl.sim import Simulator, hover_trim, simulate, simulate_batch
from heli_sitl.state import O, S, zero_state

P = load_params()


def eq32(p):
    """Eq. 32's gain and pole (roll with I_xx; pitch with I_yy), from the parameters."""
    num = (p.alpha3 * p.p3_n_m * p.l3_m * p.l8_m / p.l9_m
           + p.alpha1 * p.alpha3 / p.alpha2 * p.p2_per_m * p.p3_n_m * p.l2_m * p.l4_m)
    den = (2 * p.alpha3 * p.p3_n_m * p.l2_m * p.l4_m * p.omega_rad_s / (p.alpha2 * p.p1_per_s2)
           + p.alpha4 * p.p3_n_m * p.l1_m * (p.l2_m + p.l3_m) / p.omega_rad_s)
    return num, den


def test_table_iii_groups():
    # figures from Table III (docs/model.md)
    assert P.omega_rad_s == pytest.approx(124.62, abs=0.01)
    assert P.p1_per_s2 == pytest.approx(1008.7, abs=0.1)
    assert P.p2_per_m == pytest.approx(79.07, abs=0.01)
    assert P.p3_n_m == pytest.approx(87938, rel=1e-4)
    assert P.flybar_tau_s == pytest.approx(0.0824, abs=1e-4)
    num, den = eq32(P)
    assert num == pytest.approx(170.1, abs=0.05)
    assert den == pytest.approx(0.937, abs=0.001)


@pytest.mark.parametrize("xi", np.linspace(0.0, 2 * math.pi, 13))
def test_general_flybar_reduces_to_eq18(xi):
    p1c, a1, a2, p2, l89 = P.p1_coef, 0.4, P.alpha2, P.p2_per_m, P.l8_m / P.l9_m
    om = P.omega_rad_s
    for beta, beta_dot, phid, phidd, dphi in [(1e-6, 2e-4, 0.3, 1.5, 0.002), (-5e-7, -1e-4, -1.0, -3.0, -0.004),
                                               (2e-7, 0.0, 0.7, 0.0, 0.0)]:
        general = flybar_accel(beta, beta_dot, xi, phid, 0.0, 0.0, phidd, 0.0, dphi, 0.0, om, p1c, a1, a2,
                               p2 / l89, l89)
        paper = eq18_accel(beta, beta_dot, xi, phid, phidd, dphi, om, p1c, a1, a2, p2)
        assert abs(general - paper) < 1e-9


def test_closed_form_moments_equal_numerical_integral_of_eq21():
    """Eq. 21 integrated over azimuth (trapezoid, exact for trigonometric polynomials) and span
    (Gauss-Legendre, exact for r^3) equals the closed form of section 3.6."""
    om = P.omega_rad_s
    a_fb, c_fb, dphi, dth, p, q = 0.03, -0.02, 0.003, -0.002, 0.4, -0.7
    xi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    beta = a_fb * np.cos(xi) + c_fb * np.sin(xi)                     # eq. 26
    th = np.array([theta_cyc(x_, dphi, dth, b_, p, q, om, P.alpha3, P.alpha4, P.l1_m, P.l2_m, P.l3_m, P.l4_m,
                             P.l8_m / P.l9_m) for x_, b_ in zip(xi, beta)])
    rg, wg = np.polynomial.legendre.leggauss(4)
    br = P.b_tip_loss * P.r_m
    r = 0.5 * br * (rg + 1)
    span = 0.5 * br * np.sum(wg * r ** 3)
    k = P.n_blades * P.a_per_rad * P.c_m * P.rho_kg_m3 * om ** 2 / (4 * np.pi)   # eq. 21-22 prefactor
    m_phi_num = k * span * np.mean(-np.sin(xi + np.pi / 2) * th) * 2 * np.pi
    m_th_num = k * span * np.mean(np.cos(xi + np.pi / 2) * th) * 2 * np.pi
    m_phi, m_th = rotor_moments(dphi, dth, a_fb, c_fb, p, q, P.p3_coef, om, P.alpha3, P.alpha4, P.l1_m, P.l2_m,
                                P.l3_m, P.l4_m, P.l8_m / P.l9_m)
    assert m_phi == pytest.approx(m_phi_num, rel=1e-6)
    assert m_th == pytest.approx(m_th_num, rel=1e-6)
    assert abs(m_phi) > 0.01 and abs(m_th) > 0.01


def _no_drag():
    return P.replace(cd_a_x_m2=0.0, cd_a_y_m2=0.0, cd_a_z_m2=0.0)


@pytest.mark.parametrize("flybar", ["rotating", "averaged"])
def test_free_fall_rotor_off(flybar):
    p = _no_drag()
    o = SimOptions(flybar=flybar, ground=False)
    x0 = zero_state(0.0)                # rotor stopped
    x0[S["z"]] = -100.0
    x0[S["vx"]] = 1.0
    n = int(2.0 / o.step_s)
    X, _ = simulate(p, o, x0, np.zeros((n, 4)))
    t = n * o.step_s
    assert X[-1, S["z"]] == pytest.approx(-100.0 + 0.5 * p.g_m_s2 * t * t, abs=1e-9)
    assert X[-1, S["x"]] == pytest.approx(1.0 * t, abs=1e-12)
    assert X[-1, S["vz"]] == pytest.approx(p.g_m_s2 * t, abs=1e-9)


def test_pure_torque_rotor_off():
    p = _no_drag()
    o = SimOptions(flybar="averaged", ground=False)
    x0 = zero_state(0.0)
    x0[S["z"]] = -100.0
    n = 500
    m = np.array([0.05, 0.0, 0.0])
    X, _ = simulate(p, o, x0, np.zeros((n, 4)), moment_b=m)
    t = n * o.step_s
    assert X[-1, S["p"]] == pytest.approx(m[0] / p.i_xx_kg_m2 * t, rel=1e-12)
    assert X[-1, S["phi"]] == pytest.approx(0.5 * m[0] / p.i_xx_kg_m2 * t * t, rel=1e-9)
    # yaw torque about z, independent (the yaw gyro K_g r is electronic: switch it off for a pure torque)
    X, _ = simulate(p.replace(k_g_n_m_s_per_rad=0.0), o, x0, np.zeros((n, 4)), moment_b=[0.0, 0.0, 0.01])
    assert X[-1, S["psi"]] == pytest.approx(0.5 * 0.01 / p.i_zz_kg_m2 * t * t, rel=1e-9)


@pytest.mark.parametrize("flybar", ["rotating", "averaged", "none"])
@pytest.mark.parametrize("inflow", ["none", "uniform", "dynamic"])
def test_hover_trim_zero_accelerations(flybar, inflow):
    o = SimOptions(flybar=flybar, inflow=inflow)
    tr = hover_trim(P, o)
    xdot, out = derivative(P, o, tr.state, tr.delta)
    for name in ("vx", "vy", "vz", "p", "q", "r", "theta_o_dot", "lambda_i"):
        assert abs(xdot[S[name]]) < 1e-9, name
    assert out[O["thrust"]] == pytest.approx(tr.thrust)
    if inflow == "none":
        assert tr.delta_o_deg == pytest.approx(1.24, abs=0.01)     # docs/model.md: 1.24 deg with lambda = 0
        assert tr.delta_psi_deg == pytest.approx(4.65, abs=0.01)   # tail pitch 4.65 deg
        assert tr.tail_thrust == pytest.approx(0.347, abs=0.001)   # 0.347 N
    else:
        assert 4.7 < tr.delta_o_deg < 5.1                          # momentum inflow: about 4.9 deg


@pytest.mark.parametrize("stand,inp,inertia", [("roll", 1, "i_xx_kg_m2"), ("pitch", 2, "i_yy_kg_m2")])
def test_linearised_stand_reproduces_eq32(stand, inp, inertia):
    o = SimOptions(flybar="averaged", stand=stand)
    tr = hover_trim(P, o)
    lm = linearize(P, o, tr.state, tr.delta)
    ang, rate = lm.states[0], lm.states[1]
    qs = quasi_steady(lm, ["fb_a", "fb_c", "theta_o", "theta_o_dot"])
    num, den = eq32(P)
    inertia_v = getattr(P, inertia)
    assert qs.A[1, 1] == pytest.approx(-den / inertia_v, rel=1e-6)
    assert qs.B[1, inp] == pytest.approx(num / inertia_v, rel=1e-6)
    assert qs.A[0, 1] == pytest.approx(1.0, rel=1e-9)
    # the flybar lag kept: steady rate gain unchanged (within 2%), complex pole pair of docs/model.md
    lag = quasi_steady(lm, ["theta_o", "theta_o_dot"])
    s = [lag.index(n) for n in lag.states if n != ang]
    gain = -np.linalg.solve(lag.A[np.ix_(s, s)], lag.B[s, inp])[0]
    assert gain == pytest.approx(num / den, rel=0.02)
    poles = lag.poles()
    cplx = poles[np.abs(poles.imag) > 0.1]
    expected = {"roll": complex(-7.13, 5.68), "pitch": complex(-6.73, 2.49)}[stand]
    assert min(abs(cplx - expected)) < 0.02
    assert min(abs(cplx - expected.conjugate())) < 0.02


def test_fig6_flybar_settles_faster():
    f = fig6()
    k = lambda t: int(round(t / 0.001))  # noqa: E731
    peak_with, peak_without = np.max(f.p_with), np.max(f.p_without)
    assert abs(f.p_with[k(0.4)]) < 0.1 * peak_with          # settled within about 0.3 s after the 0.1 s pulse
    assert abs(f.p_without[k(0.4)]) > 0.4 * peak_without   # without the flybar: still half way
    assert peak_without > peak_with
    assert np.max(f.phi_without) > 2.0 * np.max(f.phi_with)   # larger response


def test_fig9_flybar_tilt_lags_and_opposes_pitch_input():
    g = fig9()
    dt = g.t[1] - g.t[0]
    x = g.d_theta - g.d_theta.mean()
    y = g.tilt - g.tilt.mean()
    lags = np.arange(0, int(0.5 / dt))
    cc = [np.dot(x[: len(x) - k], y[k:]) for k in lags]
    lag = lags[int(np.argmax(cc))] * dt
    assert 0.05 < lag < 0.5                                   # the tilt lags the input
    # its term in M_theta, -alpha3 L2 L4 C, has the opposite sign of the input's alpha3 L3 L8/L9 d_theta
    late = ((g.t > 0.45) & (g.t < 0.7)) | ((g.t > 0.95) & (g.t < 1.2))   # 0.25 s after each input change
    assert np.all(np.sign(g.tilt[late]) == np.sign(g.d_theta[late]))
    assert np.max(np.abs(g.tilt)) > 0.01


@pytest.mark.slow
def test_fig14_angle_reversal_and_fig15_linear_contrast():
    r = fig14()
    assert r.theta_at_1p5_deg == pytest.approx(46.0, abs=5.0)
    assert r.final_phi_deg == pytest.approx(45.0, abs=5.0)
    assert r.final_theta_deg == pytest.approx(0.0, abs=5.0)
    assert r.final_psi_deg == pytest.approx(90.0, abs=5.0)
    # Fig. 15's point: the linear hover model shows almost none of the coupling
    assert r.linear_final_theta_deg > 35.0
    assert abs(r.linear_final_phi_deg) < 10.0


def _doublet(n, dt, trim):
    t = np.arange(n) * dt
    d = np.tile(trim.delta, (n, 1))
    d[(t > 0.5) & (t < 1.0), 1] += 0.001
    d[(t >= 1.0) & (t < 1.5), 1] -= 0.001
    d[(t > 2.0) & (t < 2.5), 2] += 0.001
    d[(t >= 2.5) & (t < 3.0), 2] -= 0.001
    return d


@pytest.mark.slow
def test_rotating_and_averaged_flybar_agree_on_doublet():
    res = {}
    for fb in ("rotating", "averaged"):
        o = SimOptions(flybar=fb, dt=0.001)
        tr = hover_trim(P, o, z=-50.0)
        X, _ = simulate(P, o, tr.state, _doublet(5000, 0.001, tr))
        res[fb] = X[:, [S["phi"], S["theta"], S["psi"]]]
    rms = np.degrees(np.sqrt(np.mean((res["rotating"] - res["averaged"]) ** 2, axis=0)))
    assert np.all(rms < 1.0), rms
    assert np.degrees(np.max(np.abs(res["rotating"][:, 0]))) > 3.0     # the doublet really moved it


def test_per_rev_and_demodulated_beta_max_agree_within_one_revolution():
    o = SimOptions(flybar="rotating", beta_max_method="per_rev", stand="roll")
    tr = hover_trim(P, o)
    n = 2000
    t = np.arange(n) * o.step_s
    d = np.tile(tr.delta, (n, 1))
    d[:, 1] += 0.002 * np.sin(2 * np.pi * 1.0 * t)
    X, Y = simulate(P, o, tr.state, d)
    t_rev = 2 * np.pi / P.omega_rad_s
    w = int(np.ceil(2 * t_rev / o.step_s))
    rev, dem = Y[:, O["beta_max_rev"]], Y[:, O["beta_max_demod"]]
    assert np.max(dem) > 0.005
    # the demodulation sees only the 1/rev part of beta; the per-revolution maximum also sees the rest (a few
    # percent of the peak, most visible when the 1/rev amplitude passes through zero)
    tol = 0.15 * np.max(dem)
    worst = 0.0
    for k in range(w, n):
        lo, hi = dem[k - w:k + 1].min(), dem[k - w:k + 1].max()
        worst = max(worst, lo - rev[k], rev[k] - hi)
    assert worst < tol, (worst, tol)
    # and the held value is the true maximum of beta over the previous revolution
    beta, xi = X[:, S["beta"]], X[:, S["xi"]]
    wraps = np.where(np.diff(xi) < 0)[0]
    for a, c in zip(wraps[:-1], wraps[1:]):
        assert Y[c + 2, O["beta_max_rev"]] == pytest.approx(beta[a + 1:c + 1].max(), abs=2e-4)


def test_batch_equals_single_bit_for_bit_and_runs_repeat():
    o = SimOptions(flybar="rotating")
    tr = hover_trim(P, o, z=-20.0)
    rng = np.random.default_rng(7)
    M, n = 5, 400
    d = np.tile(tr.delta, (M, n, 1)) + rng.normal(0, 5e-4, (M, n, 4))
    pv = np.tile(to_vector(P), (M, 1))
    pv[:, 2] *= np.linspace(0.8, 1.2, M)     # a different I_xx per vehicle
    wind = rng.normal(0, 1.0, (M, 1, 3))
    Xb, Yb = simulate_batch(pv, o, tr.state, d, wind_ned=np.broadcast_to(wind, (M, n, 3)))
    for m in range(M):
        Xs, Ys = simulate(pv[m], o, tr.state, d[m], wind_ned=np.broadcast_to(wind[m], (n, 3)))
        assert np.array_equal(Xs, Xb[m]) and np.array_equal(Ys, Yb[m])
    X2, _ = simulate_batch(pv, o, tr.state, d, wind_ned=np.broadcast_to(wind, (M, n, 3)))
    assert np.array_equal(X2, Xb)
    # the stateful Simulator gives the same run as the array API
    sim = Simulator(P.replace(i_xx_kg_m2=pv[0, 2]), o)
    sim.reset(tr.state)
    for k in range(n):
        sim.step(d[0, k], wind_ned=wind[0, 0])
    assert np.array_equal(sim.state, Xb[0, -1])


def test_ground_rest_and_takeoff():
    o = SimOptions(flybar="averaged")
    sim = Simulator(P, o)
    z0 = sim.state[S["z"]]
    out = sim.step([0.0, 0.0, 0.0, math.radians(0.0)], n=500)     # rotor spinning, flat collective: stays put
    assert abs(out.state[S["z"]] - z0) < 2e-3
    assert out.on_ground == 4
    assert out.specific_force_b[2] == pytest.approx(-P.g_m_s2, abs=0.05)
    tr = hover_trim(P, o)
    out = sim.step([tr.delta[0] * 1.3, 0.0, 0.0, tr.delta[3]], n=500)   # more than hover collective: climbs
    assert out.state[S["z"]] < z0 - 0.3
    assert out.on_ground == 0


def test_non_finite_input_rejected():
    sim = Simulator(P, SimOptions(flybar="averaged"))
    with pytest.raises(ValueError, match="non-finite"):
        sim.step([float("nan"), 0, 0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        simulate(P, SimOptions(flybar="averaged"), sim.state, np.full((3, 4), np.inf))


def test_hover_trim_with_governor_droop_is_an_equilibrium():
    o = SimOptions(flybar="averaged", rotor="governor")
    tr = hover_trim(P, o)
    xdot, _ = derivative(P, o, tr.state, tr.delta)
    assert np.max(np.abs(xdot[[S[n] for n in ("vx", "vy", "vz", "p", "q", "r", "omega_rotor")]])) < 1e-9
    # governed speed drops by droop * K_m delta_o under the hover load
    om = tr.state[S["omega_rotor"]]
    assert om == pytest.approx(P.omega_rad_s - P.droop_rad_s_per_n_m * P.k_m_n_m_per_rad * tr.delta[0], rel=1e-9)
    assert om < P.omega_rad_s - 1.0
    sim = Simulator(P, o)
    sim.reset(tr.state)
    out = sim.step(tr.delta, n=250)                     # 1 s: stays put
    assert abs(out.state[S["z"]] - tr.state[S["z"]]) < 1e-6


def test_governor_spools_rotor_from_rest():
    o = SimOptions(flybar="averaged", rotor="governor")
    sim = Simulator(P, o)
    assert sim.state[S["omega_rotor"]] == 0.0                      # on the ground, rotor stopped
    out = sim.step([0.0, 0.0, 0.0, 0.0], n=int(3 * P.tau_spool_s / o.step_s), throttle=1.0)
    assert out.state[S["omega_rotor"]] == pytest.approx(P.omega_rad_s * (1 - math.exp(-3)), rel=1e-3)


@pytest.mark.parametrize("stand", ["roll", "pitch", "yaw", "heave"])
def test_stand_trim_is_an_equilibrium_of_the_rig(stand):
    o = SimOptions(flybar="averaged", stand=stand)
    tr = hover_trim(P, o)
    xdot, _ = derivative(P, o, tr.state, tr.delta)
    assert tr.state[S["phi"]] == 0.0 and tr.state[S["theta"]] == 0.0        # upright on the rig
    assert np.max(np.abs(xdot[[S[n] for n in ("vx", "vy", "vz", "p", "q", "r")]])) < 1e-9
    X, _ = simulate(P, o, tr.state, np.tile(tr.delta, (250, 1)))
    free = {"roll": "phi", "pitch": "theta", "yaw": "psi", "heave": "z"}[stand]
    assert abs(X[-1, S[free]] - tr.state[S[free]]) < 1e-9
    held = [n for n in ("x", "y", "z", "phi", "theta", "psi") if n != free]
    assert np.array_equal(X[-1, [S[n] for n in held]], tr.state[[S[n] for n in held]])


def test_batch_of_one_vehicle_with_broadcast_inputs():
    o = SimOptions(flybar="averaged")
    tr = hover_trim(P, o)
    Xb, _ = simulate_batch(P, o, tr.state, np.tile(tr.delta, (1, 50, 1)))
    Xs, _ = simulate(P, o, tr.state, np.tile(tr.delta, (50, 1)))
    assert np.array_equal(Xb[0], Xs)


@pytest.mark.parametrize("flybar,inflow", [("averaged", "uniform"), ("rotating", "none")])
def test_pitch_relief_trim_and_reduced_collective_gain(flybar, inflow):
    """Collective linkage compliance under load (pitch_relief_rad_per_n = k_r): eq. 19's spring settles at
    theta_o = K4/K6 delta_o - k_r T. Hover trim is an equilibrium with it, and on the heave rig a collective step
    changes the thrust by dT/dtheta / (1 + k_r dT/dtheta) per radian instead of dT/dtheta."""
    kr = 2e-3
    pr = load_params().replace(pitch_relief_rad_per_n=kr)
    o = SimOptions(flybar=flybar, inflow=inflow)
    tr = hover_trim(pr, o)
    xdot, out = derivative(to_vector(pr), o, tr.state, tr.delta)
    assert abs(xdot[S["theta_o_dot"]]) < 1e-9
    assert np.max(np.abs(xdot[[S[n] for n in ("vx", "vy", "vz", "p", "q", "r")]])) < 1e-9
    k_static = pr.k4_per_s2 / pr.k6_per_s2
    assert tr.state[S["theta_o"]] == pytest.approx(k_static * tr.delta[0] - kr * out[O["thrust"]], abs=1e-12)
    # on the roll rig (height held, so the inflow sees no climb) a small collective step changes the steady
    # thrust by K4/K6 T' / (1 + k_r T'), T' = dT/dtheta_o, instead of K4/K6 T'
    orr = SimOptions(flybar="averaged", inflow=inflow, stand="roll")
    d = 1e-3
    gains = []
    for k in (0.0, kr):
        pk = load_params().replace(pitch_relief_rad_per_n=k)
        th = hover_trim(pk, orr)
        X, Y = simulate(pk, orr, th.state, np.tile(th.delta + [d, 0, 0, 0], (100, 1)))   # 0.4 s: eq. 19 settles
        gains.append((Y[-1, O["thrust"]] - th.thrust) / d)
    t_prime = gains[0] / k_static
    assert gains[1] == pytest.approx(k_static * t_prime / (1.0 + kr * t_prime), rel=0.01)
    assert gains[1] < 0.8 * gains[0]
