"""Ground-station link: telemetry out (default udpout 127.0.0.1:14550), RC in.

Out (sim time; ``telemetry_hz`` frames of the loop carry the fast group):
- fast group, every telemetry frame: ATTITUDE, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, VFR_HUD
- GPS_RAW_INT on every GPS frame of the loop (the GPS rate)
- 1 Hz: HEARTBEAT (MAV_TYPE_HELICOPTER, component 1), SYS_STATUS, HOME_POSITION, EXTENDED_SYS_STATE.
  SYS_STATUS: present/enabled = the simulated sensors and the RC receiver; health = every subsystem healthy
  except the RC receiver while no RC is live (a health bit 0 means an error: a GCS reads a missing geofence
  health bit as "fence breach").
- PARAM_VALUE: the sim's own airframe parameters (heli_sitl.params, REAL32, read-only), all of them after
  PARAM_REQUEST_LIST (``params_per_frame`` a frame), one after PARAM_REQUEST_READ (by name or index), the
  unchanged value after PARAM_SET (the parameter protocol's refusal).
- FILE_TRANSFER_PROTOCOL: no files are served; every request gets the FTP protocol's NAK (sequence + 1,
  the request's session and opcode, size 1, the error: FileNotFound for reads of a path, FileProtected for
  writes, InvalidSession for a session that was never opened, UnknownCommand otherwise); TerminateSession
  and ResetSessions are ACKed (there is nothing to end).

In: RC_CHANNELS_OVERRIDE (70) and RC_CHANNELS (65) as RC input, accepted only from ``rc_sysids``
(default {255}, the GCS system id ArduPilot accepts) and, for overrides, addressed to our system id (or 0).
Overrides follow the MAVLink rules: channels 1-8 UINT16_MAX = ignore, 0 = release; channels 9-18 0 or
UINT16_MAX = ignore, UINT16_MAX-1 = release (released channels go back to neutral). Channels expire
``rc_timeout_s`` (default 3 s, like ArduPilot) after the last accepted frame, so a sender repeats them.
Requests (parameters, FTP) are answered when addressed to our system id (or 0). Everything else is counted
and ignored; nothing here raises on what arrives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot_bridge.link import MavLink, RateLimiter, i16 as _i16, i32 as _i32, mavlink2, u16 as _u16
from heli_sitl.basics import DEFAULT_HOME
from heli_sitl.frames import ned_to_geodetic
from heli_sitl.loop import Command, Frame
from heli_sitl.state import S

DEFAULT_URI = "udpout:127.0.0.1:14550"
UINT16_MAX = 65535
N_RC = 18

SENSORS_PRESENT = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | mavlink2.MAV_SYS_STATUS_SENSOR_GPS)
ALL_SUBSYSTEMS = 0
for _bit in mavlink2.enums["MAV_SYS_STATUS_SENSOR"]:
    if _bit < (1 << 32) and _bit & (_bit - 1) == 0:      # the single-bit values (not ENUM_END)
        ALL_SUBSYSTEMS |= _bit

# MAVLink parameter ids are at most 16 characters: the airframe field name in capitals, these four shortened
PARAM_ID_SHORT = {"k_g_n_m_s_per_rad": "K_G_NMS_PER_RAD", "m_delta_psi_n_m_per_deg": "M_DPSI_NM_PER_DG",
                  "droop_rad_s_per_n_m": "DROOP_RADS_PERNM", "pitch_relief_rad_per_n": "PITCH_RELIEF_RPN"}

# MAVLink FTP (FILE_TRANSFER_PROTOCOL payload): opcodes and error codes of the protocol
FTP_TERMINATE, FTP_RESET, FTP_LIST, FTP_OPEN_RO, FTP_READ = 1, 2, 3, 4, 5
FTP_CREATE, FTP_WRITE, FTP_REMOVE, FTP_MKDIR, FTP_RMDIR, FTP_OPEN_WO, FTP_TRUNCATE, FTP_RENAME = range(6, 14)
FTP_CRC32, FTP_BURST_READ = 14, 15
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_PROTECTED, FTP_ERR_FILE_NOT_FOUND = 4, 7, 9, 10
FTP_NAK_ERROR = {FTP_LIST: FTP_ERR_FILE_NOT_FOUND, FTP_OPEN_RO: FTP_ERR_FILE_NOT_FOUND,
                 FTP_CRC32: FTP_ERR_FILE_NOT_FOUND, FTP_READ: FTP_ERR_INVALID_SESSION,
                 FTP_BURST_READ: FTP_ERR_INVALID_SESSION, FTP_WRITE: FTP_ERR_INVALID_SESSION,
                 **{op: FTP_ERR_FILE_PROTECTED for op in (FTP_CREATE, FTP_REMOVE, FTP_MKDIR, FTP_RMDIR,
                                                         FTP_OPEN_WO, FTP_TRUNCATE, FTP_RENAME)}}


def param_table(params) -> list[tuple[str, float]]:
    """(MAVLink param id, value) of every airframe parameter, in the schema's order."""
    from heli_sitl.params import FIELDS
    if params is None:
        return []
    return [(PARAM_ID_SHORT.get(f, f.upper()), float(getattr(params, f))) for f in FIELDS]


def ftp_reply(m) -> tuple[list[int], int]:
    """The FTP reply payload (251 bytes as ints) to one FILE_TRANSFER_PROTOCOL request, and its opcode."""
    req = bytes(m.payload)
    seq = req[0] | (req[1] << 8)
    session, opcode = req[2], req[3]
    if opcode in (FTP_TERMINATE, FTP_RESET):
        op, size, data = FTP_ACK, 0, b""
    else:
        op, size, data = FTP_NAK, 1, bytes((FTP_NAK_ERROR.get(opcode, FTP_ERR_UNKNOWN_COMMAND),))
    head = bytes(((seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, op, size, opcode, 0, 0, 0, 0, 0, 0))
    return list((head + data).ljust(251, b"\0")), op



@dataclass
class GcsCounters:
    rc_override_msgs: int = 0
    rc_channels_msgs: int = 0
    rc_wrong_sender: int = 0     # RC from a system id not in rc_sysids
    rc_wrong_target: int = 0     # override addressed to another system
    rc_expired: int = 0          # times the RC input expired
    telemetry_sent: int = 0
    param_requests: int = 0      # PARAM_REQUEST_LIST / _READ / PARAM_SET answered
    params_sent: int = 0
    param_unknown: int = 0       # a PARAM_REQUEST_READ / PARAM_SET of a name or index we do not have
    ftp_requests: int = 0        # FILE_TRANSFER_PROTOCOL requests answered (NAK, or ACK of a session reset)
    ignored_msgs: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class GcsBridge:
    """Ground-station participant of the SITL loop (heli_sitl.loop.Participant).

    ``rc_map`` (heli_sitl.rc.RcMap) gives the neutral channel values; ``rc_input`` (heli_sitl.rc.RcInput), if
    given, makes this bridge *drive* the model from the received sticks (``--autopilot none``); without it the
    channels are only offered through :meth:`rc_pwm` (to the PX4 bridge's RC_CHANNELS).
    ``home``: (lat_deg, lon_deg, alt_m) of the NED origin.
    """

    name = "gcs"

    def __init__(self, link: MavLink, *, rc_map=None, rc_input=None, home=DEFAULT_HOME,
                 rc_sysids=(255,), rc_timeout_s: float = 3.0, autopilot: int = mavlink2.MAV_AUTOPILOT_GENERIC,
                 params=None, params_per_frame: int = 4):
        self.link = link
        self.rc_map = rc_map
        self.rc_input = rc_input
        self.home = tuple(float(v) for v in home)
        self.rc_sysids = set(int(s) for s in rc_sysids)
        self.rc_timeout_s = float(rc_timeout_s)
        self.autopilot = int(autopilot)
        self.counters = GcsCounters()
        self._neutral = np.full(N_RC, np.nan)
        if rc_map is not None:
            self._neutral[:16] = rc_map.sticks_to_pwm(_neutral_sticks())
        self._pwm = self._neutral.copy()
        self._rc_t: float | None = None
        self._rc_live = False
        self._hb = RateLimiter(1.0)
        self._last_gps = None
        self._armed = False
        self._throttle = 0.0
        self.params = param_table(params)
        self._param_index = {name: i for i, (name, _) in enumerate(self.params)}
        self._param_queue: list[int] = []
        self.params_per_frame = int(params_per_frame)

    # --------------------------------------------------------------------------------- incoming
    def poll(self, t_s: float) -> None:
        for m in self.link.poll():
            t = m.get_type()
            if t == "RC_CHANNELS_OVERRIDE":
                self._on_override(m, t_s)
            elif t == "RC_CHANNELS":
                self._on_rc_channels(m, t_s)
            elif t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "FILE_TRANSFER_PROTOCOL") \
                    and self._for_us(m):
                self._on_request(t, m)
            else:
                self.counters.ignored_msgs += 1
        if self._rc_live and not self._fresh(t_s):
            self._rc_live = False
            self.counters.rc_expired += 1

    def _for_us(self, m) -> bool:
        if int(m.target_system) in (0, self.link.system_id):
            return True
        self.counters.ignored_msgs += 1
        return False

    def _on_request(self, t: str, m) -> None:
        c = self.counters
        if t == "FILE_TRANSFER_PROTOCOL":
            payload, _ = ftp_reply(m)
            c.ftp_requests += 1
            self.link.send(self.link.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                                       payload))
            return
        c.param_requests += 1
        if t == "PARAM_REQUEST_LIST":
            self._param_queue = list(range(len(self.params)))     # a new request restarts the list
            return
        if t == "PARAM_REQUEST_READ" and int(m.param_index) >= 0:
            i = int(m.param_index) if int(m.param_index) < len(self.params) else None
        else:
            name = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else str(m.param_id)
            i = self._param_index.get(name.rstrip("\0"))
        if i is None:
            c.param_unknown += 1
            return
        self._send_param(i)                # PARAM_SET: the unchanged value says "refused" (read-only)

    def _send_param(self, i: int) -> None:
        name, value = self.params[i]
        if self.link.send(self.link.mav.param_value_encode(name.encode("ascii"), value,
                                                           mavlink2.MAV_PARAM_TYPE_REAL32, len(self.params), i)):
            self.counters.params_sent += 1

    def _sender_ok(self, m) -> bool:
        if m.get_srcSystem() not in self.rc_sysids:
            self.counters.rc_wrong_sender += 1
            self.link.counters.rx_rejected += 1
            return False
        return True

    def _on_override(self, m, t_s: float) -> None:
        if not self._sender_ok(m):
            return
        if int(m.target_system) not in (0, self.link.system_id):
            self.counters.rc_wrong_target += 1
            self.link.counters.rx_rejected += 1
            return
        self.counters.rc_override_msgs += 1
        for i in range(N_RC):
            v = int(getattr(m, f"chan{i + 1}_raw", UINT16_MAX if i < 8 else 0))
            if i < 8:
                if v == UINT16_MAX:
                    continue
                if v == 0:
                    self._pwm[i] = self._neutral[i]
                    continue
            else:
                if v in (0, UINT16_MAX):
                    continue
                if v == UINT16_MAX - 1:
                    self._pwm[i] = self._neutral[i]
                    continue
            self._pwm[i] = float(v)
        self._accept(t_s)

    def _on_rc_channels(self, m, t_s: float) -> None:
        if not self._sender_ok(m):
            return
        self.counters.rc_channels_msgs += 1
        n = min(int(m.chancount), N_RC)
        for i in range(n):
            v = int(getattr(m, f"chan{i + 1}_raw"))
            if v != UINT16_MAX:
                self._pwm[i] = float(v)
        self._accept(t_s)

    def _accept(self, t_s: float) -> None:
        self._rc_t = t_s
        self._rc_live = True
        if self.rc_input is not None:
            self.rc_input.update(self._pwm[:16].copy(), t_s)

    def _fresh(self, t_s: float) -> bool:
        return self._rc_t is not None and t_s - self._rc_t <= self.rc_timeout_s

    def rc_pwm(self, t_s: float) -> np.ndarray | None:
        """The live RC channels (18,) in us (NaN = never set), or None when expired / never received."""
        return self._pwm.copy() if self._fresh(t_s) else None

    # ------------------------------------------------------------------------------- recording
    def tap_channels(self) -> tuple[str, ...]:
        """The channels a recording declares up front (RC 1-8; :meth:`tap` gives every channel set)."""
        return tuple(f"rc/ch{i + 1}_us" for i in range(8))

    def tap(self, frame: Frame) -> dict:
        """The live RC channels (us) at this frame, those that were ever set; nothing once RC expired."""
        pwm = self.rc_pwm(frame.t_s)
        if pwm is None:
            return {}
        return {f"rc/ch{i + 1}_us": v for i, v in enumerate(pwm.tolist()) if v == v}

    # --------------------------------------------------------------------------- loop protocol
    def command(self, t_s: float) -> Command | None:
        if self.rc_input is None or self._rc_t is None:
            return None  # nobody flying yet: the loop's default (disarmed) holds
        delta, throttle = self.rc_input.delta(t_s)
        src = "gcs-rc" if not self.rc_input.active(t_s) else "gcs-rc-failsafe"
        return Command(np.asarray(delta, dtype=float), float(throttle), src, throttle > 0)

    def holds_clock(self) -> bool:
        return False

    def answered(self) -> bool:
        return True

    def wait(self, timeout_s: float) -> None:
        self.link.wait_readable(timeout_s)

    def status(self) -> dict:
        lc = self.link.counters
        return {"link": "rc" if self._rc_live else ("up" if self.link.connected else "down"),
                "rx": lc.rx_msgs, "tx": lc.tx_msgs, "rejects": lc.rx_rejects}

    # -------------------------------------------------------------------------------- outgoing
    def telemetry_messages(self, frame: Frame) -> list:
        """The messages this frame sends (for tests and benchmarks)."""
        mav = self.link.mav
        x = frame.state
        t_ms = int(frame.t_s * 1000) & 0xFFFFFFFF
        n, e, d = float(x[S["x"]]), float(x[S["y"]]), float(x[S["z"]])
        vn, ve, vd = float(x[S["vx"]]), float(x[S["vy"]]), float(x[S["vz"]])
        phi, theta, psi = float(x[S["phi"]]), float(x[S["theta"]]), float(x[S["psi"]])
        lat0, lon0, alt0 = self.home
        msgs = []
        cmd = frame.command
        self._armed = bool(cmd.armed or cmd.throttle > 0)
        self._throttle = float(cmd.throttle)
        if frame.gps is not None:
            self._last_gps = frame.gps
            g = frame.gps
            gvn, gve = float(g.v_ned[0]), float(g.v_ned[1])
            spd = math.hypot(gvn, gve)
            cog = UINT16_MAX if spd < 0.05 else _u16((math.degrees(math.atan2(gve, gvn)) % 360.0) * 100)
            msgs.append(mav.gps_raw_int_encode(
                int(frame.time_usec), int(g.fix_type), _i32(g.lat_deg * 1e7), _i32(g.lon_deg * 1e7),
                _i32(g.alt_m * 1000), _u16(g.eph_m * 100), _u16(g.epv_m * 100), _u16(spd * 100), cog,
                int(g.satellites)))
        if self._hb.due(frame.t_s):
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
                                                                if self._armed else 0)
            msgs.append(mav.heartbeat_encode(mavlink2.MAV_TYPE_HELICOPTER, self.autopilot, base, 0,
                                             mavlink2.MAV_STATE_ACTIVE if self._armed else mavlink2.MAV_STATE_STANDBY))
            health = ALL_SUBSYSTEMS & ~(0 if self._rc_live else mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)
            lc = self.link.counters
            msgs.append(mav.sys_status_encode(SENSORS_PRESENT | mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER,
                                              SENSORS_PRESENT | mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER,
                                              health, 0, UINT16_MAX, -1, -1, 0,
                                              min(lc.rx_rejects, 65535), 0, 0, 0, 0))
            msgs.append(mav.home_position_encode(_i32(lat0 * 1e7), _i32(lon0 * 1e7), _i32(alt0 * 1000),
                                                 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                                 int(frame.time_usec)))
            on_ground = _on_ground(frame)
            msgs.append(mav.extended_sys_state_encode(
                mavlink2.MAV_VTOL_STATE_UNDEFINED,
                mavlink2.MAV_LANDED_STATE_ON_GROUND if on_ground else mavlink2.MAV_LANDED_STATE_IN_AIR))
        if frame.telemetry:
            lat, lon, alt = ned_to_geodetic(n, e, d, lat0, lon0, alt0)
            hdg_deg = math.degrees(psi) % 360.0
            msgs.append(mav.attitude_encode(t_ms, phi, theta, psi, float(x[S["p"]]), float(x[S["q"]]),
                                            float(x[S["r"]])))
            msgs.append(mav.global_position_int_encode(t_ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
                                                       _i32(-d * 1000), _i16(vn * 100), _i16(ve * 100),
                                                       _i16(vd * 100), _u16(hdg_deg * 100) % 36000))
            msgs.append(mav.local_position_ned_encode(t_ms, n, e, d, vn, ve, vd))
            gs = math.hypot(vn, ve)
            msgs.append(mav.vfr_hud_encode(math.sqrt(gs * gs + vd * vd), gs, int(hdg_deg) % 360,
                                           int(round(100 * min(max(self._throttle, 0.0), 1.0))), alt, -vd))
        return msgs

    def publish(self, frame: Frame) -> None:
        if not self.link.connected:
            return
        msgs = self.telemetry_messages(frame)
        for _ in range(min(self.params_per_frame, len(self._param_queue))):
            self._send_param(self._param_queue.pop(0))
        if not msgs:
            return
        self.link.begin_batch()          # one datagram per frame (MAVLink parsers read several per datagram)
        for m in msgs:
            self.link.send(m)
        if self.link.end_batch():
            self.counters.telemetry_sent += len(msgs)


def _neutral_sticks() -> np.ndarray:
    """Centred roll/pitch/yaw, throttle stick at the bottom (motor off)."""
    return np.array([0.0, 0.0, 0.0, 0.0])


def _on_ground(frame: Frame) -> bool:
    from heli_sitl.state import O
    try:
        return float(frame.step.out[O["on_ground"]]) > 0
    except (AttributeError, IndexError, TypeError):
        return False
