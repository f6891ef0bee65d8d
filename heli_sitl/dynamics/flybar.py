"""Flybar, section 3.4: the general flapping equation (second row of eq. 17 with eqs. 10, 12, 14, 15), its
demodulation into beta_max / xi_max (eq. 26), and the averaged tip-path-plane form derived from it.

General form (docs/model.md, "The flybar in the rotating frame"), xi' = xi + pi/2, w = omega_B:
  p' = w1 cos xi' + w2 sin xi',  q' = -w1 sin xi' + w2 cos xi'                           (eq. 12)
  wF1 = p' cos b - (w3 + Omega) sin b,  wF2 = q' + b_dot,  wF3 = p' sin b + (w3 + Omega) cos b  (eq. 12)
  b_ddot = P1 theta_fly + wF1 wF3 + w1_dot sin xi' - w2_dot cos xi' + Omega p'          (eq. 17, row 2)
  theta_fly = alpha1 L7/(L5 L6) delta_fly - alpha2 wF2 / Omega                           (eq. 15)
"""
import math

from heli_sitl.jit import njit


@njit(cache=True, inline="always")
def flybar_accel(beta, beta_dot, xi, p, q, r, p_dot, q_dot, d_phi, d_theta, omega,
                 p1_coef, alpha1, alpha2, l7_l5l6, l8_l9):
    """beta_ddot of the rotating-frame flybar (second row of eq. 17), general motion, no small-angle step."""
    cxp = -math.sin(xi)                       # cos xi' (xi' = xi + pi/2, section 3.4)
    sxp = math.cos(xi)                        # sin xi'
    pp = p * cxp + q * sxp                    # eq. 12 (body rate in the flybar frame)
    qp = -p * sxp + q * cxp
    cb, sb = math.cos(beta), math.sin(beta)
    wz = r + omega
    wf1 = pp * cb - wz * sb                   # eq. 12, omega_F1
    wf2 = qp + beta_dot                       # eq. 12, omega_F2
    wf3 = pp * sb + wz * cb                   # eq. 12, omega_F3
    d_fly = -l8_l9 * (d_theta * math.cos(xi) - d_phi * math.sin(xi))          # eq. 10
    # P1 theta_fly (eqs. 13-15), P1 = p1_coef Omega^2; alpha2 wF2/Omega * P1 = p1_coef alpha2 Omega wF2
    aero = p1_coef * omega * (omega * alpha1 * l7_l5l6 * d_fly - alpha2 * wf2)
    return aero + wf1 * wf3 + p_dot * sxp - q_dot * cxp + omega * pp          # eq. 17, second row


@njit(cache=True, inline="always")
def eq18_accel(beta, beta_dot, xi, phi_dot, phi_ddot, d_phi, omega, p1_coef, alpha1, alpha2, p2):
    """The paper's roll-only, small-beta flybar equation (eq. 18), for the reduction test."""
    p1 = p1_coef * omega * omega
    rhs = p1 * (alpha1 * p2 * d_phi * math.sin(xi) - alpha2 * (beta_dot - phi_dot * math.cos(xi)) / omega)
    return (rhs + math.cos(xi) * phi_ddot - 2.0 * omega * math.sin(xi) * phi_dot
            + math.sin(xi) ** 2 * beta * phi_dot ** 2 - omega * omega * beta)


@njit(cache=True, inline="always")
def demodulate(beta, beta_dot, xi, omega):
    """A = beta_max cos xi_max, C = beta_max sin xi_max from the 1/rev motion beta = A cos xi + C sin xi."""
    w = max(omega, 1.0)
    c, s = math.cos(xi), math.sin(xi)
    return beta * c - beta_dot / w * s, beta * s + beta_dot / w * c


@njit(cache=True, inline="always")
def averaged_rates(fb_a, fb_c, p, q, r, p_dot, q_dot, d_phi, d_theta, omega, p1_coef, alpha1, alpha2, p2):
    """Tip-path-plane flybar: (A_dot, C_dot) from averaging the flapping equation over one revolution
    (beta = A cos xi + C sin xi with A, C slow; docs/model.md derives it). Linear in beta, exact in the rates:
      A_dot = -(D/2) A + (k/2 Omega) C - F_s/(2 Omega)
      C_dot = -(D/2) C - (k/2 Omega) A + F_c/(2 Omega)
      D = alpha2 P1 / Omega, k = (Omega + r)^2 - Omega^2,
      F_c = -alpha1 P1 P2 d_theta + D p + (2 Omega + r) q + p_dot
      F_s =  alpha1 P1 P2 d_phi   + D q - (2 Omega + r) p + q_dot
    Steady roll gives the paper's beta_max = (alpha1 P2/alpha2) d_phi - (2 Omega/(alpha2 P1)) phi_dot, xi_max = pi
    (section 4.1); the time constant is 2 Omega/(alpha2 P1)."""
    w = max(omega, 1.0)
    p1 = p1_coef * omega * omega
    dd = alpha2 * p1_coef * omega
    k = 2.0 * omega * r + r * r
    fc = -alpha1 * p1 * p2 * d_theta + dd * p + (2.0 * omega + r) * q + p_dot
    fs = alpha1 * p1 * p2 * d_phi + dd * q - (2.0 * omega + r) * p + q_dot
    a_dot = -0.5 * dd * fb_a + k / (2.0 * w) * fb_c - fs / (2.0 * w)
    c_dot = -0.5 * dd * fb_c - k / (2.0 * w) * fb_a + fc / (2.0 * w)
    return a_dot, c_dot
