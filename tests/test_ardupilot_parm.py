"""`serve --ardupilot-params FILE`: the servo map read from an ArduPilot parameter file, checked
against ArduPilot's own output formulas written out independently here, and every bad file a one-line error
naming the file, the line and the value."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot_bridge import serve
from autopilot_bridge.serve import DEFAULT_ARDUPILOT_PARAMS
from heli_sitl.swashplate import DEG, ArduPilotSwash, load_ardupilot_parm
from sitl_helpers import build, serve_args

TOL = 1e-9
BASE = """H_SW_TYPE 3
H_COL_MIN 1300
H_COL_MAX 1700
H_COL_ANG_MIN -3
H_COL_ANG_MAX 9
H_RSC_SETPOINT 66
"""


def write(tmp_path, text, name="heli.parm"):
    p = tmp_path / name
    p.write_text(text) if isinstance(text, str) else p.write_bytes(text)
    return p


def collective_pwm(p, coll):
    """AP_MotorsHeli_Single::move_actuators + AP_MotorsHeli_Swash (H3_120, no cyclic): every swashplate servo
    at 1000 + 1000 (coll (H_COL_MAX - H_COL_MIN)/1000 + (H_COL_MIN - 1000)/1000), then trim/reverse."""
    return 1000.0 + 1000.0 * (coll * (p["H_COL_MAX"] - p["H_COL_MIN"]) / 1000.0 + (p["H_COL_MIN"] - 1000) / 1000.0)


def test_shipped_file_collective_ends_are_its_blade_pitch_ends():
    p = load_ardupilot_parm(DEFAULT_ARDUPILOT_PARAMS)
    sw = ArduPilotSwash.from_ardupilot_params(p, str(DEFAULT_ARDUPILOT_PARAMS))
    assert sw.outputs == (0, 1, 2, 3, 7) and sw.kind == "H3_120"
    for coll, deg in ((0.0, p["H_COL_ANG_MIN"]), (1.0, p["H_COL_ANG_MAX"]), (0.5, None)):
        pwm = np.full(16, 1500.0)
        pwm[:3] = collective_pwm(p, coll)
        pwm[7] = 1000
        d, thr = sw.pwm_to_delta(pwm)
        want = deg if deg is not None else 0.5 * (p["H_COL_ANG_MIN"] + p["H_COL_ANG_MAX"])
        assert d[0] == pytest.approx(want * DEG, abs=TOL) and abs(d[1]) < TOL and abs(d[2]) < TOL
        assert thr == 0.0


def test_tail_and_rsc_follow_servo_ranges_and_the_set_point(tmp_path):
    """Tail: SRV_Channel::pwm_from_angle (trim + yaw (max - trim) or trim + yaw (trim - min)); RSC:
    pwm_from_range (min + out (max - min)); H_RSC_SETPOINT is the model's nominal rotor speed."""
    f = write(tmp_path, BASE + "SERVO4_MIN 1100\nSERVO4_MAX 1800\nSERVO4_TRIM 1400\n"
              "SERVO8_MIN 1100\nSERVO8_MAX 1900\n")
    sw = ArduPilotSwash.from_parm(f)
    pwm = np.full(16, 1500.0)
    for yaw, tail_us in ((1.0, 1800.0), (-1.0, 1100.0), (0.5, 1400 + 0.5 * 400), (-0.5, 1400 - 0.5 * 300)):
        pwm[3] = tail_us
        for rsc_out, thr in ((0.66, 1.0), (0.33, 0.5), (0.0, 0.0), (0.9, 1.0)):
            pwm[7] = 1100 + rsc_out * 800
            d, t = sw.pwm_to_delta(pwm)
            assert d[3] == pytest.approx((sw.tail_zero_deg + yaw * sw.tail_deg_at_full) * DEG, abs=TOL)
            assert t == pytest.approx(thr, abs=TOL)
    pwm[7] = 1100 + 0.5 * 800                     # below the set point: the RSC map is invertible there
    np.testing.assert_allclose(sw.delta_to_pwm(*sw.pwm_to_delta(pwm))[[0, 1, 2, 3, 7]], pwm[[0, 1, 2, 3, 7]],
                               atol=1e-9)


def test_servo_functions_choose_the_outputs(tmp_path):
    f = write(tmp_path, BASE + "SERVO4_FUNCTION 0\nSERVO6_FUNCTION 36\nSERVO8_FUNCTION 0\nSERVO3_FUNCTION 31\n"
              "SERVO9_FUNCTION 35\nSERVO9_REVERSED 1\nSERVO3_MIN 1000\nSERVO3_MAX 2000\n")
    sw = ArduPilotSwash.from_parm(f)
    assert sw.outputs == (0, 1, 8, 5, 2)
    d = np.array([4 * DEG, 0.002, -0.003, 7 * DEG])
    pwm = sw.delta_to_pwm(d, 0.8)
    np.testing.assert_allclose(sw.pwm_to_delta(pwm)[0], d, atol=TOL)
    plain = ArduPilotSwash.from_parm(write(tmp_path, BASE, "plain.parm"))
    p0 = plain.delta_to_pwm(d, 0.8)
    assert pwm[8] == pytest.approx(1500 - (p0[2] - 1500))      # servo 3 of the swashplate, reversed, on SERVO9


def test_serve_uses_the_file_it_is_given(tmp_path):
    f = write(tmp_path, BASE)
    s = build("--autopilot", "ardupilot", "--ardupilot-port", "0", "--gcs", "none", "--ardupilot-params", str(f))
    try:
        sw = s.extra["ardupilot"].swash
        assert (sw.col_min_us, sw.col_max_us, sw.col_ang_min_deg, sw.rsc_setpoint) == (1300, 1700, -3, 0.66)
    finally:
        s.close()


BAD = [
    ("H_COL_MIN abc\n", ":1:", "'abc'"),
    (BASE + "H_COL_MAX 1200\n", None, None),           # duplicate, names the second line
    ("H_SW_TYPE 3\nH_COL_MIN 1800\nH_COL_MAX 1700\nH_COL_ANG_MIN -3\nH_COL_ANG_MAX 9\n", ":3:", "1700"),
    (BASE.replace("H_SW_TYPE 3", "H_SW_TYPE 4"), ":1:", "= 4"),
    (BASE + "SERVO1_MIN 1600\nSERVO1_TRIM 1500\n", ":8:", "1500"),
    (BASE.replace("H_RSC_SETPOINT 66", "H_RSC_SETPOINT 150"), ":6:", "150"),
    (BASE + "H_COL_ZERO_THRST -7\n", ":7:", "-7"),
    (BASE + "SERVO4_FUNCTION 5\n", ":7:", "36"),
    ("H_SW_TYPE 3 4\n", ":1:", "H_SW_TYPE 3 4"),
    ("h_col_min 1300\n", ":1:", "h_col_min"),
    (BASE + "H_COL_MAX nan\n", ":7:", "nan"),
    (b"H_SW_TYPE 3\n\xff\xfe\x00garbage", ":2:", "0xff"),
    ("# only a comment\n\n", "no parameters", None),
    (BASE.replace("H_COL_ANG_MIN -3\n", ""), "H_COL_ANG_MIN is not set", None),
]


@pytest.mark.parametrize("text,where,value", BAD)
def test_bad_parameter_files_give_one_line_naming_file_line_value(tmp_path, capsys, text, where, value):
    if where is None:      # the duplicate case
        where, value = f":{BASE.count(chr(10)) + 1}:", "H_COL_MAX is set again (first on line 3)"
    f = write(tmp_path, text)
    with pytest.raises(ValueError) as exc:
        ArduPilotSwash.from_parm(f)
    msg = str(exc.value)
    assert "\n" not in msg and str(f) in msg and where in msg and (value is None or value in msg), msg
    rc = serve.main(serve_args("--autopilot", "ardupilot", "--ardupilot-port", "0", "--gcs", "none",
                               "--ardupilot-params", str(f), "--duration", "0.01"))
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and err.strip() == f"heli-sitl serve: {msg}"


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match="nope.parm: cannot read"):
        load_ardupilot_parm(tmp_path / "nope.parm")
