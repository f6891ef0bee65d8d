"""A test autopilot written from PX4's simulator protocol (docs/bridge.md), independent of the bridge.

It connects to the simulator's TCP port like PX4 (client of tcpin:127.0.0.1:4560), sends HEARTBEAT
(MAV_AUTOPILOT_PX4) and SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION, and answers HIL_SENSOR the way PX4's
simulator_mavlink does (its receive thread sets PX4's clock from each HIL_SENSOR; its send thread sends one
HIL_ACTUATOR_CONTROLS whenever the outputs are new, stamped with that clock):

- boot: the first ``boot_reads`` HIL_SENSOR are read and not answered (PX4's outputs are not running yet;
  the issue saw 45 sensors before the first answer);
- after it, one answer per read of the socket that brought HIL_SENSOR, for the newest of them (time_usec =
  the newest sensor's, flags = lockstep); older ones read together are skipped (``answer_newest``; False
  answers every sensor, an idealised autopilot);
- a restart is a new connection that boots again (a new instance).

The controls are built by PX4's helicopter mixing (ActuatorEffectivenessHelicopter::updateSetpoint, written
again here from the formula, not imported) from a simple cascaded controller:

    altitude PID -> thrust setpoint (0..1, around the hover thrust MPC_THR_HOVER)
    NE position PD -> tilt setpoint (<= 3 deg) -> attitude PID -> roll, pitch torque setpoints
    heading PD -> yaw torque setpoint, plus the tail feed-forward
    throttle = CA_HELI_THR curve x spool-up progress (COM_SPOOLUP_TIME)

Flight plan (sim time from HIL_SENSOR): disarmed, arm and spool up on the ground, climb to ``hover_alt_m``,
hover ``hover_s``, descend, touch down, cut the motor and disarm. State comes from HIL_STATE_QUATERNION
(the ground truth PX4 logs), so the test exercises the protocol and the model, not an estimator.

It also checks the sim's side of the clock rule on what it receives: HIL_SENSOR.time_usec strictly increasing
and advancing by exactly one frame each; ``Log.per_answer`` keeps how many sensors came per answer (in
lockstep the sim sends one per answer once the boot backlog is drained).

Run standalone: ``python tests/px4_test_autopilot.py --port 4560``.
"""
from __future__ import annotations

import argparse
import math
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

LOCKSTEP_FLAG = 1
ARMED = 128 | 64 | 16   # SAFETY_ARMED | MANUAL_INPUT_ENABLED | STABILIZE_ENABLED


# ---------------------------------------------------------------------------------- the hot codec
# PX4's C MAVLink library reads and writes a frame in a few hundred ns; pymavlink's generic parse and pack cost
# this autopilot more than its controller. So the two messages it reads every step (HIL_SENSOR,
# HIL_STATE_QUATERNION) and the one it writes (HIL_ACTUATOR_CONTROLS) are framed here, from the message
# definitions (struct layout, CRC extra) of pymavlink's dialect; anything else, or any frame that is not plain
# (signed, bad CRC, an unexpected length, a partial frame), goes through pymavlink's parser.
# tests/test_fast_codec.py checks both against pymavlink.
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)   # pymavlink's CRC-16/MCRF4XX (fastcrc) when it has it


def _crc(buf: bytes) -> int:
    return _mcrf4xx(buf, 0xFFFF) if _mcrf4xx is not None else mavlink2.x25crc(buf).crc


class _FrameType:
    __slots__ = ("cls", "struct", "size", "extra", "arrays")

    def __init__(self, cls):
        self.cls, self.struct, self.size = cls, cls.unpacker, cls.unpacker.size
        self.extra = bytes((cls.crc_extra,))
        # wire order = declaration order for the two read here; arrays: (first index, length)
        assert list(cls.orders) == sorted(cls.orders), cls.msgname
        self.arrays = [(sum(cls.lengths[:i]), n) for i, n in enumerate(cls.lengths) if n > 1]


_READ = {t.cls.id: t for t in (_FrameType(mavlink2.MAVLink_hil_sensor_message),
                               _FrameType(mavlink2.MAVLink_hil_state_quaternion_message))}
_HDR = struct.Struct("<BBBBBBBHB")
_ACT = struct.Struct("<QQ16fB")      # HIL_ACTUATOR_CONTROLS wire order: time_usec, flags, controls[16], mode
_ACT_EXTRA = bytes((mavlink2.MAVLink_hil_actuator_controls_message.crc_extra,))
_ACT_ID = mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS


def read_plain_frames(data: bytes) -> tuple[list, int]:
    """The HIL_SENSOR / HIL_STATE_QUATERNION frames at the start of data (unsigned, CRC checked) as pymavlink
    message objects with their fields; -> (messages, bytes used). Stops at the first frame of another kind."""
    out, i, n = [], 0, len(data)
    while n - i >= 12 and data[i] == 253 and data[i + 2] == 0:
        mlen = data[i + 1]
        end = i + mlen + 12
        t = _READ.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if end > n or t is None or mlen > t.size:
            break
        if _crc(data[i + 1:end - 2] + t.extra) != data[end - 2] | (data[end - 1] << 8):
            break
        payload = data[i + 10:end - 2]
        v = list(t.struct.unpack(payload + bytes(t.size - mlen) if mlen < t.size else payload))
        for a, k in reversed(t.arrays):
            v[a:a + k] = [v[a:a + k]]
        out.append(t.cls(*v))
        i = end
    return out, i


def pack_actuator_controls(mav, time_usec: int, controls, mode: int, flags: int) -> bytes:
    """HIL_ACTUATOR_CONTROLS as pymavlink's hil_actuator_controls_encode(...).pack(mav) frames it (unsigned)."""
    payload = _ACT.pack(time_usec, flags, *controls, mode)
    k = len(payload.rstrip(b"\0"))
    if k < len(payload):
        payload = payload[:k or 1]        # MAVLink 2 cuts trailing zero bytes, keeps at least one
    frame = _HDR.pack(253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, _ACT_ID & 0xFFFF,
                      _ACT_ID >> 16) + payload
    return frame + struct.pack("<H", _crc(frame[1:] + _ACT_EXTRA))


@dataclass(frozen=True)
class HeliGeometry:
    """The PX4 parameters the mixing uses (defaults = params/px4_heli.toml, tail ESC airframe 10)."""
    angles_deg: tuple = (0.0, 140.0, 220.0)
    arms: tuple = (1.0, 1.0, 1.0)
    trims: tuple = (0.0, 0.0, 0.0)
    thr_curve: tuple = (1.0, 1.0, 1.0, 1.0, 1.0)
    pitch_curve: tuple = (-0.05, 0.0725, 0.2, 0.325, 0.45)
    yaw_cp_s: float = 0.0
    yaw_cp_o: float = 0.0
    yaw_th_s: float = 0.58
    yaw_sign: float = 1.0
    ch_motor1: int = 0
    ch_tail: int = 1
    ch_swash: tuple = (2, 3, 4)
    tail_is_servo: bool = False


def interpolate_n(x: float, ys) -> float:
    """PX4 math::interpolateN over points equally spaced on [0, 1]."""
    n = len(ys) - 1
    x = min(max(x, 0.0), 1.0)
    i = min(int(x * n), n - 1)
    f = x * n - i
    return ys[i] + f * (ys[i + 1] - ys[i])


def px4_heli_mix(g: HeliGeometry, roll: float, pitch: float, yaw: float, thrust: float, spoolup: float) -> list:
    """PX4 ActuatorEffectivenessHelicopter::updateSetpoint, then PX4's output clipping."""
    throttle = interpolate_n(thrust, g.thr_curve) * spoolup
    collective = interpolate_n(thrust, g.pitch_curve)
    tail = yaw * g.yaw_sign + abs(collective - g.yaw_cp_o) * g.yaw_cp_s + throttle * g.yaw_th_s
    c = [0.0] * 16
    c[g.ch_motor1] = min(max(throttle, 0.0), 1.0)
    c[g.ch_tail] = min(max(tail, -1.0 if g.tail_is_servo else 0.0), 1.0)
    for i, ch in enumerate(g.ch_swash):
        a = math.radians(g.angles_deg[i])
        s = collective + pitch * math.cos(a) * g.arms[i] - roll * math.sin(a) * g.arms[i] + g.trims[i]
        c[ch] = min(max(s, -1.0), 1.0)
    return c


def invert_curve(y: float, ys) -> float:
    """x in [0, 1] with interpolate_n(x, ys) = y (increasing curve, clamped)."""
    n = len(ys) - 1
    if y <= ys[0]:
        return 0.0
    if y >= ys[-1]:
        return 1.0
    for i in range(n):
        if y <= ys[i + 1]:
            return (i + (y - ys[i]) / (ys[i + 1] - ys[i])) / n
    return 1.0


def euler_from_quat(w, x, y, z):
    """ZYX Euler angles (phi, theta, psi) of a body-to-NED quaternion."""
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


@dataclass
class Plan:
    t_arm_s: float = 0.5
    spoolup_s: float = 4.0          # COM_SPOOLUP_TIME
    t_climb_s: float = 6.5          # after spool-up and the governor settling
    climb_s: float = 4.0
    hover_alt_m: float = 2.0        # CG height above the ground plane (NED z = -2)
    hover_s: float = 32.0
    descent_m_s: float = 0.4
    ground_alt_m: float = 0.22      # CG height resting on the skids (touch-down detection)

    @property
    def t_hover_s(self) -> float:
        return self.t_climb_s + self.climb_s

    @property
    def t_descend_s(self) -> float:
        return self.t_hover_s + self.hover_s


@dataclass
class Gains:
    """Loop gains in physical units (poles placed on Kim & Tilbury's eq. 32 / eq. 25 plants with Table III,
    the numbers heli_sitl.pilot.design_gains gives: attitude wn 6 rad/s zeta 0.8, altitude 1.5 rad/s) and the
    physical scaling of this airframe's PX4 outputs (params/px4_heli.toml [physical]): the autopilot's tuning."""
    # trim (hover): collective rad at rest, tail pitch rad
    delta_o_hover: float = 0.021615
    delta_psi_hover: float = 0.081169
    roll_kp: float = 0.029          # m / rad
    roll_kd: float = 0.00222        # m / (rad/s)
    pitch_kp: float = 0.0468
    pitch_kd: float = 0.00696
    att_ki: float = 0.02            # m / (rad s)
    yaw_kp: float = 0.297           # rad / rad
    yaw_ki: float = 0.297
    yaw_ff: float = 3.755           # tail pitch per collective (K_m / M_delta_psi)
    alt_k1: float = 0.75            # (m/s) per m
    alt_k2: float = 3.0             # (m/s^2) per (m/s)
    alt_ki: float = 1.35
    thrust_slope_n_per_rad: float = 616.4
    mass_kg: float = 1.36
    pos_k1: float = 0.35
    pos_k2: float = 1.4
    max_tilt_rad: float = math.radians(3.0)
    max_climb_m_s: float = 0.6
    # PX4 output scaling (px4_heli.toml [physical]) used to turn delta into torque / thrust setpoints
    collective_deg_per_unit: float = 20.0
    cyclic_m_per_unit: float = 0.008
    tail_esc_full_deg: float = 15.0
    tail_esc_exponent: float = 2.0


@dataclass
class Log:
    sensors: int = 0
    answers: int = 0
    time_violations: int = 0        # time_usec not strictly increasing
    step_violations: int = 0        # in lockstep, time advanced by other than one frame
    other_msgs: int = 0
    states: int = 0
    first_time_usec: int | None = None
    last_time_usec: int | None = None
    frame_us: int | None = None
    landed_t_s: float | None = None
    unanswered: int = 0             # sensors read and not answered (boot, or skipped for a newer one)
    boot_unanswered: int = 0        # of these, during the boot
    per_answer: list = field(default_factory=list)   # sensors read since the previous answer, per answer
    samples: list = field(default_factory=list)   # (t_s, alt_m, phi, theta, psi) every 25 sensors


class Px4TestAutopilot:
    """Client of the sim's HIL TCP port. ``answer_delay_s``: sleep before each answer (a slow autopilot)."""

    def __init__(self, port: int, host: str = "127.0.0.1", *, geometry: HeliGeometry = HeliGeometry(),
                 plan: Plan = Plan(), gains: Gains = Gains(), answer_delay_s: float = 0.0,
                 state_interval_us: int = 4000, home_alt_m: float = 488.0, max_sensors: int | None = None,
                 system_id: int = 1, junk=None, junk_per_answer: int = 0, boot_reads: int = 45,
                 answer_newest: bool = True, boot_stall_s: float = 0.0):
        self.addr = (host, port)
        self.g = geometry
        self.plan = plan
        self.k = gains
        self.answer_delay_s = answer_delay_s
        self.state_interval_us = state_interval_us
        self.home_alt_m = home_alt_m
        self.max_sensors = max_sensors
        self.boot_reads = int(boot_reads)
        self.answer_newest = bool(answer_newest)
        self.boot_stall_s = float(boot_stall_s)    # after the boot reads PX4 stalls this long (modules starting)
        self._since_answer = 0
        self.junk = iter(junk) if junk is not None else None     # byte chunks to send before answers
        self.junk_per_answer = junk_per_answer
        self.junk_sent = 0
        self.log = Log()
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.mav.robust_parsing = True
        self.sock: socket.socket | None = None
        self.state = None       # latest HIL_STATE_QUATERNION
        self.home_ne = None
        self.i_alt = self.i_roll = self.i_pitch = self.i_yaw = 0.0
        self.psi_ref = None
        self.armed = False
        self.done = False
        self._t_ground = None
        self._stop = False

    # ------------------------------------------------------------------------------ transport
    def connect(self, timeout_s: float = 10.0) -> None:
        t_end = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.create_connection(self.addr, timeout=1.0)
                break
            except OSError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(5.0)
        self._send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_HELICOPTER, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                                             mavlink2.MAV_STATE_STANDBY))
        self._send(self.mav.command_long_encode(0, 0, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                                                self.state_interval_us, 0, 0, 0, 0, 0))

    def _send(self, msg) -> None:
        self.sock.sendall(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def _send_actuators(self, time_usec: int, controls, mode: int) -> None:
        self.sock.sendall(pack_actuator_controls(self.mav, time_usec, controls, mode, LOCKSTEP_FLAG))
        self.mav.seq = (self.mav.seq + 1) % 256

    def _parse(self, data: bytes) -> list:
        """Messages in data: the plain hot frames read here while pymavlink has nothing pending, the rest
        (and everything after the first other frame) by pymavlink."""
        msgs: list = []
        if self.mav.buf_len() == 0:
            msgs, used = read_plain_frames(data)
            if used == len(data):
                return msgs
            data = data[used:]
        return msgs + (self.mav.parse_buffer(data) or [])

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None

    def stop(self) -> None:
        self._stop = True

    # ----------------------------------------------------------------------------- controller
    def _controls(self, t_s: float) -> tuple[list, int]:
        p, k = self.plan, self.k
        if t_s < p.t_arm_s or self.done or self.state is None:
            return [0.0] * 16, 0
        s = self.state
        phi, theta, psi = euler_from_quat(*s.attitude_quaternion)
        if self.psi_ref is None:
            self.psi_ref = psi
        alt = s.alt / 1000.0 - self.home_alt_m
        climb = -s.vz / 100.0
        lat, lon = s.lat * 1e-7, s.lon * 1e-7
        n = math.radians(lat) * 6378137.0
        e = math.radians(lon) * 6378137.0 * math.cos(math.radians(lat))
        if self.home_ne is None:
            self.home_ne = (n, e)
        n -= self.home_ne[0]
        e -= self.home_ne[1]
        vn, ve = s.vx / 100.0, s.vy / 100.0
        dt = (self.log.frame_us or 4000) * 1e-6
        spool = min(max((t_s - p.t_arm_s) / p.spoolup_s, 0.0), 1.0)
        airborne = alt > p.ground_alt_m + 0.05
        # --- altitude setpoint from the plan
        climb_ff = 0.0
        if t_s < p.t_climb_s:
            alt_sp = None
        elif t_s < p.t_hover_s:
            f = (t_s - p.t_climb_s) / p.climb_s
            h = p.hover_alt_m - p.ground_alt_m
            alt_sp = p.ground_alt_m + h * (3 * f * f - 2 * f * f * f)
            climb_ff = h * (6 * f - 6 * f * f) / p.climb_s
        elif t_s < p.t_descend_s:
            alt_sp = p.hover_alt_m
        else:
            alt_sp = max(p.hover_alt_m - p.descent_m_s * (t_s - p.t_descend_s), p.ground_alt_m - 0.3)
            climb_ff = -p.descent_m_s if alt_sp > p.ground_alt_m - 0.3 else 0.0
        # --- touch-down: on the ground after the descent -> cut and disarm
        if t_s > p.t_descend_s and alt < p.ground_alt_m + 0.03 and abs(climb) < 0.1:
            if self._t_ground is None:
                self._t_ground = t_s
            elif t_s - self._t_ground > 0.5:
                self.done = True
                self.log.landed_t_s = t_s
                return [0.0] * 16, 0
        else:
            self._t_ground = None
        # --- vertical: climb-rate cascade -> collective (eq. 20 thrust slope)
        if alt_sp is None:
            d_o = math.radians(-1.0)
            self.i_alt = 0.0
        else:
            climb_cmd = min(max(climb_ff + k.alt_k1 * (alt_sp - alt), -p.descent_m_s - 0.2), k.max_climb_m_s)
            c_err = climb_cmd - climb
            self.i_alt = min(max(self.i_alt + c_err * dt, -2.0), 2.0)
            a_up = min(max(k.alt_k2 * c_err + k.alt_ki * self.i_alt, -3.0), 3.0)
            tilt = max(0.5, math.cos(phi) * math.cos(theta))
            d_o = k.delta_o_hover + k.mass_kg * ((9.80665 + a_up) / tilt - 9.80665) / k.thrust_slope_n_per_rad
        # --- horizontal: position -> tilt about level
        theta_sp = phi_sp = 0.0
        if airborne:
            vn_cmd, ve_cmd = -k.pos_k1 * n, -k.pos_k1 * e
            an, ae = k.pos_k2 * (vn_cmd - vn), k.pos_k2 * (ve_cmd - ve)
            cps, sps = math.cos(psi), math.sin(psi)
            a_fwd, a_right = cps * an + sps * ae, -sps * an + cps * ae
            theta_sp = min(max(-a_fwd / 9.81, -k.max_tilt_rad), k.max_tilt_rad)
            phi_sp = min(max(a_right / 9.81, -k.max_tilt_rad), k.max_tilt_rad)
        e_phi, e_theta = phi_sp - phi, theta_sp - theta
        e_psi = math.atan2(math.sin(self.psi_ref - psi), math.cos(self.psi_ref - psi))
        if airborne:
            self.i_roll = min(max(self.i_roll + e_phi * dt, -0.2), 0.2)
            self.i_pitch = min(max(self.i_pitch + e_theta * dt, -0.2), 0.2)
            self.i_yaw = min(max(self.i_yaw + e_psi * dt, -0.5), 0.5)
        d_phi = k.roll_kp * e_phi - k.roll_kd * s.rollspeed + k.att_ki * self.i_roll
        d_theta = k.pitch_kp * e_theta - k.pitch_kd * s.pitchspeed + k.att_ki * self.i_pitch
        d_psi = k.delta_psi_hover + k.yaw_ff * (d_o - k.delta_o_hover) + k.yaw_kp * e_psi + k.yaw_ki * self.i_yaw
        if not airborne and alt_sp is None:
            d_phi = d_theta = 0.0
            d_psi = k.delta_psi_hover * spool
        # --- delta -> PX4 normalised setpoints (this airframe's output scaling), then PX4's mixing
        roll = min(max(d_phi / k.cyclic_m_per_unit, -1.0), 1.0)
        pitch = min(max(d_theta / k.cyclic_m_per_unit, -1.0), 1.0)
        coll = math.degrees(d_o) / k.collective_deg_per_unit
        thrust = invert_curve(coll, self.g.pitch_curve)
        tail = (max(math.degrees(d_psi), 0.0) / k.tail_esc_full_deg) ** (1.0 / k.tail_esc_exponent)
        # the yaw setpoint that gives this tail output after the mixing's throttle feed-forward
        # (CA_HELI_YAW_CP_S is 0 in this airframe)
        throttle = interpolate_n(thrust, self.g.thr_curve) * spool
        yaw = (tail - throttle * self.g.yaw_th_s) * self.g.yaw_sign
        return px4_heli_mix(self.g, roll, pitch, yaw, thrust, spool), ARMED

    # ------------------------------------------------------------------------------------ run
    def _on_sensor(self, m) -> bool:
        """Read one HIL_SENSOR (PX4's receive side: the clock). True if it may be answered (boot is over)."""
        lg = self.log
        t_us = int(m.time_usec)
        if lg.last_time_usec is not None:
            if t_us <= lg.last_time_usec:
                lg.time_violations += 1
            elif lg.frame_us is None:
                lg.frame_us = t_us - lg.last_time_usec
            elif t_us - lg.last_time_usec != lg.frame_us:
                lg.step_violations += 1
        else:
            lg.first_time_usec = t_us
        lg.last_time_usec = t_us
        lg.sensors += 1
        self._since_answer += 1
        if lg.sensors <= self.boot_reads:
            lg.unanswered += 1
            lg.boot_unanswered += 1
            if lg.sensors == self.boot_reads and self.boot_stall_s > 0:
                time.sleep(self.boot_stall_s)      # the sim keeps sending: they queue in the socket
            return False
        return True

    def _answer(self, m) -> None:
        """PX4's send side: one HIL_ACTUATOR_CONTROLS stamped with the clock (the sensor m's time)."""
        lg = self.log
        t_us = int(m.time_usec)
        t_s = t_us * 1e-6
        controls, mode = self._controls(t_s)
        if self.answer_delay_s > 0:
            time.sleep(self.answer_delay_s)
        if self.junk is not None:          # garbage in the same stream, just before the answer
            for _ in range(self.junk_per_answer):
                chunk = next(self.junk, None)
                if chunk is None:
                    self.junk = None
                    break
                self.sock.sendall(chunk)
                self.junk_sent += len(chunk)
        self._send_actuators(t_us, controls, mode)
        lg.answers += 1
        lg.per_answer.append(self._since_answer)
        self._since_answer = 0
        if lg.answers % 25 == 0 and self.state is not None:
            s = self.state
            phi, theta, psi = euler_from_quat(*s.attitude_quaternion)
            lg.samples.append((t_s, s.alt / 1000.0 - self.home_alt_m, phi, theta, psi))

    def run(self, until_landed: bool = True, timeout_s: float = 120.0) -> Log:
        """Serve until landed (or max_sensors, stop(), the sim closing, or timeout_s of wall time)."""
        if self.sock is None:
            self.connect()
        t_end = time.monotonic() + timeout_s
        try:
            while not self._stop and time.monotonic() < t_end:
                try:
                    data = self.sock.recv(65536)
                except socket.timeout:
                    continue
                except OSError:
                    break
                if not data:
                    break
                newest = None
                for m in self._parse(data):
                    t = m.get_type()
                    if t == "HIL_SENSOR":
                        if self._on_sensor(m):
                            if not self.answer_newest:
                                self._answer(m)
                            else:
                                if newest is not None:
                                    self.log.unanswered += 1      # skipped: a newer one came with it
                                newest = m
                        if self.max_sensors is not None and self.log.sensors >= self.max_sensors:
                            break
                    elif t == "HIL_STATE_QUATERNION":
                        self.state = m
                        self.log.states += 1
                    else:
                        self.log.other_msgs += 1
                if newest is not None:
                    self._answer(newest)
                if until_landed and self.done and self.log.landed_t_s is not None:
                    if self.log.last_time_usec * 1e-6 > self.log.landed_t_s + 1.0:
                        break
                if self.max_sensors is not None and self.log.sensors >= self.max_sensors:
                    break
        finally:
            self.close()
        return self.log


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=4560)
    ap.add_argument("--delay", type=float, default=0.0, help="seconds to sleep before each answer")
    ap.add_argument("--max-sensors", type=int, default=None)
    ap.add_argument("--hover-s", type=float, default=32.0)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--boot-reads", type=int, default=45, help="sensors read before the first answer (PX4 boot)")
    a = ap.parse_args(argv)
    pilot = Px4TestAutopilot(a.port, a.host, answer_delay_s=a.delay, max_sensors=a.max_sensors,
                          plan=Plan(hover_s=a.hover_s), boot_reads=a.boot_reads)
    pilot.connect(timeout_s=30.0)
    t0 = time.perf_counter()
    lg = pilot.run(timeout_s=a.timeout)
    wall = time.perf_counter() - t0
    print(f"sensors {lg.sensors} answers {lg.answers} time_violations {lg.time_violations} "
          f"step_violations {lg.step_violations} landed_t_s {lg.landed_t_s} wall {wall:.2f} s "
          f"({lg.sensors / wall:.0f} steps/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
