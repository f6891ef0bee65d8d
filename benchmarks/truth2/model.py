"""A second truth model of the Kim & Tilbury (2004) helicopter, written from the paper apart from heli_sitl,
so that the diagnosis is tested on logs whose model form is not its own. It is the benchmark's "other implementation": where the paper leaves a choice open, it chooses
differently from heli_sitl's model, and it carries its own effect forms (effects.py).

Choices (docs/gap.md, "The second truth source"):
* rotating flybar: the flapping equation (eqs. 12, 15, 17) with the full trigonometry (no small-angle terms), the
  rotor azimuth a state, classical RK4 at 1 ms; the cyclic moments use the per-revolution form of section 3.6 with
  the flybar disc tilt reconstructed in quadrature from the instantaneous beta and beta' (A = beta cos xi -
  beta'/Omega sin xi, C = beta sin xi + beta'/Omega cos xi), not a per-revolution peak search;
* tail rotor: eq. 24 blade-element thrust with the induced inflow from momentum theory at hover, held there,
  geometry not in the paper (R_T 0.13 m, K_Omega 4.5, two blades, chord 8 mm), rigged (pitch = gain x delta_psi +
  offset) so that its hover trim and slope equal Table III's M_delta_psi. Tried and dropped: the momentum feedback
  live (the curvature of T_T in delta_psi put a mean yaw moment into every yaw-stand log, read, rightly, as a tail
  offset) and the tail hub's climb through the yaw rate and side speed (with the inflow held it is a side force
  of 0.7 N per m/s of climb heli_sitl lacks: every free-flight log carried a lateral gap 4x its noise). Both are
  real physics; the effect-free logs of this source must carry a small gap only;
* fuselage drag: quadratic per body axis, D_i = 1/2 rho CdA_i v_i |v_i| (heli_sitl: the airspeed magnitude);
* main-rotor inflow: lambda = 0 at the rotor as in the paper's simulation (momentum inflow on the main rotor adds a
  heave damping the replay's nominal model lacks, i.e. a library effect; it is not part of the effect-free truth);
* rotor speed: constant unless the droop effect adds its own speed state (thrust-squared droop);
* ground: a stiff vertical skid spring, only as a floor.
The hover trim and the hover derivatives equal Table III's (the paper identified them at hover); the forms differ
away from it. Nothing here imports heli_sitl's dynamics.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
from numba import njit          # cached: every kernel and the constants it freezes live in this file (numba stamps
                                # the cache by this file alone); one import name (__init__.py)

PARAMS_TOML = Path(__file__).resolve().parents[2] / "params" / "ikarus_eco.toml"
DEG = math.pi / 180.0

# state vector
X, Y, Z, VX, VY, VZ, PHI, THETA, PSI, P, Q, R, BETA, BETAD, XI, TH0, TH0D, OM = range(18)
NX = 18
# parameter vector
(M, G, IXX, IYY, IZZ, KT, B3, P1C, P2A, P3C, A3L, A3F, A4L, ALPHA2, K4, K5, K6, LT, KG, KM, TKT, TB3, TB2, TAREA,
 TVTIP, TRIG_S, TRIG_0, CDX, CDY, CDZ, RHO, OM0, LRX, LRY, GE, GE_R, DROOP_TAU, DROOP_K, T_HOVER, SKID, ALPHA4,
 HR, TLI0) = range(43)
NP = 43
STANDS = {"free": 0, "roll": 1, "pitch": 2, "yaw": 3, "heave": 4}


def read_table3(path=PARAMS_TOML) -> dict:
    """The airframe values (Table III), read straight from the TOML (flat dict)."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    out = {}
    for sec, vals in doc.items():
        if sec in ("meta", "uncertainty"):
            continue
        out.update(vals)
    return out


def build_params(tab: dict | None = None, **change) -> np.ndarray:
    """Parameter vector of this model from Table III values; `change` overrides derived entries by name
    (ixx, iyy, izz, lr_x, lr_y, ge, ge_r, droop_tau, droop_k)."""
    t = dict(tab or read_table3())
    pv = np.zeros(NP)
    om = t["omega_rpm"] * 2.0 * math.pi / 60.0
    n, a, B, c, Rr, rho = t["n_blades"], t["a_per_rad"], t["b_tip_loss"], t["c_m"], t["r_m"], t["rho_kg_m3"]
    pv[M], pv[G] = t["m_kg"], t["g_m_s2"]
    pv[IXX], pv[IYY], pv[IZZ] = t["i_xx_kg_m2"], t["i_yy_kg_m2"], t["i_zz_kg_m2"]
    pv[KT] = 0.5 * n * a * c * rho * math.pi * Rr ** 3          # eq. 20 coefficient of Omega^2
    pv[B3] = B ** 3 / 3.0
    pv[P1C] = n * rho * a * t["c2_m"] * (B ** 4 * t["r2_m"] ** 4 - t["r1_m"] ** 4) / (8.0 * t["i_f_kg_m2"])
    L = [t[f"l{i}_m"] for i in range(1, 10)]
    pv[P2A] = t["alpha1"] * L[6] / (L[4] * L[5]) * L[7] / L[8]   # alpha1 L7/(L5 L6) * L8/L9 (eqs. 10, 15)
    pv[P3C] = n * rho * a * c * Rr ** 4 * B ** 4 / (16.0 * L[0] * (L[1] + L[2]))
    pv[A3L] = t["alpha3"] * L[2] * L[7] / L[8]                   # alpha3 L3 L8 / L9
    pv[A3F] = t["alpha3"] * L[1] * L[3]                          # alpha3 L2 L4
    pv[A4L] = t["alpha4"] * L[0] * (L[1] + L[2])
    pv[ALPHA2] = t["alpha2"]
    pv[ALPHA4] = t["alpha4"]
    pv[K4], pv[K5], pv[K6] = t["k4_per_s2"], t["k5_per_s"], t["k6_per_s2"]
    pv[LT], pv[KM] = t["l_t_m"], t["k_m_n_m_per_deg"] / DEG
    pv[CDX], pv[CDY], pv[CDZ] = t["cd_a_x_m2"], t["cd_a_y_m2"], t["cd_a_z_m2"]
    pv[RHO], pv[OM0] = rho, om
    pv[SKID] = t["skid_z_m"]
    pv[HR] = t["h_r_m"]
    pv[GE_R] = Rr
    # tail rotor (not in the paper): two blades, R_T 0.13 m, chord 8 mm, a_T 5.5, K_Omega 4.5
    rt, kom = 0.13, 4.5
    pv[TKT] = 0.5 * 2 * 5.5 * 0.008 * rho * math.pi * rt ** 3 * (kom * om) ** 2
    pv[TB3], pv[TB2] = B ** 3 / 3.0, B ** 2 / 2.0
    pv[TAREA], pv[TVTIP] = math.pi * rt ** 2, kom * om * rt
    # hover trim thrust (upright, no drag) and the tail rigging: T_T(theta_T) L_T = M_dpsi * delta_psi at hover,
    # with the same slope; theta_T = TRIG_S delta_psi + TRIG_0
    mdp = t["m_delta_psi_n_m_per_deg"] / DEG
    pv[T_HOVER] = pv[M] * pv[G]
    d_o = pv[T_HOVER] / (pv[KT] * om * om * pv[B3]) * pv[K6] / pv[K4]
    tt_trim = pv[KM] * d_o / pv[LT]
    # the tail's induced inflow from momentum theory at hover, held there in flight (module docstring)
    pv[TLI0] = _tail_inflow(pv, tt_trim, 0.0)
    th_t = _tail_pitch_for(pv, tt_trim, 0.0)
    e = 1e-6
    dth = (_tail_pitch_for(pv, tt_trim + e, 0.0) - _tail_pitch_for(pv, tt_trim - e, 0.0)) / (2 * e)  # rad per N
    pv[TRIG_S] = mdp / pv[LT] * dth
    pv[TRIG_0] = th_t - pv[TRIG_S] * (tt_trim * pv[LT] / mdp)
    pv[KG] = t["k_g_n_m_s_per_rad"]
    pv[DROOP_TAU], pv[DROOP_K] = 1.0, 0.0
    for k, v in change.items():
        idx = {"ixx": IXX, "iyy": IYY, "izz": IZZ, "lr_x": LRX, "lr_y": LRY, "ge": GE, "ge_r": GE_R,
               "droop_tau": DROOP_TAU, "droop_k": DROOP_K}[k]
        pv[idx] = v
    return pv


def _tail_pitch_for(pv, tt, v_climb):
    """Tail blade pitch giving tail thrust tt at this climb speed (induced inflow held at hover)."""
    li = pv[TLI0]
    lam = v_climb / pv[TVTIP] + li
    return (tt / pv[TKT] + pv[TB2] * lam) / pv[TB3]


@njit(cache=True)
def _tail_inflow(pv, tt, lam_c):
    """Induced inflow ratio for a thrust tt (momentum theory, axial flow)."""
    ct = max(tt, 0.0) / (pv[RHO] * pv[TAREA] * pv[TVTIP] ** 2)
    return -0.5 * lam_c + math.sqrt(0.25 * lam_c * lam_c + 0.5 * ct)


@njit(cache=True)
def tail_thrust(pv, th_t, v_climb):
    """Eq. 24: T = KT (b3 th - b2 (lam_c + lam_i)); lam_i held at its hover value (TLI0 >= 0) or from momentum
    theory (Newton, TLI0 < 0: used to rig the tail at hover)."""
    lam_c = v_climb / pv[TVTIP]
    if pv[TLI0] >= 0.0:
        return max(pv[TKT] * (pv[TB3] * th_t - pv[TB2] * (lam_c + pv[TLI0])), 0.0)
    tt = pv[TKT] * (pv[TB3] * th_t - pv[TB2] * (lam_c + 0.03))
    for _ in range(12):
        li = _tail_inflow(pv, tt, lam_c)
        f = tt - pv[TKT] * (pv[TB3] * th_t - pv[TB2] * (lam_c + li))
        e = 1e-7 + 1e-6 * abs(tt)
        li2 = _tail_inflow(pv, tt + e, lam_c)
        f2 = tt + e - pv[TKT] * (pv[TB3] * th_t - pv[TB2] * (lam_c + li2))
        d = (f2 - f) / e
        tt = tt - f / d
        if tt < 0.0:
            tt = 0.0
    return tt


@njit(cache=True)
def deriv(x, u, pv, stand, wind_ned, dx):
    """d/dt of the state x (18,) under the actuated command u (4,) = (delta_o, delta_phi, delta_theta, delta_psi)."""
    phi, th, ps = x[PHI], x[THETA], x[PSI]
    p, q, r = x[P], x[Q], x[R]
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th), math.cos(ps), math.sin(ps)
    # R_IB (ZYX)
    r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    r20, r21, r22 = -st, sf * ct, cf * ct
    ax, ay, az = x[VX] - wind_ned[0], x[VY] - wind_ned[1], x[VZ] - wind_ned[2]
    ub = r00 * ax + r10 * ay + r20 * az
    vb = r01 * ax + r11 * ay + r21 * az
    wb = r02 * ax + r12 * ay + r22 * az
    om = x[OM]
    s2 = (om / pv[OM0]) ** 2
    # main rotor thrust (eq. 20, lambda = 0), ground effect (this model's own curve, a thrust factor)
    thrust = pv[KT] * om * om * pv[B3] * x[TH0]
    if pv[GE] > 0.0:
        h = max(-x[Z] + pv[HR], 0.5 * pv[GE_R])
        thrust *= 1.0 + pv[GE] * 0.0382 * (2.0 * pv[GE_R] / h) ** 2
    # tail (eq. 24, inflow held at its hover value, no climb term: module docstring)
    th_t = pv[TRIG_S] * u[3] + pv[TRIG_0]
    tt = tail_thrust(pv, th_t, 0.0) * s2
    # drag: quadratic per body axis
    k = 0.5 * pv[RHO]
    fx = -k * pv[CDX] * ub * abs(ub)
    fy = -k * pv[CDY] * vb * abs(vb) - tt
    fz = -k * pv[CDZ] * wb * abs(wb) - thrust
    # ground floor (skids)
    if stand == 0:
        pen = x[Z] + pv[SKID]
        if pen > 0.0:
            fz_i = -(4000.0 * pen + 80.0 * x[VZ])
            fx += r20 * fz_i
            fy += r21 * fz_i
            fz += r22 * fz_i
    mg = pv[M] * pv[G]
    fx += r20 * mg
    fy += r21 * mg
    fz += r22 * mg
    # flybar disc tilt in quadrature from the rotating flybar (per-revolution form of section 3.6)
    xi, be, bed = x[XI], x[BETA], x[BETAD]
    cx, sx = math.cos(xi), math.sin(xi)
    A = be * cx - bed / om * sx
    C = be * sx + bed / om * cx
    p3 = pv[P3C] * om * om
    m_phi = p3 * (pv[A3L] * u[1] - pv[A3F] * A - pv[A4L] * p / om)
    m_th = p3 * (pv[A3L] * u[2] - pv[A3F] * C - pv[A4L] * q / om) - thrust * pv[LRX]
    m_phi += -thrust * pv[LRY]
    m_psi = tt * pv[LT] - pv[KG] * r - pv[KM] * u[0] * s2
    ixx, iyy, izz = pv[IXX], pv[IYY], pv[IZZ]
    pd = (m_phi - (izz - iyy) * q * r) / ixx
    qd = (m_th - (ixx - izz) * p * r) / iyy
    rd = (m_psi - (iyy - ixx) * p * q) / izz
    for i in range(NX):
        dx[i] = 0.0
    # flybar (eqs. 12, 15, 17): beta'' from omega_F2' = omega_F1 omega_F3 + P1 theta_fly
    cb, sb = math.cos(be), math.sin(be)
    w_in = -p * sx + q * cx
    wf1 = -(r + om) * sb + cb * w_in
    wf3 = (r + om) * cb + sb * w_in
    wf2 = -q * sx - p * cx + bed
    d_fly = pv[P2A] * (u[2] * cx - u[1] * sx)       # alpha1 L7/(L5 L6) * delta_fly (eq. 10 sign inside)
    th_fly = -d_fly - pv[ALPHA2] * wf2 / om
    p1 = pv[P1C] * om * om
    # omega_F2' = -q' sx - q om cx - p' cx + p om sx + beta''
    if stand == 0:
        pdd, qdd = pd, qd
    elif stand == 1:
        pdd, qdd = pd, 0.0
    elif stand == 2:
        pdd, qdd = 0.0, qd
    else:
        pdd, qdd = 0.0, 0.0
    dx[BETA] = bed
    dx[BETAD] = wf1 * wf3 + p1 * th_fly + qdd * sx + q * om * cx + pdd * cx - p * om * sx
    dx[XI] = om
    dx[TH0] = x[TH0D]
    dx[TH0D] = pv[K4] * u[0] - pv[K5] * x[TH0D] - pv[K6] * x[TH0]
    if pv[DROOP_K] > 0.0:
        dx[OM] = (pv[OM0] * (1.0 - pv[DROOP_K] * ((thrust / pv[T_HOVER]) ** 2 - 1.0)) - om) / pv[DROOP_TAU]
    if stand == 0:
        dx[X], dx[Y], dx[Z] = x[VX], x[VY], x[VZ]
        mi = 1.0 / pv[M]
        dx[VX] = (r00 * fx + r01 * fy + r02 * fz) * mi
        dx[VY] = (r10 * fx + r11 * fy + r12 * fz) * mi
        dx[VZ] = (r20 * fx + r21 * fy + r22 * fz) * mi
        tt_ = st / ct
        dx[PHI] = p + (q * sf + r * cf) * tt_
        dx[THETA] = q * cf - r * sf
        dx[PSI] = (q * sf + r * cf) / ct
        dx[P], dx[Q], dx[R] = pd, qd, rd
    elif stand == 1:
        dx[PHI], dx[P] = p, pd
    elif stand == 2:
        dx[THETA], dx[Q] = q, qd
    elif stand == 3:
        dx[PSI], dx[R] = r, rd
    else:
        dx[Z] = x[VZ]
        dx[VZ] = fz / pv[M]


@njit(cache=True)
def fly_row(x, u_cmd, pv, stand, wind_ned, n_sub, h, servo, sstate, hist):
    """n_sub RK4 steps of h under the row's command u_cmd (4,) passed through the servo chain (per step):
    deadband about a centre, integer-step transport delay (ring buffer), first-order lag and second-order servo,
    each per channel. servo (7, 4): rows = deadband half-width, delay steps, lag tau, wn, zeta (0 = off),
    deadband centre, ring write position. sstate (3 + D, 4): lag state, servo2 position, servo2 rate, then the
    delay ring (D > the largest delay in steps). Each step's state goes
    to hist (n_sub, NX)."""
    k1 = np.empty(NX)
    k2 = np.empty(NX)
    k3 = np.empty(NX)
    k4 = np.empty(NX)
    xt = np.empty(NX)
    u = np.empty(4)
    nring = sstate.shape[0] - 3
    for s in range(n_sub):
        for j in range(4):
            v = u_cmd[j]
            db = servo[0, j]
            if db > 0.0:
                e = v - servo[5, j]
                if e > db:
                    v = servo[5, j] + e - db
                elif e < -db:
                    v = servo[5, j] + e + db
                else:
                    v = servo[5, j]
            nd = int(servo[1, j])
            out = v
            if nd > 0:
                pos = int(servo[6, j]) % nring
                sstate[3 + pos, j] = v
                out = sstate[3 + (pos - nd) % nring, j]
                servo[6, j] = (pos + 1) % nring
            tau = servo[2, j]
            if tau > 0.0:
                a = math.exp(-h / tau)
                # exact mean of the lag over the step (the step holds `out`)
                y0 = sstate[0, j]
                mean = out + (y0 - out) * tau / h * (1.0 - a)
                sstate[0, j] = out + (y0 - out) * a
                out = mean
            wn = servo[3, j]
            if wn > 0.0:
                zeta = servo[4, j]
                # semi-implicit sub-stepping of the 2nd-order servo at h/4
                hs = h / 4.0
                acc_mean = 0.0
                for _ in range(4):
                    acc = wn * wn * (out - sstate[1, j]) - 2.0 * zeta * wn * sstate[2, j]
                    sstate[2, j] += hs * acc
                    sstate[1, j] += hs * sstate[2, j]
                    acc_mean += 0.25 * sstate[1, j]
                out = acc_mean
            u[j] = out
        deriv(x, u, pv, stand, wind_ned, k1)
        for i in range(NX):
            xt[i] = x[i] + 0.5 * h * k1[i]
        deriv(xt, u, pv, stand, wind_ned, k2)
        for i in range(NX):
            xt[i] = x[i] + 0.5 * h * k2[i]
        deriv(xt, u, pv, stand, wind_ned, k3)
        for i in range(NX):
            xt[i] = x[i] + h * k3[i]
        deriv(xt, u, pv, stand, wind_ned, k4)
        for i in range(NX):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if x[XI] > 2.0 * math.pi:
            x[XI] -= 2.0 * math.pi
        for i in range(NX):
            hist[s, i] = x[i]


def hover_trim(pv: np.ndarray, stand: str = "free", z: float = -1.5) -> tuple[np.ndarray, np.ndarray]:
    """(state, command) at hover: this model's own fixed-point iteration (upright on a stand): thrust balances
    weight along the tilted body z, the tail thrust balances the motor torque, the bank angle balances the
    tail's side force; the cyclic zeroes the moments (the flybar disc at rest has no tilt)."""
    x = np.zeros(NX)
    x[Z] = z
    x[OM] = pv[OM0]
    mg = pv[M] * pv[G]
    phi = 0.0
    for _ in range(50):
        thrust = mg * math.cos(phi) if stand == "free" else mg
        th0 = thrust / (pv[KT] * pv[OM0] ** 2 * pv[B3])
        d_o = th0 * pv[K6] / pv[K4]
        tt = pv[KM] * d_o / pv[LT]
        if stand == "free":
            phi = math.asin(min(0.5, tt / mg))
    th_t = _tail_pitch_for(pv, tt, 0.0)
    d_psi = (th_t - pv[TRIG_0]) / pv[TRIG_S]
    # cyclic: M_theta = - T l_r must be cancelled; M_phi = -T l_y
    d_th = thrust * pv[LRX] / (pv[P3C] * pv[OM0] ** 2 * pv[A3L])
    d_ph = thrust * pv[LRY] / (pv[P3C] * pv[OM0] ** 2 * pv[A3L])
    x[PHI] = phi if stand == "free" else 0.0
    x[TH0] = th0
    return x, np.array([d_o, d_ph, d_th, d_psi])
