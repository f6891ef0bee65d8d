"""Main rotor, sections 3.3, 3.5.1, 3.5.2 and 3.6: inflow (eqs. 6-8), collective compliance (eq. 19),
thrust (eq. 20), pitch and roll moments (eqs. 21-22 in the closed form of section 3.6)."""
import math

from heli_sitl.jit import njit

INFLOW_ZERO = 0      # lambda = 0: the paper's simulation (eq. 8 "not modelled in more detail")
INFLOW_DESCENT = 1   # lambda = -nu: eq. 8 with v_i = 0
INFLOW_UNIFORM = 2   # lambda = -nu + v_i/(R Omega), v_i from momentum theory (quasi-static)
INFLOW_DYNAMIC = 3   # as UNIFORM, v_i a first-order state


@njit(cache=True, inline="always")
def descent_ratio(vx_air, vy_air, vz_air, p, q, r, l_r, h_r, R, omega):
    """nu (eqs. 6-7): hub velocity v_q^b = omega_B x q_b + v_B, q_b = [l_r, 0, -h_r]; returns (nu, mu)."""
    qx, qz = l_r, -h_r
    vhx = q * qz - r * 0.0 + vx_air      # eq. 6, x
    vhy = r * qx - p * qz + vy_air        # eq. 6, y
    vhz = p * 0.0 - q * qx + vz_air       # eq. 6, z
    v_tip = R * omega
    return vhz / v_tip, math.sqrt(vhx * vhx + vhy * vhy) / v_tip   # eq. 7 (and the advance ratio mu)


@njit(cache=True, inline="always")
def thrust(thrust_coef, omega, B, theta_o, lam):
    """T = (n/2) a c rho pi R^3 Omega^2 (B^3/3 theta_o - B^2/2 lambda) (eq. 20)."""
    return thrust_coef * omega * omega * (B * B * B / 3.0 * theta_o - B * B / 2.0 * lam)


@njit(cache=True)
def momentum_inflow(thrust_coef, omega, B, theta_o, lam_c, mu, rho, area, R, lam_i0):
    """Uniform induced inflow lambda_i solving eq. 20 together with momentum theory (Glauert):
    lambda_i = C_T / (2 sqrt(mu^2 + (lambda_c + lambda_i)^2)),  C_T = T / (rho A (Omega R)^2).
    Newton from lam_i0, a fixed number of iterations (deterministic, branch-free cost)."""
    k = thrust_coef * omega * omega / (rho * area * (omega * R) ** 2)   # C_T per unit of the bracket of eq. 20
    b3 = B * B * B / 3.0
    b2 = B * B / 2.0
    li = lam_i0
    for _ in range(8):
        lam = lam_c + li
        ct = k * (b3 * theta_o - b2 * lam)
        s = math.sqrt(mu * mu + lam * lam) + 1e-9
        g = 2.0 * li * s - ct
        dg = 2.0 * s + 2.0 * li * lam / s + k * b2
        li = li - g / dg
        if li < 0.0:
            li = 0.0
    return li


@njit(cache=True, inline="always")
def collective_accel(theta_o, theta_o_dot, delta_o, k4, k5, k6):
    """theta_o'' = K4 delta_o - K5 theta_o' - K6 theta_o (eq. 19)."""
    return k4 * delta_o - k5 * theta_o_dot - k6 * theta_o


@njit(cache=True, inline="always")
def ground_effect_factor(height, R):
    """Cheeseman-Bennett T/T_inf = 1 / (1 - (R / 4h)^2), capped at 1.4 (not in the paper; effects option)."""
    h = max(height, 0.5 * R)
    return min(1.0 / (1.0 - (R / (4.0 * h)) ** 2), 1.4)


@njit(cache=True, inline="always")
def rotor_moments(d_phi, d_theta, fb_a, fb_c, p, q, p3_coef, omega, alpha3, alpha4, l1, l2, l3, l4, l8_l9):
    """Closed form of eqs. 21-22 with beta = A cos xi + C sin xi (eq. 26; A = beta_max cos xi_max,
    C = beta_max sin xi_max), section 3.6:
      M_phi   = P3 (alpha3 (L3 L8/L9 d_phi   - L2 L4 A) - alpha4 L1 (L2+L3) p / Omega)
      M_theta = P3 (alpha3 (L3 L8/L9 d_theta - L2 L4 C) - alpha4 L1 (L2+L3) q / Omega)
    with P3 = p3_coef Omega^2, so the rate term is p3_coef Omega (no division: safe as Omega -> 0)."""
    p3 = p3_coef * omega * omega
    damp = alpha4 * p3_coef * omega * l1 * (l2 + l3)
    m_phi = p3 * alpha3 * (l3 * l8_l9 * d_phi - l2 * l4 * fb_a) - damp * p        # section 3.6, M_phi
    m_theta = p3 * alpha3 * (l3 * l8_l9 * d_theta - l2 * l4 * fb_c) - damp * q    # section 3.6, M_theta
    return m_phi, m_theta


@njit(cache=True)
def theta_cyc(xi, d_phi, d_theta, beta, p, q, omega, alpha3, alpha4, l1, l2, l3, l4, l8_l9):
    """Cyclic pitch of a main blade at azimuth xi (section 3.5.2), with delta_cyc of eq. 9 and
    omega_M2 = -q sin xi - p cos xi. Used to check the closed-form moments against eq. 21 numerically."""
    d_cyc = -l8_l9 * (d_theta * math.sin(xi) + d_phi * math.cos(xi))          # eq. 9
    w_m2 = -q * math.sin(xi) - p * math.cos(xi)                                 # section 3.5.2
    return alpha3 * (l3 / (l1 * (l2 + l3)) * d_cyc + l2 * l4 / (l1 * (l2 + l3)) * beta) - alpha4 * w_m2 / omega
