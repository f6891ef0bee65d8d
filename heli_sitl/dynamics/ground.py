"""Skid ground contact (not in the paper): four spring-damper contact points with regularised Coulomb friction
on the ground plane z = 0 (NED), so a flight can start on the ground, take off and land."""
import math

from heli_sitl.jit import njit


@njit(cache=True)
def contact(x, y, z, vx, vy, vz, p, q, r, R, sx, sy, sz, k_n, c_n, mu, v_slip):
    """Total contact force (body FRD) and moment about the CG (body FRD), and the number of points touching.
    R is R_IB as a 9-tuple. The lowest possible point is checked first so that flight costs one comparison."""
    fbx = fby = fbz = 0.0
    mbx = mby = mbz = 0.0
    n = 0
    reach = math.sqrt(sx * sx + sy * sy + sz * sz)
    if z + reach < 0.0:
        return fbx, fby, fbz, mbx, mby, mbz, n
    for i in range(4):
        cx = sx if i < 2 else -sx
        cy = sy if (i % 2) == 0 else -sy
        cz = sz
        # point position, NED
        pz = z + R[6] * cx + R[7] * cy + R[8] * cz
        if pz <= 0.0:
            continue
        # point velocity: v + R (omega x c)
        ox = q * cz - r * cy
        oy = r * cx - p * cz
        oz = p * cy - q * cx
        pvx = vx + R[0] * ox + R[1] * oy + R[2] * oz
        pvy = vy + R[3] * ox + R[4] * oy + R[5] * oz
        pvz = vz + R[6] * ox + R[7] * oy + R[8] * oz
        nf = k_n * pz + c_n * pvz
        if nf <= 0.0:
            continue
        n += 1
        vt = math.sqrt(pvx * pvx + pvy * pvy + v_slip * v_slip)
        fnx = -mu * nf * pvx / vt
        fny = -mu * nf * pvy / vt
        fnz = -nf
        # to body: R^T f
        bx = R[0] * fnx + R[3] * fny + R[6] * fnz
        by = R[1] * fnx + R[4] * fny + R[7] * fnz
        bz = R[2] * fnx + R[5] * fny + R[8] * fnz
        fbx += bx
        fby += by
        fbz += bz
        mbx += cy * bz - cz * by
        mby += cz * bx - cx * bz
        mbz += cx * by - cy * bx
    return fbx, fby, fbz, mbx, mby, mbz, n
