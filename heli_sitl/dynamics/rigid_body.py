"""Rigid body, section 3.2: ZYX Euler kinematics (eq. 1 / Y of eq. 5) and Euler's equations (eq. 2, eq. 5)."""
import math

from heli_sitl.jit import njit


@njit(cache=True, inline="always")
def dcm(phi, theta, psi):
    """R_IB = Rz(psi) Ry(theta) Rx(phi) (section 3.1), row-major 9-tuple."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    return (cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps,
            cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps,
            -sth, sph * cth, cph * cth)


@njit(cache=True, inline="always")
def euler_rates(phi, theta, p, q, r):
    """(phi_dot, theta_dot, psi_dot) = Y omega_B (eq. 5; Y is the inverse of the matrix of eq. 1)."""
    sph, cph = math.sin(phi), math.cos(phi)
    cth = math.cos(theta)
    tth = math.sin(theta) / cth
    return (p + (q * sph + r * cph) * tth,   # eq. 5, Y row 1
            q * cph - r * sph,               # eq. 5, Y row 2
            (q * sph + r * cph) / cth)       # eq. 5, Y row 3


@njit(cache=True, inline="always")
def angular_accel(tx, ty, tz, p, q, r, ixx, iyy, izz, ixz):
    """omega_dot = I^-1 (tau_B - omega x I omega) (eq. 5), with I_xz kept (the paper sets it to 0, section 3.2)."""
    # I omega, with I = [[Ixx, 0, -Ixz], [0, Iyy, 0], [-Ixz, 0, Izz]] (section 3.2)
    hx = ixx * p - ixz * r
    hy = iyy * q
    hz = -ixz * p + izz * r
    # tau - omega x (I omega)
    bx = tx - (q * hz - r * hy)
    by = ty - (r * hx - p * hz)
    bz = tz - (p * hy - q * hx)
    det = ixx * izz - ixz * ixz
    return ((izz * bx + ixz * bz) / det, by / iyy, (ixz * bx + ixx * bz) / det)
