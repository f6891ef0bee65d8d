"""The PX4 bridge's per-frame arithmetic, compiled: reading HIL_ACTUATOR_CONTROLS frames, the helicopter mixer's
inverse, and the HIL_STATE_QUATERNION + HIL_SENSOR frames, with the MAVLink 2 CRC.

Each kernel is the same arithmetic as its Python reference, in the same order (so the same numbers, bit for bit;
tests/test_fast_codec.py): ``scan_actuators`` = link framing + pymavlink's decode + heli_sitl.limits
.clamp_counted, ``mix_px4`` = Px4HeliMixer.actuators_to_delta + Px4HilBridge.command's arming rule,
``encode_state_sensor`` = Px4HilBridge.state_values / sensor_values packed as link.Packer packs them (unsigned
frames only: a signed link keeps the Python path, which signs). The wire layouts are checked against pymavlink's
message classes at import, so a dialect that changed them fails here, not on the wire.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heli_sitl.basics import DEG
from heli_sitl.frames import geodetic_about as _geodetic  # the one compiled ECEF -> geodetic
from heli_sitl.jit import njit

_ACT = mavlink2.MAVLink_hil_actuator_controls_message
_SEN = mavlink2.MAVLink_hil_sensor_message
_STA = mavlink2.MAVLink_hil_state_quaternion_message
_GPS = mavlink2.MAVLink_hil_gps_message
_HB = mavlink2.MAVLink_heartbeat_message
for _cls, _fmt in ((_ACT, "<QQ16fB"), (_SEN, "<QfffffffffffffIB"), (_STA, "<Q4ffffiiihhhHHhhh"),
                   (_GPS, "<QiiiHHHhhhHBBBH"), (_HB, "<IBBBBB")):
    if _cls.unpacker.format != _fmt:        # pragma: no cover - a changed dialect
        raise ImportError(f"px4_kernels: {_cls.msgname} wire format {_cls.unpacker.format!r}, expected {_fmt!r}")
ACT_ID, ACT_EXTRA, ACT_SIZE = int(_ACT.id), int(_ACT.crc_extra), int(_ACT.unpacker.size)
SEN_ID, SEN_EXTRA, SEN_SIZE = int(_SEN.id), int(_SEN.crc_extra), int(_SEN.unpacker.size)
STA_ID, STA_EXTRA, STA_SIZE = int(_STA.id), int(_STA.crc_extra), int(_STA.unpacker.size)
GPS_ID, GPS_EXTRA, GPS_SIZE = int(_GPS.id), int(_GPS.crc_extra), int(_GPS.unpacker.size)
HB_ID, HB_EXTRA, HB_SIZE = int(_HB.id), int(_HB.crc_extra), int(_HB.unpacker.size)
MAVLINK_VERSION = 3                     # HEARTBEAT.mavlink_version, as pymavlink's heartbeat_encode fills it
# the bridge's HEARTBEAT (link.heartbeat's arguments): type, autopilot, base_mode, custom_mode, system_status
PX4_HEARTBEAT = (int(mavlink2.MAV_TYPE_HELICOPTER), int(mavlink2.MAV_AUTOPILOT_INVALID), 0, 0,
                 int(mavlink2.MAV_STATE_ACTIVE))
ACCEL_CLIP_M_S2 = 16 * 9.80665          # PX4 clips HIL_SENSOR accel at +-16 g and gyro at +-2000 deg/s
GYRO_CLIP_RAD_S = math.radians(2000.0)
_MG = 1000.0 / 9.80665
MAX_RECORDS = 16                        # actuator frames one scan decodes (more: the rest goes the generic way)
TX_BYTES = 2 * 280                      # HIL_STATE_QUATERNION + HIL_SENSOR, unsigned, at most
GPS_BYTES = 12 + 39                     # HIL_GPS, unsigned, at most
HB_BYTES = 12 + 9                       # HEARTBEAT, unsigned, at most
UINT16_MAX = 65535


# ------------------------------------------------------------------------------------- geodetic pose
@njit(cache=True)
def _quat_from_euler(phi: float, theta: float, psi: float) -> tuple:
    """heli_sitl.frames.quat_from_euler in scalars (the same expressions, compiled): (w, x, y, z), w >= 0."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


@njit(cache=True)
def _pose(phi: float, theta: float, psi: float, n: float, e: float, d: float, o, r) -> tuple:
    """(qw, qx, qy, qz, lat_deg, lon_deg, alt_m): HIL_STATE_QUATERNION's pose, one compiled call (scalars in:
    no state indices are frozen into the cached code)."""
    qw, qx, qy, qz = _quat_from_euler(phi, theta, psi)
    lat, lon, alt = _geodetic(n, e, d, o, r)
    return qw, qx, qy, qz, lat, lon, alt


# ------------------------------------------------------------------------------------------- bytes
@njit(cache=True)
def _crc(buf, a: int, b: int, extra: int) -> int:
    """CRC-16/MCRF4XX of buf[a:b] followed by the crc_extra byte (MAVLink's x25 checksum)."""
    crc = 0xFFFF
    for i in range(a, b + 1):
        v = buf[i] if i < b else extra
        t = (v ^ crc) & 0xFF
        t = (t ^ (t << 4)) & 0xFF
        crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def _put_int(buf, at: int, v: int, nbytes: int) -> None:
    """Little-endian two's complement of v in nbytes bytes (struct's Q, I, i, h, H, B of a value in range)."""
    for i in range(nbytes):
        buf[at + i] = (v >> (8 * i)) & 0xFF


@njit(cache=True)
def _put_f32(buf, at: int, v: float, f32, u8) -> None:
    """struct.pack('<f', v): v rounded to float32 (f32 (1,) and u8 its byte view: scratch)."""
    f32[0] = v
    for i in range(4):
        buf[at + i] = u8[i]


@njit(cache=True)
def _finish(buf, at: int, size: int, seq: int, sysid: int, compid: int, msg_id: int, extra: int) -> int:
    """MAVLink 2 frame around the payload already at buf[at+10 : at+10+size]: trailing zero bytes cut (one
    kept), header, CRC (link.Packer's rules, unsigned). Returns the end of the frame."""
    n = size
    while n > 1 and buf[at + 9 + n] == 0:
        n -= 1
    buf[at] = 253
    buf[at + 1] = n
    buf[at + 2] = 0
    buf[at + 3] = 0
    buf[at + 4] = seq & 0xFF
    buf[at + 5] = sysid
    buf[at + 6] = compid
    buf[at + 7] = msg_id & 0xFF
    buf[at + 8] = (msg_id >> 8) & 0xFF
    buf[at + 9] = msg_id >> 16
    c = _crc(buf, at + 1, at + 10 + n, extra)
    buf[at + 10 + n] = c & 0xFF
    buf[at + 11 + n] = c >> 8
    return at + 12 + n


@njit(cache=True)
def _sat(v: float, lo: int, hi: int) -> int:
    """int(max(lo, min(hi, round(v)))): link.i16 / u16 / i32 (round half to even, as Python's round)."""
    r = np.rint(v)
    if r < lo:
        return lo
    if r > hi:
        return hi
    return int(r)


# ------------------------------------------------------------------------------------------ HIL_GPS
@njit(cache=True)
def gps_speed_cog(vn: float, ve: float) -> tuple:
    """(ground speed m/s, course over ground in cdeg, or -1 below 0.05 m/s where it is undefined): the values
    HIL_GPS derives from the NED velocity, in one compiled function that the bridge's Python encoder and the
    compiled frame loop both call (so both have the same hypot and the same rounding)."""
    speed = math.hypot(vn, ve)
    if speed < 0.05:
        return speed, -1.0
    return speed, (math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0


@njit(cache=True)
def encode_gps(tx, at: int, seq: int, sysid: int, compid: int, time_usec: int, fix: int, lat: float, lon: float,
               alt: float, eph_m: float, epv_m: float, vn: float, ve: float, vd: float, sats: int) -> int:
    """HIL_GPS at tx[at:], unsigned, as Px4HilBridge.encode_gps's pymavlink message packs (id 0, yaw 0);
    returns the end of the frame."""
    speed, cog = gps_speed_cog(vn, ve)
    p = at + 10
    _put_int(tx, p, time_usec, 8)
    _put_int(tx, p + 8, _sat(lat * 1e7, -2147483648, 2147483647), 4)
    _put_int(tx, p + 12, _sat(lon * 1e7, -2147483648, 2147483647), 4)
    _put_int(tx, p + 16, _sat(alt * 1000.0, -2147483648, 2147483647), 4)
    _put_int(tx, p + 20, _sat(eph_m * 100.0, 0, 65534), 2)
    _put_int(tx, p + 22, _sat(epv_m * 100.0, 0, 65534), 2)
    _put_int(tx, p + 24, _sat(speed * 100.0, 0, 65534), 2)
    _put_int(tx, p + 26, _sat(vn * 100.0, -32768, 32767), 2)
    _put_int(tx, p + 28, _sat(ve * 100.0, -32768, 32767), 2)
    _put_int(tx, p + 30, _sat(vd * 100.0, -32768, 32767), 2)
    _put_int(tx, p + 32, UINT16_MAX if cog < 0 else _sat(cog, 0, 65534), 2)
    tx[p + 34] = fix
    tx[p + 35] = sats
    tx[p + 36] = 0
    _put_int(tx, p + 37, 0, 2)
    return _finish(tx, at, GPS_SIZE, seq, sysid, compid, GPS_ID, GPS_EXTRA)


@njit(cache=True)
def encode_heartbeat(tx, at: int, seq: int, sysid: int, compid: int, mav_type: int, autopilot: int,
                     base_mode: int, custom_mode: int, system_status: int) -> int:
    """HEARTBEAT at tx[at:], unsigned, as link.heartbeat's pymavlink message packs; returns the end of the
    frame."""
    p = at + 10
    _put_int(tx, p, custom_mode, 4)
    tx[p + 4] = mav_type
    tx[p + 5] = autopilot
    tx[p + 6] = base_mode
    tx[p + 7] = system_status
    tx[p + 8] = MAVLINK_VERSION
    return _finish(tx, at, HB_SIZE, seq, sysid, compid, HB_ID, HB_EXTRA)


# ------------------------------------------------------------------------------------ incoming frames
@njit(cache=True)
def scan_actuators(buf, end: int, rec_i, rec_ctrl) -> int:
    """Decode the unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frames at the start of buf[:end] (each complete, its
    CRC valid, its payload not longer than the message), stopping at the first byte that is not one: the rest
    is for the generic framing. Per frame j (at most MAX_RECORDS): rec_ctrl[j] the 16 controls clamped to -1..1
    (float32 widened, as pymavlink gives them), rec_i[j] = (mode, flags & 1, number clamped, number
    non-finite, frame start, frame end, time_usec as int64 bits). Returns the number of frames."""
    i = 0
    k = 0
    while k < MAX_RECORDS and end - i >= 12:
        if buf[i] != 253 or buf[i + 2] != 0:
            break
        mlen = buf[i + 1]
        if mlen > ACT_SIZE or mlen == 0:
            break
        if buf[i + 7] != ACT_ID or buf[i + 8] != 0 or buf[i + 9] != 0:
            break
        stop = i + 12 + mlen
        if stop > end:
            break
        if _crc(buf, i + 1, i + 10 + mlen, ACT_EXTRA) != (buf[stop - 2] | (buf[stop - 1] << 8)):
            break
        pay = np.zeros(ACT_SIZE, np.uint8)      # the payload with its cut trailing zeros restored
        pay[:mlen] = buf[i + 10:i + 10 + mlen]
        t = 0
        for b in range(8):
            t |= int(pay[b]) << (8 * b)        # two's complement bits of the uint64
        rec_i[k, 6] = t
        vals = pay[16:80].view(np.float32)
        clamped = 0
        bad = 0
        for c in range(16):
            v = float(vals[c])
            if v - v != 0.0:
                bad += 1
                v = np.nan
            elif v < -1.0:
                clamped += 1
                v = -1.0
            elif v > 1.0:
                clamped += 1
                v = 1.0
            rec_ctrl[k, c] = v
        rec_i[k, 0] = pay[80]
        rec_i[k, 1] = pay[8] & 1                # flags bit 0: lockstep
        rec_i[k, 2] = clamped
        rec_i[k, 3] = bad
        rec_i[k, 4] = i
        rec_i[k, 5] = stop
        k += 1
        i = stop
    return k


# ------------------------------------------------------------------------------------------- mixing
# mix_px4's configuration (Px4HilBridge._mix_cfg): integers (channels) and floats (servo inverse, scaling)
MIX_I_MOTOR, MIX_I_TAIL, MIX_I_TAIL_SERVO, MIX_I_NSW, MIX_I_SW = 0, 1, 2, 3, 4          # + up to 4 channels
MIX_F_NOMINAL, MIX_F_CUTOFF, MIX_F_CZ, MIX_F_CDU, MIX_F_CYC, MIX_F_TZ, MIX_F_TDU, MIX_F_EFULL, MIX_F_EEXP, \
    MIX_F_TRIM, MIX_F_PINV = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 13                          # trims 4, pinv 3 x 4
N_MIX_I, N_MIX_F = 8, 25


@njit(cache=True)
def mix_px4(ctrl, armed: bool, mi, mf, u) -> None:
    """controls (16,) -> u[:4] = delta, u[4] = throttle: Px4HeliMixer.actuators_to_delta (the swashplate pose of
    the servos by the least-squares inverse, the tail, Motor1 through the MotorMap) and the bridge's rule that a
    disarmed PX4 gives throttle 0, clamped to 0..1."""
    motor1 = ctrl[mi[MIX_I_MOTOR]]
    tail = ctrl[mi[MIX_I_TAIL]]
    nsw = mi[MIX_I_NSW]
    s = np.empty(3)
    for row in range(3):
        acc = 0.0
        for j in range(nsw):
            acc += mf[MIX_F_PINV + 4 * row + j] * (ctrl[mi[MIX_I_SW + j]] - mf[MIX_F_TRIM + j])
        s[row] = acc
    coll, pitch, roll = s[0], s[1], s[2]
    if mi[MIX_I_TAIL_SERVO]:
        psi_deg = mf[MIX_F_TZ] + tail * mf[MIX_F_TDU]
    else:
        psi_deg = mf[MIX_F_EFULL] * min(max(tail, 0.0), 1.0) ** mf[MIX_F_EEXP]
    u[0] = (mf[MIX_F_CZ] + coll * mf[MIX_F_CDU]) * DEG
    u[1] = roll * mf[MIX_F_CYC]
    u[2] = pitch * mf[MIX_F_CYC]
    u[3] = psi_deg * DEG
    thr = 0.0
    if math.isfinite(motor1) and not motor1 < mf[MIX_F_CUTOFF]:
        thr = min(motor1 / mf[MIX_F_NOMINAL], 1.0)
    if not armed:
        thr = 0.0
    u[4] = min(max(thr, 0.0), 1.0)


def mixer_config(mixer) -> tuple[np.ndarray, np.ndarray] | None:
    """mix_px4's arrays for a Px4HeliMixer (autopilot_bridge.swashplate), or None for a mixer it does not cover
    (another class, more than 4 swash servos: the Python mixer serves it)."""
    from heli_sitl.swashplate import Px4HeliMixer
    if type(mixer) is not Px4HeliMixer or len(mixer._ch_swash) > 4:
        return None
    ph = mixer.phys
    mi = np.zeros(N_MIX_I, np.int64)
    mi[MIX_I_MOTOR], mi[MIX_I_TAIL] = mixer.ch_motor1, mixer.ch_tail
    mi[MIX_I_TAIL_SERVO], mi[MIX_I_NSW] = bool(mixer.tail_is_servo), len(mixer._ch_swash)
    mi[MIX_I_SW:MIX_I_SW + len(mixer._ch_swash)] = mixer._ch_swash
    mf = np.zeros(N_MIX_F)
    mf[MIX_F_NOMINAL], mf[MIX_F_CUTOFF] = mixer.motor_map.nominal, mixer.motor_map.cutoff
    mf[MIX_F_CZ], mf[MIX_F_CDU] = ph["collective_zero_deg"], ph["collective_deg_per_unit"]
    mf[MIX_F_CYC], mf[MIX_F_TZ], mf[MIX_F_TDU] = (ph["cyclic_m_per_unit"], ph["tail_servo_zero_deg"],
                                                  ph["tail_servo_deg_per_unit"])
    mf[MIX_F_EFULL], mf[MIX_F_EEXP] = ph["tail_esc_full_deg"], ph["tail_esc_exponent"]
    mf[MIX_F_TRIM:MIX_F_TRIM + len(mixer._trims)] = mixer._trims
    for row, vals in enumerate(mixer._pinv_rows):
        mf[MIX_F_PINV + 4 * row:MIX_F_PINV + 4 * row + len(vals)] = vals
    return mi, mf


# ---------------------------------------------------------------------------------------- outgoing
# encode_state_sensor's header (Px4HilBridge._tx_hdr, int64): the frame's fields, then the state and output
# indices it reads (passed in: no index is frozen into the cached code)
H_TIME, H_SEQ, H_SYS, H_COMP, H_FIELDS, H_STATE_ON, H_STATE_END = 0, 1, 2, 3, 4, 5, 6
X_PHI, X_P, X_POS, X_VEL, Y_SF, N_HDR = 7, 8, 9, 10, 11, 12


@njit(cache=True)
def encode_state_sensor(x, y, imu, geo, hdr, tx) -> int:
    """HIL_STATE_QUATERNION (when hdr[H_STATE_ON]; sequence hdr[H_SEQ]) then HIL_SENSOR (the next sequence) into
    tx, unsigned; returns the end of the bytes written, hdr[H_STATE_END] = where HIL_SENSOR starts. x the state,
    y the step's outputs (true specific force), imu the 13 IMU values (sensors.N_IMU_OUT), hdr[X_PHI:] the first
    index of phi/theta/psi, p/q/r, x/y/z, vx/vy/vz in x and of sf_x/y/z in y; geo (12,) the home's ECEF point
    and NED->ECEF rows (HomeGeodetic o, r)."""
    f32 = np.zeros(1, np.float32)
    u8 = f32.view(np.uint8)
    o, r = geo[:3], geo[3:]
    t_us = hdr[H_TIME]
    seq = hdr[H_SEQ]
    sysid, compid = hdr[H_SYS], hdr[H_COMP]
    at = 0
    if hdr[H_STATE_ON]:
        ip, iw, ix, iv, isf = hdr[X_PHI], hdr[X_P], hdr[X_POS], hdr[X_VEL], hdr[Y_SF]
        qw, qx, qy, qz, lat, lon, alt = _pose(x[ip], x[ip + 1], x[ip + 2], x[ix], x[ix + 1], x[ix + 2], o, r)
        vn, ve, vd = x[iv], x[iv + 1], x[iv + 2]
        sfx, sfy, sfz = y[isf], y[isf + 1], y[isf + 2]
        spd = _sat(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0, 0, 65534)
        p = at + 10
        _put_int(tx, p, t_us, 8)
        _put_f32(tx, p + 8, qw, f32, u8)
        _put_f32(tx, p + 12, qx, f32, u8)
        _put_f32(tx, p + 16, qy, f32, u8)
        _put_f32(tx, p + 20, qz, f32, u8)
        _put_f32(tx, p + 24, x[iw], f32, u8)
        _put_f32(tx, p + 28, x[iw + 1], f32, u8)
        _put_f32(tx, p + 32, x[iw + 2], f32, u8)
        _put_int(tx, p + 36, _sat(lat * 1e7, -2147483648, 2147483647), 4)
        _put_int(tx, p + 40, _sat(lon * 1e7, -2147483648, 2147483647), 4)
        _put_int(tx, p + 44, _sat(alt * 1000.0, -2147483648, 2147483647), 4)
        _put_int(tx, p + 48, _sat(vn * 100, -32768, 32767), 2)
        _put_int(tx, p + 50, _sat(ve * 100, -32768, 32767), 2)
        _put_int(tx, p + 52, _sat(vd * 100, -32768, 32767), 2)
        _put_int(tx, p + 54, spd, 2)
        _put_int(tx, p + 56, spd, 2)
        _put_int(tx, p + 58, _sat(sfx * _MG, -32768, 32767), 2)
        _put_int(tx, p + 60, _sat(sfy * _MG, -32768, 32767), 2)
        _put_int(tx, p + 62, _sat(sfz * _MG, -32768, 32767), 2)
        at = _finish(tx, at, STA_SIZE, seq, sysid, compid, STA_ID, STA_EXTRA)
        seq += 1
    hdr[H_STATE_END] = at
    p = at + 10
    _put_int(tx, p, t_us, 8)
    lim_a, lim_g = ACCEL_CLIP_M_S2, GYRO_CLIP_RAD_S
    for i in range(13):
        v = imu[i]
        if i < 3:
            v = lim_a if v > lim_a else (-lim_a if v < -lim_a else v)
        elif i < 6:
            v = lim_g if v > lim_g else (-lim_g if v < -lim_g else v)
        _put_f32(tx, p + 8 + 4 * i, v, f32, u8)
    _put_int(tx, p + 60, hdr[H_FIELDS], 4)
    tx[p + 64] = 0
    return _finish(tx, at, SEN_SIZE, seq, sysid, compid, SEN_ID, SEN_EXTRA)


_WARM: list = []


def warm_up() -> None:
    """Compile (or load from the cache) the kernels, once a process (the first Px4HilBridge does it)."""
    if _WARM:
        return
    from heli_sitl.compile_notice import compiling
    with compiling("the PX4 frame kernels"):
        _warm_up()
    _WARM.append(True)


def _warm_up() -> None:
    scan_actuators(np.zeros(64, np.uint8), 64, np.zeros((MAX_RECORDS, 7), np.int64), np.zeros((MAX_RECORDS, 16)))
    mix_px4(np.zeros(16), False, np.zeros(N_MIX_I, np.int64), np.ones(N_MIX_F), np.zeros(5))
    encode_state_sensor(np.zeros(30), np.zeros(40), np.zeros(13), np.zeros(12), np.zeros(N_HDR, np.int64),
                        np.zeros(TX_BYTES, np.uint8))
    encode_gps(np.zeros(GPS_BYTES, np.uint8), 0, 0, 1, 1, 0, 3, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 10)
    gps_speed_cog(0.0, 0.0)     # px4_hil's HIL_GPS calls it from Python: its first GPS frame compiled it
    encode_heartbeat(np.zeros(HB_BYTES, np.uint8), 0, 0, 1, 1, 4, 8, 0, 0, 4)
