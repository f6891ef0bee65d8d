"""Fuselage drag D_F of eq. 3 (the paper gives no coefficients): quadratic flat-plate drag per body axis."""
import math

from heli_sitl.jit import njit


@njit(cache=True, inline="always")
def drag(vx, vy, vz, rho, cdax, cday, cdaz):
    """D_F = 1/2 rho |v| (CdA_i v_i) along each body axis, v = airspeed in FRD (drag opposes it)."""
    q = 0.5 * rho * math.sqrt(vx * vx + vy * vy + vz * vz)
    return q * cdax * vx, q * cday * vy, q * cdaz * vz
