"""Rotor speed (not in the paper, which holds Omega constant): a governed motor, for spool-up and droop."""
from heli_sitl.jit import njit


@njit(cache=True, inline="always")
def governor_accel(omega, throttle, omega_nom, tau_spool, droop, load_torque):
    """Omega_dot = (Omega_target - Omega) / tau_spool, Omega_target = throttle Omega_nom - droop * load,
    load = the motor torque the paper's eq. 23 says the rotor needs (K_m delta_o), never below zero."""
    target = throttle * omega_nom - droop * max(load_torque, 0.0)
    if target < 0.0:
        target = 0.0
    return (target - omega) / tau_spool
