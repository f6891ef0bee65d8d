"""The complete model of Kim & Tilbury (2004), section 3.6: state derivative, summing heli_sitl/dynamics/.

`derivative_core` is a pure compiled function of (state, inputs, params vector, options); it also fills the
per-step outputs (forces, moments, beta_max, ...). Integration lives in heli_sitl/integrate.py.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from heli_sitl.jit import njit

from .dynamics.flybar import averaged_rates, demodulate, flybar_accel
from .dynamics.fuselage import drag
from .dynamics.ground import contact
from .dynamics.main_rotor import (INFLOW_DESCENT, INFLOW_DYNAMIC, INFLOW_UNIFORM, INFLOW_ZERO, collective_accel,
                                  descent_ratio, ground_effect_factor, momentum_inflow, rotor_moments, thrust)
from .dynamics.rigid_body import angular_accel, dcm, euler_rates
from .dynamics.rotor_speed import governor_accel
from .dynamics.tail_rotor import motor_torque, tail_thrust, yaw_moment
from .params import PV
from .stands import STANDS
from .state import N_OUT, N_STATE, O, S

# ----------------------------------------------------------------------------------------------------------
# options
# ----------------------------------------------------------------------------------------------------------
FLYBAR = {"rotating": 0, "averaged": 1, "none": 2}
BETA_MAX = {"demod": 0, "per_rev": 1}
INFLOW = {"none": INFLOW_ZERO, "descent": INFLOW_DESCENT, "uniform": INFLOW_UNIFORM, "dynamic": INFLOW_DYNAMIC}
STAND = {"free": 0, **{name: k + 1 for k, name in enumerate(STANDS)}}   # free, roll, pitch, yaw, heave
ROTOR = {"constant": 0, "governor": 1}
# the choices of each option, in the order the docs and the command line list them
CHOICES = {"flybar": tuple(FLYBAR), "beta_max_method": tuple(BETA_MAX), "inflow": tuple(INFLOW),
           "stand": tuple(STAND), "rotor": tuple(ROTOR)}
N_OPT = 6
N_U = 5     # delta_o, delta_phi, delta_theta, delta_psi, throttle
N_DIST = 6  # body force (3) N, body moment (3) N m
N_AUX = 6   # per-revolution tracker (heli_sitl/integrate.py): held beta_max, xi_max; running peak; running sample max


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """Model options (docs/api.md). dt=None picks 1 ms for the rotating flybar and 4 ms otherwise."""
    flybar: str = "rotating"
    beta_max_method: str = "demod"
    inflow: str = "none"
    stand: str = "free"
    rotor: str = "constant"
    ground: bool = True
    dt: float | None = None

    def __post_init__(self):
        for name, table in (("flybar", FLYBAR), ("beta_max_method", BETA_MAX), ("inflow", INFLOW),
                            ("stand", STAND), ("rotor", ROTOR)):
            if getattr(self, name) not in table:
                raise ValueError(f"SimOptions.{name} = {getattr(self, name)!r}; choose one of {sorted(table)}")
        if self.dt is not None and not (0.0 < self.dt <= 0.02):
            raise ValueError(f"SimOptions.dt = {self.dt!r}; must be in (0, 0.02] s")

    @property
    def step_s(self) -> float:
        if self.dt is not None:
            return float(self.dt)
        return 0.001 if self.flybar == "rotating" else 0.004

    def to_vector(self) -> np.ndarray:
        return np.array([FLYBAR[self.flybar], BETA_MAX[self.beta_max_method], INFLOW[self.inflow],
                         STAND[self.stand], ROTOR[self.rotor], int(bool(self.ground))], dtype=np.int64)

    def replace(self, **kw) -> "SimOptions":
        return dataclasses.replace(self, **kw)


# ----------------------------------------------------------------------------------------------------------
# indices frozen as compile-time constants for numba
# ----------------------------------------------------------------------------------------------------------
_X, _Y, _Z, _VX, _VY, _VZ = S["x"], S["y"], S["z"], S["vx"], S["vy"], S["vz"]
_PHI, _THETA, _PSI, _P, _Q, _R = S["phi"], S["theta"], S["psi"], S["p"], S["q"], S["r"]
_BETA, _BETAD, _XI, _FA, _FC = S["beta"], S["beta_dot"], S["xi"], S["fb_a"], S["fb_c"]
_TH0, _TH0D, _OM, _LI = S["theta_o"], S["theta_o_dot"], S["omega_rotor"], S["lambda_i"]

_m, _g, _ixx, _iyy, _izz, _ixz = PV["m"], PV["g"], PV["ixx"], PV["iyy"], PV["izz"], PV["ixz"]
_B, _R_, _rho, _omn = PV["B"], PV["R"], PV["rho"], PV["omega_nom"]
_a1, _a2, _a3, _a4, _lr, _hr = PV["alpha1"], PV["alpha2"], PV["alpha3"], PV["alpha4"], PV["l_r"], PV["h_r"]
_p1c, _p2, _p3c, _tc, _area = PV["p1_coef"], PV["p2"], PV["p3_coef"], PV["thrust_coef"], PV["disc_area"]
_l1, _l2, _l3, _l4, _l89, _swph = PV["l1"], PV["l2"], PV["l3"], PV["l4"], PV["l8_l9"], PV["swash_phase"]
_k4, _k5, _k6 = PV["k4"], PV["k5"], PV["k6"]
_relief = PV["relief"]
_lt, _kg, _km, _mdpsi = PV["l_t"], PV["k_g"], PV["k_m"], PV["m_dpsi"]
_cdx, _cdy, _cdz = PV["cdax"], PV["cday"], PV["cdaz"]
_sx, _sy, _sz, _kn, _cn, _mu, _vsl = (PV["skid_x"], PV["skid_y"], PV["skid_z"], PV["k_n"], PV["c_n"], PV["mu"],
                                      PV["v_slip"])
_tsp, _droop, _ge, _tin = PV["tau_spool"], PV["droop"], PV["ground_effect"], PV["tau_inflow"]

(_oT, _oTT, _oMP, _oMT, _oMS, _oTM, _oTX, _oTY, _oTZ, _oFX, _oFY, _oFZ, _oSX, _oSY, _oSZ, _oBM, _oXM, _oFA, _oFC,
 _oBR, _oXR, _oBD, _oXD, _oLAM, _oGND, _oTH0) = (O[n] for n in (
    "thrust", "tail_thrust", "m_phi", "m_theta", "m_psi", "tau_m", "tau_x", "tau_y", "tau_z", "f_x", "f_y", "f_z",
    "sf_x", "sf_y", "sf_z", "beta_max", "xi_max", "fb_a_used", "fb_c_used", "beta_max_rev", "xi_max_rev",
    "beta_max_demod", "xi_max_demod", "lambda_total", "on_ground", "theta_o_used"))


@njit(cache=True)
def derivative_core(x, u, dist, wind, pv, opt, aux, xdot, out, want_out):
    """xdot = f(x, u, dist, wind; params) for the complete model (section 3.6). Pure: writes only xdot (and
    out when want_out). u = (delta_o rad, delta_phi m, delta_theta m, delta_psi rad, throttle 0..1);
    dist = external body force (3) N and moment (3) N m; wind = NED m/s; aux = per-revolution tracker."""
    flybar_mode, bmax_mode, inflow_mode, stand, rotor_mode, ground_on = opt[0], opt[1], opt[2], opt[3], opt[4], opt[5]
    phi, theta, psi = x[_PHI], x[_THETA], x[_PSI]
    p, q, r = x[_P], x[_Q], x[_R]
    omega = x[_OM]
    if omega < 0.0:
        omega = 0.0
    w_safe = max(omega, 1.0)
    d_o = u[0]
    # swashplate mixing phase error (0 = eqs. 9-10 as printed): rotates the cyclic command
    if pv[_swph] != 0.0:
        cph_s, sph_s = math.cos(pv[_swph]), math.sin(pv[_swph])
        d_phi = u[1] * cph_s - u[2] * sph_s
        d_theta = u[1] * sph_s + u[2] * cph_s
    else:
        d_phi = u[1]
        d_theta = u[2]
    d_psi = u[3]

    R = dcm(phi, theta, psi)
    # body-frame velocity and airspeed: v_B = R_IB^T v_I (section 3.1)
    vix, viy, viz = x[_VX] - wind[0], x[_VY] - wind[1], x[_VZ] - wind[2]
    vbx = R[0] * vix + R[3] * viy + R[6] * viz
    vby = R[1] * vix + R[4] * viy + R[7] * viz
    vbz = R[2] * vix + R[5] * viy + R[8] * viz

    # ---- flybar tilt used by the moments: A = beta_max cos xi_max, C = beta_max sin xi_max (eq. 26) -------
    fa_dm = fc_dm = 0.0
    if flybar_mode == 0 and (bmax_mode == 0 or want_out):
        fa_dm, fc_dm = demodulate(x[_BETA], x[_BETAD], x[_XI], omega)
    if flybar_mode == 0:
        if bmax_mode == 0:
            fa, fc = fa_dm, fc_dm
        else:  # the paper's per-revolution beta_max, xi_max held from the previous revolution
            fa, fc = aux[0] * math.cos(aux[1]), aux[0] * math.sin(aux[1])
    elif flybar_mode == 1:
        fa, fc = x[_FA], x[_FC]
    else:
        fa, fc = 0.0, 0.0

    # ---- main rotor: inflow (eqs. 6-8), thrust (eq. 20), moments (section 3.6) ---------------------------
    theta_o = x[_TH0]
    nu, mu = descent_ratio(vbx, vby, vbz, p, q, r, pv[_lr], pv[_hr], pv[_R_], w_safe)
    lam_i_qs = 0.0
    if inflow_mode == INFLOW_ZERO:
        lam = 0.0
    elif inflow_mode == INFLOW_DESCENT:
        lam = -nu                                                     # eq. 8 with v_i = 0
    elif inflow_mode == INFLOW_UNIFORM:
        lam_i_qs = momentum_inflow(pv[_tc], w_safe, pv[_B], theta_o, -nu, mu, pv[_rho], pv[_area], pv[_R_],
                                   x[_LI] if x[_LI] > 0.0 else 0.04)
        lam = -nu + lam_i_qs                                          # eq. 8
    else:
        lam_i_qs = momentum_inflow(pv[_tc], w_safe, pv[_B], theta_o, -nu, mu, pv[_rho], pv[_area], pv[_R_],
                                   x[_LI] if x[_LI] > 0.0 else 0.04)
        lam = -nu + x[_LI]                                            # eq. 8, v_i lagging
    t_main = thrust(pv[_tc], omega, pv[_B], theta_o, lam)             # eq. 20
    if pv[_ge] > 0.0:
        hub_z = x[_Z] + R[6] * pv[_lr] - R[8] * pv[_hr]
        t_main *= 1.0 + pv[_ge] * (ground_effect_factor(-hub_z, pv[_R_]) - 1.0)
    m_phi, m_theta = rotor_moments(d_phi, d_theta, fa, fc, p, q, pv[_p3c], omega, pv[_a3], pv[_a4],
                                   pv[_l1], pv[_l2], pv[_l3], pv[_l4], pv[_l89])

    # ---- tail rotor and motor (eqs. 23-25) ---------------------------------------------------------------
    t_tail = tail_thrust(d_psi, pv[_mdpsi], pv[_lt], omega, pv[_omn])     # eq. 24 via M_delta_psi
    m_psi = yaw_moment(t_tail, pv[_lt], pv[_kg], r)                        # eq. 25
    tau_m = motor_torque(d_o, pv[_km], omega, pv[_omn])                    # eq. 23

    # ---- fuselage drag, ground ---------------------------------------------------------------------------
    dfx, dfy, dfz = drag(vbx, vby, vbz, pv[_rho], pv[_cdx], pv[_cdy], pv[_cdz])
    gfx = gfy = gfz = gmx = gmy = gmz = 0.0
    n_contact = 0
    if ground_on != 0 and stand == 0:
        gfx, gfy, gfz, gmx, gmy, gmz, n_contact = contact(
            x[_X], x[_Y], x[_Z], x[_VX], x[_VY], x[_VZ], p, q, r, R, pv[_sx], pv[_sy], pv[_sz],
            pv[_kn], pv[_cn], pv[_mu], pv[_vsl])

    # ---- body force (eq. 3) and torque (eq. 4) -----------------------------------------------------------
    m = pv[_m]
    mg = m * pv[_g]
    ax_nongrav = -dfx + gfx + dist[0]                   # eq. 3, x (plus ground, disturbance)
    ay_nongrav = -dfy - t_tail + gfy + dist[1]          # eq. 3, y
    az_nongrav = -dfz - t_main + gfz + dist[2]          # eq. 3, z
    fbx = ax_nongrav + R[6] * mg                         # + R_IB^T [0 0 mg]
    fby = ay_nongrav + R[7] * mg
    fbz = az_nongrav + R[8] * mg
    # thrust acting at the hub q_b = [l_r, 0, -h_r] (eq. 6): q_b x (0, 0, -T) = (0, l_r T, 0). The paper's eq. 4
    # prints -T l_r; with l_r measured as in eq. 6 the cross product gives +T l_r (docs/model.md).
    tqx = m_phi + gmx + dist[3]                          # eq. 4, x
    tqy = m_theta + pv[_lr] * t_main + gmy + dist[4]     # eq. 4, y
    tqz = m_psi + tau_m + gmz + dist[5]                  # eq. 4, z

    # ---- rigid body (eq. 5) ------------------------------------------------------------------------------
    pd, qd, rd = angular_accel(tqx, tqy, tqz, p, q, r, pv[_ixx], pv[_iyy], pv[_izz], pv[_ixz])
    ephi, eth, epsi = euler_rates(phi, theta, p, q, r)
    xdot[_X] = x[_VX]                                    # eq. 5, position
    xdot[_Y] = x[_VY]
    xdot[_Z] = x[_VZ]
    xdot[_VX] = (R[0] * fbx + R[1] * fby + R[2] * fbz) / m    # eq. 5, (1/m) R_IB f_B
    xdot[_VY] = (R[3] * fbx + R[4] * fby + R[5] * fbz) / m
    xdot[_VZ] = (R[6] * fbx + R[7] * fby + R[8] * fbz) / m
    xdot[_PHI] = ephi                                    # eq. 5, Y omega_B
    xdot[_THETA] = eth
    xdot[_PSI] = epsi
    # stands (section 4): the rig holds every other degree of freedom
    if stand == 1:
        pd_, qd_, rd_ = pd, 0.0, 0.0
    elif stand == 2:
        pd_, qd_, rd_ = 0.0, qd, 0.0
    elif stand == 3:
        pd_, qd_, rd_ = 0.0, 0.0, rd
    elif stand == 4:
        pd_, qd_, rd_ = 0.0, 0.0, 0.0
    else:
        pd_, qd_, rd_ = pd, qd, rd
    xdot[_P] = pd_
    xdot[_Q] = qd_
    xdot[_R] = rd_
    if stand != 0:
        xdot[_X] = 0.0
        xdot[_Y] = 0.0
        xdot[_VX] = 0.0
        xdot[_VY] = 0.0
        if stand != 4:
            xdot[_Z] = 0.0
            xdot[_VZ] = 0.0
        if stand != 1:
            xdot[_PHI] = 0.0
        if stand != 2:
            xdot[_THETA] = 0.0
        if stand != 3:
            xdot[_PSI] = 0.0

    # ---- flybar (section 3.4) ----------------------------------------------------------------------------
    if flybar_mode == 0:
        xdot[_BETA] = x[_BETAD]
        xdot[_BETAD] = flybar_accel(x[_BETA], x[_BETAD], x[_XI], p, q, r, pd_, qd_, d_phi, d_theta, omega,
                                    pv[_p1c], pv[_a1], pv[_a2], pv[_p2] / pv[_l89], pv[_l89])  # eq. 17, row 2
        xdot[_FA] = 0.0
        xdot[_FC] = 0.0
    elif flybar_mode == 1:
        xdot[_BETA] = 0.0
        xdot[_BETAD] = 0.0
        a_dot, c_dot = averaged_rates(x[_FA], x[_FC], p, q, r, pd_, qd_, d_phi, d_theta, omega,
                                      pv[_p1c], pv[_a1], pv[_a2], pv[_p2])
        xdot[_FA] = a_dot
        xdot[_FC] = c_dot
    else:
        xdot[_BETA] = 0.0
        xdot[_BETAD] = 0.0
        xdot[_FA] = 0.0
        xdot[_FC] = 0.0
    xdot[_XI] = omega                                    # xi_dot = Omega (section 3.4)

    # ---- collective compliance (eq. 19), rotor speed, inflow state ---------------------------------------
    xdot[_TH0] = x[_TH0D]
    xdot[_TH0D] = collective_accel(theta_o, x[_TH0D], d_o, pv[_k4], pv[_k5], pv[_k6])   # eq. 19
    if pv[_relief] != 0.0:
        # a compliant linkage under the blade load: the spring of eq. 19 settles at K4/K6 delta_o - k_r T
        # (not in the paper; off by default; heli_sitl.gap's linkage-compliance candidate)
        xdot[_TH0D] -= pv[_k6] * pv[_relief] * t_main
    if rotor_mode == 1:
        xdot[_OM] = governor_accel(omega, u[4], pv[_omn], pv[_tsp], pv[_droop], pv[_km] * d_o)
    else:
        xdot[_OM] = 0.0
    if inflow_mode == INFLOW_DYNAMIC:
        xdot[_LI] = (lam_i_qs - x[_LI]) / pv[_tin]
    else:
        xdot[_LI] = 0.0

    if want_out:
        out[_oT] = t_main
        out[_oTT] = t_tail
        out[_oMP] = m_phi
        out[_oMT] = m_theta
        out[_oMS] = m_psi
        out[_oTM] = tau_m
        out[_oTX] = tqx
        out[_oTY] = tqy
        out[_oTZ] = tqz
        out[_oFX] = fbx
        out[_oFY] = fby
        out[_oFZ] = fbz
        out[_oSX] = ax_nongrav / m                       # specific force = non-gravitational force / m
        out[_oSY] = ay_nongrav / m
        out[_oSZ] = az_nongrav / m
        out[_oBM] = math.sqrt(fa * fa + fc * fc)
        out[_oXM] = math.atan2(fc, fa) % (2.0 * math.pi)
        out[_oFA] = fa
        out[_oFC] = fc
        out[_oBR] = aux[0]
        out[_oXR] = aux[1]
        out[_oBD] = math.sqrt(fa_dm * fa_dm + fc_dm * fc_dm)
        out[_oXD] = math.atan2(fc_dm, fa_dm) % (2.0 * math.pi)
        out[_oLAM] = lam
        out[_oGND] = n_contact
        out[_oTH0] = theta_o


def empty_out() -> np.ndarray:
    return np.zeros(N_OUT)


def derivative(p, options: SimOptions, x, delta, force_b=None, moment_b=None, wind_ned=None, throttle=1.0,
               aux=None) -> tuple[np.ndarray, np.ndarray]:
    """(xdot, y): the state derivative and the outputs, Python-callable, for tests and linearisation.
    p: HeliParams or params vector."""
    from .params import to_vector
    pv = p if isinstance(p, np.ndarray) else to_vector(p)
    u = np.zeros(N_U)
    u[:4] = delta
    u[4] = throttle
    dist = np.zeros(N_DIST)
    if force_b is not None:
        dist[:3] = force_b
    if moment_b is not None:
        dist[3:] = moment_b
    wind = np.zeros(3) if wind_ned is None else np.asarray(wind_ned, dtype=float)
    xdot = np.zeros(N_STATE)
    out = np.zeros(N_OUT)
    derivative_core(np.asarray(x, dtype=float), u, dist, wind, pv, options.to_vector(),
                    np.zeros(N_AUX) if aux is None else aux, xdot, out, True)
    return xdot, out
