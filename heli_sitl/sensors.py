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
from heli_sitl.jit import njit

from heli_sitl.basics import DEFAULT_HOME, is_finite_number
from heli_sitl.frames import geodetic_about, home_ecef
from heli_sitl.state import EULER, O, POS, S

_SF_X, _SF_Y, _SF_Z = O["sf_x"], O["sf_y"], O["sf_z"]
_PHI, _P, _Z, _VX = S["phi"], S["p"], S["z"], S["vx"]
_X = S["x"]
assert S["y"] == _X + 1 and _Z == _X + 2 and S["vz"] == _VX + 2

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


@njit(cache=True)
def _isa_pressure_hpa(alt_m: float) -> float:
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_m / ISA_T0_K) ** ISA_EXP / 100.0


@njit(cache=True)
def _isa_density(alt_m: float) -> float:
    return _isa_pressure_hpa(alt_m) * 100.0 / (ISA_R_J_KG_K * (ISA_T0_K - ISA_LAPSE_K_M * alt_m))


# _imu_kernel's configuration vector (SensorSuite._imu_cfg): biases, noise sigmas, earth field, home altitude
_C_AB, _C_GB, _C_SA, _C_SG, _C_SM, _C_MAG, _C_ALT0, _C_SBARO, N_IMU_CFG = 0, 3, 6, 7, 8, 9, 12, 13, 14
N_IMU_OUT = 13    # accel 3, gyro 3, mag 3, abs pressure hPa, diff pressure hPa, pressure altitude m, temperature C


@njit(cache=True)
def _imu_kernel(x, y, w, c, out) -> None:
    """One IMU/mag/baro sample into out (N_IMU_OUT,) from the state x, the outputs y (specific force), the ten
    standard normal draws w (accel 3, gyro 3, mag 3, baro 1) and the configuration c (N_IMU_CFG,). Compiled:
    it runs once per frame; ``_imu_kernel.py_func`` is the same code interpreted (the test compares the two
    bit for bit)."""
    sfx, sfy, sfz = y[_SF_X], y[_SF_Y], y[_SF_Z]
    phi, theta, psi = x[_PHI], x[_PHI + 1], x[_PHI + 2]
    # R_BI = R_IB^T with R_IB = Rz(psi) Ry(theta) Rx(phi) (frames.dcm_from_euler, section 3.1)
    cph, sph, cth, sth, cps, sps = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                                    math.cos(psi), math.sin(psi))
    r00, r01, r02 = cth * cps, cth * sps, -sth
    r10, r11, r12 = sph * sth * cps - cph * sps, sph * sth * sps + cph * cps, sph * cth
    r20, r21, r22 = cph * sth * cps + sph * sps, cph * sth * sps - sph * cps, cph * cth
    sa, sg, sm = c[_C_SA], c[_C_SG], c[_C_SM]
    lim_a, lim_g = ACCEL_RANGE_M_S2, GYRO_RANGE_RAD_S
    for i in range(3):
        # min(max(v, -lim), lim) as conditionals (the same value, NaN included)
        a = (sfx, sfy, sfz)[i] + c[_C_AB + i] + w[i] * sa
        out[i] = lim_a if a > lim_a else (-lim_a if a < -lim_a else a)
        g = x[_P + i] + c[_C_GB + i] + w[3 + i] * sg
        out[3 + i] = lim_g if g > lim_g else (-lim_g if g < -lim_g else g)
    mn, me, md = c[_C_MAG], c[_C_MAG + 1], c[_C_MAG + 2]
    out[6] = r00 * mn + r01 * me + r02 * md + w[6] * sm
    out[7] = r10 * mn + r11 * me + r12 * md + w[7] * sm
    out[8] = r20 * mn + r21 * me + r22 * md + w[8] * sm
    alt_msl = c[_C_ALT0] - x[_Z]
    alt_meas = alt_msl + w[9] * c[_C_SBARO]
    u_fwd = r00 * x[_VX] + r01 * x[_VX + 1] + r02 * x[_VX + 2]     # still air: airspeed along x_B
    q_pa = 0.5 * _isa_density(alt_msl) * u_fwd * u_fwd if u_fwd > 0.0 else 0.0
    out[9] = _isa_pressure_hpa(alt_meas)
    out[10] = q_pa / 100.0
    out[11] = alt_meas
    out[12] = ISA_T0_K - ISA_LAPSE_K_M * alt_msl - 273.15


# _gps_kernel's configuration g (N_GPS_CFG,): Gauss-Markov time constant, position stds (h, h, v), velocity
# std, then the home's ECEF point and NED->ECEF rows (frames.home_ecef)
_G_TAU, _G_STD, _G_VSTD, _G_O, _G_R, N_GPS_CFG = 0, 1, 4, 5, 8, 17
N_GPS_OUT = 6     # lat deg, lon deg, alt m (MSL), vn, ve, vd m/s


@njit(cache=True)
def _gps_kernel(dt, x, err, w, g, out) -> None:
    """One GPS sample into out (N_GPS_OUT,): the position error err (3,) advanced dt seconds as a Gauss-Markov
    walk (in place: e = a e + sigma sqrt(1 - a^2) w, a = exp(-dt / tau)), the position plus it as WGS-84
    around home (frames.geodetic_about), the velocity plus white noise; w: the six standard normal draws
    (position 3, velocity 3). Compiled: SensorSuite.gps and autopilot_bridge.px4_frames run this one function."""
    a = math.exp(-dt / g[_G_TAU])
    s = math.sqrt(max(1.0 - a * a, 0.0))
    for i in range(3):
        err[i] = a * err[i] + g[_G_STD + i] * s * w[i]
    lat, lon, alt = geodetic_about(x[_X] + err[0], x[_X + 1] + err[1], x[_X + 2] + err[2], g[_G_O:_G_O + 3],
                                   g[_G_R:_G_R + 9])
    out[0] = lat
    out[1] = lon
    out[2] = alt
    for i in range(3):
        out[3 + i] = x[_VX + i] + w[3 + i] * g[_G_VSTD]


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
    # the N_IMU_OUT values in _imu_kernel's order (the arrays above are views of it): for compiled encoders
    values: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)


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
        self._imu_cfg = np.concatenate([self.accel_bias_frd, self.gyro_bias_frd,
                                        [p.accel_std_m_s2, p.gyro_std_rad_s, p.mag_std_gauss], self.mag_ned_gauss,
                                        [self.home[2], p.baro_alt_std_m]]).astype(float)
        assert self._imu_cfg.shape == (N_IMU_CFG,)
        self._gps_err = rng.standard_normal(3) * np.array([p.gps_pos_std_h_m, p.gps_pos_std_h_m, p.gps_pos_std_v_m])
        self._gps_t: float | None = None
        o, r = home_ecef(*self.home)
        self._gps_cfg = np.concatenate([[p.gps_pos_tau_s, p.gps_pos_std_h_m, p.gps_pos_std_h_m, p.gps_pos_std_v_m,
                                         p.gps_vel_std_m_s], o, r]).astype(float)
        assert self._gps_cfg.shape == (N_GPS_CFG,)

    # -- IMU, magnetometer, barometer ----------------------------------------------------------------------
    def imu(self, t_s: float, x, y) -> ImuSample:
        """x: state (N_STATE,); y: output (N_OUT,) or StepOutput, for the specific force sf_x..sf_z (FRD).

        The arithmetic is the compiled _imu_kernel (it runs once per frame in lockstep)."""
        if not (type(x) is np.ndarray and x.dtype == np.float64):
            x = np.asarray(x, dtype=float)
        ys = getattr(y, "out", y)
        if not (type(ys) is np.ndarray and ys.dtype == np.float64):
            ys = np.asarray(ys, dtype=float)
        r = np.empty(N_IMU_OUT)
        _imu_kernel(x, ys, self.imu_noise(), self._imu_cfg, r)
        return self.imu_sample(r)

    def imu_noise(self) -> np.ndarray:
        """The standard normal draws of one IMU sample (one draw of ten: accel 3, gyro 3, mag 3, baro 1)."""
        return self.rng.standard_normal(10)

    def imu_sample(self, r: np.ndarray) -> ImuSample:
        """The sample of the N_IMU_OUT values _imu_kernel wrote into r, through the IMU delay line."""
        v = r.tolist()
        sample = object.__new__(ImuSample)      # ImuSample(...) without the frozen __init__'s eight
        sample.__dict__.update(accel_frd=r[0:3], gyro_frd=r[3:6], mag_frd_gauss=r[6:9],  # __setattr__ calls
                               abs_pressure_hpa=v[9], diff_pressure_hpa=v[10], pressure_alt_m=v[11],
                               temperature_c=v[12], values=r)
        return self._imu_delay.push(sample)

    # -- GPS ---------------------------------------------------------------------------------------------
    def gps(self, t_s: float, x) -> GpsSample:
        """Geodetic position around home (WGS-84) with a Gauss-Markov error, NED velocity with white noise."""
        x = np.asarray(x, dtype=float)
        t = float(t_s)
        dt = 0.0 if self._gps_t is None else max(t - self._gps_t, 0.0)
        self._gps_t = t
        # e_k+1 = a e_k + sigma sqrt(1 - a^2) w_k: stationary std sigma, correlation time tau (_gps_kernel)
        out = np.empty(N_GPS_OUT)
        _gps_kernel(dt, x, self._gps_err, self.rng.standard_normal(6), self._gps_cfg, out)
        return self._delay["gps"].push(self.gps_sample(out))

    def gps_sample(self, out: np.ndarray) -> GpsSample:
        """The GpsSample of the N_GPS_OUT values _gps_kernel wrote into out (no delay line)."""
        p = self.profile
        lat, lon, alt = out[:3].tolist()
        return GpsSample(lat_deg=lat, lon_deg=lon, alt_m=alt, v_ned=out[3:6], fix_type=3, eph_m=p.gps_eph_m,
                         epv_m=p.gps_epv_m, satellites=p.gps_satellites)

    # -- Polhemus tracker (section 4) --------------------------------------------------------------------
    def polhemus(self, t_s: float, x) -> tuple[np.ndarray, np.ndarray]:
        """(pos_ned (3,) m, euler (3,) rad) with the tracker's static accuracy (profile pose_*)."""
        p = self.profile
        x = np.asarray(x, dtype=float)
        pos = x[POS] + self.rng.standard_normal(3) * p.pose_pos_std_m
        eul = x[EULER] + self.rng.standard_normal(3) * p.pose_euler_std_rad
        return self._delay["polhemus"].push((pos, eul))
