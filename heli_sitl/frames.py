"""Frames and conversions, in one place: ZYX Euler (eq. 1), quaternions (w, x, y, z), NED <-> geodetic.

Inertial frame NED, body frame FRD (Kim & Tilbury section 3.1).
"""
from __future__ import annotations

import math

import numpy as np

from heli_sitl.jit import njit

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def dcm_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_IB = Rz(psi) Ry(theta) Rx(phi) (section 3.1): body FRD -> inertial NED."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    return np.array([
        [cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps],
        [cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps],
        [-sth, sph * cth, cph * cth],
    ])


def euler_from_dcm(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of dcm_from_euler (theta in [-pi/2, pi/2])."""
    theta = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    phi = math.atan2(r[2, 1], r[2, 2])
    psi = math.atan2(r[1, 0], r[0, 0])
    return phi, theta, psi


def quat_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of R_IB, w >= 0 (Hamilton convention, as MAVLink HIL_STATE_QUATERNION)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    q = np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])
    return q if q[0] >= 0 else -q


def quat_from_euler_array(euler: np.ndarray) -> np.ndarray:
    """Vectorised quat_from_euler: (N, 3) -> (N, 4) (w, x, y, z)."""
    e = np.asarray(euler, dtype=float)
    cr, sr = np.cos(e[..., 0] / 2), np.sin(e[..., 0] / 2)
    cp, sp = np.cos(e[..., 1] / 2), np.sin(e[..., 1] / 2)
    cy, sy = np.cos(e[..., 2] / 2), np.sin(e[..., 2] / 2)
    q = np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                  cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def euler_from_quat(q) -> tuple[float, float, float]:
    """(w, x, y, z) -> ZYX Euler (phi, theta, psi)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


def body_to_euler_rates(phi: float, theta: float, omega_frd) -> np.ndarray:
    """Y omega_B (eq. 5): body rates -> (phi_dot, theta_dot, psi_dot)."""
    p, q, r = omega_frd
    sph, cph, tth, cth = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    return np.array([p + (q * sph + r * cph) * tth, q * cph - r * sph, (q * sph + r * cph) / cth])


def euler_rates_to_body(phi: float, theta: float, euler_rates) -> np.ndarray:
    """Eq. 1: (phi_dot, theta_dot, psi_dot) -> omega_B."""
    dphi, dth, dpsi = euler_rates
    sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([dphi - dpsi * sth, dth * cph + dpsi * cth * sph, -dth * sph + dpsi * cth * cph])


def wrap_pi(a):
    """Wrap an angle (or array) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _ecef(lat: float, lon: float, alt: float) -> np.ndarray:
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)
    return np.array([(n + alt) * cl * math.cos(lon), (n + alt) * cl * math.sin(lon), (n * (1 - WGS84_E2) + alt) * sl])


def _r_ned_ecef(lat: float, lon: float) -> np.ndarray:
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


def home_ecef(lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A home point's ECEF position o (3,) and its NED->ECEF rotation as the 9 rows of R_ned_ecef (r): the
    ECEF point of an NED offset is o + R^T [n e d]."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    return _ecef(lat0, lon0, alt0_m), _r_ned_ecef(lat0, lon0).ravel()


@njit(cache=True)
def geodetic_about(n: float, e: float, d: float, o, r) -> tuple:
    """NED offset (m) around a home given as home_ecef's (o, r) -> (lat_deg, lon_deg, alt_m) on WGS-84: the ECEF
    point, then the Bowring-style fixed point for the latitude (converges to < 1e-12 rad in a few passes near
    the surface). Compiled: the one implementation behind ned_to_geodetic, the GPS sensor and the PX4 bridge's
    HIL_STATE_QUATERNION (scalars in, so nothing is frozen into the cached code)."""
    x = o[0] + (r[0] * n + r[3] * e + r[6] * d)
    y = o[1] + (r[1] * n + r[4] * e + r[7] * d)
    z = o[2] + (r[2] * n + r[5] * e + r[8] * d)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1 - WGS84_E2))
    for _ in range(6):
        sl = math.sin(lat)
        nn = WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)
        alt = p / math.cos(lat) - nn
        nxt = math.atan2(z, p * (1 - WGS84_E2 * nn / (nn + alt)))
        if nxt == lat:
            break               # a fixed point to the bit: the passes left would give the same bits
        lat = nxt
    sl = math.sin(lat)
    nn = WGS84_A / math.sqrt(1 - WGS84_E2 * sl * sl)
    alt = p / math.cos(lat) - nn
    return math.degrees(lat), math.degrees(lon), alt


def ned_to_geodetic(n: float, e: float, d: float, lat0_deg: float, lon0_deg: float, alt0_m: float):
    """NED offset (m) around a home point -> (lat_deg, lon_deg, alt_m) on WGS-84 (exact, via ECEF;
    :func:`geodetic_about` around :func:`home_ecef`)."""
    o, r = home_ecef(lat0_deg, lon0_deg, alt0_m)
    return geodetic_about(float(n), float(e), float(d), o, r)


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float):
    """Inverse of ned_to_geodetic."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    d_ecef = _ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m) - _ecef(lat0, lon0, alt0_m)
    return _r_ned_ecef(lat0, lon0) @ d_ecef
