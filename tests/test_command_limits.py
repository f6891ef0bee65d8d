"""One range policy for every command path: RC PWM, PX4 actuator controls and ArduPilot servo
PWM are clamped to their actuator's range and counted by the same function (heli_sitl.limits.clamp_counted);
the model never gets a command its actuators could not produce."""
from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest

from autopilot_bridge.ardupilot_json import MAGIC_16
from autopilot_bridge.link import mavlink2
from autopilot_bridge.serve import DEFAULT_ARDUPILOT_PARAMS
from heli_sitl.limits import clamp_counted
from heli_sitl.rc import load_rc_map
from heli_sitl.swashplate import DEG, ArduPilotSwash, load_ardupilot_parm
from sitl_helpers import ClientThread, build


def test_clamp_counted_clamps_counts_and_reports_non_finite():
    out, clamped, bad = clamp_counted([0.5, 7.0, -3.0, math.nan, math.inf, "x", 1.0], -1.0, 1.0)
    assert out[:3] == [0.5, 1.0, -1.0] and out[6] == 1.0 and all(v != v for v in out[3:6])
    assert clamped == 2 and bad == 3
    out, clamped, bad = clamp_counted([900, 2500, 1500], [1000, 1100, 1200], [2000, 1900, 1800])
    assert out == [1000.0, 1900.0, 1500.0] and clamped == 2 and bad == 0
    with pytest.raises(ValueError, match="bounds"):
        clamp_counted([1, 2], [0], [3, 3])


def test_rc_path_clamps_and_counts_by_the_shared_policy():
    m = load_rc_map()
    r = m.pwm_to_delta([65535, 1500, 1500, 1500])
    ref = m.pwm_to_delta([2200, 1500, 1500, 1500])
    assert r.clamped == 1 and r.rejected == 0
    np.testing.assert_array_equal(r.delta, ref.delta)


def test_px4_path_clamps_and_counts_by_the_shared_policy():
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none")
    try:
        px4 = s.extra["px4"]
        controls = [5.0, -7.0] + [0.25] * 14
        msg = mavlink2.MAVLink_hil_actuator_controls_message(0, controls, 0, 1)
        px4._on_actuators(msg)
        assert px4.counters.actuator_clamped == 2 and px4.counters.actuator_rejected == 0
        np.testing.assert_array_equal(px4.hil.controls, [1.0, -1.0] + [0.25] * 14)
    finally:
        s.close()


def _ardupilot_exchange(port, pwm, count=1):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    try:
        sock.sendto(struct.pack("<HHI16H", MAGIC_16, 1000, count, *pwm), ("127.0.0.1", port))
        return sock.recvfrom(65536)[0]
    finally:
        sock.close()


def test_ardupilot_servo_pwm_is_clamped_to_the_servo_range_and_counted():
    """65535 us on every servo (unclamped, one such packet gave a 26.9 rad collective and a 22 m climb) reaches
    the model as the servos at SERVOn_MAX of the shipped .parm, the only outputs ArduPilot's SRV_Channel can produce."""
    s = build("--autopilot", "ardupilot", "--ardupilot-port", "0", "--gcs", "none", "--sensor-profile", "ideal")
    try:
        br = s.extra["ardupilot"]
        th = ClientThread(lambda: _ardupilot_exchange(br.local_port, [65535] * 16))
        th.start()
        s.loop.run(until=lambda f: not th.is_alive() or f.t_s > 60.0)
        th.join_checked(10)
        cmd = br.command(s.loop.t_us * 1e-6)
        assert br.counters.servo_clamped == 5          # swash 1-3, tail, RSC (the other 11 drive nothing)
    finally:
        s.close()
    params = load_ardupilot_parm(DEFAULT_ARDUPILOT_PARAMS)
    at_max = [params.get(f"SERVO{n}_MAX", 1900) for n in range(1, 17)]
    ref_delta, ref_throttle = ArduPilotSwash.from_ardupilot_params(params).pwm_to_delta(at_max)
    np.testing.assert_allclose(cmd.delta, ref_delta, rtol=0, atol=1e-12)
    assert cmd.throttle == ref_throttle == 1.0
    # physically possible: all servos at SERVOn_MAX lift the swashplate to its top, the collective that
    # H_COL_MIN..MAX = H_COL_ANG_MIN..MAX extends to there (17 deg for the shipped file), not 26.9 rad
    lo, hi = params["H_COL_MIN"], params["H_COL_MAX"]
    a_lo, a_hi = params["H_COL_ANG_MIN"], params["H_COL_ANG_MAX"]
    top_deg = a_lo + (params["SERVO1_MAX"] - lo) / (hi - lo) * (a_hi - a_lo)
    assert cmd.delta[0] == pytest.approx(top_deg * DEG, abs=1e-9) and top_deg < 20
    assert np.all(np.abs(cmd.delta[1:3]) <= 0.02)
