"""Swashplate mixing (heli_sitl/swashplate.py, re-exported by autopilot_bridge/swashplate.py): PX4 and ArduPilot
forward mixing and their exact inverses."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from heli_sitl.swashplate import (DEFAULT_PX4_PATH, ArduPilotSwash, MixerConfigError, MotorMap, Px4HeliMixer,
                                  interpolate_n, invert_curve, load_px4_mixer, px4_mixer_from_mapping)

DEG = math.pi / 180
TOL = 1e-9


def px4_data() -> dict:
    return tomllib.loads(DEFAULT_PX4_PATH.read_text())


# ---------------------------------------------------------------------------------------------------------
# PX4
# ---------------------------------------------------------------------------------------------------------
def test_px4_interpolate_n_is_piecewise_linear_and_constant_outside():
    ys = [-0.05, 0.0725, 0.2, 0.325, 0.45]
    assert interpolate_n(0.0, ys) == -0.05 and interpolate_n(1.0, ys) == 0.45
    assert interpolate_n(0.5, ys) == pytest.approx(0.2)
    assert interpolate_n(0.125, ys) == pytest.approx((-0.05 + 0.0725) / 2)
    assert interpolate_n(-3.0, ys) == -0.05 and interpolate_n(7.0, ys) == 0.45
    for x in np.linspace(0, 1, 17):
        assert invert_curve(interpolate_n(x, ys), ys) == pytest.approx(x, abs=1e-12)


def test_px4_mix_matches_updatesetpoint_by_hand():
    m = load_px4_mixer(CA_HELI_YAW_TH_S=0.0)
    assert (m.airframe, m.n_servos) == (10, 3)
    roll, pitch, yaw, thrust = 0.1, -0.2, 0.3, 0.5
    c = m.mix(roll, pitch, yaw, thrust)
    coll = 0.2                                               # CA_HELI_PITCH_C2 at thrust 0.5
    assert c[0] == 1.0                                       # Motor1: flat throttle curve 1.0
    assert c[1] == pytest.approx(0.3)                        # tail: yaw (no feed-forward by default)
    expect = [coll + pitch * math.cos(a * DEG) - roll * math.sin(a * DEG) for a in (0.0, 140.0, 220.0)]
    np.testing.assert_allclose(c[2:5], expect, atol=1e-15)
    assert c[2] == pytest.approx(0.0)                        # front servo: 0.2 - 0.2
    np.testing.assert_array_equal(c[5:], 0.0)
    # spool-up scales Motor1 only; PX4 clips servos at +-1
    c = m.mix(0.0, 0.0, 0.0, 0.5, spoolup=0.25)
    assert c[0] == 0.25 and c[2] == pytest.approx(0.2)
    assert m.mix(0.0, 5.0, 0.0, 0.5)[2] == 1.0


def test_px4_feed_forward_and_ccw_rotor():
    data = px4_data()
    data["px4"].update(CA_HELI_YAW_CP_S=0.3, CA_HELI_YAW_CP_O=0.1, CA_HELI_YAW_TH_S=0.2, CA_HELI_YAW_CCW=1,
                       CA_HELI_THR_C2=0.8)
    m = px4_mixer_from_mapping(data, "test")
    c = m.mix(0.0, 0.0, -0.25, 0.5)
    # tail = yaw * (-1) + |0.2 - 0.1| * 0.3 + 0.8 * 0.2
    assert c[1] == pytest.approx(0.25 + 0.03 + 0.16)
    sp = m.demix(c)
    assert sp.yaw == pytest.approx(-0.25, abs=TOL) and sp.throttle == pytest.approx(0.8)
    assert m.mix(0.0, 0.0, 0.25, 0.5)[1] == 0.0            # a tail ESC cannot go below 0: PX4 clips


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1))
def test_px4_demix_inverts_mix(roll, pitch, yaw, thrust):
    data = px4_data()
    data["px4"].update(CA_HELI_YAW_CP_S=0.2, CA_HELI_YAW_CP_O=0.05, CA_HELI_YAW_TH_S=0.1, CA_HELI_THR_C0=0.6,
                       CA_SV_CS1_TRIM=0.03)
    m = px4_mixer_from_mapping(data, "test")
    c = m.mix(roll, pitch, yaw, thrust, clip=False)
    assume(np.all(np.abs(c[2:5]) <= 1.0) and 0.0 <= c[1] <= 1.0)   # within the servo range: PX4 does not clip
    np.testing.assert_allclose(m.mix(roll, pitch, yaw, thrust), c, atol=0)
    sp = m.demix(c)
    assert (sp.roll, sp.pitch, sp.yaw, sp.thrust) == pytest.approx((roll, pitch, yaw, thrust), abs=TOL)


@pytest.mark.parametrize("airframe", [10, 11])
@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.floats(-2, 10), st.floats(-0.008, 0.008), st.floats(-0.008, 0.008), st.floats(0, 15),
       st.floats(0.05, 1.0))
def test_px4_actuators_to_delta_inverts_delta_to_actuators(airframe, d_o_deg, d_phi, d_theta, d_psi_deg, thr):
    m = load_px4_mixer(CA_AIRFRAME=airframe)
    delta = np.array([d_o_deg * DEG, d_phi, d_theta, d_psi_deg * DEG])
    c = m.delta_to_actuators(delta, thr)
    tail_lo = -1.0 if airframe == 11 else 0.0
    assume(np.all(np.abs(c[2:5]) <= 1.0) and tail_lo <= c[1] <= 1.0)
    d2, thr2 = m.actuators_to_delta(c)
    np.testing.assert_allclose(d2, delta, rtol=0, atol=TOL)
    assert thr2 == pytest.approx(thr, abs=TOL)
    # and the other way: any in-range outputs of the 3-servo plate are consistent, so the round trip is exact
    np.testing.assert_allclose(m.delta_to_actuators(d2, thr2), c, atol=TOL)


def test_px4_signs_follow_the_model_convention():
    m = load_px4_mixer(CA_HELI_YAW_TH_S=0.0)     # the geometry alone (the shipped airframe feeds throttle forward)
    base, _ = m.actuators_to_delta(m.mix(0, 0, 0.5, 0.5))
    d, _ = m.actuators_to_delta(m.mix(0.2, 0, 0.5, 0.5))
    assert d[1] == pytest.approx(0.2 * 0.008)                # PX4 roll right -> delta_phi > 0
    d, _ = m.actuators_to_delta(m.mix(0, 0.2, 0.5, 0.5))
    assert d[2] == pytest.approx(0.2 * 0.008)                # PX4 pitch up -> delta_theta > 0
    d, _ = m.actuators_to_delta(m.mix(0, 0, 0.7, 0.5))
    assert d[3] > base[3]                                    # more yaw right -> more tail pitch
    d, _ = m.actuators_to_delta(m.mix(0, 0, 0.5, 0.75))
    assert d[0] == pytest.approx(0.325 * 20 * DEG)           # thrust up -> collective up (curve C3)
    # tail ESC at Motor2 = 0.5: 15 deg * 0.5^2
    assert base[3] == pytest.approx(15 * 0.25 * DEG)


def test_px4_disarmed_all_zero_stops_the_rotor():
    m = load_px4_mixer()
    d, thr = m.actuators_to_delta(np.zeros(16))
    assert thr == 0.0
    np.testing.assert_allclose(d, [0.0, 0.0, 0.0, 0.0], atol=1e-15)


def test_px4_bad_controls_never_raise_and_are_counted():
    m = load_px4_mixer()
    c = m.mix(0.1, 0.1, 0.5, 0.5)
    c[2] = np.nan
    d, thr = m.actuators_to_delta(c)
    assert np.all(np.isfinite(d)) and m.rejected == 1
    m.actuators_to_delta([0.5, 0.2])                          # short: 1 for the length
    assert m.rejected == 2
    m.actuators_to_delta("garbage")
    assert m.rejected == 3


def test_px4_four_servo_plate_least_squares():
    data = px4_data()
    data["px4"].update(CA_SP0_COUNT=4, CA_SP0_ANG0=0.0, CA_SP0_ANG1=90.0, CA_SP0_ANG2=180.0, CA_SP0_ANG3=270.0)
    data["outputs"]["swash"] = [3, 4, 5, 6]
    m = px4_mixer_from_mapping(data, "test")
    delta = np.array([3 * DEG, 0.002, -0.003, 6 * DEG])
    c = m.delta_to_actuators(delta, 1.0)
    np.testing.assert_allclose(m.actuators_to_delta(c)[0], delta, atol=TOL)
    # an inconsistent set (one servo off by e): least squares spreads it; collective moves by e/4
    c[5] += 0.04
    d, _ = m.actuators_to_delta(c)
    assert d[0] == pytest.approx(delta[0] + 0.01 * 20 * DEG, abs=TOL)


@pytest.mark.parametrize("change, key", [
    ({"px4": {"CA_AIRFRAME": 12}}, "px4.CA_AIRFRAME"),
    ({"px4": {"CA_SP0_COUNT": 2}}, "px4.CA_SP0_COUNT"),
    ({"px4": {"CA_SP0_ANG1": 0.0, "CA_SP0_ANG2": 180.0}}, "rank"),
    ({"px4": {"CA_HELI_PITCH_C0": "x"}}, "px4.CA_HELI_PITCH_C0"),
    ({"px4": {"CA_NOT_A_PARAM": 1}}, "px4.CA_NOT_A_PARAM"),
    ({"outputs": {"tail": 1}}, "distinct channels"),
    ({"outputs": {"swash": [3, 4]}}, "outputs.swash"),
    ({"physical": {"cyclic_m_per_unit": 0.0}}, "physical.cyclic_m_per_unit"),
    ({"motor": {"motor1_cutoff": 2.0}}, "motor.motor1_cutoff"),
])
def test_px4_bad_config_names_key(change, key):
    data = px4_data()
    for sec, kv in change.items():
        data[sec].update(kv)
    with pytest.raises(MixerConfigError) as ei:
        px4_mixer_from_mapping(data, "cfg.toml")
    assert "cfg.toml" in str(ei.value) and key in str(ei.value)


def test_px4_missing_key_and_file(tmp_path):
    data = px4_data()
    del data["physical"]["tail_esc_exponent"]
    with pytest.raises(MixerConfigError, match="missing key 'physical.tail_esc_exponent'"):
        px4_mixer_from_mapping(data, "cfg.toml")
    with pytest.raises(MixerConfigError, match="cannot read"):
        load_px4_mixer(tmp_path / "none.toml")
    with pytest.raises(MixerConfigError, match="unknown PX4 parameter 'CA_FOO'"):
        load_px4_mixer(CA_FOO=1)
    assert Px4HeliMixer.from_toml(CA_AIRFRAME=11).tail_is_servo


def test_motor_map_cutoff_and_inverse():
    mm = MotorMap(nominal=0.8, cutoff=0.05)
    assert mm.throttle(0.0) == 0.0 and mm.throttle(0.04) == 0.0 and mm.throttle(float("nan")) == 0.0
    assert mm.throttle(0.4) == pytest.approx(0.5) and mm.throttle(1.0) == 1.0
    for t in (0.0, 0.1, 0.5, 1.0):
        assert mm.throttle(mm.motor(t)) == pytest.approx(t, abs=1e-15)


# ---------------------------------------------------------------------------------------------------------
# ArduPilot
# ---------------------------------------------------------------------------------------------------------
def ap_forward(kind, roll, pitch, coll_scaled):
    """get_servo_out + rc_write_swash, written out per ArduPilot's factor tables (independent of the class)."""
    f = {"H3_120": [(0.866025, 0.5, 1), (-0.866025, 0.5, 1), (0, -1, 1)],
         "H3_140": [(1, 1, 1), (-1, 1, 1), (0, -1, 1)],
         "H1": [(1, 0, 0), (0, 1, 0), (0, 0, 1)]}[kind]
    out = []
    for i, (rf, pf, cf) in enumerate(f):
        servo = (rf * roll + pf * pitch) * 0.45 + cf * coll_scaled
        if kind == "H1" and i < 2:
            servo += 0.5
        out.append(1500 + 500 * (2 * servo - 1))
    return np.array(out)


@pytest.mark.parametrize("kind", ["H3_120", "H3_140", "H1"])
def test_ardupilot_forward_matches_get_servo_out(kind):
    sw = ArduPilotSwash(kind)
    roll, pitch, coll = 0.3, -0.5, 0.6           # ArduPilot's roll/pitch -1..1, collective 0..1
    coll_scaled = coll * 0.5 + 0.25              # H_COL_MIN 1250 .. H_COL_MAX 1750
    d_o = (-2 + coll * 12) * DEG
    delta = np.array([d_o, roll * 0.008, pitch * 0.008, 5 * DEG])
    pwm = sw.delta_to_pwm(delta, 1.0)
    np.testing.assert_allclose(pwm[:3], ap_forward(kind, roll, pitch, coll_scaled), atol=1e-9)
    assert pwm[3] == pytest.approx(1500.0) and pwm[7] == pytest.approx(1700.0)


@pytest.mark.parametrize("kind", ["H3_120", "H3_140", "H1"])
@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.floats(-2, 10), st.floats(-0.008, 0.008), st.floats(-0.008, 0.008), st.floats(-5, 15),
       st.floats(0.6, 1.0) | st.just(0.0))
def test_ardupilot_inverse_is_exact(kind, d_o_deg, d_phi, d_theta, d_psi_deg, thr):
    sw = ArduPilotSwash(kind)
    delta = np.array([d_o_deg * DEG, d_phi, d_theta, d_psi_deg * DEG])
    pwm = sw.delta_to_pwm(delta, thr)
    assume(np.all((pwm[[0, 1, 2, 3, 7]] >= 1000) & (pwm[[0, 1, 2, 3, 7]] <= 2000)))
    d2, thr2 = sw.pwm_to_delta(pwm)
    np.testing.assert_allclose(d2, delta, rtol=0, atol=TOL)
    assert thr2 == pytest.approx(thr, abs=TOL)
    np.testing.assert_allclose(sw.delta_to_pwm(d2, thr2), pwm, atol=1e-7)


def test_ardupilot_signs_agree_with_its_own_sitl():
    """SIM_Helicopter.cpp reads roll_cyclic ~ s1 - s2 and pitch_cyclic ~ (s1 + s2)/2 - s3 (H3_120 layout)."""
    for kind in ("H3_120", "H3_140"):
        sw = ArduPilotSwash(kind)
        s = lambda d: (sw.delta_to_pwm(d, 1.0)[:3] - 1000) / 1000   # noqa: E731
        base = np.array([3 * DEG, 0, 0, 5 * DEG])
        roll = s(base + [0, 0.004, 0, 0])
        assert roll[0] - roll[1] > 0                                   # rolls right
        pitch = s(base + [0, 0, 0.004, 0])
        assert (pitch[0] + pitch[1]) / 2 - pitch[2] > 0                # nose up
        up = s(base + [1 * DEG, 0, 0, 0])
        assert np.all(up > s(base))                                    # collective raises every servo


def test_ardupilot_interlock_and_bad_pwm():
    sw = ArduPilotSwash("H3_120")
    pwm = sw.delta_to_pwm([3 * DEG, 0, 0, 5 * DEG], 1.0)
    for us, thr in ((1000, 0.0), (1400, 0.0), (1401, 0.401 / 0.7), (1700, 1.0), (2000, 1.0)):
        pwm[7] = us
        assert sw.pwm_to_delta(pwm)[1] == pytest.approx(thr)
    bad = pwm.copy()
    bad[0] = np.nan
    d, _ = sw.pwm_to_delta(bad)
    assert np.all(np.isfinite(d)) and sw.rejected == 1
    sw.pwm_to_delta([1500, 1500])            # servos 3, 4, 8 missing
    assert sw.rejected == 4
    with pytest.raises(ValueError, match="kind"):
        ArduPilotSwash("H4_90")


def test_ardupilot_servo_trim_and_reverse():
    """SRV_Channels::set_output_pwm_trimmed: out = trim + (pwm - 1500), or trim - (pwm - 1500) if reversed."""
    plain = ArduPilotSwash("H3_120")
    sw = ArduPilotSwash("H3_120", servo_trim_us=(1520.0, 1480.0, 1500.0), servo_reversed=(False, True, False))
    d = np.array([4 * DEG, 0.002, -0.001, 5 * DEG])
    p0, p1 = plain.delta_to_pwm(d), sw.delta_to_pwm(d)
    assert p1[0] == pytest.approx(p0[0] + 20.0)
    assert p1[1] == pytest.approx(1480.0 - (p0[1] - 1500.0))
    assert p1[2] == pytest.approx(p0[2])
    np.testing.assert_allclose(sw.pwm_to_delta(p1)[0], d, atol=TOL)
    with pytest.raises(ValueError, match="servo_trim_us"):
        ArduPilotSwash("H1", servo_trim_us=(1500.0, 1500.0))


def test_ardupilot_reversed_collective():
    sw = ArduPilotSwash("H3_120", col_reversed=True)
    normal = ArduPilotSwash("H3_120")
    d = np.array([6 * DEG, 0.0, 0.0, 5 * DEG])
    assert np.all(sw.delta_to_pwm(d)[:3] < 1500) and np.all(normal.delta_to_pwm(d)[:3] > 1500)
    np.testing.assert_allclose(sw.pwm_to_delta(sw.delta_to_pwm(d))[0], d, atol=TOL)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-0.2, 1.2), st.floats(0, 1))
def test_px4_mix_agrees_with_the_test_autopilots_independent_mixer(roll, pitch, yaw, thrust, spool):
    """Two implementations of PX4's updateSetpoint (ours, and the one in tests/px4_test_autopilot.py that the
    socket flight test uses), clipping included, agree for any setpoint."""
    from px4_test_autopilot import HeliGeometry, px4_heli_mix
    m = load_px4_mixer()
    np.testing.assert_allclose(m.mix(roll, pitch, yaw, thrust, spoolup=spool),
                               px4_heli_mix(HeliGeometry(), roll, pitch, yaw, thrust, spool), atol=1e-15)


def test_ardupilot_from_param_names():
    sw = ArduPilotSwash.from_ardupilot_params({"H_SW_TYPE": 2, "H_COL_MIN": 1300, "H_COL_MAX": 1700,
                                               "H_COL_ANG_MIN": -2, "H_COL_ANG_MAX": 10, "H_RSC_SETPOINT": 80,
                                               "SERVO2_REVERSED": 1, "SERVO3_TRIM": 1510})
    assert sw.kind == "H3_140" and sw.rsc_setpoint == 0.8 and sw._sign == [1.0, -1.0, 1.0]
    # collective at H_COL_MIN reads H_COL_ANG_MIN: every servo at 1300 us (servo 2 mirrored, servo 3 trimmed)
    d, thr = sw.pwm_to_delta([1300, 1500 - (1300 - 1500), 1310, 1500, 0, 0, 0, 1800])
    assert d[0] == pytest.approx(-2 * DEG, abs=TOL) and d[1] == pytest.approx(0, abs=TOL)
    assert thr == pytest.approx(1.0)
    with pytest.raises(ValueError, match="heli.param: key 'H_SW_TYPE' = 4"):
        ArduPilotSwash.from_ardupilot_params({"H_SW_TYPE": 4}, "heli.param")


def test_bridge_module_re_exports_the_one_implementation():
    import autopilot_bridge.swashplate as bridge
    import heli_sitl.swashplate as core
    assert bridge.__all__ == core.__all__
    for name in core.__all__:
        assert getattr(bridge, name) is getattr(core, name), name


@pytest.mark.parametrize("airframe", [10, 11])
def test_px4_pwm_to_controls_inverts_the_pwm_output_law(airframe):
    """PX4's output law (motors PWM_MIN + u (MAX - MIN), servos centre + u (MAX - MIN)/2) inverted; motors are
    Motor1, and the tail only on the tail-ESC airframe."""
    m = load_px4_mixer(CA_AIRFRAME=airframe)
    c = m.mix(roll=0.1, pitch=-0.2, yaw=0.3, thrust=0.6)
    motors = {0, 1} if airframe == 10 else {0}
    assert set(m.motor_channels()) == motors
    for lo, hi in ((1000.0, 2000.0), (1100.0, 1900.0)):
        pwm = np.array([lo + v * (hi - lo) if i in motors else 0.5 * (lo + hi) + v * 0.5 * (hi - lo)
                        for i, v in enumerate(c)])
        back = m.pwm_to_controls(pwm, lo, hi)
        used = [m.ch_motor1, m.ch_tail, *m.ch_swash.tolist()]
        assert back[used] == pytest.approx(c[used], abs=1e-12)
        assert back[5] == pwm[5]                           # a channel the mixer does not read passes through
    with pytest.raises(ValueError, match="pwm_min_us < pwm_max_us"):
        m.pwm_to_controls(np.full(16, 1500.0), 2000.0, 1000.0)
