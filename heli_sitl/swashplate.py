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
            + (H_COL_MIN - 1000)/1000, then SRV_Channels::set_output_pwm_trimmed (SERVOn_TRIM, _REVERSED);
    tail (SRV_Channel::pwm_from_angle): SERVOn_TRIM + yaw (SERVOn_MAX - TRIM) or (TRIM - SERVOn_MIN);
    rotor speed (RSC, SRV_Channel::pwm_from_range): SERVOn_MIN + rsc (SERVOn_MAX - SERVOn_MIN); every output
    constrained to SERVOn_MIN..MAX. Which output is which: SERVOn_FUNCTION (heli defaults 1-3, 4, 8).
Both inverses solve the servo equations by least squares (exact for consistent outputs).
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from heli_sitl.basics import DEG, interpolate_n, invert_curve
from heli_sitl.limits import clamp_counted
from heli_sitl.resources import data_path, find

N_CONTROLS = 16
DEFAULT_PX4_PATH = data_path("params/px4_heli.toml")
PX4_FORMAT = "heli-px4-mixer/1"
SWASH_KINDS = ("H3_120", "H3_140", "H1")     # ArduPilot swashplate types ArduPilotSwash implements

__all__ = ["DEG", "N_CONTROLS", "DEFAULT_PX4_PATH", "PX4_FORMAT", "SWASH_KINDS", "H_SW_TYPE", "MixerConfigError",
           "interpolate_n", "invert_curve", "MotorMap", "Px4Setpoint", "Px4HeliMixer", "px4_mixer_from_mapping",
           "load_px4_mixer", "ArduPilotSwash", "ArduPilotParams", "load_ardupilot_parm"]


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

    ``outputs``: the output index (0-based: SERVOn is n-1) of swashplate servos 1-3 (SERVOn_FUNCTION 33-35),
    the tail servo (36) and the rotor speed output (RSC, 31); ArduPilot's heli defaults are 1-3, 4 and 8.
    ``servo_min_us``/``servo_max_us``: SERVOn_MIN/MAX of those five, in that order; ``servo_trim_us``/
    ``servo_reversed``: SERVOn_TRIM/REVERSED of the three swashplate servos; ``tail_trim_us``/``tail_reversed``,
    ``rsc_reversed`` likewise. col_min_us/col_max_us: H_COL_MIN/H_COL_MAX; col_ang_min_deg/max_deg: the blade
    pitch there (H_COL_ANG_MIN/MAX, set for this airframe); rsc_setpoint: H_RSC_SETPOINT as a fraction (the
    RSC output that holds the nominal rotor speed); the rotor is off at or below ``interlock_us``.

    Range policy (heli_sitl.limits): a pulse outside SERVOn_MIN..MAX is clamped to it and counted
    (``clamped``), since ArduPilot's SRV_Channel constrains every output to that range; a missing or
    non-finite value is counted (``rejected``) and the servo holds its last good position (trim before the
    first). A pulse of 0 is ArduPilot's "no output" (a channel not yet driven at boot): the servo holds, the
    rotor is off; counted in ``no_pulse``, not a reject. The defaults are the bridge's historic geometry
    (all ranges 1000..2000 us); ``from_ardupilot_params`` / ``from_parm`` build it from ArduPilot's names.
    """

    _ROLES = ("servo 1", "servo 2", "servo 3", "tail", "RSC")

    def __init__(self, kind: str = "H3_120", *, col_min_us: float = 1250.0, col_max_us: float = 1750.0,
                 col_ang_min_deg: float = -2.0, col_ang_max_deg: float = 10.0, col_reversed: bool = False,
                 cyclic_m_at_full: float = 0.008, tail_deg_at_full: float = 10.0, tail_zero_deg: float = 5.0,
                 rsc_setpoint: float = 0.7, interlock_us: float = 1400.0,
                 servo_trim_us=(1500.0, 1500.0, 1500.0), servo_reversed=(False, False, False),
                 outputs=(0, 1, 2, 3, 7), servo_min_us=(1000.0,) * 5, servo_max_us=(2000.0,) * 5,
                 tail_trim_us: float = 1500.0, tail_reversed: bool = False, rsc_reversed: bool = False):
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
        outputs = tuple(int(o) for o in outputs)
        if len(outputs) != 5 or len(set(outputs)) != 5 or not all(0 <= o < 32 for o in outputs):
            raise ValueError(f"ArduPilotSwash: outputs must be 5 distinct indices 0..31 (swash 1-3, tail, RSC), "
                             f"got {outputs!r}")
        lo = [float(v) for v in servo_min_us]
        hi = [float(v) for v in servo_max_us]
        if len(lo) != 5 or len(hi) != 5 or not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"ArduPilotSwash: servo_min_us < servo_max_us needed for each of 5 outputs, got "
                             f"{servo_min_us!r}, {servo_max_us!r}")
        trims = [float(t) for t in servo_trim_us] + [float(tail_trim_us)]
        for k, t in enumerate(trims):
            if not lo[k] <= t <= hi[k]:
                raise ValueError(f"ArduPilotSwash: {self._ROLES[k]} trim {t} lies outside its range "
                                 f"{lo[k]}..{hi[k]}")
        self.kind = kind
        self.outputs = outputs
        self.servo_min_us, self.servo_max_us = lo, hi
        # SRV_Channels::set_output_pwm_trimmed: out = trim + sign (pwm - 1500), sign -1 when SERVOn_REVERSED
        self._trim = trims[:3]
        self._sign = [-1.0 if r else 1.0 for r in servo_reversed]
        self.tail_trim_us, self.tail_sign = float(tail_trim_us), (-1.0 if tail_reversed else 1.0)
        self.rsc_reversed = bool(rsc_reversed)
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
        self._held = trims + [lo[4]]        # the last good pulse of each output (trim / rotor off at first)
        self.rejected = 0
        self.clamped = 0
        self.no_pulse = 0
        self.last_clamped = 0               # outputs clamped in the last pwm_to_delta call

    @classmethod
    def from_ardupilot_params(cls, params: dict, source: str = "<params>", **physical) -> "ArduPilotSwash":
        """Build from ArduPilot parameter names (as in a .parm file): H_SW_TYPE (1 H1, 2 H3_140, 3 H3_120),
        H_SW_COL_DIR, H_COL_MIN, H_COL_MAX, H_COL_ANG_MIN, H_COL_ANG_MAX, H_COL_ZERO_THRST, H_RSC_SETPOINT (%),
        SERVOn_FUNCTION (33-35 swashplate, 36 tail, 31 RSC) and SERVOn_MIN/MAX/TRIM/REVERSED of those outputs.
        H_COL_ANG_MIN/MAX are required (ArduPilot's +-90 defaults are placeholders); any other missing name
        takes ArduPilot's default (heli outputs 1-3, 4, 8; SERVOn 1100/1900/1500). A value
        ArduPilot or this sim cannot use is a ValueError naming the source (``params.where(key)`` when the
        mapping has it: file and line), the key and the value. ``physical`` passes cyclic_m_at_full,
        tail_deg_at_full, tail_zero_deg."""
        kinds = {v: k for k, v in H_SW_TYPE.items()}
        where = getattr(params, "where", None)

        def at(key):
            return where(key) if where is not None else source

        def num(key, default, lo=-math.inf, hi=math.inf, integer=False):
            v = params.get(key, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
                raise ValueError(f"{at(key)}: key '{key}' must be a finite number, got {v!r}")
            v = float(v)
            if not lo <= v <= hi or (integer and v != int(v)):
                kind_txt = "a whole number " if integer else ""
                raise ValueError(f"{at(key)}: key '{key}' = {v:g} must be {kind_txt}in {lo:g}..{hi:g}")
            return v

        sw = int(num("H_SW_TYPE", 3, 0, 5, True))
        if sw not in kinds:
            raise ValueError(f"{at('H_SW_TYPE')}: key 'H_SW_TYPE' = {sw} is not supported (1 H1, 2 H3_140, "
                             f"3 H3_120)")
        col_min, col_max = num("H_COL_MIN", 1250, 1000, 2000), num("H_COL_MAX", 1750, 1000, 2000)
        if col_min >= col_max:
            raise ValueError(f"{at('H_COL_MAX')}: key 'H_COL_MAX' = {col_max:g} must exceed H_COL_MIN = "
                             f"{col_min:g}")
        for key in ("H_COL_ANG_MIN", "H_COL_ANG_MAX"):
            if key not in params:   # ArduPilot's defaults (-90 / 90) are placeholders, not an airframe's pitch
                raise ValueError(f"{source}: {key} is not set; the simulator needs the blade pitch (deg) at "
                                 f"{'H_COL_MIN' if key.endswith('MIN') else 'H_COL_MAX'}")
        ang_min, ang_max = num("H_COL_ANG_MIN", -10, -20, 0), num("H_COL_ANG_MAX", 10, 5, 20)
        num("H_COL_ZERO_THRST", 0, ang_min, min(ang_max, 0.0))
        # which output drives what: the first SERVOn with the function, else ArduPilot's heli default
        functions = {}
        for n in range(1, 33):
            key = f"SERVO{n}_FUNCTION"
            if key in params:
                fn = int(num(key, 0, -1, 1000, True))
                functions.setdefault(fn, n)
        outputs = []
        for fn, default_n in ((33, 1), (34, 2), (35, 3), (36, 4), (31, 8)):
            n = functions.get(fn)
            if n is None:
                dkey = f"SERVO{default_n}_FUNCTION"
                if dkey in params and int(params[dkey]) != fn:
                    raise ValueError(f"{at(dkey)}: no output has function {fn} ({_AP_FUNCTION_NAMES[fn]}) and "
                                     f"its default output SERVO{default_n} is set to {int(params[dkey])}")
                n = default_n
            outputs.append(n)
        lo, hi, trim, rev = [], [], [], []
        for n in outputs:
            a, b = num(f"SERVO{n}_MIN", 1100, 500, 2200), num(f"SERVO{n}_MAX", 1900, 800, 2200)
            if a >= b:
                raise ValueError(f"{at(f'SERVO{n}_MAX')}: key 'SERVO{n}_MAX' = {b:g} must exceed "
                                 f"SERVO{n}_MIN = {a:g}")
            t = num(f"SERVO{n}_TRIM", 1500, a, b)
            lo.append(a), hi.append(b), trim.append(t)
            rev.append(num(f"SERVO{n}_REVERSED", 0, 0, 1, True) == 1)
        for k in range(3):
            if not 1000.0 <= trim[k] <= 2000.0:
                n = outputs[k]
                raise ValueError(f"{at(f'SERVO{n}_TRIM')}: key 'SERVO{n}_TRIM' = {trim[k]:g} must be in "
                                 f"1000..2000 for a swashplate servo")
        return cls(kinds[sw], col_min_us=col_min, col_max_us=col_max, col_ang_min_deg=ang_min,
                   col_ang_max_deg=ang_max, col_reversed=num("H_SW_COL_DIR", 0, 0, 1, True) == 1,
                   rsc_setpoint=num("H_RSC_SETPOINT", 70, 10, 100) / 100.0, interlock_us=lo[4],
                   servo_trim_us=tuple(trim[:3]), servo_reversed=tuple(rev[:3]),
                   outputs=tuple(n - 1 for n in outputs), servo_min_us=tuple(lo), servo_max_us=tuple(hi),
                   tail_trim_us=trim[3], tail_reversed=rev[3], rsc_reversed=rev[4], **physical)

    @classmethod
    def from_parm(cls, path, **physical) -> "ArduPilotSwash":
        """Read an ArduPilot parameter file (heli_sitl.swashplate.load_ardupilot_parm) and build from it."""
        params = load_ardupilot_parm(path)
        return cls.from_ardupilot_params(params, str(path), **physical)

    def _read(self, pwm_us) -> list[float]:
        """The five outputs (swash 1-3, tail, RSC) as pulses within their ranges, by the range policy."""
        try:
            raw = np.asarray(pwm_us, dtype=float).ravel().tolist()
        except (TypeError, ValueError):
            raw = []
        n = len(raw)
        vals = [raw[i] if i < n else math.nan for i in self.outputs]
        held = self._held
        for k in range(5):
            if vals[k] == 0.0:                       # ArduPilot's "no output"
                self.no_pulse += 1
                vals[k] = held[k] if k < 4 else self.servo_min_us[4]
        out, clamped, bad = clamp_counted(vals, self.servo_min_us, self.servo_max_us)
        if bad:
            self.rejected += bad
            out = [h if v != v else v for v, h in zip(out, held)]
        self.clamped += clamped
        self.last_clamped = clamped
        self._held = out
        return out

    def pwm_to_delta(self, pwm_us) -> tuple[np.ndarray, float]:
        """Servo PWM (16 or 32,) us -> (delta (4,), throttle)."""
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
        # tail: SRV_Channel::pwm_from_angle, trim +- the travel to SERVOn_MAX / SERVOn_MIN
        t0, t_lo, t_hi = self.tail_trim_us, self.servo_min_us[3], self.servo_max_us[3]
        yaw = (tail_us - t0) / (t_hi - t0) if tail_us >= t0 else (tail_us - t0) / (t0 - t_lo)
        yaw *= self.tail_sign
        delta = np.array([d_o, roll * self.cyclic_m_at_full, pitch * self.cyclic_m_at_full,
                          (self.tail_zero_deg + yaw * self.tail_deg_at_full) * DEG])
        # rotor speed: SRV_Channel::pwm_from_range, SERVOn_MIN..MAX = 0..1 of the RSC output
        r_lo, r_hi = self.servo_min_us[4], self.servo_max_us[4]
        rsc = (rsc_us - r_lo) / (r_hi - r_lo)
        if self.rsc_reversed:
            rsc = 1.0 - rsc
        off = (rsc_us >= self.interlock_us) if self.rsc_reversed else (rsc_us <= self.interlock_us)
        throttle = 0.0 if off else min(max(rsc / self.rsc_setpoint, 0.0), 1.0)
        return delta, throttle

    def delta_to_pwm(self, delta, throttle: float = 1.0) -> np.ndarray:
        """Inverse of pwm_to_delta -> PWM us (floats; ArduPilot itself truncates to whole us), 16 outputs (32
        when an output lies beyond 16), unused ones 1500. Exact within the servo ranges, for throttle 0 and for
        throttle whose RSC output lies beyond the interlock."""
        d_o, d_phi, d_theta, d_psi = (float(v) for v in delta)
        coll = (d_o / DEG - self.col_ang_min_deg) / (self.col_ang_max_deg - self.col_ang_min_deg)
        cs = coll * (self.col_max_us - self.col_min_us) / 1000.0 + (self.col_min_us - 1000.0) / 1000.0
        if self.col_reversed:
            cs = 1.0 - cs
        mix = self.m @ np.array([d_phi / self.cyclic_m_at_full, d_theta / self.cyclic_m_at_full, cs]) + self.offset
        out = np.full(N_CONTROLS if max(self.outputs) < N_CONTROLS else 32, 1500.0)
        o = self.outputs
        # rc_write_swash: 1000 + 1000 mix, then set_output_pwm_trimmed: trim + sign (pwm - 1500)
        for k, (t, g, v) in enumerate(zip(self._trim, self._sign, mix.tolist())):
            out[o[k]] = t + g * (1000.0 * v - 500.0)
        yaw = self.tail_sign * (d_psi / DEG - self.tail_zero_deg) / self.tail_deg_at_full
        t0 = self.tail_trim_us
        out[o[3]] = t0 + yaw * ((self.servo_max_us[3] - t0) if yaw >= 0 else (t0 - self.servo_min_us[3]))
        t = min(max(float(throttle), 0.0), 1.0)
        rsc = t * self.rsc_setpoint
        if self.rsc_reversed:
            rsc = 1.0 - rsc
        out[o[4]] = self.servo_min_us[4] + rsc * (self.servo_max_us[4] - self.servo_min_us[4])
        return out


_AP_FUNCTION_NAMES = {31: "HeliRSC", 33: "Motor1", 34: "Motor2", 35: "Motor3", 36: "Motor4"}


class ArduPilotParams(dict):
    """An ArduPilot parameter file read by load_ardupilot_parm: name -> value, with ``where(name)`` ->
    "FILE:LINE" for messages (the file alone for a name the file does not set)."""

    def __init__(self, source: str):
        super().__init__()
        self.source = source
        self.lines: dict[str, int] = {}

    def where(self, name: str) -> str:
        line = self.lines.get(name)
        return f"{self.source}:{line}" if line is not None else self.source


_PARM_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")


def load_ardupilot_parm(path) -> ArduPilotParams:
    """Read an ArduPilot parameter file (.parm / .param: "NAME VALUE" or "NAME,VALUE" per line, '#' comments,
    as MAVProxy and Mission Planner write them). Every name the file sets is kept. A line that is not a name
    and a finite number, a name given twice, or a file that cannot be read is a ValueError of one line naming
    the file, the line number and the text."""
    path = find(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ArduPilot parameter file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ValueError(f"{path}:{line}: not a text parameter file (byte 0x{raw[exc.start]:02x} is not "
                         f"UTF-8)") from None
    params = ArduPilotParams(str(path))
    for i, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        parts = [p for p in re.split(r"[,\s]+", body) if p]
        shown = body if len(body) <= 60 else body[:57] + "..."
        if len(parts) != 2 or not _PARM_NAME.fullmatch(parts[0]):
            raise ValueError(f"{path}:{i}: expected NAME VALUE (NAME: capitals, digits, _; up to 16), got "
                             f"{shown!r}")
        name, value = parts
        try:
            v = float(value)
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            raise ValueError(f"{path}:{i}: {name} = {value!r} is not a finite number")
        if name in params:
            raise ValueError(f"{path}:{i}: {name} is set again (first on line {params.lines[name]})")
        params[name] = int(v) if v == int(v) and abs(v) < 2 ** 53 else v
        params.lines[name] = i
    if not params:
        raise ValueError(f"{path}: no parameters in the file")
    return params
