"""RC map: PWM <-> sticks <-> delta (heli_sitl/rc.py), every mapping option, bad input, loss failsafe."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heli_sitl.basics import interpolate_n as curve_eval, invert_curve as curve_invert
from heli_sitl.rc import (DEFAULT_DIR, RcInput, RcMapError, expo_apply, expo_invert,
                          load_rc_map, rc_map_from_mapping)

DEG = math.pi / 180
MODE2 = DEFAULT_DIR / "mode2.toml"


def variant(tmp_path: Path, *replacements: tuple[str, str], name: str = "map.toml") -> Path:
    text = MODE2.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new, 1)
    p = tmp_path / name
    p.write_text(text)
    return p


def modified(changes: dict):
    """The default map with some values changed ("section.key": value), built from the parsed file."""
    data = tomllib.loads(MODE2.read_text())
    for k, v in changes.items():
        sec, key = k.split(".")
        data[sec][key] = v
    return rc_map_from_mapping(data, "modified-mode2")


# ---------------------------------------------------------------------------------------------------------
def test_default_map_neutral_and_hover_collective():
    m = load_rc_map()
    r = m.pwm_to_delta([1500, 1500, 1500, 1500])
    assert r.ok and r.clamped == 0 and r.rejected == 0
    # mid stick: 1.25 deg, the paper's lambda = 0 hover collective is 1.24 deg (docs/model.md)
    assert r.delta[0] == pytest.approx(1.25 * DEG, abs=1e-12)
    assert abs(r.delta[0] / DEG - 1.24) < 0.05
    assert r.delta[1] == 0.0 and r.delta[2] == 0.0
    assert r.delta[3] == pytest.approx(5.0 * DEG, abs=1e-12)
    assert r.throttle == 1.0
    np.testing.assert_allclose(r.sticks, [0, 0, 0.5, 0])
    # the whole collective range over the stick: -2 .. +10 deg
    assert m.pwm_to_delta([1500, 1500, 1000, 1500]).delta[0] == pytest.approx(-2 * DEG)
    assert m.pwm_to_delta([1500, 1500, 2000, 1500]).delta[0] == pytest.approx(10 * DEG)
    assert m.pwm_to_delta([1500, 1500, 1000, 1500]).throttle == 0.0


def test_sign_conventions_mode2_aetr():
    m = load_rc_map("mode2")
    right_roll = m.pwm_to_delta([2000, 1500, 1500, 1500]).delta
    assert right_roll[1] == pytest.approx(0.008)          # rolls right
    fwd_pitch = m.pwm_to_delta([1500, 2000, 1500, 1500]).delta
    assert fwd_pitch[2] == pytest.approx(-0.008)          # stick forward: nose down
    right_yaw = m.pwm_to_delta([1500, 1500, 1500, 2000]).delta
    assert right_yaw[3] == pytest.approx(15 * DEG)        # yaws right
    left_yaw = m.pwm_to_delta([1500, 1500, 1500, 1000]).delta
    assert left_yaw[3] == pytest.approx(-5 * DEG)
    half = m.pwm_to_delta([1750, 1250, 1500, 1500]).delta
    assert half[1] == pytest.approx(0.004) and half[2] == pytest.approx(0.004)


def test_channel_order_taer(tmp_path):
    m = load_rc_map(variant(tmp_path, ('order = "AETR"', 'order = "TAER"')))
    # ch1 throttle, ch2 roll, ch3 pitch, ch4 yaw
    r = m.pwm_to_delta([2000, 1750, 1500, 1500])
    assert r.delta[0] == pytest.approx(10 * DEG) and r.delta[1] == pytest.approx(0.004)
    pwm = m.delta_to_pwm(r.delta)
    np.testing.assert_allclose(pwm[:4], [2000, 1750, 1500, 1500], atol=1e-9)
    # channels beyond the map: order with unused channels
    m2 = load_rc_map(variant(tmp_path, ('order = "AETR"', 'order = "--AETR"'), name="m2.toml"))
    assert m2.pwm_to_delta([900, 900, 2000, 1500, 1500, 1500]).delta[1] == pytest.approx(0.008)
    assert m2.pwm_to_delta([2000, 1500]).rejected == 4


def test_reverse_expo_and_asymmetric_endpoints():
    m = modified({"roll.reverse": True, "pitch.expo": 0.3, "yaw.min_us": 1100, "yaw.trim_us": 1520,
                  "yaw.max_us": 1900, "throttle.reverse": True})
    assert m.pwm_to_delta([2000, 1500, 1500, 1500]).delta[1] == pytest.approx(-0.008)   # reversed roll
    # expo 0.3 at half stick: 0.7 * 0.5 + 0.3 * 0.125 = 0.3875 of the throw
    assert m.pwm_to_delta([1500, 1750, 1500, 1500]).delta[2] == pytest.approx(-0.3875 * 0.008)
    # yaw: half way from trim 1520 to max 1900 is 1710 -> stick +0.5 -> 5 + 0.5 * 10 deg
    assert m.pwm_to_delta([1500, 1500, 1500, 1710]).delta[3] == pytest.approx(10 * DEG)
    # and from trim down to min: 1310 -> -0.5 -> 5 - 0.5 * 10
    assert m.pwm_to_delta([1500, 1500, 1500, 1310]).delta[3] == pytest.approx(0.0, abs=1e-15)
    # reversed throttle: PWM low = stick top
    assert m.pwm_to_delta([1500, 1500, 1000, 1500]).delta[0] == pytest.approx(10 * DEG)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.floats(1000, 2000), min_size=4, max_size=4), st.floats(0.0, 0.9))
def test_pwm_delta_pwm_round_trip(pwm, expo):
    from heli_sitl.rc import AxisCal
    m = load_rc_map()
    for f in ("roll", "pitch", "yaw"):
        a = m.axes[f]
        m.axes[f] = AxisCal(a.min_us, a.trim_us, a.max_us, f == "yaw", expo)
    r = m.pwm_to_delta(pwm)
    back = m.delta_to_pwm(r.delta)
    np.testing.assert_allclose(back[:4], pwm, atol=1e-7)
    np.testing.assert_allclose(m.pwm_to_delta(back).delta, r.delta, atol=1e-12)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.floats(-2, 10), st.floats(-0.008, 0.008), st.floats(-0.008, 0.008), st.floats(-5, 15))
def test_delta_pwm_delta_round_trip(d_o_deg, d_phi, d_theta, d_psi_deg):
    for name in ("mode1", "mode2"):
        m = load_rc_map(name)
        delta = np.array([d_o_deg * DEG, d_phi, d_theta, d_psi_deg * DEG])
        r = m.pwm_to_delta(m.delta_to_pwm(delta))
        np.testing.assert_allclose(r.delta, delta, rtol=0, atol=1e-12)


def test_unused_channels_and_throttle_curve_value():
    m = load_rc_map()
    pwm = m.delta_to_pwm([1.25 * DEG, 0, 0, 5 * DEG])
    np.testing.assert_allclose(pwm, [1500, 1500, 1500, 1500] + [1500] * 12)
    # stick 12.5 %: throttle curve 0 -> 0.9 at 25 %: 0.45
    assert m.pwm_to_delta([1500, 1500, 1125, 1500]).throttle == pytest.approx(0.45)


def test_curve_and_expo_helpers_invert_exactly():
    ys = np.array([-2.0, -0.4, 1.25, 5.5, 10.0])
    for x in np.linspace(0, 1, 41):
        assert curve_invert(curve_eval(x, ys), ys) == pytest.approx(x, abs=1e-12)
    assert curve_invert(-5.0, ys) == 0.0 and curve_invert(50.0, ys) == 1.0
    for e in (0.0, 1e-300, 1e-9, 9e-4, 1.1e-3, 0.2, 0.5, 0.95, 0.999):
        for s in np.linspace(-1, 1, 21):
            assert expo_invert(expo_apply(s, e), e) == pytest.approx(s, abs=1e-12)


def test_out_of_range_clamped_and_counted():
    m = load_rc_map()
    r = m.pwm_to_delta([2500, 500, 1500, 1500])
    assert r.clamped == 2 and r.rejected == 0 and r.ok
    assert r.delta[1] == pytest.approx(0.008)       # clamped to the roll max endpoint
    assert r.delta[2] == pytest.approx(0.008)       # pitch min endpoint: stick back, nose up
    # inside 800..2200 but past the endpoints: saturates at full stick, not counted
    r = m.pwm_to_delta([2100, 1500, 1500, 1500])
    assert r.clamped == 0 and r.delta[1] == pytest.approx(0.008)


def test_nan_missing_and_garbage_rejected_keep_last_good():
    m = load_rc_map()
    m.pwm_to_delta([1750, 1500, 1500, 1500])
    r = m.pwm_to_delta([float("nan"), 1500, 1500, float("inf")])
    assert r.rejected == 2 and not r.ok
    assert r.delta[1] == pytest.approx(0.004)      # roll kept its last good 1750 us
    assert r.delta[3] == pytest.approx(5 * DEG)    # yaw kept its last good (neutral) value
    assert m.pwm_to_delta([1500, 1500]).rejected == 2
    assert m.pwm_to_delta(None).rejected == 4
    assert m.pwm_to_delta(["x", None, object(), 1500]).rejected == 3
    assert m.pwm_to_delta(12345).rejected == 4          # not a sequence: nothing usable, never raises
    m.reset()
    assert m.pwm_to_delta([]).delta[0] == pytest.approx(-2 * DEG)   # neutral: throttle at the bottom


def test_mode1_and_mode2_stick_layouts():
    m1, m2 = load_rc_map("mode1"), load_rc_map("mode2")
    assert (m1.mode, m2.mode) == (1, 2)
    # mode 2: left stick up = throttle; mode 1: left stick up = pitch forward
    s2 = m2.physical_to_sticks(left_x=0.0, left_y=1.0, right_x=0.5, right_y=0.0)
    np.testing.assert_allclose(s2, [0.5, 0.0, 1.0, 0.0])
    s1 = m1.physical_to_sticks(left_x=0.0, left_y=1.0, right_x=0.5, right_y=0.0)
    np.testing.assert_allclose(s1, [0.5, 1.0, 0.5, 0.0])
    # the same function values give the same PWM whatever the mode
    phys1 = m1.sticks_to_physical(s2)
    np.testing.assert_allclose(m1.sticks_to_pwm(m1.physical_to_sticks(**phys1)), m2.sticks_to_pwm(s2))
    assert phys1 == {"left_x": 0.0, "left_y": 0.0, "right_x": 0.5, "right_y": 1.0}


@pytest.mark.parametrize("repl, key", [
    (('mode = 2', 'mode = 3'), "layout.mode"),
    (('order = "AETR"', 'order = "AETT"'), "layout.order"),
    (('expo = 0.0', 'expo = 1.5'), "roll.expo"),
    (('collective_deg = [-2.0, -0.4, 1.25, 5.5, 10.0]', 'collective_deg = [-2.0, 3.0, 1.25, 5.5, 10.0]'),
     "curves.collective_deg"),
    (('throttle = [0.0, 0.9, 1.0, 1.0, 1.0]', 'throttle = [0.0, 0.9, 1.5, 1.0, 1.0]'), "curves.throttle"),
    (('delta_phi_max_m = 0.008', 'delta_phi_max_m = -0.008'), "throws.delta_phi_max_m"),
    (('delta_psi_deg = [-5.0, 5.0, 15.0]', 'delta_psi_deg = [5.0, -5.0, 15.0]'), "throws.delta_psi_deg"),
    (('min_us = 1000', 'min_us = 1600'), "roll.min_us"),
    (('max_us = 2000', 'max_us = 2500'), "roll.max_us"),
    (('reverse = false', 'reverse = "no"'), "roll.reverse"),
    (('[throws]', '[throws]\nextra_key = 1'), "throws.extra_key"),
    (('delta_theta_max_m = 0.008\n', ''), "throws.delta_theta_max_m"),
    (('format = "heli-rc-map/1"', 'format = "other/2"'), "meta.format"),
])
def test_bad_files_name_file_and_key(tmp_path, repl, key):
    p = variant(tmp_path, repl)
    with pytest.raises(RcMapError) as ei:
        load_rc_map(p)
    assert str(p) in str(ei.value) and key in str(ei.value)


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(RcMapError, match="cannot read"):
        load_rc_map(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[layout\nmode = 2")
    with pytest.raises(RcMapError, match=r"bad\.toml:\d+: not valid TOML"):
        load_rc_map(bad)


# ---------------------------------------------------------------------------------------------------------
def test_rc_input_failsafes_after_timeout():
    m = load_rc_map()
    frame = [1750, 1250, 1875, 1750]                  # roll right, pitch back, 87.5 % throttle, yaw right
    live = m.pwm_to_delta(frame)
    m.reset()
    expect = {
        "hold": (live.delta, live.throttle),
        "neutral": (np.array([1.25 * DEG, 0, 0, 5 * DEG]), 1.0),
        "collective_down": (np.array([-2 * DEG, 0, 0, 5 * DEG]), 0.0),
    }
    for fs, (d_fs, thr_fs) in expect.items():
        rc = RcInput(load_rc_map(), timeout_s=0.5, failsafe=fs)
        d0, thr0 = rc.delta(0.0)                      # no frame yet: failsafe (hold: nothing to hold, motor off)
        assert rc.counters["failsafe_active"] and rc.active(0.0)
        first = expect["neutral" if fs == "neutral" else "collective_down"]
        np.testing.assert_allclose(d0, first[0], atol=1e-15)
        assert thr0 == first[1]
        rc.update(frame, 1.0)
        d, thr = rc.delta(1.5)                        # exactly at the timeout: still live
        np.testing.assert_allclose(d, live.delta, atol=1e-15)
        assert thr == live.throttle and not rc.counters["failsafe_active"]
        d, thr = rc.delta(1.5001)                     # past it: failsafe
        np.testing.assert_allclose(d, d_fs, atol=1e-15)
        assert thr == pytest.approx(thr_fs)
        assert rc.counters["failsafe_active"] and rc.counters["failsafe_events"] == 2
        rc.update(frame, 2.0)                         # signal back
        assert not rc.active(2.1)
        np.testing.assert_allclose(rc.delta(2.1)[0], live.delta, atol=1e-15)


def test_rc_input_counts_and_bad_time():
    rc = RcInput(load_rc_map(), timeout_s=0.2, failsafe="neutral")
    rc.update([2500, float("nan"), 1500, 1500], 0.0)
    rc.update([1500, 1500, 1500], 0.01)
    assert rc.update([1500] * 4, float("nan")) is None
    assert rc.counters == {"clamped": 1, "rejected": 2, "failsafe_active": False, "updates": 2,
                           "failsafe_events": 0, "bad_time": 1}
    with pytest.raises(ValueError, match="failsafe"):
        RcInput(load_rc_map(), failsafe="land")
