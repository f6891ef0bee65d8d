"""Simulated sensors from the state and the simulator's specific force: IMU, magnetometer, barometer, GPS, and
the Polhemus 6-DOF tracker of the paper's section 4 experiments.

All frames follow docs/api.md: NED inertial, FRD body. Units at the boundary are in the names
(m/s^2, rad/s, gauss, hPa, m, degC, deg). Randomness comes only from the numpy Generator passed in; time
only from the t_s arguments. Same seed, same calls -> the same samples, bit for bit.

Noise profiles (NoiseProfile; pass a name or an instance):
  "jmavsim"   jMAVSim's defaults: accel 0.05 m/s^2, gyro 0.01 rad/s,
              mag 0.005 G, baro altitude 0.1 m white Gaussian; GPS position a first-order Gauss-Markov
              random walk; no bias.
  "polhemus"  as "jmavsim", plus the Polhemus tracker's static accuracy (Kim & Tilbury section 4):
              0.5 in (12.7 mm) rms position, 2 deg rms orientation, on `.polhemus()`.
  "ideal"     no noise and no bias anywhere.
Latency: each stream (IMU at imu_rate_hz, GPS at gps_rate_hz, Polhemus at polhemus_rate_hz) goes through a
delay line of round(latency * rate) samples, so call each method once per sample of its rate.
"""
from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from heli_sitl.basics import DEFAULT_HOME, is_finite_number
from heli_sitl.frames import ned_to_geodetic
from heli_sitl.state import EULER, O, POS, S, VEL

_SF_X, _SF_Y, _SF_Z = O["sf_x"], O["sf_y"], O["sf_z"]
_PHI, _P, _Z, _VX = S["phi"], S["p"], S["z"], S["vx"]

G0_M_S2 = 9.80665
# ISA troposphere (ICAO Doc 7488)
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_R_J_KG_K = 287.05287
ISA_EXP = G0_M_S2 / (ISA_R_J_KG_K * ISA_LAPSE_K_M)   # 5.25588
# PX4 clips HIL_SENSOR accel at +-16 g and gyro at +-2000 deg/s; a real MEMS IMU saturates the same way
ACCEL_RANGE_M_S2 = 16.0 * G0_M_S2
GYRO_RANGE_RAD_S = math.radians(2000.0)

JMAVSIM_MAG_NED_GAUSS = (0.21523, 0.00771, 0.42741)   # jMAVSim's earth field, valid at DEFAULT_HOME
# IGRF-13 (epoch 2020) dipole coefficients, nT: used for the field away from the default home
_IGRF_G10, _IGRF_G11, _IGRF_H11 = -29404.8, -1450.9, 4652.5


# ---------------------------------------------------------------------------------------------------------
# atmosphere and field models
# ---------------------------------------------------------------------------------------------------------
def isa_pressure_hpa(alt_m):
    """ISA static pressure (hPa) at geopotential altitude alt_m: p0 (1 - L h / T0)^(g / (R L))."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * np.asarray(alt_m, dtype=float) / ISA_T0_K) ** ISA_EXP / 100.0


def isa_altitude_m(p_hpa):
    """Pressure altitude (m) of a static pressure (hPa): the inverse of isa_pressure_hpa."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (np.asarray(p_hpa, dtype=float) * 100.0 / ISA_P0_PA)
                                       ** (1.0 / ISA_EXP))


def isa_temperature_c(alt_m):
    """ISA temperature (degC): T0 - L h."""
    return ISA_T0_K - ISA_LAPSE_K_M * np.asarray(alt_m, dtype=float) - 273.15


def isa_density_kg_m3(alt_m):
    t = ISA_T0_K - ISA_LAPSE_K_M * np.asarray(alt_m, dtype=float)
    return isa_pressure_hpa(alt_m) * 100.0 / (ISA_R_J_KG_K * t)


def _isa_pressure_hpa(alt_m: float) -> float:
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_m / ISA_T0_K) ** ISA_EXP / 100.0


def _isa_density(alt_m: float) -> float:
    return _isa_pressure_hpa(alt_m) * 100.0 / (ISA_R_J_KG_K * (ISA_T0_K - ISA_LAPSE_K_M * alt_m))


def dipole_field_ned_gauss(lat_deg: float, lon_deg: float) -> np.ndarray:
    """Earth field (gauss, NED) of the IGRF-13 tilted dipole at the surface (spherical earth, r = a).

    V = a (a/r)^2 [g10 cos t + (g11 cos l + h11 sin l) sin t], t colatitude, l longitude;
    X = -B_theta (north), Y = B_lambda (east), Z = -B_r (down). Accurate to some 10-20 deg in declination:
    pass SensorSuite(mag_ned_gauss=...) where the autopilot checks the field against its own model.
    """
    t = math.radians(90.0 - lat_deg)
    lo = math.radians(lon_deg)
    ct, st, cl, sl = math.cos(t), math.sin(t), math.cos(lo), math.sin(lo)
    m = _IGRF_G11 * cl + _IGRF_H11 * sl
    b_r = 2.0 * (_IGRF_G10 * ct + m * st)
    b_t = -(-_IGRF_G10 * st + m * ct)
    b_l = -(-_IGRF_G11 * sl + _IGRF_H11 * cl)
    return np.array([-b_t, b_l, -b_r]) * 1e-5      # nT -> gauss


# ---------------------------------------------------------------------------------------------------------
# noise profiles
# ---------------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class NoiseProfile:
    """1-sigma values. White noise per sample; biases drawn once per SensorSuite; GPS position error a
    first-order Gauss-Markov process (std gps_pos_std_*, correlation time gps_pos_tau_s)."""
    name: str
    accel_std_m_s2: float = 0.0
    gyro_std_rad_s: float = 0.0
    mag_std_gauss: float = 0.0
    baro_alt_std_m: float = 0.0
    accel_bias_std_m_s2: float = 0.0
    gyro_bias_std_rad_s: float = 0.0
    gps_pos_std_h_m: float = 0.0
    gps_pos_std_v_m: float = 0.0
    gps_pos_tau_s: float = 60.0
    gps_vel_std_m_s: float = 0.0
    gps_eph_m: float = 1.0          # reported accuracy (HIL_GPS eph/epv); PX4 needs < 3 m / 5 m
    gps_epv_m: float = 1.5
    gps_satellites: int = 10
    pose_pos_std_m: float = 0.0     # Polhemus tracker
    pose_euler_std_rad: float = 0.0


_JMAVSIM = dict(accel_std_m_s2=0.05, gyro_std_rad_s=0.01, mag_std_gauss=0.005, baro_alt_std_m=0.1,
                gps_pos_std_h_m=0.3, gps_pos_std_v_m=0.5, gps_pos_tau_s=60.0, gps_vel_std_m_s=0.05)
PROFILES = {
    "jmavsim": NoiseProfile("jmavsim", **_JMAVSIM),
    "polhemus": NoiseProfile("polhemus", **_JMAVSIM, pose_pos_std_m=0.5 * 0.0254,
                             pose_euler_std_rad=math.radians(2.0)),
    "ideal": NoiseProfile("ideal"),
}


@dataclasses.dataclass(frozen=True)
class ImuSample:
    """One HIL_SENSOR worth: FRD specific force m/s^2 and rates rad/s, field gauss FRD, baro."""
    accel_frd: np.ndarray
    gyro_frd: np.ndarray
    mag_frd_gauss: np.ndarray
    abs_pressure_hpa: float
    diff_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


@dataclasses.dataclass(frozen=True)
class GpsSample:
    lat_deg: float
    lon_deg: float
    alt_m: float            # MSL (home altitude - z)
    v_ned: np.ndarray       # m/s
    fix_type: int           # 3 = 3D fix
    eph_m: float
    epv_m: float
    satellites: int


class DelayLine:
    """Fixed delay of n samples: push(x_k) returns x_{k-n} (x_0 while fewer than n samples have come)."""

    def __init__(self, n: int):
        if n < 0:
            raise ValueError(f"DelayLine: n must be >= 0, got {n}")
        self.n = int(n)
        self._buf: collections.deque = collections.deque(maxlen=self.n + 1)

    def push(self, item):
        if not self._buf:
            self._buf.extend([item] * (self.n + 1))
        else:
            self._buf.append(item)
        return self._buf[0]


class SensorSuite:
    """IMU + magnetometer + barometer, GPS and Polhemus from the simulator state.

    profile: a PROFILES name or a NoiseProfile. rng: numpy Generator (the only randomness).
    home: (lat_deg, lon_deg, alt_m MSL) of the NED origin. latency_s: delay of every stream (s);
    gps_latency_s overrides it for GPS (jMAVSim uses 0.2 s). mag_ned_gauss: earth field at home; default
    jMAVSim's field at the default home, else the IGRF dipole at home.
    """

    def __init__(self, profile="jmavsim", rng: np.random.Generator | None = None, home=DEFAULT_HOME,
                 latency_s: float = 0.0, *, imu_rate_hz: float = 250.0, gps_rate_hz: float = 10.0,
                 polhemus_rate_hz: float = 50.0, gps_latency_s: float | None = None, mag_ned_gauss=None):
        if isinstance(profile, str):
            if profile not in PROFILES:
                raise ValueError(f"SensorSuite: unknown profile {profile!r} (known: {', '.join(PROFILES)})")
            profile = PROFILES[profile]
        if not isinstance(profile, NoiseProfile):
            raise TypeError(f"SensorSuite: profile must be a name or a NoiseProfile, got {profile!r}")
        if rng is None:
            raise ValueError("SensorSuite: pass a seeded numpy Generator (rng=np.random.default_rng(seed))")
        for name, v in (("latency_s", latency_s), ("gps_latency_s", 0.0 if gps_latency_s is None else gps_latency_s)):
            if not (is_finite_number(v) and v >= 0):
                raise ValueError(f"SensorSuite: {name} must be a finite number >= 0, got {v!r}")
        for name, v in (("imu_rate_hz", imu_rate_hz), ("gps_rate_hz", gps_rate_hz),
                        ("polhemus_rate_hz", polhemus_rate_hz)):
            if not (is_finite_number(v) and v > 0):
                raise ValueError(f"SensorSuite: {name} must be a finite number > 0, got {v!r}")
        self.profile = profile
        self.rng = rng
        self.home = tuple(float(v) for v in home)
        if mag_ned_gauss is None:
            at_default = (abs(self.home[0] - DEFAULT_HOME[0]) < 1.0 and abs(self.home[1] - DEFAULT_HOME[1]) < 1.0)
            mag_ned_gauss = JMAVSIM_MAG_NED_GAUSS if at_default else dipole_field_ned_gauss(*self.home[:2])
        self.mag_ned_gauss = np.array(mag_ned_gauss, dtype=float)
        gl = latency_s if gps_latency_s is None else gps_latency_s
        self.delay_samples = {"imu": int(round(latency_s * imu_rate_hz)), "gps": int(round(gl * gps_rate_hz)),
                              "polhemus": int(round(latency_s * polhemus_rate_hz))}
        self._delay = {k: DelayLine(n) for k, n in self.delay_samples.items()}
        self._imu_delay = self._delay["imu"]
        p = profile
        self.accel_bias_frd = rng.standard_normal(3) * p.accel_bias_std_m_s2
        self.gyro_bias_frd = rng.standard_normal(3) * p.gyro_bias_std_rad_s
        self._accel_bias = self.accel_bias_frd.tolist()
        self._gyro_bias = self.gyro_bias_frd.tolist()
        self._mag = self.mag_ned_gauss.tolist()
        self._gps_err = rng.standard_normal(3) * np.array([p.gps_pos_std_h_m, p.gps_pos_std_h_m, p.gps_pos_std_v_m])
        self._gps_t: float | None = None

    # -- IMU, magnetometer, barometer ----------------------------------------------------------------------
    def imu(self, t_s: float, x, y) -> ImuSample:
        """x: state (N_STATE,); y: output (N_OUT,) or StepOutput, for the specific force sf_x..sf_z (FRD).

        Written in scalar floats (no small numpy temporaries): it runs once per physics frame in lockstep.
        """
        p = self.profile
        xs = x.tolist() if type(x) is np.ndarray and x.dtype == np.float64 else np.asarray(x, dtype=float).tolist()
        ys = getattr(y, "out", y)
        ys = ys.tolist() if type(ys) is np.ndarray and ys.dtype == np.float64 else \
            np.asarray(ys, dtype=float).tolist()
        sfx, sfy, sfz = ys[_SF_X], ys[_SF_Y], ys[_SF_Z]
        phi, theta, psi = xs[_PHI], xs[_PHI + 1], xs[_PHI + 2]
        # R_BI = R_IB^T with R_IB = Rz(psi) Ry(theta) Rx(phi) (frames.dcm_from_euler, section 3.1)
        cph, sph, cth, sth, cps, sps = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                                        math.cos(psi), math.sin(psi))
        r00, r01, r02 = cth * cps, cth * sps, -sth
        r10, r11, r12 = sph * sth * cps - cph * sps, sph * sth * sps + cph * cps, sph * cth
        r20, r21, r22 = cph * sth * cps + sph * sps, cph * sth * sps - sph * cps, cph * cth
        w = self.rng.standard_normal(10).tolist()     # one draw per sample: accel 3, gyro 3, mag 3, baro 1
        ab, gb = self._accel_bias, self._gyro_bias
        sa, sg, sm = p.accel_std_m_s2, p.gyro_std_rad_s, p.mag_std_gauss
        lim_a, lim_g = ACCEL_RANGE_M_S2, GYRO_RANGE_RAD_S
        a0, a1, a2 = sfx + ab[0] + w[0] * sa, sfy + ab[1] + w[1] * sa, sfz + ab[2] + w[2] * sa
        g0, g1, g2 = xs[_P] + gb[0] + w[3] * sg, xs[_P + 1] + gb[1] + w[4] * sg, xs[_P + 2] + gb[2] + w[5] * sg
        # min(max(v, -lim), lim) as conditionals (the same value, NaN included; no builtin calls)
        accel = [lim_a if v > lim_a else (-lim_a if v < -lim_a else v) for v in (a0, a1, a2)]
        gyro = [lim_g if v > lim_g else (-lim_g if v < -lim_g else v) for v in (g0, g1, g2)]
        mn, me, md = self._mag
        mag = (r00 * mn + r01 * me + r02 * md + w[6] * sm, r10 * mn + r11 * me + r12 * md + w[7] * sm,
               r20 * mn + r21 * me + r22 * md + w[8] * sm)
        alt_msl = self.home[2] - xs[_Z]
        alt_meas = alt_msl + w[9] * p.baro_alt_std_m
        u_fwd = r00 * xs[_VX] + r01 * xs[_VX + 1] + r02 * xs[_VX + 2]     # still air: airspeed along x_B
        q_pa = 0.5 * _isa_density(alt_msl) * u_fwd * u_fwd if u_fwd > 0.0 else 0.0
        sample = ImuSample(np.array(accel), np.array(gyro), np.array(mag), _isa_pressure_hpa(alt_meas),
                           q_pa / 100.0, alt_meas, ISA_T0_K - ISA_LAPSE_K_M * alt_msl - 273.15)
        return self._imu_delay.push(sample)

    # -- GPS ---------------------------------------------------------------------------------------------
    def gps(self, t_s: float, x) -> GpsSample:
        """Geodetic position around home (WGS-84) with a Gauss-Markov error, NED velocity with white noise."""
        p = self.profile
        x = np.asarray(x, dtype=float)
        t = float(t_s)
        dt = 0.0 if self._gps_t is None else max(t - self._gps_t, 0.0)
        self._gps_t = t
        a = math.exp(-dt / p.gps_pos_tau_s)
        sig = np.array([p.gps_pos_std_h_m, p.gps_pos_std_h_m, p.gps_pos_std_v_m])
        # e_k+1 = a e_k + sigma sqrt(1 - a^2) w_k: stationary std sigma, correlation time tau
        self._gps_err = a * self._gps_err + sig * math.sqrt(max(1.0 - a * a, 0.0)) * self.rng.standard_normal(3)
        n, e, d = x[POS] + self._gps_err
        lat, lon, alt = ned_to_geodetic(n, e, d, *self.home)
        v = x[VEL] + self.rng.standard_normal(3) * p.gps_vel_std_m_s
        sample = GpsSample(lat_deg=lat, lon_deg=lon, alt_m=alt, v_ned=v, fix_type=3, eph_m=p.gps_eph_m,
                           epv_m=p.gps_epv_m, satellites=p.gps_satellites)
        return self._delay["gps"].push(sample)

    # -- Polhemus tracker (section 4) --------------------------------------------------------------------
    def polhemus(self, t_s: float, x) -> tuple[np.ndarray, np.ndarray]:
        """(pos_ned (3,) m, euler (3,) rad) with the tracker's static accuracy (profile pose_*)."""
        p = self.profile
        x = np.asarray(x, dtype=float)
        pos = x[POS] + self.rng.standard_normal(3) * p.pose_pos_std_m
        eul = x[EULER] + self.rng.standard_normal(3) * p.pose_euler_std_rad
        return self._delay["polhemus"].push((pos, eul))
