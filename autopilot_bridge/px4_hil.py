"""PX4's simulator MAVLink API (HIL over TCP): the simulator listens on 127.0.0.1:4560, PX4 connects.

sim -> PX4, per frame of the loop (docs/bridge.md):
- HIL_SENSOR (107) every frame, id 0, time_usec = sim time (strictly increasing: it drives PX4's clock);
  accel = specific force FRD m/s^2, gyro rad/s FRD, mag gauss FRD, abs/diff pressure hPa, pressure_alt m,
  temperature degC; fields_updated 0x1BFF (accel 0x7, gyro 0x38, mag 0x1C0, baro 0x1A00) or 0x1FFF with
  differential pressure. PX4 clips accel at +-16 g and gyro at +-2000 deg/s: so do we.
- HIL_GPS (113) on GPS frames (lat/lon degE7, alt mm, eph/epv cm, vel/vn/ve/vd cm/s, cog cdeg,
  time_usec in Unix microseconds = ``unix_epoch_s`` + sim time: deterministic).
- HIL_STATE_QUATERNION (115, ground truth) at the interval PX4 asks with SET_MESSAGE_INTERVAL (default 50 Hz).
- RC_CHANNELS (65, the RC path PX4 reads) at ``rc_hz`` while an RC source gives channels.
- HEARTBEAT at 1 Hz of sim time.

PX4 -> sim: HIL_ACTUATOR_CONTROLS (93): controls[16] as mapped by PWM_MAIN_FUNCn (motor 0..1, servos -1..1),
mode bit 128 = armed, flags bit 0 (value 1) = lockstep. The mixer file (params/px4_heli.toml) inverts
PX4's helicopter mixing into (delta, throttle).

Lockstep as PX4's own simulators run it (PX4's simulator_mavlink, learnt from its source): PX4 sets its clock
from each HIL_SENSOR and sends one HIL_ACTUATOR_CONTROLS whenever its outputs are new, stamped with that
clock, i.e. it answers the newest sensor it has read. While it boots it reads sensors and answers none (its
outputs are not running yet); when several sensors arrive together it answers once, for the newest. So the sim
does not count sensors against answers (that deadlocks at PX4's boot: 45 sent, 1 answer, both wait): until
the first HIL_ACTUATOR_CONTROLS with the lockstep flag the loop sends sensors on its own in real time; after
it, the loop steps on each answer to its newest HIL_SENSOR and otherwise waits. An answer stamped with the time
of an older sensor of this connection (the backlog of the boot, or a second answer to a sensor already
stepped on) updates the controls but does not step: the answer to the newest is on its way, and once it is in,
one sensor is in flight per answer (counted ``actuator_stale``). An answer with any other stamp steps, so a
client with its own clock cannot stall the loop.

A disconnect (PX4 restart) drops the clock and the loop carries on sending sensors until the next PX4
connects; the new one is served from the current sim time (time keeps increasing), the simulation is not
restarted. While no PX4 is connected, the last controls are held for ``loss_hold_s`` of sim time (``serve
--px4-loss-hold``, default 1 s, as an RC receiver holds its last pulses), then the default command takes
over (disarmed: motor off, swashplate neutral), the failsafe.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot_bridge import px4_frames, px4_kernels as kernels
from autopilot_bridge.px4_kernels import _geodetic, _pose, _quat_from_euler  # noqa: F401 (the compiled pose)
from autopilot_bridge.link import MavLink, Packer, RateLimiter, i16 as _i16, i32 as _i32, mavlink2, u16 as _u16
from heli_sitl.basics import DEFAULT_HOME
from heli_sitl.frames import home_ecef
from heli_sitl.limits import clamp_counted
from heli_sitl.loop import Command, Frame
from heli_sitl.state import O, S

DEFAULT_URI = "tcpin:127.0.0.1:4560"
FIELDS_IMU_BARO_MAG = 0x1BFF
FIELDS_WITH_DIFF_PRESSURE = 0x1FFF
ACCEL_CLIP_M_S2 = 16 * 9.80665
GYRO_CLIP_RAD_S = math.radians(2000.0)
G0 = 9.80665
UINT16_MAX = 65535
MODE_FLAG_ARMED = 128          # MAV_MODE_FLAG_SAFETY_ARMED
LOCKSTEP_FLAG = 1              # HIL_ACTUATOR_CONTROLS.flags bit 0


_X, _Y, _Z, _VX, _VY, _VZ = S["x"], S["y"], S["z"], S["vx"], S["vy"], S["vz"]
_PHI, _THETA, _PSI, _P, _Q, _R = S["phi"], S["theta"], S["psi"], S["p"], S["q"], S["r"]
_SF = (O["sf_x"], O["sf_y"], O["sf_z"])
_MG = 1000.0 / G0


for _a, _b in ((_PHI, _PSI), (_P, _R), (_X, _Z), (_VX, _VZ), (_SF[0], _SF[2])):
    assert _b == _a + 2, "px4_kernels.encode_state_sensor reads these state/output triples as consecutive"


class ActuatorRecord:
    """One HIL_ACTUATOR_CONTROLS as the compiled scanner decodes it (px4_kernels.scan_actuators): the fields
    the bridge reads, the controls already range-checked (clamped to -1..1, counts kept), no pymavlink object."""

    __slots__ = ("time_usec", "controls", "mode", "flags", "clamped", "bad")

    def __init__(self, time_usec: int, controls: np.ndarray, mode: int, flags: int, clamped: int, bad: int):
        self.time_usec, self.controls, self.mode, self.flags = time_usec, controls, mode, flags
        self.clamped, self.bad = clamped, bad

    @staticmethod
    def get_type() -> str:
        return "HIL_ACTUATOR_CONTROLS"


_SENSOR = Packer(mavlink2.MAVLink_hil_sensor_message)
_STATE = Packer(mavlink2.MAVLink_hil_state_quaternion_message)


def warm_up() -> None:
    """Compile (or load from the cache) this module's kernels before the loop runs."""
    g = HomeGeodetic(0.0, 0.0, 0.0)
    _pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g.o, g.r)
    kernels.warm_up()


class HomeGeodetic:
    """heli_sitl.frames.ned_to_geodetic around one fixed home: the home's ECEF point and NED->ECEF rotation
    (frames.home_ecef) computed once, then frames.geodetic_about (the same function, so the same numbers);
    HIL_STATE_QUATERNION needs it every frame (250 Hz)."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float):
        self.o, self.r = home_ecef(lat0_deg, lon0_deg, alt0_m)

    def __call__(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        return _geodetic(float(n), float(e), float(d), self.o, self.r)


@dataclass
class Px4Counters:
    actuator_msgs: int = 0
    actuator_rejected: int = 0   # wrong length or a non-finite control
    actuator_unsolicited: int = 0  # a further answer before the loop stepped (read together: one step)
    actuator_stale: int = 0      # an answer to an older sensor of the connection: controls used, no step
    actuator_clamped: int = 0    # controls outside -1..1, clamped (heli_sitl.limits)
    sensors_sent: int = 0
    gps_sent: int = 0
    state_sent: int = 0
    rc_sent: int = 0
    reconnects: int = 0
    loss_holds: int = 0          # PX4 lost with controls in force: the last command held (loss_hold_s)
    loss_failsafes: int = 0      # ... and then given up for the default command (motor off)
    ignored_msgs: int = 0        # valid MAVLink we do not handle

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class HilState:
    """Per-connection lockstep state (reset when PX4 reconnects)."""
    generation: int = -1
    lockstep: bool = False        # PX4 announced lockstep and answered once
    n_sent: int = 0               # HIL_SENSOR sent on this connection
    n_answers: int = 0            # HIL_ACTUATOR_CONTROLS accepted on this connection
    answer_in: bool = False       # an answer came in since the newest HIL_SENSOR was sent: the loop may step
    steps_on_answer: int = 0      # sensors sent after an answer (in lockstep: every one)
    controls: np.ndarray | None = None
    mode: int = 0
    last_sensor_usec: int = -1    # the newest HIL_SENSOR sent on this connection
    first_sensor_usec: int = -1
    heartbeat_seen: bool = False
    state_interval_us: int = 20000
    next_state_us: int = 0
    msgs: list = field(default_factory=list)

    def sensor_sent(self, time_usec: int) -> None:
        """A HIL_SENSOR stamped time_usec went out whole on this connection: an answer from now on may step."""
        self.last_sensor_usec = time_usec
        if self.first_sensor_usec < 0:
            self.first_sensor_usec = time_usec
        self.n_sent += 1
        if self.answer_in:
            self.steps_on_answer += 1
        self.answer_in = False


class Px4HilBridge:
    """The PX4 HIL participant of the SITL loop (heli_sitl.loop.Participant).

    ``mixer``: has ``actuators_to_delta(controls (16,)) -> (delta (4,), throttle)`` (autopilot_bridge.swashplate
    .Px4HeliMixer). ``rc_source(t_s) -> pwm (16,) | None`` gives the channels sent as RC_CHANNELS.
    ``home``: (lat_deg, lon_deg, alt_m) of the NED origin. ``unix_epoch_s``: wall time that sim time 0 maps to
    in HIL_GPS (injected, so runs are reproducible). ``loss_hold_s``: how long (sim time) the last command is
    held after PX4 is lost (0: the default command at once). ``lockstep_pacing``: whether the loop runs in
    lockstep (the status line says "lockstep" only then; under real-time pacing PX4's answers do not hold it).
    """

    name = "px4"

    def __init__(self, link: MavLink, mixer, *, home=DEFAULT_HOME,
                 rc_source: Callable[[float], np.ndarray | None] | None = None, rc_hz: float = 50.0,
                 unix_epoch_s: float = 1.7e9, with_diff_pressure: bool = False, loss_hold_s: float = 1.0,
                 lockstep_pacing: bool = True):
        if not (math.isfinite(loss_hold_s) and 0.0 <= loss_hold_s <= 60.0):
            raise ValueError(f"loss_hold_s {loss_hold_s!r}: expected 0..60 s")
        self.link = link
        self.loss_hold_s = float(loss_hold_s)
        self.lockstep_pacing = bool(lockstep_pacing)
        self._last_cmd: Command | None = None    # the last command PX4 gave (held after a loss)
        self._lost_t: float | None = None
        self.mixer = mixer
        self.home = tuple(float(v) for v in home)
        self._geodetic = HomeGeodetic(*self.home)
        self.rc_source = rc_source
        self.unix_epoch_us = int(round(unix_epoch_s * 1e6))
        self.fields_updated = FIELDS_WITH_DIFF_PRESSURE if with_diff_pressure else FIELDS_IMU_BARO_MAG
        self.counters = Px4Counters()
        self.hil = HilState()
        self._hb = RateLimiter(1.0)
        self._rc = RateLimiter(1.0 / rc_hz)
        self._mav = link.mav  # encoder; refreshed on reconnect
        link.fast_decode(mavlink2.MAVLink_hil_actuator_controls_message)   # one per lockstep step
        # compiled per-frame paths (px4_kernels; unsigned links only, a signed link keeps the checked Python path)
        kernels.warm_up()
        link.fast_scan = self._scan
        self._rec_ctrl = np.zeros((kernels.MAX_RECORDS, 16))
        self._rec_i = np.zeros((kernels.MAX_RECORDS, 7), np.int64)
        self._mix = kernels.mixer_config(mixer)
        self._u = np.zeros(5)
        self._tx = np.zeros(kernels.TX_BYTES, np.uint8)
        self._tx_view = memoryview(self._tx)
        self._tx_hdr = np.zeros(kernels.N_HDR, np.int64)
        self._tx_hdr[kernels.X_PHI:] = (_PHI, _P, _X, _VX, _SF[0])
        self._geo = np.concatenate([self._geodetic.o, self._geodetic.r])
        # whole steady lockstep frames in one compiled call (SitlLoop.run decides when; px4_frames)
        px4_frames.warm_up()
        self.frame_kernel = px4_frames.FrameKernel(self)

    # --------------------------------------------------------------------------------- incoming
    def _check_generation(self) -> None:
        g = self.link.generation
        if g != self.hil.generation:
            if self.link.counters.connects > 1 and self.link.connected:
                self.counters.reconnects += 1
            self.hil = HilState(generation=g)
            self._hb.next_t = -1.0

    def poll(self, t_s: float) -> None:
        msgs = self.link.poll()
        self._check_generation()
        for m in msgs:  # handled even when the peer has just closed: its last answer counts
            t = m.get_type()
            if t == "HIL_ACTUATOR_CONTROLS":
                self._on_actuators(m)
            elif t == "HEARTBEAT":
                self.hil.heartbeat_seen = True
            elif t == "COMMAND_LONG":
                self._on_command(m)
            else:
                self.counters.ignored_msgs += 1
        if not self.link.connected:
            self.hil.lockstep = False

    def _scan(self, arr: np.ndarray, n: int, out: list) -> tuple[int, int]:
        """link.fast_scan: the HIL_ACTUATOR_CONTROLS frames at the start of a read, compiled, as ActuatorRecord."""
        k = kernels.scan_actuators(arr, n, self._rec_i, self._rec_ctrl)
        if not k:
            return 0, 0
        ri = self._rec_i[:k].tolist()
        ctrl = self._rec_ctrl
        for j in range(k):
            r = ri[j]
            out.append(ActuatorRecord(r[6] & 0xFFFFFFFFFFFFFFFF, ctrl[j].copy(), r[0], r[1], r[2], r[3]))
        return ri[k - 1][5], k

    def _on_actuators(self, m) -> None:
        if type(m) is ActuatorRecord:       # decoded and range-checked by the compiled scanner
            ok = m.bad == 0
            c = m.controls
            if ok:
                self.counters.actuator_clamped += m.clamped
        else:
            c = m.controls
            try:
                n = len(c)
            except TypeError:
                n = 0
            ok = n == 16
            if ok:
                # the range policy shared with the RC and ArduPilot paths (heli_sitl.limits): clamp and count
                vals, clamped, bad = clamp_counted(c, -1.0, 1.0)
                ok = bad == 0
                if ok:
                    c = np.array(vals)
                    self.counters.actuator_clamped += clamped
        if not ok:
            self.counters.actuator_rejected += 1
            self.link.counters.rx_rejected += 1
            return
        self.counters.actuator_msgs += 1
        h = self.hil
        h.n_answers += 1
        t_us = m.time_usec
        if h.first_sensor_usec <= t_us < h.last_sensor_usec:
            self.counters.actuator_stale += 1      # the answer to an older sensor: the newest's is coming
        elif h.answer_in:
            self.counters.actuator_unsolicited += 1
        else:
            h.answer_in = True
        h.controls = c
        h.mode = int(m.mode)
        if int(m.flags) & LOCKSTEP_FLAG:
            h.lockstep = True

    def _on_command(self, m) -> None:
        if int(m.command) == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(m.param1) if math.isfinite(m.param1) else -1
            interval = m.param2
            ok = msg_id == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION and math.isfinite(interval)
            if ok:
                if interval < 0:
                    self.hil.state_interval_us = 0  # disabled
                elif interval == 0:
                    self.hil.state_interval_us = 20000
                else:
                    self.hil.state_interval_us = max(1, int(interval))
            result = mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_UNSUPPORTED
        else:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
        self.link.send(self.link.mav.command_ack_encode(int(m.command) & 0xFFFF, result))

    # --------------------------------------------------------------------------- loop protocol
    def holds_clock(self) -> bool:
        return self.link.connected and self.hil.lockstep

    def answered(self) -> bool:
        return self.hil.answer_in

    def wait(self, timeout_s: float) -> None:
        self.link.wait_readable(timeout_s)

    def command(self, t_s: float) -> Command | None:
        h = self.hil
        if self.link.connected and h.controls is not None:
            armed = bool(h.mode & MODE_FLAG_ARMED)
            if self._mix is not None:       # compiled: the same arithmetic (px4_kernels.mix_px4)
                u = self._u
                kernels.mix_px4(h.controls, armed, self._mix[0], self._mix[1], u)
                cmd = Command(u[:4].copy(), float(u[4]), "px4", armed)
            else:
                delta, throttle = self.mixer.actuators_to_delta(h.controls)
                throttle = float(throttle) if armed else 0.0
                cmd = Command(np.asarray(delta, dtype=float), min(max(throttle, 0.0), 1.0), "px4", armed)
            self._last_cmd, self._lost_t = cmd, None
            return cmd
        last = self._last_cmd       # PX4 lost (or restarted, not answering yet): hold, then the failsafe
        if last is None:
            return None
        if self._lost_t is None:
            self._lost_t = t_s
            self.counters.loss_holds += 1
        if t_s - self._lost_t < self.loss_hold_s:
            return Command(last.delta, last.throttle, "px4-hold", last.armed)
        self._last_cmd = None
        self.counters.loss_failsafes += 1
        return None

    # ------------------------------------------------------------------------------- recording
    def tap_channels(self) -> tuple[str, ...]:
        """The channels :meth:`tap` gives: ``actuators/N`` for the outputs the mixer reads (all 16 for a mixer
        that does not name them), ``actuators/armed``."""
        return tuple(n for _, n in self._tap_outputs()) + ("actuators/armed",)

    def _tap_outputs(self) -> list[tuple[int, str]]:
        cached = getattr(self, "_tap_cache", None)
        if cached is None or cached[0] is not self.mixer:
            m = self.mixer
            used = tuple(range(16))
            if m is not None and hasattr(m, "ch_motor1"):
                used = tuple(sorted({int(m.ch_motor1), int(m.ch_tail), *(int(c) for c in m.ch_swash)}))
            cached = self._tap_cache = (m, [(i, f"actuators/{i}") for i in used])
        return cached[1]

    def tap(self, frame: Frame) -> dict:
        """PX4's outputs behind this frame's command (HIL_ACTUATOR_CONTROLS after the bridge's clipping), while
        they drive the model."""
        c = self.hil.controls
        if frame.command.source != self.name or c is None:
            return {}
        out = {name: c[i] for i, name in self._tap_outputs()}
        out["actuators/armed"] = 1.0 if frame.command.armed else 0.0
        return out

    def status(self) -> dict:
        lc = self.link.counters
        if self.link.connected:
            state = "lockstep" if self.holds_clock() and self.lockstep_pacing else "connected"
        else:
            state = "hold" if self._last_cmd is not None and self._lost_t is not None else "waiting"
        return {"link": state, "rx": lc.rx_msgs, "tx": lc.tx_msgs, "rejects": lc.rx_rejects
                + self.counters.actuator_rejected, "reconnects": self.counters.reconnects}

    # -------------------------------------------------------------------------------- outgoing
    def sensor_values(self, frame: Frame) -> tuple:
        """The HIL_SENSOR fields in wire order (for link.send_values: no message object; the pymavlink reference is
        autopilot_bridge.testing.px4_encode_sensor)."""
        imu = frame.imu
        lim_a, lim_g = ACCEL_CLIP_M_S2, GYRO_CLIP_RAD_S
        ax, ay, az = imu.accel_frd.tolist()
        gx, gy, gz = imu.gyro_frd.tolist()
        mx, my, mz = imu.mag_frd_gauss.tolist()
        return (frame.time_usec,
                lim_a if ax > lim_a else (-lim_a if ax < -lim_a else ax),
                lim_a if ay > lim_a else (-lim_a if ay < -lim_a else ay),
                lim_a if az > lim_a else (-lim_a if az < -lim_a else az),
                lim_g if gx > lim_g else (-lim_g if gx < -lim_g else gx),
                lim_g if gy > lim_g else (-lim_g if gy < -lim_g else gy),
                lim_g if gz > lim_g else (-lim_g if gz < -lim_g else gz),
                mx, my, mz, float(imu.abs_pressure_hpa), float(imu.diff_pressure_hpa), float(imu.pressure_alt_m),
                float(imu.temperature_c), self.fields_updated, 0)

    def state_values(self, frame: Frame) -> tuple:
        """The HIL_STATE_QUATERNION fields in wire order (quaternion flattened), in scalars (the pymavlink reference
        is autopilot_bridge.testing.px4_encode_state)."""
        x = frame.state.tolist()
        g = self._geodetic
        qw, qx, qy, qz, lat, lon, alt = _pose(x[_PHI], x[_THETA], x[_PSI], x[_X], x[_Y], x[_Z], g.o, g.r)
        vn, ve, vd = x[_VX], x[_VY], x[_VZ]
        if frame.step is None:
            sfx, sfy, sfz = frame.imu.accel_frd.tolist()
        else:
            out = frame.step.out
            sfx, sfy, sfz = float(out[_SF[0]]), float(out[_SF[1]]), float(out[_SF[2]])
        spd = _u16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0)
        return (frame.time_usec, qw, qx, qy, qz, x[_P], x[_Q], x[_R],
                _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000.0), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100),
                spd, spd, _i16(sfx * _MG), _i16(sfy * _MG), _i16(sfz * _MG))

    def encode_gps(self, frame: Frame):
        g = frame.gps
        vn, ve, vd = (float(v) for v in g.v_ned)
        speed, cogf = kernels.gps_speed_cog(vn, ve)      # compiled: the frame loop's numbers (px4_frames)
        cog = UINT16_MAX if cogf < 0 else _u16(cogf)
        return self.link.mav.hil_gps_encode(
            self.unix_epoch_us + frame.time_usec, int(g.fix_type), _i32(g.lat_deg * 1e7), _i32(g.lon_deg * 1e7),
            _i32(g.alt_m * 1000.0), _u16(g.eph_m * 100.0), _u16(g.epv_m * 100.0), _u16(speed * 100.0),
            _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), cog, int(g.satellites), 0, 0)

    def encode_rc(self, t_s: float, pwm) -> object:
        ch = [UINT16_MAX] * 18
        n = 0
        for i, v in enumerate(pwm[:18]):
            if v is not None and math.isfinite(v):
                ch[i] = _u16(v)
                n = i + 1
        return self.link.mav.rc_channels_encode(int(t_s * 1000) & 0xFFFFFFFF, n, *ch, 255)

    def publish(self, frame: Frame) -> None:
        self._check_generation()
        link = self.link
        if not link.connected:
            return
        h = self.hil
        if self._hb.due(frame.t_s):
            link.heartbeat(*kernels.PX4_HEARTBEAT)     # the compiled frame loop sends the same
        if frame.time_usec <= h.last_sensor_usec:  # never: the loop's time is strictly increasing
            raise RuntimeError(f"HIL_SENSOR time_usec {frame.time_usec} not after {h.last_sensor_usec}")
        link.begin_batch()      # one write per frame: all of this frame's messages, HIL_SENSOR last
        if frame.gps is not None and link.send(self.encode_gps(frame)):
            self.counters.gps_sent += 1
        state_on = h.state_interval_us > 0 and frame.time_usec >= h.next_state_us
        if state_on:
            h.next_state_us = max(h.next_state_us + h.state_interval_us, frame.time_usec)
        rc = None
        if self.rc_source is not None and self._rc.due(frame.t_s):
            pwm = self.rc_source(frame.t_s)
            if pwm is not None:
                rc = self.encode_rc(frame.t_s, pwm)
        imu = frame.imu
        values = getattr(imu, "values", None)
        if rc is None and link.signing is None and values is not None and frame.step is not None:
            # compiled: HIL_STATE_QUATERNION and HIL_SENSOR packed by px4_kernels (the bytes Packer gives)
            mav, hdr = link.mav, self._tx_hdr
            hdr[0], hdr[1], hdr[2], hdr[3], hdr[4], hdr[5] = (frame.time_usec, mav.seq, mav.srcSystem,
                                                              mav.srcComponent, self.fields_updated, state_on)
            end = kernels.encode_state_sensor(frame.state, frame.step.out, values, self._geo, hdr, self._tx)
            a = int(hdr[kernels.H_STATE_END])
            if state_on and link.send_packed(bytes(self._tx_view[:a])):
                self.counters.state_sent += 1
            link.send_packed(bytes(self._tx_view[a:end]))
        else:
            if state_on and link.send_values(_STATE, self.state_values(frame)):
                self.counters.state_sent += 1
            if rc is not None and link.send(rc):
                self.counters.rc_sent += 1
            # HIL_SENSOR last: the autopilot answers it, everything else of this frame is already there
            link.send_values(_SENSOR, self.sensor_values(frame))
        if link.end_batch() and link.connected:
            self.counters.sensors_sent += 1
            h.sensor_sent(frame.time_usec)
        else:
            h.lockstep = False
