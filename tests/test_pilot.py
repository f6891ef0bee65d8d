"""The built-in pilot: gains from eq. 32, closed loop on the linearised model, and flights on the full model."""
from __future__ import annotations

import numpy as np
import pytest

from heli_sitl.linear import linearize
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.pilot import Pilot, design_gains, eq32_roll_pitch, thrust_slope
from heli_sitl.sim import Simulator, ground_state, hover_trim
from heli_sitl.state import S

P = load_params()
AVG = SimOptions(flybar="averaged")
TRIM = hover_trim(P, AVG)


def fly(sim, pilot, x0, seconds, schedule=(), pilot_every=1):
    """Close the loop: pilot.command then sim.step each step; schedule = [(t, kwargs for set_target)]."""
    sim.reset(x0)
    n = int(round(seconds / sim.dt))
    xs = np.empty((n + 1, len(x0)))
    xs[0] = sim.state
    todo = sorted(schedule, key=lambda s: s[0])
    d = None
    for k in range(n):
        t = k * sim.dt
        while todo and todo[0][0] <= t + 1e-9:
            pilot.set_target(**todo.pop(0)[1])
        if k % pilot_every == 0:
            d = pilot.command(t, xs[k])
        xs[k + 1] = sim.step(d).state
    return xs


def test_eq32_figures_match_model_notes():
    e = eq32_roll_pitch(P, "averaged")
    assert e["roll_k"] == pytest.approx(1241, abs=1) and e["roll_a"] == pytest.approx(6.84, abs=0.01)
    assert e["pitch_k"] == pytest.approx(770, abs=1) and e["pitch_a"] == pytest.approx(4.24, abs=0.01)
    # Fig. 6: without the flybar the roll damping pole is 2.12 1/s (one third)
    assert eq32_roll_pitch(P, "none")["roll_a"] == pytest.approx(2.12, abs=0.01)
    # eq. 20: hover thrust = weight at delta_o = 1.24 deg (docs/model.md), so the slope is m g / 0.0216 rad
    assert thrust_slope(P) * np.radians(1.24) == pytest.approx(P.m_kg * P.g_m_s2, rel=0.01)


def test_attitude_gains_place_poles_on_eq32_plant():
    g = design_gains(P, AVG, att_wn=6.0, att_zeta=0.8)
    e = eq32_roll_pitch(P, "averaged")
    for ax in ("roll", "pitch"):
        k, a = e[f"{ax}_k"], e[f"{ax}_a"]
        poles = np.roots([1.0, a + k * getattr(g, f"{ax}_kd"), k * getattr(g, f"{ax}_kp")])
        assert np.abs(poles) == pytest.approx([6.0, 6.0], rel=1e-9)
        assert -poles.real / np.abs(poles) == pytest.approx([0.8, 0.8], rel=1e-9)
    # a 0.2 s delay lowers the attitude bandwidth to 0.6/0.2 = 3 rad/s
    gd = design_gains(P, AVG, delay_s=0.2)
    assert gd.roll_kp * e["roll_k"] == pytest.approx(9.0, rel=1e-9)


def test_linearised_closed_loop_is_stable():
    """The pilot's feedback (its Jacobian at trim) closed around the model's linearisation: every pole in the
    open left half plane, the slowest no slower than the position loop."""
    lm = linearize(P, AVG, TRIM.state, TRIM.delta)
    pilot = Pilot(P, AVG, trim=TRIM)
    pilot.set_target(pos_ned=TRIM.state[[S["x"], S["y"], S["z"]]], psi=0.0)
    K = np.zeros((4, len(lm.states)))
    for j, name in enumerate(lm.states):
        h = 1e-6
        xp, xm = TRIM.state.copy(), TRIM.state.copy()
        xp[S[name]] += h
        xm[S[name]] -= h
        pilot.reset()
        pilot.set_target(pos_ned=TRIM.state[[S["x"], S["y"], S["z"]]], psi=0.0)
        up = pilot.command(0.0, xp)
        pilot.reset()
        pilot.set_target(pos_ned=TRIM.state[[S["x"], S["y"], S["z"]]], psi=0.0)
        um = pilot.command(0.0, xm)
        K[:, j] = (up - um) / (2 * h)
    open_poles = np.linalg.eigvals(lm.A)
    assert np.max(open_poles.real) > -1e-6          # the bare helicopter is not asymptotically stable
    closed = np.linalg.eigvals(lm.A + lm.B @ K)
    assert np.max(closed.real) < -0.2


def test_hover_hold_from_trim_full_model():
    sim = Simulator(P, AVG)
    pilot = Pilot(P, AVG, trim=TRIM)
    pilot.set_target(pos_ned=(0.0, 0.0, -2.0), psi=0.0)
    # then a 0.3 N m roll moment for 0.5 s is rejected
    xs = fly(sim, pilot, TRIM.state, 4.0)
    assert np.max(np.abs(xs[:, S["x"]])) < 1e-6 and np.max(np.abs(xs[:, S["z"]] + 2.0)) < 1e-6
    sim.reset(TRIM.state)
    pilot.reset()
    pilot.set_target(pos_ned=(0.0, 0.0, -2.0), psi=0.0)
    for k in range(int(6.0 / sim.dt)):
        d = pilot.command(k * sim.dt, sim.state)
        m = np.array([0.3, 0.0, 0.0]) if k * sim.dt < 0.5 else None
        sim.step(d, moment_b=m)
    x = sim.state
    assert abs(x[S["phi"]] - TRIM.state[S["phi"]]) < 0.01
    assert np.hypot(x[S["x"]], x[S["y"]]) < 0.1 and abs(x[S["z"]] + 2.0) < 0.05


def test_takeoff_hover_land_from_ground():
    sim = Simulator(P, AVG)
    pilot = Pilot(P, AVG, trim=TRIM)
    x0 = ground_state(P, AVG)
    xs = fly(sim, pilot, x0, 14.0, [(0.0, dict(pos_ned=(0.0, 0.0, -1.5), psi=0.0)), (7.0, dict(alt_m=0.0))])
    t = np.arange(len(xs)) * sim.dt
    hover = (t > 5.0) & (t < 7.0)
    assert np.max(np.abs(xs[hover, S["z"]] + 1.5)) < 0.06          # hovering at 1.5 m
    assert np.max(np.abs(xs[:, S["phi"]])) < 0.1 and np.max(np.abs(xs[:, S["theta"]])) < 0.1
    assert np.max(np.hypot(xs[:, S["x"]], xs[:, S["y"]])) < 0.1
    end = xs[-1]
    assert end[S["z"]] == pytest.approx(x0[S["z"]], abs=0.01)       # back on the skids
    assert abs(end[S["vz"]]) < 0.01 and pilot.landed
    assert np.max(xs[:, S["vz"]]) < 0.6                               # touchdown speed under 0.6 m/s


def test_waypoints_rotating_flybar_with_pilot_at_250hz():
    opt = SimOptions(flybar="rotating")
    trim = hover_trim(P, opt)
    sim = Simulator(P, opt)
    pilot = Pilot(P, opt, trim=trim)
    pilot.waypoints([(0.0, 0.0, -2.0), {"pos_ned": (1.0, 0.0, -2.0), "hold_s": 0.5},
                     {"pos_ned": (1.0, 1.0, -2.5), "psi": 0.5}])
    xs = fly(sim, pilot, trim.state, 9.0, pilot_every=4)
    assert pilot.done and pilot.waypoint_index == 2 and pilot.mode == "waypoint"
    end = xs[-1]
    assert np.linalg.norm(end[[S["x"], S["y"], S["z"]]] - [1.0, 1.0, -2.5]) < 0.3
    assert abs(end[S["psi"]] - 0.5) < 0.05


def test_delay_line_shifts_commands_exactly():
    rng = np.random.default_rng(3)
    states = np.tile(TRIM.state, (200, 1))
    states[:, S["phi"]] += rng.normal(0, 0.02, 200)
    states[:, S["z"]] += rng.normal(0, 0.1, 200)
    dt, delay = 0.004, 0.02    # 5 steps
    a = Pilot(P, AVG, trim=TRIM, gains=design_gains(P, AVG))
    b = Pilot(P, AVG, trim=TRIM, gains=design_gains(P, AVG), delay_s=delay)
    for pl in (a, b):
        pl.set_target(alt_m=2.0)
    ua = np.array([a.command(k * dt, states[k]) for k in range(200)])
    ub = np.array([b.command(k * dt, states[k]) for k in range(200)])
    assert np.array_equal(ub[5:], ua[:-5])
    assert np.array_equal(ub[:5], np.tile(ua[0], (5, 1)))


def test_a_delay_between_samples_acts_after_the_next_whole_sample():
    """0.15 s at 50 Hz is 7.5 pilot samples: the pilot acts on the newest command at least 0.15 s old, the one
    8 samples back (a servo delay would interpolate); asked off its rate, a delayed pilot says so."""
    rng = np.random.default_rng(4)
    states = np.tile(TRIM.state, (120, 1))
    states[:, S["theta"]] += rng.normal(0, 0.02, 120)
    dt = 0.02
    a = Pilot(P, AVG, trim=TRIM, gains=design_gains(P, AVG))
    b = Pilot(P, AVG, trim=TRIM, gains=design_gains(P, AVG), delay_s=0.15)
    ua = np.array([a.command(k * dt, states[k]) for k in range(120)])
    ub = np.array([b.command(k * dt, states[k]) for k in range(120)])
    assert not np.array_equal(ua[1:], ua[:-1])
    assert np.array_equal(ub[8:], ua[:-8]) and np.array_equal(ub[:8], np.tile(ua[0], (8, 1)))
    b.command(120 * dt, states[0])
    with pytest.raises(ValueError, match="fixed rate"):
        b.command(120 * dt + 0.5 * dt, states[0])
    b.reset()                           # a new flight: a new rate
    b.command(0.0, states[0])
    b.command(0.004, states[1])


def test_stick_noise_seeded_and_scaled():
    def run(seed, n=4000):
        pl = Pilot(P, AVG, trim=TRIM, stick_noise=0.1, rng=np.random.default_rng(seed))
        ref = Pilot(P, AVG, trim=TRIM)
        return np.array([pl.command(k * 0.004, TRIM.state) - ref.command(k * 0.004, TRIM.state)
                         for k in range(n)]), pl.gains
    n1, g = run(7)
    n2, _ = run(7)
    n3, _ = run(8)
    assert np.array_equal(n1, n2) and not np.array_equal(n1, n3)
    std = n1[500:].std(axis=0) / (0.1 * g.half_travel)
    assert std == pytest.approx(np.ones(4), abs=0.25)            # coloured noise: 16 s of 0.15 s correlation
    lag1 = np.corrcoef(n1[500:-1, 1], n1[501:, 1])[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.004 / g.noise_tau_s), abs=0.02)


def test_bad_arguments():
    with pytest.raises(ValueError, match="needs rng"):
        Pilot(P, AVG, trim=TRIM, stick_noise=0.1)
    with pytest.raises(ValueError, match="delay_s must be >= 0"):
        Pilot(P, AVG, trim=TRIM, delay_s=-1)
    pl = Pilot(P, AVG, trim=TRIM)
    with pytest.raises(ValueError, match="waypoint 1: unknown key"):
        pl.waypoints([(0, 0, -1), {"pos": (1, 2, 3)}])
    pl.command(1.0, TRIM.state)
    with pytest.raises(ValueError, match="time went backwards"):
        pl.command(0.5, TRIM.state)


def test_thrust_slope_from_model_matches_momentum_theory():
    """Eq. 20 with lambda held: the model's slope equals the closed form; with momentum inflow
    (lambda_i = sqrt(T / (2 rho A)) / (Omega R)) it drops to slope / (1 + k B^2/2 dlambda/dT), dlambda/dT = lambda/2T."""
    from heli_sitl.pilot import model_thrust_slope
    assert model_thrust_slope(P, AVG, TRIM) == pytest.approx(thrust_slope(P), rel=1e-6)
    opt = SimOptions(flybar="averaged", inflow="uniform")
    trim = hover_trim(P, opt)
    k = P.thrust_coef * P.omega_rad_s ** 2
    thrust = P.m_kg * P.g_m_s2
    lam = np.sqrt(thrust / (2 * P.rho_kg_m3 * P.disc_area_m2)) / (P.omega_rad_s * P.r_m)
    expect = thrust_slope(P) / (1 + k * P.b_tip_loss ** 2 / 2 * lam / (2 * thrust))
    assert model_thrust_slope(P, opt, trim) == pytest.approx(expect, rel=0.01)
    # and the pilot flown with it climbs and holds under momentum inflow
    sim = Simulator(P, opt)
    pilot = Pilot(P, opt, trim=trim)
    xs = fly(sim, pilot, ground_state(P, opt), 8.0, [(0.0, dict(pos_ned=(0.0, 0.0, -1.0), psi=0.0))])
    assert -xs[-1, S["z"]] == pytest.approx(1.0, abs=0.05)


def test_on_a_rig_without_ground_the_pilot_holds_a_low_height_instead_of_landing():
    """Pilot(ground=False) (a stand: nothing below): a target 0.1 m above z = 0, under the skids' resting
    height, is held; the default pilot reads it as a landing and cuts the collective."""
    from heli_sitl.runner import fly as run

    class Source:
        def __init__(self, pilot):
            self.pilot = pilot

        def command(self, k, t_s, x):
            return self.pilot.command(t_s, x)

    opt = SimOptions(flybar="averaged", stand="heave")
    trim = hover_trim(P, opt, z=-0.6)
    ends = {}
    for ground in (True, False):
        pilot = Pilot(P, opt, trim=trim, ground=ground)
        pilot.set_target(alt_m=0.1)
        sim = Simulator(P, opt)
        sim.reset(trim.state)
        f = run(sim, Source(pilot), 8 * 50, 5)                 # 8 s at 50 Hz
        ends[ground] = (-sim.state[S["z"]], f.delta[-1, 0])
    print(f"height after 8 s: ground=False {ends[False][0]:.3f} m, ground=True {ends[True][0]:.3f} m "
          f"(collective {ends[True][1]:.3f} rad)")
    assert abs(ends[False][0] - 0.1) < 0.02
    assert ends[True][1] == pytest.approx(pilot.gains.collective_min_rad) and ends[True][0] < 0.0
