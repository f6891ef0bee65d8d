"""Not public (docs/api.md): reference codecs the tests and benchmarks check the bridges' fast paths against.

- :func:`parse_reply`: an ArduPilot SIM_JSON reply read the way ArduPilot reads it (strict compact JSON).
- :func:`px4_encode_sensor` / :func:`px4_encode_state`: HIL_SENSOR / HIL_STATE_QUATERNION of a loop frame as
  pymavlink message objects, from the frame with numpy and heli_sitl.frames (no compiled code, no Packer): what
  Px4HilBridge.sensor_values / state_values, link.Packer and px4_kernels.encode_state_sensor must give, byte
  for byte (tests/test_fast_codec.py, tests/test_px4_kernels.py; benchmarks/bench_hil_encode.py times both).
"""
from __future__ import annotations

import json
import math

from autopilot_bridge.link import i16 as _i16, i32 as _i32, u16 as _u16
from autopilot_bridge.px4_hil import (_MG, _P, _PHI, _PSI, _Q, _R, _SF, _THETA, _VX, _VY, _VZ, _X, _Y, _Z,
                                      ACCEL_CLIP_M_S2, GYRO_CLIP_RAD_S, Px4HilBridge)
from heli_sitl.frames import ned_to_geodetic, quat_from_euler
from heli_sitl.loop import Frame


def parse_reply(data: bytes) -> dict:
    """Parse a reply the way ArduPilot's SIM_JSON does: strict compact "key":value, no spaces."""
    text = data.decode("ascii")
    if not (text.startswith("\n") and text.endswith("\n")):
        raise ValueError("reply must be framed by newlines")
    body = text.strip("\n")
    if " " in body:
        raise ValueError("reply contains a space")
    return json.loads(body)


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


def px4_encode_sensor(bridge: Px4HilBridge, frame: Frame):
    """HIL_SENSOR of the frame as a pymavlink message (the bridge's codec, clip limits and fields_updated)."""
    imu = frame.imu
    ax, ay, az = (_clamp(v, ACCEL_CLIP_M_S2) for v in imu.accel_frd.tolist())
    gx, gy, gz = (_clamp(v, GYRO_CLIP_RAD_S) for v in imu.gyro_frd.tolist())
    mx, my, mz = imu.mag_frd_gauss.tolist()
    return bridge.link.mav.hil_sensor_encode(
        frame.time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, float(imu.abs_pressure_hpa),
        float(imu.diff_pressure_hpa), float(imu.pressure_alt_m), float(imu.temperature_c),
        bridge.fields_updated, 0)


def px4_encode_state(bridge: Px4HilBridge, frame: Frame):
    """HIL_STATE_QUATERNION of the frame as a pymavlink message (ground truth around the bridge's home; the
    true specific force of the step, the IMU's when the frame has no step)."""
    x = frame.state.tolist()
    q = quat_from_euler(x[_PHI], x[_THETA], x[_PSI]).tolist()
    lat, lon, alt = ned_to_geodetic(x[_X], x[_Y], x[_Z], *bridge.home)
    vn, ve, vd = x[_VX], x[_VY], x[_VZ]
    sf = frame.imu.accel_frd.tolist() if frame.step is None else [float(frame.step.out[i]) for i in _SF]
    spd = math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0
    return bridge.link.mav.hil_state_quaternion_encode(
        frame.time_usec, q, x[_P], x[_Q], x[_R],
        _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100),
        _u16(spd), _u16(spd), _i16(sf[0] * _MG), _i16(sf[1] * _MG), _i16(sf[2] * _MG))
