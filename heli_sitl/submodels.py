"""Reduced sub-models: parts of the complete model (heli_sitl.model) run on their own, the other states held.

The gap diagnosis (heli_sitl.gap.engine) needs a few states of the model before it simulates anything: the
collective pitch and the governed rotor speed over the whole command history, the averaged flybar tilt under the
measured body rates, and body rates from measured Euler-angle rates. Each sub-model here is built on the compiled
function the complete model itself calls (heli_sitl.dynamics), so there is one copy of each law;
tests/test_submodels.py checks each one against `heli_sitl.model.derivative` with the other states held.

* collective pitch, eq. 19: `collective_matrices` (A, B of theta_o'' = K4 delta_o - K5 theta_o' - K6 theta_o, read
  off `collective_accel`, which is linear), `collective_history` (exact under a command held over each step);
* governed rotor speed: `governor_history`, the exact solution of `governor_accel` (first order in Omega) under a
  command held over each step;
* averaged flybar (tip-path plane): `flybar_quasi_steady` (the tilt at which `averaged_rates` is zero: it is affine
  in the tilt), `flybar_history` (RK4 on `averaged_rates` under sampled body rates, linearly interpolated);
* kinematics, eq. 1: `body_rates` (Euler-angle rates -> body rates, the inverse of `euler_rates` of eq. 5);
* the reduced plants of section 4, the one definition the pilot's gains, the identification (heli_sitl.sysid)
  and the benchmark generator use: `cyclic_plant` (eq. 31: the roll or pitch moment of `rotor_moments` with the
  averaged flybar at its quasi-steady tilt, whose K/(s (s + a)) is eq. 32) and `thrust_slopes` (eq. 20: dT/d
  theta_o and -dT/d lambda of `thrust`), each read off the model's own law.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from heli_sitl.dynamics.flybar import averaged_rates
from heli_sitl.dynamics.main_rotor import collective_accel, rotor_moments, thrust
from heli_sitl.dynamics.rotor_speed import governor_accel
from heli_sitl.jit import njit
from heli_sitl.params import PV

__all__ = ["collective_matrices", "collective_history", "governor_history", "flybar_quasi_steady",
           "flybar_history", "body_rates", "CyclicPlant", "cyclic_plant", "thrust_slopes"]


# ------------------------------------------------------------------------------------------------------------
# collective pitch (eq. 19)
# ------------------------------------------------------------------------------------------------------------
def collective_matrices(pv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A (2, 2), B (2,)) with d/dt (theta_o, theta_o') = A (theta_o, theta_o') + B delta_o: eq. 19 read off the
    model's `collective_accel` (linear, so its values at unit arguments are its coefficients, exactly)."""
    k4, k5, k6 = pv[PV["k4"]], pv[PV["k5"]], pv[PV["k6"]]
    a_th = collective_accel(1.0, 0.0, 0.0, k4, k5, k6)
    a_thd = collective_accel(0.0, 1.0, 0.0, k4, k5, k6)
    b = collective_accel(0.0, 0.0, 1.0, k4, k5, k6)
    return np.array([[0.0, 1.0], [a_th, a_thd]]), np.array([0.0, b])


@njit(cache=True)
def _lin2_run(Ad, Bd, u, x, xs):
    for k in range(u.shape[0]):
        xs[k, 0] = x[0]
        xs[k, 1] = x[1]
        a = Ad[0, 0] * x[0] + Ad[0, 1] * x[1] + Bd[0] * u[k]
        b = Ad[1, 0] * x[0] + Ad[1, 1] * x[1] + Bd[1] * u[k]
        x[0] = a
        x[1] = b


def collective_discrete(pv: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of eq. 19 under a command held over each step of h (zero-order hold, exact)."""
    A, B = collective_matrices(pv)
    Ad, Bd, _, _, _ = signal.cont2discrete((A, B[:, None], np.eye(2), np.zeros((2, 1))), h, method="zoh")
    return Ad, Bd[:, 0].copy()


def collective_history(d_o: np.ndarray, pv: np.ndarray, h: float, disc=None) -> tuple[np.ndarray, np.ndarray]:
    """theta_o, theta_o' at the start of every step of h under the held commands d_o (N,), from rest at the
    static point of the first command (theta_o = -B/A delta_o = K4/K6 delta_o). disc: (Ad, Bd) if known."""
    A, B = collective_matrices(pv)
    Ad, Bd = disc if disc is not None else collective_discrete(pv, h)
    xs = np.empty((len(d_o), 2))
    x = np.array([-B[1] / A[1, 0] * float(d_o[0]), 0.0])
    _lin2_run(Ad, Bd, np.ascontiguousarray(d_o, dtype=float), x, xs)
    return xs[:, 0], xs[:, 1]


# ------------------------------------------------------------------------------------------------------------
# governed rotor speed
# ------------------------------------------------------------------------------------------------------------
@njit(cache=True)
def _governor_run(d_o, thr, omega_nom, tau, droop, k_m, h, out):
    # Omega' = governor_accel(Omega) is (target - Omega)/tau: over a held step Omega moves by
    # (1 - exp(-h/tau)) of the way to the target, i.e. by governor_accel(Omega_k) tau (1 - exp(-h/tau))
    a1 = -math.expm1(-h / tau)
    w = governor_accel(0.0, thr[0], omega_nom, tau, droop, k_m * d_o[0]) * tau    # at rest: the first target
    for k in range(d_o.shape[0]):
        out[k] = w
        w = w + governor_accel(w, thr[k], omega_nom, tau, droop, k_m * d_o[k]) * tau * a1


def governor_history(d_o: np.ndarray, pv: np.ndarray, h: float, throttle=None) -> np.ndarray:
    """Rotor speed at the start of every step of h under the governor (heli_sitl.dynamics.rotor_speed), the
    commands d_o (N,) and throttle ((N,) or None: 1) held over each step, starting at the first step's target."""
    d = np.ascontiguousarray(d_o, dtype=float)
    thr = np.ones(len(d)) if throttle is None else np.ascontiguousarray(np.broadcast_to(throttle, d.shape),
                                                                        dtype=float)
    out = np.empty(len(d))
    _governor_run(d, thr, pv[PV["omega_nom"]], pv[PV["tau_spool"]], pv[PV["droop"]], pv[PV["k_m"]], h, out)
    return out


# ------------------------------------------------------------------------------------------------------------
# averaged flybar (tip-path plane)
# ------------------------------------------------------------------------------------------------------------
@njit(cache=True)
def _qs(p, q, r, pd, qd, dphi, dth, omega, p1c, a1, a2, p2):
    # averaged_rates is affine in (A, C): rates = f0 + M (A, C); solve M (A, C) = -f0
    f0a, f0c = averaged_rates(0.0, 0.0, p, q, r, pd, qd, dphi, dth, omega, p1c, a1, a2, p2)
    fa_a, fa_c = averaged_rates(1.0, 0.0, p, q, r, pd, qd, dphi, dth, omega, p1c, a1, a2, p2)
    fc_a, fc_c = averaged_rates(0.0, 1.0, p, q, r, pd, qd, dphi, dth, omega, p1c, a1, a2, p2)
    m00, m10, m01, m11 = fa_a - f0a, fa_c - f0c, fc_a - f0a, fc_c - f0c
    det = m00 * m11 - m01 * m10
    return (-f0a * m11 + f0c * m01) / det, (-m00 * f0c + m10 * f0a) / det


@njit(cache=True)
def _flybar_run(t, rates, drates, dcyc, omega, p1c, a1, a2, p2, n_sub, out):
    fa, fc = _qs(rates[0, 0], rates[0, 1], rates[0, 2], drates[0, 0], drates[0, 1], dcyc[0, 0], dcyc[0, 1],
                 omega, p1c, a1, a2, p2)
    out[0, 0] = fa
    out[0, 1] = fc
    for k in range(t.shape[0] - 1):
        dt = (t[k + 1] - t[k]) / n_sub
        dp = rates[k + 1, 0] - rates[k, 0]
        dq = rates[k + 1, 1] - rates[k, 1]
        dr = rates[k + 1, 2] - rates[k, 2]
        pd, qd, u1, u2 = drates[k, 0], drates[k, 1], dcyc[k, 0], dcyc[k, 1]
        for j in range(n_sub):
            f0, fm, f1 = j / n_sub, (j + 0.5) / n_sub, (j + 1.0) / n_sub
            p0, q0, r0 = rates[k, 0] + f0 * dp, rates[k, 1] + f0 * dq, rates[k, 2] + f0 * dr
            pm, qm, rm = rates[k, 0] + fm * dp, rates[k, 1] + fm * dq, rates[k, 2] + fm * dr
            p1, q1, r1 = rates[k, 0] + f1 * dp, rates[k, 1] + f1 * dq, rates[k, 2] + f1 * dr
            k1a, k1c = averaged_rates(fa, fc, p0, q0, r0, pd, qd, u1, u2, omega, p1c, a1, a2, p2)
            k2a, k2c = averaged_rates(fa + 0.5 * dt * k1a, fc + 0.5 * dt * k1c, pm, qm, rm, pd, qd, u1, u2, omega,
                                      p1c, a1, a2, p2)
            k3a, k3c = averaged_rates(fa + 0.5 * dt * k2a, fc + 0.5 * dt * k2c, pm, qm, rm, pd, qd, u1, u2, omega,
                                      p1c, a1, a2, p2)
            k4a, k4c = averaged_rates(fa + dt * k3a, fc + dt * k3c, p1, q1, r1, pd, qd, u1, u2, omega, p1c, a1, a2,
                                      p2)
            fa += dt / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
            fc += dt / 6.0 * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
        out[k + 1, 0] = fa
        out[k + 1, 1] = fc


def _flybar_pv(pv):
    return (pv[PV["omega_nom"]], pv[PV["p1_coef"]], pv[PV["alpha1"]], pv[PV["alpha2"]], pv[PV["p2"]])


def flybar_quasi_steady(pv: np.ndarray, rates, drates, d_cyc, omega: float | None = None) -> tuple[float, float]:
    """Averaged flybar tilt (A, C) at which its rates vanish for these body rates (p, q, r), accelerations
    (p', q') and cyclic commands (delta_phi, delta_theta); omega: rotor speed (default the nominal)."""
    om, p1c, a1, a2, p2 = _flybar_pv(pv)
    return _qs(*map(float, rates), *map(float, drates), *map(float, d_cyc), om if omega is None else omega,
               p1c, a1, a2, p2)


def flybar_history(t: np.ndarray, rates: np.ndarray, drates: np.ndarray, d_cyc: np.ndarray, pv: np.ndarray,
                   n_sub: int = 4) -> np.ndarray:
    """(N, 2) averaged flybar tilt (A, C) at the sample times t (N,), driven by body rates (N, 3) (linear between
    samples), body accelerations (N, 2) (p', q') and cyclic commands (N, 2) (delta_phi, delta_theta) held from
    each sample to the next, the rotor at its nominal speed; RK4 with n_sub steps per sample interval, from the
    quasi-steady tilt of the first sample."""
    om, p1c, a1, a2, p2 = _flybar_pv(pv)
    out = np.empty((len(t), 2))
    f = np.ascontiguousarray
    _flybar_run(f(t, dtype=float), f(rates, dtype=float), f(drates, dtype=float), f(d_cyc, dtype=float), om, p1c,
                a1, a2, p2, int(n_sub), out)
    return out


# ------------------------------------------------------------------------------------------------------------
# kinematics
# ------------------------------------------------------------------------------------------------------------
def body_rates(phi, theta, dphi, dtheta, dpsi):
    """Body rates (p, q, r) from Euler-angle rates (eq. 1, the inverse of `euler_rates`, eq. 5); arrays."""
    sph, cph = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    return dphi - dpsi * sth, dtheta * cph + dpsi * sph * cth, -dtheta * sph + dpsi * cph * cth


# ------------------------------------------------------------------------------------------------------------
# the reduced plants of section 4: eq. 31/32 (roll, pitch) and eq. 20 (collective), at the nominal rotor speed
# ------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CyclicPlant:
    """The roll moment of the model (pitch: the same linkage, with delta_theta and q) under a steady body rate,
    per unit of each cause: M_phi = m_direct delta_phi - m_beta A - d_rotor p (section 3.6, `rotor_moments`),
    the averaged flybar tilt A at its quasi-steady value A = -beta_per_delta delta_phi + tau p (section 4.1's
    beta_max = (alpha1 P2/alpha2) delta_phi - tau phi_dot at xi_max = pi), which it approaches with the lag
    ``tau``. So M_phi = m_delta delta_phi - damping p: eq. 31, and K/(s (s + a)) with K = m_delta / I,
    a = damping / I is eq. 32. SI: N m per m of swashplate travel, N m per rad, N m s, s."""

    m_direct: float         # P3 alpha3 L3 L8/L9: the Bell-Hiller mixer's direct path
    m_beta: float           # P3 alpha3 L2 L4: per rad of flybar tilt
    d_rotor: float          # alpha4 P3 L1 (L2 + L3) / Omega
    beta_per_delta: float   # alpha1 P2 / alpha2: quasi-steady flybar tilt per m of cyclic
    tau: float              # 2 Omega / (alpha2 P1): the flybar's lag, and its quasi-steady tilt per rad/s

    def m_delta(self, flybar: bool = True) -> float:
        """Control moment per m of cyclic, the flybar's share included (or not: a rotor without flybar)."""
        return self.m_direct + self.m_beta * self.beta_per_delta if flybar else self.m_direct

    @property
    def d_flybar(self) -> float:
        return self.m_beta * self.tau

    def damping(self, flybar: bool = True) -> float:
        """Moment per rad/s of body rate, N m s: the rotor's, and the flybar's at its quasi-steady tilt."""
        return self.d_flybar + self.d_rotor if flybar else self.d_rotor


def cyclic_plant(pv: np.ndarray) -> CyclicPlant:
    """Eq. 31's coefficients read off the model's laws (`rotor_moments`, `averaged_rates`: both affine, so
    their values at unit arguments are their coefficients) at the nominal rotor speed.

    >>> from heli_sitl.params import load_params, to_vector
    >>> c = cyclic_plant(to_vector(load_params()))
    >>> round(c.m_delta(), 2), round(c.damping(), 4), round(c.tau, 4)      # Table III's helicopter
    (170.09, 0.9374, 0.0824)
    """
    om = pv[PV["omega_nom"]]
    rotor = (pv[PV["p3_coef"]], om, pv[PV["alpha3"]], pv[PV["alpha4"]], pv[PV["l1"]], pv[PV["l2"]], pv[PV["l3"]],
             pv[PV["l4"]], pv[PV["l8_l9"]])
    m_direct = rotor_moments(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, *rotor)[0]
    m_beta = -rotor_moments(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, *rotor)[0]
    d_rotor = -rotor_moments(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, *rotor)[0]
    _, p1c, a1, a2, p2 = _flybar_pv(pv)
    # A_dot = r_a A + r_d delta_phi + r_p p (q = r = 0, no accelerations): A -> -(r_d delta_phi + r_p p) / r_a
    r_a = averaged_rates(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, om, p1c, a1, a2, p2)[0]
    r_d = averaged_rates(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, om, p1c, a1, a2, p2)[0]
    r_p = averaged_rates(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, om, p1c, a1, a2, p2)[0]
    return CyclicPlant(float(m_direct), float(m_beta), float(d_rotor), float(r_d / r_a), float(-r_p / r_a))


def thrust_slopes(pv: np.ndarray) -> tuple[float, float]:
    """(dT/d theta_o N/rad, -dT/d lambda N) of eq. 20 at the nominal rotor speed, read off the model's `thrust`
    (linear in both). In hover dT/d delta_o is the first times the static collective gain K4/K6 of eq. 19; the
    thrust lost per m/s of induced velocity is the second over Omega R."""
    tc, om, b = pv[PV["thrust_coef"]], pv[PV["omega_nom"]], pv[PV["B"]]
    return float(thrust(tc, om, b, 1.0, 0.0)), float(-thrust(tc, om, b, 0.0, 1.0))
