"""RC map, mixers and sensors against the real simulator: the sticks and the autopilot outputs move the model
the way docs/api.md says, and the sensors read the simulator's own state and specific force."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot_bridge.swashplate import ArduPilotSwash, load_px4_mixer
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.rc import load_rc_map
from heli_sitl.sensors import SensorSuite
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import S

DEG = math.pi / 180
P = load_params()
OPT = SimOptions(flybar="averaged")
TRIM = hover_trim(P, OPT)
N_STEPS = 75          # 0.3 s at the averaged model's 4 ms step


def response(delta, throttle: float = 1.0) -> np.ndarray:
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    return sim.step(np.asarray(delta, dtype=float), n=N_STEPS, throttle=throttle).state


def test_rc_sticks_move_the_model_as_the_sign_convention_says():
    m = load_rc_map("mode2")
    neutral = m.pwm_to_delta([1500, 1500, 1500, 1500]).delta
    # the map's centre sticks sit near the hover trim (1.24 deg collective, 4.65 deg tail with lambda = 0)
    assert abs(neutral[0] - TRIM.delta[0]) < 0.05 * DEG and abs(neutral[3] - TRIM.delta[3]) < 0.5 * DEG
    # use the trim as the neutral so each stick's effect is measured alone
    base = response(TRIM.delta)

    def moved(pwm):
        return response(TRIM.delta + (m.pwm_to_delta(pwm).delta - neutral))

    assert moved([1600, 1500, 1500, 1500])[S["phi"]] - base[S["phi"]] > 0.01         # right roll: phi grows
    assert moved([1500, 1600, 1500, 1500])[S["theta"]] - base[S["theta"]] < -0.01    # forward: nose down
    assert moved([1500, 1500, 1500, 1600])[S["psi"]] - base[S["psi"]] > 0.01         # right yaw: psi grows
    assert moved([1500, 1500, 1600, 1500])[S["z"]] - base[S["z"]] < -0.01            # throttle up: climbs


def test_px4_and_ardupilot_outputs_move_the_model_the_same_way():
    px4 = load_px4_mixer(CA_AIRFRAME=11)
    hover_c = px4.delta_to_actuators(TRIM.delta, 1.0)
    base = response(px4.actuators_to_delta(hover_c)[0])
    np.testing.assert_allclose(px4.actuators_to_delta(hover_c)[0], TRIM.delta, atol=1e-12)
    coll = px4.demix(hover_c).collective
    # PX4 roll setpoint +0.1 on top of the hover outputs: servo_i += -0.1 sin(ang_i)
    c = hover_c.copy()
    c[px4.ch_swash] += -0.1 * np.sin(px4.angles_rad)
    assert response(px4.actuators_to_delta(c)[0])[S["phi"]] - base[S["phi"]] > 0.01
    c = hover_c.copy()
    c[px4.ch_swash] += 0.1 * np.cos(px4.angles_rad)                              # pitch setpoint +0.1: nose up
    assert response(px4.actuators_to_delta(c)[0])[S["theta"]] - base[S["theta"]] > 0.01
    assert coll == pytest.approx(TRIM.delta[0] / (20 * DEG), abs=1e-12)
    for kind in ("H3_120", "H3_140", "H1"):
        ap = ArduPilotSwash(kind)
        pwm = ap.delta_to_pwm(TRIM.delta, 1.0)
        d, thr = ap.pwm_to_delta(pwm)
        assert thr == 1.0
        right = ap.delta_to_pwm(TRIM.delta + [0, 0.001, 0, 0], 1.0)
        assert response(ap.pwm_to_delta(right)[0])[S["phi"]] - base[S["phi"]] > 0.01


def test_disarmed_px4_leaves_the_rotor_stopped_and_motor1_spools_it_up():
    px4 = load_px4_mixer()
    gov = SimOptions(flybar="averaged", rotor="governor")
    sim = Simulator(P, gov)
    sim.reset()                                     # on the skids, rotor stopped
    z0 = sim.state[S["z"]]
    d, thr = px4.actuators_to_delta(np.zeros(16))    # disarmed: all outputs 0
    st = sim.step(d, n=250, throttle=thr).state      # 1 s
    assert thr == 0.0 and st[S["omega_rotor"]] == pytest.approx(0.0, abs=1e-9)
    assert st[S["z"]] == pytest.approx(z0, abs=1e-6)
    armed = px4.mix(0.0, 0.0, 0.5, 0.0)              # armed, thrust 0: Motor1 = throttle curve = 1.0
    d, thr = px4.actuators_to_delta(armed)
    assert thr == 1.0
    st = sim.step(d, n=int(3 * P.tau_spool_s / sim.options.step_s), throttle=thr).state   # 3 spool-up time constants
    assert st[S["omega_rotor"]] == pytest.approx(P.omega_rad_s, rel=0.08)


def test_sensors_read_the_simulator_at_rest_on_the_ground():
    sim = Simulator(P, SimOptions(flybar="averaged", rotor="governor"))
    sim.reset()
    out = sim.step(np.zeros(4), n=50, throttle=0.0)
    s = SensorSuite("ideal", rng=np.random.default_rng(0), home=(47.4, 8.5, 400.0))
    imu = s.imu(out.t, out.state, out)
    np.testing.assert_allclose(imu.accel_frd, [0.0, 0.0, -P.g_m_s2], atol=1e-6)
    np.testing.assert_allclose(imu.gyro_frd, 0.0, atol=1e-9)
    assert imu.pressure_alt_m == pytest.approx(400.0 - out.state[S["z"]], abs=1e-9)
    noisy = SensorSuite("jmavsim", rng=np.random.default_rng(1))
    acc = np.array([noisy.imu(out.t, out.state, out).accel_frd for _ in range(400)])
    assert abs(acc[:, 2].mean() + P.g_m_s2) < 4 * 0.05 / math.sqrt(400)
