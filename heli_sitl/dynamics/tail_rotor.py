"""Tail rotor, motor torque and yaw gyro, section 3.5.3: eqs. 23-25."""
from heli_sitl.jit import njit


@njit(cache=True, inline="always")
def tail_thrust(delta_psi, m_dpsi, l_t, omega, omega_nom):
    """T_T from eq. 24 through the measured M_delta_psi (section 4.2): T_T L_T = M_delta_psi delta_psi, with
    lambda_T ignored as the paper does. Scaled by (Omega/Omega_nom)^2 (eq. 24: Omega_T = K_Omega Omega), which
    is 1 at the paper's constant rotor speed."""
    s = omega / omega_nom
    return m_dpsi * delta_psi / l_t * s * s


@njit(cache=True, inline="always")
def yaw_moment(t_t, l_t, k_g, r):
    """M_psi = T_T L_T - K_g omega_B3 (eq. 25)."""
    return t_t * l_t - k_g * r


@njit(cache=True, inline="always")
def motor_torque(delta_o, k_m, omega, omega_nom):
    """tau_m = -K_m delta_o (eq. 23), scaled by (Omega/Omega_nom)^2 so a stopped rotor has no reaction."""
    s = omega / omega_nom
    return -k_m * delta_o * s * s
