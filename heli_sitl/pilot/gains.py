"""The built-in pilot's loop gains, placed on the reduced plants of Kim & Tilbury (2004): eq. 32 for roll and
pitch, eq. 25 for heading, eq. 20 (or the model's own slope) for the collective; cascades for altitude and
position (heli_sitl.pilot, module docstring)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from heli_sitl.state import S


@dataclass(frozen=True)
class PilotGains:
    """Loop gains (SI: delta in rad or m per rad, m, m/s) and limits. Build one with :func:`design_gains`."""

    roll_kp: float          # m / rad
    roll_kd: float          # m / (rad/s)
    pitch_kp: float
    pitch_kd: float
    yaw_kp: float           # rad / rad
    yaw_kd: float           # rad / (rad/s)
    yaw_ki: float           # rad / (rad s)
    alt_k1: float           # (m/s) climb command per m of altitude error
    alt_k2: float           # (m/s^2) per (m/s) of climb-rate error
    alt_ki: float           # (m/s^2) per m of integrated climb-rate error
    pos_k1: float           # (m/s) per m
    pos_k2: float           # (m/s^2) per (m/s)
    pos_ki: float           # (m/s^2) per m
    thrust_slope_n_per_rad: float   # dT/d delta_o at hover (eq. 20 x K4/K6)
    yaw_ff: float           # K_m / M_delta_psi: tail pitch per rad of collective (eq. 23 vs eq. 25)
    max_tilt_rad: float = 0.35
    max_speed_m_s: float = 1.5
    max_climb_m_s: float = 0.8
    max_descent_m_s: float = 0.5
    max_accel_m_s2: float = 3.0
    collective_min_rad: float = -0.02
    collective_max_rad: float = 0.20
    cyclic_max_m: float = 0.010
    tail_max_rad: float = 0.40
    yaw_rate_max_rad_s: float = 1.5
    accept_radius_m: float = 0.3
    ground_margin_m: float = 0.02
    noise_tau_s: float = 0.15
    alt_i_max: float = 2.0          # m/s s: the altitude integrator's clip (alt_ki times it: its authority)

    @property
    def half_travel(self) -> np.ndarray:
        """Each channel's half stick travel in delta units (scale of the stick noise)."""
        return np.array([0.5 * (self.collective_max_rad - self.collective_min_rad), self.cyclic_max_m,
                         self.cyclic_max_m, self.tail_max_rad])


def eq32_roll_pitch(p, flybar: str = "averaged") -> dict[str, float]:
    """Eq. 32 (and its pitch twin): Phi/delta_phi = K/(s (s + a)). Returns roll_k, roll_a, pitch_k, pitch_a.

    With the flybar: K = (alpha3 P3 L3 L8/L9 + alpha1 alpha3/alpha2 P2 P3 L2 L4)/I, a = (2 alpha3 P3 L2 L4 Omega /
    (alpha2 P1) + alpha4 P3 L1 (L2 + L3)/Omega)/I. Without (flybar "none", beta = 0): only the first terms. The
    coefficients are the model's (heli_sitl.submodels.cyclic_plant).
    """
    from heli_sitl.params import to_vector
    from heli_sitl.submodels import cyclic_plant
    c = cyclic_plant(to_vector(p))
    with_flybar = flybar != "none" and p.alpha2 > 0.0
    gain, damp = c.m_delta(with_flybar), c.damping(with_flybar)
    return {"roll_k": gain / p.i_xx_kg_m2, "roll_a": damp / p.i_xx_kg_m2,
            "pitch_k": gain / p.i_yy_kg_m2, "pitch_a": damp / p.i_yy_kg_m2}


def thrust_slope(p) -> float:
    """dT/d delta_o in hover, N/rad: eq. 20 with lambda held (n/2 a c rho pi R^3 Omega^2 B^3/3), times K4/K6
    (heli_sitl.submodels.thrust_slopes: the model's own thrust law)."""
    from heli_sitl.params import to_vector
    from heli_sitl.submodels import thrust_slopes
    return thrust_slopes(to_vector(p))[0] * (p.k4_per_s2 / p.k6_per_s2)


def model_thrust_slope(p, options, trim) -> float:
    """dT/d delta_o at the trim from the model itself (heli_sitl.model.derivative): the vertical acceleration
    per unit of theta_o, times m and the static gain K4/K6 of eq. 19. With momentum inflow this is lower than
    :func:`thrust_slope` (the inflow grows with the thrust)."""
    from heli_sitl.model import derivative
    x = np.array(trim.state, dtype=float)
    h = 1e-5
    xp, xm = x.copy(), x.copy()
    xp[S["theta_o"]] += h
    xm[S["theta_o"]] -= h
    # quasi-static inflow: the altitude loop is much slower than the inflow lag (tau_inflow 0.05 s)
    opts = options.replace(stand="free", ground=False,
                           inflow="uniform" if options.inflow == "dynamic" else options.inflow)
    dvz = (derivative(p, opts, xp, trim.delta)[0][S["vz"]] - derivative(p, opts, xm, trim.delta)[0][S["vz"]]) / (2 * h)
    tilt = math.cos(x[S["phi"]]) * math.cos(x[S["theta"]])
    return float(-dvz * p.m_kg / tilt * (p.k4_per_s2 / p.k6_per_s2))


def design_gains(p, options=None, *, att_wn: float = 6.0, att_zeta: float = 0.8, yaw_wn: float = 5.0,
                 yaw_zeta: float = 0.9, alt_wn: float = 1.5, pos_wn: float = 0.7, delay_s: float = 0.0,
                 trim=None, **limits) -> PilotGains:
    """Gains placing each loop's poles (rad/s, damping) on the reduced plants named in the module docstring.

    ``delay_s`` lowers the bandwidths (attitude wn <= 0.6/delay_s, the others in proportion) so the pilot keeps
    about 30 deg of phase margin with the delay. ``trim`` (with ``options``): take the thrust slope from the model
    at that trim (:func:`model_thrust_slope`, right for any inflow option) instead of eq. 20 with lambda held.
    ``limits`` override the PilotGains limit fields.
    """
    flybar = getattr(options, "flybar", "averaged") if options is not None else "averaged"
    if delay_s > 0.0:
        scale = min(1.0, 0.6 / (delay_s * att_wn))
        att_wn, yaw_wn, alt_wn, pos_wn = att_wn * scale, yaw_wn * scale, alt_wn * scale, pos_wn * scale
    e = eq32_roll_pitch(p, flybar)

    def pd(k, a, wn, zeta):
        return wn ** 2 / k, max(0.0, (2.0 * zeta * wn - a) / k)

    roll_kp, roll_kd = pd(e["roll_k"], e["roll_a"], att_wn, att_zeta)
    pitch_kp, pitch_kd = pd(e["pitch_k"], e["pitch_a"], att_wn, att_zeta)
    yaw_k = p.m_delta_psi_n_m_per_rad / p.i_zz_kg_m2     # eq. 25: psi'' = (M_dpsi dpsi - K_g r)/I_zz
    yaw_a = p.k_g_n_m_s_per_rad / p.i_zz_kg_m2
    yaw_kp, yaw_kd = pd(yaw_k, yaw_a, yaw_wn, yaw_zeta)
    yaw_ki = 0.2 * yaw_wn * yaw_kp
    # cascades of two first-order loops: s^2 + k2 s + k1 k2, critically damped at wn
    alt_k2, alt_k1 = 2.0 * alt_wn, 0.5 * alt_wn
    pos_k2, pos_k1 = 2.0 * pos_wn, 0.5 * pos_wn
    fields = dict(roll_kp=roll_kp, roll_kd=roll_kd, pitch_kp=pitch_kp, pitch_kd=pitch_kd, yaw_kp=yaw_kp,
                  yaw_kd=yaw_kd, yaw_ki=yaw_ki, alt_k1=alt_k1, alt_k2=alt_k2, alt_ki=0.3 * alt_wn * alt_k2,
                  pos_k1=pos_k1, pos_k2=pos_k2, pos_ki=0.2 * pos_wn * pos_k2,
                  thrust_slope_n_per_rad=(model_thrust_slope(p, options, trim) if trim is not None and options
                                          is not None else thrust_slope(p)),
                  yaw_ff=p.k_m_n_m_per_rad / p.m_delta_psi_n_m_per_rad)
    unknown = set(limits) - set(PilotGains.__dataclass_fields__)
    if unknown:
        raise TypeError(f"design_gains: unknown limit(s) {', '.join(sorted(unknown))}")
    fields.update(limits)
    return PilotGains(**fields)
