"""Physical parameters <-> stand transfer functions (Kim & Tilbury 2004, eqs. 31-33, sections 4.1-4.3).

Roll (pitch is the same with I_yy, delta_theta, theta), from eq. 31:

    M_phi = M_delta delta_phi - D phi_dot,      M_delta = alpha3 P3 L3 L8/L9 + (alpha1 alpha3/alpha2) P2 P3 L2 L4
    D = D_flybar + D_rotor,  D_flybar = 2 alpha3 P3 L2 L4 Omega/(alpha2 P1) = M_beta tau,  D_rotor = alpha4 P3 L1 (L2+L3)/Omega

Paper structure (eq. 32, quasi-steady flybar):  Phi/delta = (M_delta/I) / (s (s + D/I)).

Flybar-aware structure: the flybar's tip-path plane lags with tau = 2 Omega/(alpha2 P1) (the averaged flybar
model; heli_sitl.params.HeliParams.flybar_tau_s): tau b' = -b - tau phi_dot (+ alpha1 input term), moment
M_delta delta + M_beta b - D_rotor phi_dot with M_beta = alpha3 P3 L2 L4. With alpha1 = 0:

    Phi/delta = (M_delta/I) (s + 1/tau) / (s (s^2 + (1/tau + D_rotor/I) s + D/(I tau)))

Its steady rate gain M_delta/D equals eq. 32's. Yaw (section 4.2): Psi/delta_psi = (M_dpsi/I_zz)/(s (s + K_g/I_zz)).
Heave (section 4.3, eqs. 19 and 33): Z/delta_o = K3 K4 / ((s^2 + K1 s + K2)(s^2 + K5 s + K6)), height up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import DEG, HeliParams, to_vector
from ..submodels import cyclic_plant, thrust_slopes
from .convert import TF


@dataclass(frozen=True)
class CyclicAxis:
    """Eq. 31 coefficients for roll or pitch (SI: N m per m of swashplate travel, N m s)."""

    m_delta: float      # N m / m
    m_beta: float       # N m / rad of flybar tilt, alpha3 P3 L2 L4
    d_flybar: float     # N m s, 2 alpha3 P3 L2 L4 Omega / (alpha2 P1)
    d_rotor: float      # N m s, alpha4 P3 L1 (L2 + L3) / Omega
    tau: float          # s, flybar lag 2 Omega / (alpha2 P1)
    inertia: float      # kg m^2 (the value in the params: the "truth" for a simulated stand)

    @property
    def damping(self) -> float:
        return self.d_flybar + self.d_rotor

    def tf_paper(self, inertia: float | None = None) -> TF:
        """Eq. 32."""
        i = self.inertia if inertia is None else inertia
        return TF([self.m_delta / i], [1.0, self.damping / i, 0.0])

    def tf_flybar(self, inertia: float | None = None) -> TF:
        """Third order, flybar lag kept."""
        i = self.inertia if inertia is None else inertia
        it = 1.0 / self.tau
        return TF(np.array([1.0, it]) * self.m_delta / i,
                  [1.0, it + self.d_rotor / i, self.damping / (i * self.tau), 0.0])


def cyclic_axis(p: HeliParams, axis: str) -> CyclicAxis:
    """Eq. 31 for axis 'roll' or 'pitch' from the params (the two axes share the linkage, differ in inertia);
    the coefficients are the model's (heli_sitl.submodels.cyclic_plant)."""
    if axis not in ("roll", "pitch"):
        raise ValueError(f"cyclic_axis: axis must be 'roll' or 'pitch', got {axis!r}")
    c = cyclic_plant(to_vector(p))
    inertia = p.i_xx_kg_m2 if axis == "roll" else p.i_yy_kg_m2
    return CyclicAxis(c.m_delta(), c.m_beta, c.d_flybar, c.d_rotor, c.tau, inertia)


def inertia_from_paper_tf(ax: CyclicAxis, gain: float, pole: float) -> dict[str, float]:
    """Eq. 32 inverted: K = M_delta/I and a = D/I give two estimates; the paper averages them."""
    from_gain = ax.m_delta / gain
    from_pole = ax.damping / pole
    return {"from_gain": from_gain, "from_pole": from_pole, "mean": 0.5 * (from_gain + from_pole)}


def inertia_from_flybar_tf(ax: CyclicAxis, gain: float, a1: float, a0: float) -> dict[str, float]:
    """Third-order structure inverted: gain = M_delta/I, a1 = 1/tau + D_rotor/I, a0 = D/(I tau).
    Three estimates; 'mean' averages the gain and a0 estimates (the two the paper's method also has:
    control power and steady damping). The a1 one is ill-conditioned (1/tau dominates a1) and only reported."""
    from_gain = ax.m_delta / gain
    from_a0 = ax.damping / (ax.tau * a0)
    rest = a1 - 1.0 / ax.tau
    from_a1 = ax.d_rotor / rest if rest > 0 else float("nan")
    return {"from_gain": from_gain, "from_a0": from_a0, "from_a1": from_a1, "mean": 0.5 * (from_gain + from_a0)}


# ---------------------------------------------------------------------------------------------------------
# yaw, section 4.2
# ---------------------------------------------------------------------------------------------------------
def yaw_tf(p: HeliParams) -> TF:
    """Psi/delta_psi (rad/rad) = M_dpsi/I_zz / (s (s + K_g/I_zz))."""
    izz = p.i_zz_kg_m2
    return TF([p.m_delta_psi_n_m_per_rad / izz], [1.0, p.k_g_n_m_s_per_rad / izz, 0.0])


def yaw_from_tf(p: HeliParams, gain: float, pole: float) -> dict[str, float]:
    """I_zz = M_dpsi / gain (M_dpsi per rad, measured by spring scale in the paper); K_g = pole * I_zz."""
    izz = p.m_delta_psi_n_m_per_rad / gain
    return {"i_zz_kg_m2": izz, "k_g_n_m_s_per_rad": pole * izz, "pole_per_s": pole}


# ---------------------------------------------------------------------------------------------------------
# heave, section 4.3
# ---------------------------------------------------------------------------------------------------------
def heave_k3(p: HeliParams) -> float:
    """K3 = n a c rho pi R^3 Omega^2 B^3 / (6 m), per rad of theta_o (m/s^2 per rad): the model's thrust slope
    (heli_sitl.submodels.thrust_slopes) over the mass."""
    return thrust_slopes(to_vector(p))[0] / p.m_kg


def heave_tf(k1: float, k2: float, k3k4: float, k5: float, k6: float) -> TF:
    """Height (up, m) per rad of delta_o."""
    return TF([k3k4], np.polymul([1.0, k1, k2], [1.0, k5, k6]))


def heave_from_tf(tf: TF) -> dict[str, float]:
    """Split a 4-pole heave TF into the slow pair (K1, K2) and the fast collective pair (K5, K6), eq. 19/33.
    The numerator's constant term (after dropping small ones) is K3 K4."""
    poles = tf.poles
    order = np.argsort(np.abs(poles))
    slow, fast = poles[order[:2]], poles[order[2:]]
    k1, k2 = float(-(slow.sum()).real), float((slow.prod()).real)
    k5, k6 = float(-(fast.sum()).real), float((fast.prod()).real)
    k3k4 = float(tf.num[-1] / 1.0)
    return {"k1_per_s": k1, "k2_per_s2": k2, "k3k4_per_s4": k3k4, "k5_per_s": k5, "k6_per_s2": k6,
            "k3k4_m_per_s4_per_deg": k3k4 * DEG}
