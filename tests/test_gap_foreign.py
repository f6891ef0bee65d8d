"""heli_sitl.gap on logs it was not built with: flown here by heli_sitl.sim directly (rotating flybar at 4 ms,
not the benchmark generator's averaged one), closed by this file's own attitude / position / height / yaw PD
loops on noisy measurements, excited by multisines, with the effect in its own form: a transport delay as a
buffer of whole log samples, a first-order servo integrated exactly at every 4 ms step. Free flight, 50 Hz,
the benchmark's noise (0.3 deg, 0.6 deg/s, 1 cm, 2 cm/s)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from heli_sitl.gap.data import GapData
from heli_sitl.gap.diagnose import diagnose
from heli_sitl.logs.flightlog import read_flight_log, write_flight_log
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import S

P = load_params()
SIGMA = {"x": 0.01, "y": 0.01, "z": 0.01, "phi": math.radians(0.3), "theta": math.radians(0.3),
         "psi": math.radians(0.3), "p": math.radians(0.6), "q": math.radians(0.6), "r": math.radians(0.6),
         "vx": 0.02, "vy": 0.02, "vz": 0.02}
COLS = {"x": "x_m", "y": "y_m", "z": "z_m", "phi": "phi_rad", "theta": "theta_rad", "psi": "psi_rad",
        "p": "p_rad_s", "q": "q_rad_s", "r": "r_rad_s", "vx": "vx_m_s", "vy": "vy_m_s", "vz": "vz_m_s"}


def _multisine(t, rng, f_lo, f_hi, n, amp):
    f = np.exp(rng.uniform(np.log(f_lo), np.log(f_hi), n))
    ph = rng.uniform(0.0, 2.0 * np.pi, n)
    return amp * np.sum(np.sin(2 * np.pi * f[:, None] * t[None, :] + ph[:, None]), axis=0) / np.sqrt(n / 2)


def fly(path, seed, delay_rows=0, lag_s=None, bias_phi_deg=0.0, duration_s=60.0, rate_hz=50.0, dt=0.004):
    rng = np.random.default_rng(seed)
    opt = SimOptions(flybar="rotating", dt=dt)
    trim = hover_trim(P, opt, z=-2.5)
    sim = Simulator(P, opt)
    sim.reset(trim.state)
    n_sub = int(round(1.0 / (rate_hz * sim.dt)))
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    phi_ref = trim.state[S["phi"]] + _multisine(t, rng, 0.05, 1.5, 6, math.radians(3.0))
    th_ref = trim.state[S["theta"]] + _multisine(t, rng, 0.05, 1.5, 6, math.radians(3.0))
    ex_cyc = np.column_stack([_multisine(t, rng, 0.3, 4.0, 8, 2.5e-4) for _ in range(2)])
    hold = int(4 * rate_hz)
    z_ref = -2.5 + np.repeat(rng.uniform(-0.6, 0.6, n // hold + 2), hold)[:n]
    ex_o, ex_psi = _multisine(t, rng, 0.2, 3.0, 6, 0.004), _multisine(t, rng, 0.2, 3.0, 6, 0.01)
    pipe = [trim.delta.copy() for _ in range(delay_rows)]
    servo = trim.delta.copy()
    a = 1.0 - math.exp(-sim.dt / lag_s) if lag_s else None
    x = trim.state
    logged = np.empty((n, 4))
    meas = {c: np.empty(n) for c in COLS}
    for k in range(n):
        m = {c: x[S[c]] + SIGMA[c] * rng.standard_normal() for c in COLS}
        m["phi"] += math.radians(bias_phi_deg)          # a sensor bias: logged, and seen by the loops
        for c in COLS:
            meas[c][k] = m[c]
        cp, sp = math.cos(m["psi"]), math.sin(m["psi"])
        ex, ey = cp * m["x"] + sp * m["y"], -sp * m["x"] + cp * m["y"]
        evx, evy = cp * m["vx"] + sp * m["vy"], -sp * m["vx"] + cp * m["vy"]
        u = trim.delta.copy()
        u[1] += (-36.0 * (m["phi"] - phi_ref[k] + 0.03 * ey + 0.08 * evy) - 8.0 * m["p"]) / 1241.0 + ex_cyc[k, 0]
        u[2] += (-36.0 * (m["theta"] - th_ref[k] - 0.03 * ex - 0.08 * evx) - 8.0 * m["q"]) / 770.0 + ex_cyc[k, 1]
        d_o = (4.0 * (m["z"] - z_ref[k]) + 4.0 * m["vz"]) / 500.0 + ex_o[k]
        u[0] += d_o
        u[3] += (-16.0 * m["psi"] - 6.0 * m["r"]) / 84.0 + 3.75 * d_o + ex_psi[k]
        logged[k] = u
        if delay_rows:
            pipe.append(u.copy())
            u = pipe.pop(0)
        if a is None:
            x = sim.step(u, n=n_sub).state
        else:
            for _ in range(n_sub):                  # the servo integrated exactly at the model's own step
                servo = servo + a * (u - servo)
                x = sim.step(servo, n=1).state
        assert abs(x[S["phi"]]) < 1.0 and abs(x[S["theta"]]) < 1.0 and x[S["z"]] < -0.1
    inputs = dict(zip(("delta_o_rad", "delta_phi_m", "delta_theta_m", "delta_psi_rad"), logged.T))
    return write_flight_log(path, t, inputs, {COLS[c]: v for c, v in meas.items()}, meta={"stand": "free"})


def _fit(dg, candidates):
    for f in dg.accepted:
        if f.candidate in candidates:
            return f
    return None


@pytest.mark.slow
def test_buffer_delay_in_closed_loop_free_flight(tmp_path):
    """A 60 ms transport delay (3 log samples) is named, as the delay / latency pair the data cannot split (a
    servo-bandwidth form may join it when it fits within the tie rule), and its value comes back within 3 ms."""
    dg = diagnose(GapData.from_log(read_flight_log(fly(tmp_path / "d.csv", seed=1, delay_rows=3))), P)
    assert dg.verdict == "effect"
    assert {"servo_delay", "sensor_latency"} <= set(dg.groups[0]) <= {"servo_delay", "sensor_latency",
                                                                       "servo_bandwidth"}
    f = _fit(dg, ("servo_delay", "sensor_latency"))
    assert f is not None and abs(float(f.theta[0]) - 0.060) < 0.003
    assert dg.shrink_pct > 60.0


@pytest.mark.slow
def test_first_order_servo_in_closed_loop_free_flight(tmp_path):
    """A 40 ms first-order servo is named as servo bandwidth, and a first-order fit recovers tau within 10 %
    (before the servo output was averaged over each replay step, it came out 17 % short)."""
    dg = diagnose(GapData.from_log(read_flight_log(fly(tmp_path / "l.csv", seed=2, lag_s=0.04))), P)
    assert dg.verdict == "effect" and dg.groups[0][0] == "servo_bandwidth"
    f = _fit(dg, ("servo_lag1", "servo_slew"))
    assert f is not None and abs(float(f.theta[0]) - 0.040) < 0.004


@pytest.mark.slow
def test_sensor_bias_beats_a_wind_with_fewer_parameters(tmp_path):
    """A +3 deg phi sensor bias, seen by the loops too: a steady wind (3 parameters) explains most of it (its
    score within a few per cent of the bias's; with the long initial-state window it won on the score's
    parameter penalty, the bias leaving a held-out cost 4x lower), but the bias (6 parameters) leaves a held-out
    cost well below the wind's (0.59x at the short window this free flight takes): the bias is named first, its
    value back within 0.3 deg."""
    dg = diagnose(GapData.from_log(read_flight_log(fly(tmp_path / "b.csv", seed=6, bias_phi_deg=3.0))), P)
    by_score = sorted([f for f in dg.rounds[0] if not f.screened], key=lambda f: -f.score)
    fits = {f.effect: f for f in by_score}
    assert fits["wind"].score > 0.8                       # the case the rule is for: the wind explains most of it
    assert fits["sensor_bias"].test_cost < 0.75 * fits["wind"].test_cost
    assert dg.groups[0][0] == "sensor_bias"
    f = _fit(dg, ("sensor_bias",))
    assert abs(math.degrees(float(f.theta[list(f.param_names).index("bias_phi")])) - 3.0) < 0.3
