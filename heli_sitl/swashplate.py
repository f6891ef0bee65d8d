"""Autopilot actuator outputs <-> the model's four commands delta, for PX4's and ArduPilot's helicopter mixers.

The one implementation of the swashplate mixing: the live links (autopilot_bridge.px4_hil, .ardupilot_json,
through the re-export autopilot_bridge.swashplate) and the log replay (heli_sitl.replay: HIL_ACTUATOR_CONTROLS,
actuator_outputs, SERVO_OUTPUT_RAW, RCOU) both turn actuator outputs into delta here. It is actuator geometry,
not protocol, so it lives in heli_sitl (which never imports autopilot_bridge).

delta = (delta_o rad collective at rest, delta_phi m and delta_theta m of lower-swashplate travel,
delta_psi rad tail pitch) as in docs/api.md; throttle = the model's governor target (0..1 of nominal speed).

PX4 (src/modules/control_allocator/ActuatorEffectiveness/ActuatorEffectivenessHelicopter.cpp, updateSetpoint):
    throttle   = interpolateN(thrust, CA_HELI_THR_C0..4) * spool-up progress       -> Motor1
    collective = interpolateN(thrust, CA_HELI_PITCH_C0..4)
    tail       = yaw * yaw_sign + |collective - CA_HELI_YAW_CP_O| * CA_HELI_YAW_CP_S
                 + throttle * CA_HELI_YAW_TH_S                                       -> Motor2 or Servo1
    servo_i    = collective + pitch cos(ang_i) arm_i - roll sin(ang_i) arm_i + trim_i  (i < CA_SP0_COUNT)
  interpolateN: N points equally spaced over 0..1, constant outside. Positive roll/pitch/yaw are PX4's FRD
  torques: roll right, nose up, yaw right, the same signs as delta_phi, delta_theta, delta_psi.
ArduPilot (libraries/AP_Motors/AP_MotorsHeli_Swash.cpp get_servo_out, AP_MotorsHeli::rc_write_swash):
    mix_i = 0.45 (rollFactor_i roll + pitchFactor_i pitch) + collFactor_i coll_scaled (+0.5 on H1 servos 1, 2)
    pwm_i = 1500 + 500 (2 mix_i - 1) = 1000 + 1000 mix_i,  coll_scaled = coll (H_COL_MAX - H_COL_MIN)/1000
            + (H_COL_MIN - 1000)/1000; tail servo 4: 1500 + 500 yaw; rotor speed servo 8 (RSC), 1000..2000,
    and ArduPilot's own SITL (SIM_Helicopter.cpp) reads the motor interlock as servo 8 > 1400 us.
Both inverses solve the servo equations by least squares (exact for consistent outputs).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from heli_sitl.basics import DEG, interpolate_n, invert_curve
from heli_sitl.resources import data_path, find

N_CONTROLS = 16
DEFAULT_PX4_PATH = data_path("params/px4_heli.toml")
PX4_FORMAT = "heli-px4-mixer/1"
SWASH_KINDS = ("H3_120", "H3_140", "H1")     # ArduPilot swashplate types ArduPilotSwash implements

__all__ = ["DEG", "N_CONTROLS", "DEFAULT_PX4_PATH", "PX4_FORMAT", "SWASH_KINDS", "H_SW_TYPE", "MixerConfigError",
           "interpolate_n", "invert_curve", "MotorMap", "Px4Setpoint", "Px4HeliMixer", "px4_mixer_from_mapping",
           "load_px4_mixer", "ArduPilotSwash"]


class MixerConfigError(ValueError):
    """A mixer params file that cannot be used; the message names the file and the key."""


# ---------------------------------------------------------------------------------------------------------
# motor / governor: autopilot main-motor output -> model throttle
# ---------------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class MotorMap:
    """Main motor output (0..1) -> model throttle (governor target, 0..1 of the nominal rotor speed).

    Below `cutoff` the ESC stops the motor (throttle 0: a disarmed autopilot sends 0, the rotor stops);
    above it the ESC's governor holds a rotor speed proportional to the command, reaching the nominal speed
    at `nominal` (throttle = min(motor / nominal, 1)). The spool-up time and the droop under load are the
    model's (SimOptions(rotor="governor"), params [rotor_speed] tau_spool_s, droop_rad_s_per_n_m).
    """
    nominal: float = 1.0
    cutoff: float = 0.05

    def throttle(self, motor: float) -> float:
        m = float(motor)
        if not math.isfinite(m) or m < self.cutoff:
            return 0.0
        return min(m / self.nominal, 1.0)

    def motor(self, throttle: float) -> float:
        """Inverse: exact for throttle 0 and for throttle in [cutoff / nominal, 1]."""
        t = min(max(float(throttle), 0.0), 1.0)
        m = t * self.nominal
        return m if m >= self.cutoff else 0.0


# ---------------------------------------------------------------------------------------------------------
# PX4
# ---------------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Px4Setpoint:
    """PX4 control-allocator inputs (normalised): roll, pitch, yaw torques -1..1, thrust 0..1 (= -THRUST_Z),
    plus the collective (servo units) and the Motor1 throttle the mixer produced from them."""
    roll: float
    pitch: float
    yaw: float
    thrust: float
    collective: float
    throttle: float


_PX4_KEYS = (["CA_AIRFRAME", "CA_SP0_COUNT"] + [f"CA_SP0_ANG{i}" for i in range(4)]
             + [f"CA_SP0_ARM_L{i}" for i in range(4)] + [f"CA_SV_CS{i}_TRIM" for i in range(4)]
             + [f"CA_HELI_THR_C{i}" for i in range(5)] + [f"CA_HELI_PITCH_C{i}" for i in range(5)]
             + ["CA_HELI_YAW_CP_S", "CA_HELI_YAW_CP_O", "CA_HELI_YAW_TH_S", "CA_HELI_YAW_CCW"])
_PHYS_KEYS = ("collective_deg_per_unit", "collective_zero_deg", "cyclic_m_per_unit", "tail_servo_deg_per_unit",
              "tail_servo_zero_deg", "tail_esc_full_deg", "tail_esc_exponent")
_SECTIONS = {"meta": ("format", "name"), "px4": tuple(_PX4_KEYS), "outputs": ("motor1", "tail", "swash"),
             "physical": _PHYS_KEYS, "motor": ("motor1_nominal", "motor1_cutoff")}


class Px4HeliMixer:
    """PX4's helicopter mixing and its inverse, with the physical scaling to the model's commands.

    controls: (16,) HIL_ACTUATOR_CONTROLS.controls (motors 0..1, servos -1..1); the channel of each
    function comes from [outputs]. Never raises on bad controls: a non-finite value reads as 0 and is
    counted in `self.rejected`.
    """

    def __init__(self, px4: dict, outputs: dict, physical: dict, motor: dict, source: str = "<code>",
                 name: str = ""):
        self.source, self.name = source, name
        self.airframe = int(px4["CA_AIRFRAME"])
        self.tail_is_servo = self.airframe == 11
        n = int(px4["CA_SP0_COUNT"])
        self.n_servos = n
        self.angles_rad = np.array([px4[f"CA_SP0_ANG{i}"] for i in range(n)], dtype=float) * DEG
        self.arms = np.array([px4[f"CA_SP0_ARM_L{i}"] for i in range(n)], dtype=float)
        self.trims = np.array([px4[f"CA_SV_CS{i}_TRIM"] for i in range(n)], dtype=float)
        self.thr_curve = np.array([px4[f"CA_HELI_THR_C{i}"] for i in range(5)], dtype=float)
        self.pitch_curve = np.array([px4[f"CA_HELI_PITCH_C{i}"] for i in range(5)], dtype=float)
        self.yaw_cp_s = float(px4["CA_HELI_YAW_CP_S"])
        self.yaw_cp_o = float(px4["CA_HELI_YAW_CP_O"])
        self.yaw_th_s = float(px4["CA_HELI_YAW_TH_S"])
        self.yaw_sign = -1.0 if int(px4["CA_HELI_YAW_CCW"]) == 1 else 1.0
        self.ch_motor1 = int(outputs["motor1"]) - 1
        self.ch_tail = int(outputs["tail"]) - 1
        self.ch_swash = np.array(outputs["swash"], dtype=int) - 1
        self.phys = {k: float(physical[k]) for k in _PHYS_KEYS}
        self.motor_map = MotorMap(nominal=float(motor["motor1_nominal"]), cutoff=float(motor["motor1_cutoff"]))
        # servo_i - trim_i = A_i . (collective, pitch, roll)
        self.a = np.column_stack([np.ones(n), np.cos(self.angles_rad) * self.arms,
                                  -np.sin(self.angles_rad) * self.arms])
        self.a_pinv = np.linalg.pinv(self.a)
        self._pinv_rows = self.a_pinv.tolist()
        self._trims = self.trims.tolist()
        self._ch_swash = self.ch_swash.tolist()
        self.rejected = 0

    @classmethod
    def from_toml(cls, path: str | Path | None = None, **px4_overrides) -> "Px4HeliMixer":
        """Same as load_px4_mixer(path, **px4_overrides) (default params/px4_heli.toml)."""
        return load_px4_mixer(path, **px4_overrides)

    # -- forward: PX4's updateSetpoint ------------------------------------------------------------------
    def mix(self, roll: float, pitch: float, yaw: float, thrust: float, spoolup: float = 1.0,
            clip: bool = True) -> np.ndarray:
        """Setpoints -> controls (16,) exactly as ActuatorEffectivenessHelicopter::updateSetpoint (then PX4's
        clip to motors 0..1, servos -1..1 when clip)."""
        throttle = interpolate_n(thrust, self.thr_curve) * spoolup
        collective = interpolate_n(thrust, self.pitch_curve)
        tail = (yaw * self.yaw_sign + abs(collective - self.yaw_cp_o) * self.yaw_cp_s
                + throttle * self.yaw_th_s)
        servos = self.a @ np.array([collective, pitch, roll]) + self.trims
        return self._place(throttle, tail, servos, clip)

    def _place(self, motor1: float, tail: float, servos: np.ndarray, clip: bool) -> np.ndarray:
        c = np.zeros(N_CONTROLS)
        tail_lo = -1.0 if self.tail_is_servo else 0.0
        if clip:
            motor1 = min(max(motor1, 0.0), 1.0)
            tail = min(max(tail, tail_lo), 1.0)
            servos = np.clip(servos, -1.0, 1.0)
        c[self.ch_motor1] = motor1
        c[self.ch_tail] = tail
        c[self.ch_swash] = servos
        return c

    def _read(self, controls) -> tuple[float, float, list[float]]:
        """(Motor1, tail, [swash servos]) as floats; a missing or non-finite value reads 0 and is counted."""
        try:
            raw = np.asarray(controls, dtype=float).ravel().tolist()
        except (TypeError, ValueError):
            raw = []
        if len(raw) != N_CONTROLS:
            self.rejected += 1

        def get(i: int) -> float:
            v = raw[i] if i < len(raw) else 0.0
            if v - v != 0.0:                  # NaN or inf
                self.rejected += 1
                return 0.0
            return v
        return get(self.ch_motor1), get(self.ch_tail), [get(i) for i in self._ch_swash]

    def solve_swash(self, servos) -> tuple[float, float, float]:
        """Least squares (collective, pitch, roll) from the swash servo outputs (pinv(A) (servos - trims))."""
        e = [float(v) - t for v, t in zip(servos, self._trims)]
        return tuple(sum(a * b for a, b in zip(row, e)) for row in self._pinv_rows)

    def demix(self, controls) -> Px4Setpoint:
        """Inverse of mix (within the servo range and with a strictly increasing pitch curve)."""
        motor1, tail, servos = self._read(controls)
        coll, pitch, roll = self.solve_swash(servos)
        yaw = self.yaw_sign * (tail - abs(coll - self.yaw_cp_o) * self.yaw_cp_s - motor1 * self.yaw_th_s)
        thrust = invert_curve(coll, self.pitch_curve) if np.all(np.diff(self.pitch_curve) > 0) else math.nan
        return Px4Setpoint(roll=float(roll), pitch=float(pitch), yaw=float(yaw), thrust=float(thrust),
                           collective=float(coll), throttle=float(motor1))

    # -- PX4 PWM outputs (a real vehicle's actuator_outputs) -> controls ---------------------------------
    def motor_channels(self) -> tuple[int, ...]:
        """0-based control channels that drive motors (0..1): Motor1, and the tail on CA_AIRFRAME 10."""
        return (self.ch_motor1,) if self.tail_is_servo else (self.ch_motor1, self.ch_tail)

    def pwm_to_controls(self, pwm_us, pwm_min_us: float = 1000.0, pwm_max_us: float = 2000.0) -> np.ndarray:
        """PWM us (16,) -> controls (16,): PX4's PWM output law inverted, with PWM_MAIN_MINn/MAXn = pwm_min_us,
        pwm_max_us on every channel: motors 0..1 = (pwm - min)/(max - min), servos -1..1 =
        (pwm - (min + max)/2) / ((max - min)/2). Channels this mixer does not read pass through unchanged
        (NaN stays NaN)."""
        v = np.full(N_CONTROLS, np.nan)
        raw = np.asarray(pwm_us, dtype=float).ravel()[:N_CONTROLS]
        v[:raw.size] = raw
        span = float(pwm_max_us) - float(pwm_min_us)
        if not span > 0:
            raise ValueError(f"pwm_to_controls: need pwm_min_us < pwm_max_us, got {pwm_min_us}, {pwm_max_us}")
        out = v.copy()
        motors = list(self.motor_channels())
        servos = [c for c in [self.ch_tail, *self._ch_swash] if c not in motors]
        out[motors] = (v[motors] - pwm_min_us) / span
        out[servos] = (v[servos] - 0.5 * (pwm_min_us + pwm_max_us)) / (0.5 * span)
        return out

    # -- physical: actuator outputs <-> delta ------------------------------------------------------------
    def actuators_to_delta(self, controls) -> tuple[np.ndarray, float]:
        """controls (16,) -> (delta (4,), throttle): the swashplate pose the servos hold, the tail pitch the
        tail servo (or the tail motor's thrust-equivalent pitch) gives, and Motor1 through the MotorMap."""
        ph = self.phys
        motor1, tail, servos = self._read(controls)
        coll, pitch, roll = self.solve_swash(servos)
        if self.tail_is_servo:
            psi_deg = ph["tail_servo_zero_deg"] + tail * ph["tail_servo_deg_per_unit"]
        else:
            psi_deg = ph["tail_esc_full_deg"] * min(max(tail, 0.0), 1.0) ** ph["tail_esc_exponent"]
        delta = np.array([(ph["collective_zero_deg"] + coll * ph["collective_deg_per_unit"]) * DEG,
                          roll * ph["cyclic_m_per_unit"], pitch * ph["cyclic_m_per_unit"], psi_deg * DEG])
        return delta, self.motor_map.throttle(motor1)

    def delta_to_actuators(self, delta, throttle: float = 1.0) -> np.ndarray:
        """Inverse of actuators_to_delta -> controls (16,) (unclipped, so out-of-range delta shows)."""
        ph = self.phys
        d_o, d_phi, d_theta, d_psi = (float(v) for v in delta)
        coll = (d_o / DEG - ph["collective_zero_deg"]) / ph["collective_deg_per_unit"]
        servos = self.a @ np.array([coll, d_theta / ph["cyclic_m_per_unit"], d_phi / ph["cyclic_m_per_unit"]]) \
            + self.trims
        if self.tail_is_servo:
            tail = (d_psi / DEG - ph["tail_servo_zero_deg"]) / ph["tail_servo_deg_per_unit"]
        else:
            tail = (max(d_psi / DEG, 0.0) / ph["tail_esc_full_deg"]) ** (1.0 / ph["tail_esc_exponent"])
        return self._place(self.motor_map.motor(throttle), tail, servos, clip=False)


def _px4_num(src, key, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise MixerConfigError(f"{src}: key '{key}' must be a finite number, got {v!r}")
    return float(v)


def px4_mixer_from_mapping(data: dict, source: str = "<mapping>") -> Px4HeliMixer:
    src = source
    for sec, keys in _SECTIONS.items():
        if not isinstance(data.get(sec), dict):
            raise MixerConfigError(f"{src}: missing section '[{sec}]'")
        for k in data[sec]:
            if k not in keys:
                raise MixerConfigError(f"{src}: unknown key '{sec}.{k}'")
        for k in keys:
            if k not in data[sec] and not (sec == "meta" and k == "name"):
                raise MixerConfigError(f"{src}: missing key '{sec}.{k}'")
    for sec in data:
        if sec not in _SECTIONS:
            raise MixerConfigError(f"{src}: unknown section '[{sec}]'")
    if data["meta"]["format"] != PX4_FORMAT:
        raise MixerConfigError(f"{src}: key 'meta.format' must be '{PX4_FORMAT}', got {data['meta']['format']!r}")
    px4 = {k: _px4_num(src, f"px4.{k}", v) for k, v in data["px4"].items()}
    if px4["CA_AIRFRAME"] not in (10.0, 11.0):
        raise MixerConfigError(f"{src}: key 'px4.CA_AIRFRAME' must be 10 (tail ESC) or 11 (tail servo), got "
                               f"{data['px4']['CA_AIRFRAME']!r}")
    if px4["CA_SP0_COUNT"] not in (3.0, 4.0):
        raise MixerConfigError(f"{src}: key 'px4.CA_SP0_COUNT' must be 3 or 4, got {data['px4']['CA_SP0_COUNT']!r}")
    if px4["CA_HELI_YAW_CCW"] not in (0.0, 1.0):
        raise MixerConfigError(f"{src}: key 'px4.CA_HELI_YAW_CCW' must be 0 or 1")
    n = int(px4["CA_SP0_COUNT"])
    out = data["outputs"]
    sw = out["swash"]
    if not isinstance(sw, list) or len(sw) != n:
        raise MixerConfigError(f"{src}: key 'outputs.swash' must list {n} channels (CA_SP0_COUNT), got {sw!r}")
    chans = [out["motor1"], out["tail"], *sw]
    for k, v in zip(["motor1", "tail"] + [f"swash[{i}]" for i in range(n)], chans):
        if isinstance(v, bool) or not isinstance(v, int) or not (1 <= v <= N_CONTROLS):
            raise MixerConfigError(f"{src}: key 'outputs.{k}' must be a channel 1..16, got {v!r}")
    if len(set(chans)) != len(chans):
        raise MixerConfigError(f"{src}: keys in [outputs] must name distinct channels, got {chans!r}")
    phys = {k: _px4_num(src, f"physical.{k}", v) for k, v in data["physical"].items()}
    for k in ("collective_deg_per_unit", "cyclic_m_per_unit", "tail_servo_deg_per_unit", "tail_esc_full_deg",
              "tail_esc_exponent"):
        if phys[k] <= 0:
            raise MixerConfigError(f"{src}: key 'physical.{k}' must be > 0, got {phys[k]!r}")
    mot = {k: _px4_num(src, f"motor.{k}", v) for k, v in data["motor"].items()}
    if not (0 < mot["motor1_nominal"] <= 1) or not (0 <= mot["motor1_cutoff"] < mot["motor1_nominal"]):
        raise MixerConfigError(f"{src}: keys 'motor.motor1_nominal' in (0, 1] and 'motor.motor1_cutoff' in "
                               f"[0, nominal) required, got {mot!r}")
    mixer = Px4HeliMixer(px4, out, phys, mot, source=src, name=str(data["meta"].get("name", "")))
    if np.linalg.matrix_rank(mixer.a) < 3:
        raise MixerConfigError(f"{src}: swash servo angles CA_SP0_ANG* do not determine collective, roll and "
                               f"pitch (the servo matrix has rank < 3)")
    return mixer


def load_px4_mixer(path: str | Path | None = None, **px4_overrides) -> Px4HeliMixer:
    """Load params/px4_heli.toml (or `path`); keyword overrides replace [px4] values (CA_AIRFRAME=11, ...)."""
    path = find(path) if path is not None else DEFAULT_PX4_PATH
    from heli_sitl.safeio import read_toml
    _, data = read_toml(path, "mixer file", MixerConfigError)
    for k, v in px4_overrides.items():
        if k not in _PX4_KEYS:
            raise MixerConfigError(f"override: unknown PX4 parameter '{k}'")
        data["px4"][k] = v
    return px4_mixer_from_mapping(data, str(path))


# ---------------------------------------------------------------------------------------------------------
# ArduPilot
# ---------------------------------------------------------------------------------------------------------
# (rollFactor, pitchFactor, collectiveFactor, fixed offset) per servo 1..3, from calculate_roll_pitch_collective_
# factors: servo 1 left, 2 right, 3 rear (elevator) on H3_120/H3_140; H1: 1 roll, 2 pitch, 3 collective.
_AP_FACTORS = {
    "H3_120": ((0.866025, 0.5, 1.0, 0.0), (-0.866025, 0.5, 1.0, 0.0), (0.0, -1.0, 1.0, 0.0)),
    "H3_140": ((1.0, 1.0, 1.0, 0.0), (-1.0, 1.0, 1.0, 0.0), (0.0, -1.0, 1.0, 0.0)),
    "H1": ((1.0, 0.0, 0.0, 0.5), (0.0, 1.0, 0.0, 0.5), (0.0, 0.0, 1.0, 0.0)),
}
H_SW_TYPE = {"H1": 1, "H3_140": 2, "H3_120": 3}   # ArduPilot's H_SW_TYPE values


class ArduPilotSwash:
    """ArduPilot traditional-helicopter outputs (servo PWM us) <-> delta, throttle.

    Servos 1-3 swashplate, 4 tail (1500 + 500 yaw), 8 rotor speed (RSC, 1000..2000; interlock above
    interlock_us). col_min_us/col_max_us: H_COL_MIN/H_COL_MAX; col_ang_min_deg/max_deg: the blade pitch there
    (H_COL_ANG_MIN/MAX, set for this airframe); rsc_setpoint: H_RSC_SETPOINT as a fraction (servo 8 output
    that holds the nominal rotor speed). Non-finite PWM reads as the channel's neutral and is counted.
    """

    def __init__(self, kind: str = "H3_120", *, col_min_us: float = 1250.0, col_max_us: float = 1750.0,
                 col_ang_min_deg: float = -2.0, col_ang_max_deg: float = 10.0, col_reversed: bool = False,
                 cyclic_m_at_full: float = 0.008, tail_deg_at_full: float = 10.0, tail_zero_deg: float = 5.0,
                 rsc_setpoint: float = 0.7, interlock_us: float = 1400.0,
                 servo_trim_us=(1500.0, 1500.0, 1500.0), servo_reversed=(False, False, False)):
        if kind not in _AP_FACTORS:
            raise ValueError(f"ArduPilotSwash: kind must be one of {', '.join(_AP_FACTORS)}, got {kind!r}")
        if not (1000.0 <= col_min_us < col_max_us <= 2000.0):
            raise ValueError(f"ArduPilotSwash: need 1000 <= col_min_us < col_max_us <= 2000, got "
                             f"{col_min_us}, {col_max_us}")
        if not (0.0 < rsc_setpoint <= 1.0):
            raise ValueError(f"ArduPilotSwash: rsc_setpoint must be in (0, 1], got {rsc_setpoint}")
        if len(servo_trim_us) != 3 or len(servo_reversed) != 3 or \
                not all(1000.0 <= float(t) <= 2000.0 for t in servo_trim_us):
            raise ValueError(f"ArduPilotSwash: servo_trim_us (3 values in 1000..2000) and servo_reversed (3 "
                             f"booleans) required, got {servo_trim_us!r}, {servo_reversed!r}")
        self.kind = kind
        # SRV_Channels::set_output_pwm_trimmed: out = trim + sign (pwm - 1500), sign -1 when SERVOn_REVERSED
        self._trim = [float(t) for t in servo_trim_us]
        self._sign = [-1.0 if r else 1.0 for r in servo_reversed]
        self.col_min_us, self.col_max_us = float(col_min_us), float(col_max_us)
        self.col_ang_min_deg, self.col_ang_max_deg = float(col_ang_min_deg), float(col_ang_max_deg)
        self.col_reversed = bool(col_reversed)
        self.cyclic_m_at_full = float(cyclic_m_at_full)
        self.tail_deg_at_full, self.tail_zero_deg = float(tail_deg_at_full), float(tail_zero_deg)
        self.rsc_setpoint, self.interlock_us = float(rsc_setpoint), float(interlock_us)
        f = np.array(_AP_FACTORS[kind])
        # mix_i = M_i . (roll, pitch, coll_scaled) + offset_i
        self.m = np.column_stack([0.45 * f[:, 0], 0.45 * f[:, 1], f[:, 2]])
        self.offset = f[:, 3]
        self.m_pinv = np.linalg.pinv(self.m)
        self._pinv_rows = self.m_pinv.tolist()
        self._offset = self.offset.tolist()
        self.rejected = 0

    @classmethod
    def from_ardupilot_params(cls, params: dict, source: str = "<params>", **physical) -> "ArduPilotSwash":
        """Build from ArduPilot parameter names (as in a .param file): H_SW_TYPE (1 H1, 2 H3_140, 3 H3_120),
        H_COL_MIN, H_COL_MAX, H_COL_ANG_MIN, H_COL_ANG_MAX, H_SW_COL_DIR, H_RSC_SETPOINT (%), SERVOn_TRIM,
        SERVOn_REVERSED (n = 1..3). Missing names take ArduPilot's defaults; unknown H_SW_TYPE is an error
        naming the source and key. `physical` passes cyclic_m_at_full, tail_deg_at_full, tail_zero_deg."""
        kinds = {v: k for k, v in H_SW_TYPE.items()}

        def num(key, default):
            v = params.get(key, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise ValueError(f"{source}: key '{key}' must be a finite number, got {v!r}")
            return float(v)
        sw = int(num("H_SW_TYPE", 3))
        if sw not in kinds:
            raise ValueError(f"{source}: key 'H_SW_TYPE' = {sw} is not supported (1 H1, 2 H3_140, 3 H3_120)")
        return cls(kinds[sw], col_min_us=num("H_COL_MIN", 1250), col_max_us=num("H_COL_MAX", 1750),
                   col_ang_min_deg=num("H_COL_ANG_MIN", -10), col_ang_max_deg=num("H_COL_ANG_MAX", 10),
                   col_reversed=num("H_SW_COL_DIR", 0) == 1, rsc_setpoint=num("H_RSC_SETPOINT", 70) / 100.0,
                   servo_trim_us=tuple(num(f"SERVO{i}_TRIM", 1500) for i in (1, 2, 3)),
                   servo_reversed=tuple(num(f"SERVO{i}_REVERSED", 0) == 1 for i in (1, 2, 3)), **physical)

    def _read(self, pwm_us) -> list[float]:
        """Servos 1-4 and 8 as floats; a missing or non-finite one reads neutral (1500, RSC 1000), counted."""
        try:
            raw = np.asarray(pwm_us, dtype=float).ravel().tolist()
        except (TypeError, ValueError):
            raw = []
        out = []
        for i, neutral in ((0, 1500.0), (1, 1500.0), (2, 1500.0), (3, 1500.0), (7, 1000.0)):
            v = raw[i] if i < len(raw) else math.nan
            if v - v != 0.0:                  # NaN, inf or missing
                self.rejected += 1
                v = neutral
            out.append(v)
        return out

    def pwm_to_delta(self, pwm_us) -> tuple[np.ndarray, float]:
        """Servo PWM (16,) us -> (delta (4,), throttle)."""
        s1, s2, s3, tail_us, rsc_us = self._read(pwm_us)
        tr, sg = self._trim, self._sign
        s1, s2, s3 = (1500.0 + sg[0] * (s1 - tr[0]), 1500.0 + sg[1] * (s2 - tr[1]), 1500.0 + sg[2] * (s3 - tr[2]))
        e = [(s1 - 1000.0) / 1000.0 - self._offset[0], (s2 - 1000.0) / 1000.0 - self._offset[1],
             (s3 - 1000.0) / 1000.0 - self._offset[2]]
        roll, pitch, cs = (sum(a * b for a, b in zip(row, e)) for row in self._pinv_rows)
        if self.col_reversed:
            cs = 1.0 - cs
        coll = (cs - (self.col_min_us - 1000.0) / 1000.0) / ((self.col_max_us - self.col_min_us) / 1000.0)
        d_o = (self.col_ang_min_deg + coll * (self.col_ang_max_deg - self.col_ang_min_deg)) * DEG
        yaw = (tail_us - 1500.0) / 500.0
        delta = np.array([d_o, roll * self.cyclic_m_at_full, pitch * self.cyclic_m_at_full,
                          (self.tail_zero_deg + yaw * self.tail_deg_at_full) * DEG])
        rsc = (rsc_us - 1000.0) / 1000.0
        throttle = 0.0 if rsc_us <= self.interlock_us else min(max(rsc / self.rsc_setpoint, 0.0), 1.0)
        return delta, throttle

    def delta_to_pwm(self, delta, throttle: float = 1.0) -> np.ndarray:
        """Inverse of pwm_to_delta -> (16,) PWM us (floats; ArduPilot itself truncates to whole us).
        Exact for throttle 0 and for throttle whose RSC output lies above the interlock threshold."""
        d_o, d_phi, d_theta, d_psi = (float(v) for v in delta)
        coll = (d_o / DEG - self.col_ang_min_deg) / (self.col_ang_max_deg - self.col_ang_min_deg)
        cs = coll * (self.col_max_us - self.col_min_us) / 1000.0 + (self.col_min_us - 1000.0) / 1000.0
        if self.col_reversed:
            cs = 1.0 - cs
        mix = self.m @ np.array([d_phi / self.cyclic_m_at_full, d_theta / self.cyclic_m_at_full, cs]) + self.offset
        out = np.full(N_CONTROLS, 1500.0)
        # rc_write_swash: 1000 + 1000 mix, then set_output_pwm_trimmed: trim + sign (pwm - 1500)
        out[:3] = [t + g * (1000.0 * v - 500.0) for t, g, v in zip(self._trim, self._sign, mix.tolist())]
        out[3] = 1500.0 + 500.0 * (d_psi / DEG - self.tail_zero_deg) / self.tail_deg_at_full
        t = min(max(float(throttle), 0.0), 1.0)
        out[7] = 1000.0 + 1000.0 * t * self.rsc_setpoint if t > 0 else 1000.0
        return out
