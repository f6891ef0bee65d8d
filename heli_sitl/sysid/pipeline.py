"""The identification pipeline of Kim & Tilbury (2004), section 4, and a flybar-aware variant.

Two structures per axis:

* ``paper`` -- exactly the paper's procedure: trim removal (eq. 29); the paper's prefilter (output only for
  roll, pitch and yaw; different input and output filters for heave); a discrete TF with as many zeros as
  poles (2 for roll/pitch/yaw, 4 for heave) by direct least squares (ARX); d2c by the matrix logarithm with
  ZOH; the simplifications (the near-zero pole moved to the origin, small numerator terms dropped); the
  physical parameters from eq. 32 (roll, pitch: I from the gain and from the pole, averaged as the paper
  does), section 4.2 (I_zz, K_g) and eq. 33 with eq. 19 (K1..K6).
* ``flybar`` -- the physical structure with the flybar's first-order lag kept (roll, pitch: third order,
  tau = 2 Omega/(alpha2 P1) from the params, see physical.py; yaw and heave: the paper's own physical
  structure, which has no flybar), fitted by output error (the simulated output from the input, with the
  initial state by least squares, against the measured output), started from the ARX result, with the same
  Butterworth filter on input and output (which leaves the transfer function unchanged).

Why the paper's structure is biased (measured in docs/sysid.md): (1) a second-order model of a third-order
system; (2) an output-only prefilter adds the filter's pole to the identified model; (3) equation-error least
squares puts the output noise in the regressors; (4) closed-loop data correlate the input with the past
output (measured to be a minor contributor with pilot-like gains: study.loop_study). Output error with a
filter on both signals has neither (2) nor (3).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..params import HeliParams
from .arx import (SysidDataError, arx_fit, check_signal, forced_response, free_response_basis, remove_trim, rms,
                  simulate_with_initial_state)
from .convert import TF, D2CError, c2d, d2c
from .physical import (cyclic_axis, heave_from_tf, heave_k3, heave_tf, inertia_from_flybar_tf, inertia_from_paper_tf,
                       yaw_from_tf, yaw_tf)
from .prefilter import PAPER_PREFILTERS
from .simplify import simplify_paper

STRUCTURES = ("paper", "flybar")
AXIS_NAMES = ("roll", "pitch", "yaw", "heave")
MIN_SECONDS = 5.0
N_INIT = 50


@dataclass
class AxisResult:
    axis: str
    structure: str
    discrete: TF | None            # the ARX H(z) (paper) / c2d of the fitted model (flybar)
    continuous: TF                 # d2c of H(z) (paper) / the fitted continuous model (flybar)
    simplified: TF                 # after the paper's simplifications (paper) / same as continuous (flybar)
    physical: dict                 # identified physical values (SI, params-file key names where they exist)
    rms: float                     # Table I: measured (trim removed) vs simulated from the input, x0 from 50 points
    y_sim: np.ndarray
    y_meas: np.ndarray             # trim removed
    u: np.ndarray                  # trim removed
    trims: dict
    notes: list = field(default_factory=list)    # simplifications and what they change
    prefilter: str = ""
    rms_all: float = float("nan")  # the same with the initial state by least squares over all points

    def summary(self) -> dict:
        return {"axis": self.axis, "structure": self.structure,
                "discrete": str(self.discrete) if self.discrete else None,
                "continuous": str(self.continuous), "simplified": str(self.simplified),
                "poles": [complex(z) for z in self.simplified.poles], "physical": self.physical,
                "rms": self.rms, "rms_all": self.rms_all, "notes": self.notes, "prefilter": self.prefilter, "trims": self.trims}


def _prepare(u, y, fs_hz):
    min_len = int(MIN_SECONDS * fs_hz)
    u = check_signal("input", u, min_len)
    y = check_signal("output", y, min_len)
    if u.size != y.size:
        raise SysidDataError(f"input and output lengths differ ({u.size} vs {y.size})")
    uh, ut = remove_trim(u)       # eq. 29
    yh, yt = remove_trim(y)
    if np.std(uh) <= 1e-9 * max(1e-12, np.abs(u).max()) or np.ptp(uh) == 0.0:
        raise SysidDataError("input has no excitation (constant): nothing to identify")
    return uh, yh, {"input": ut, "output": yt}


# ---------------------------------------------------------------------------------------------------------
# paper structure
# ---------------------------------------------------------------------------------------------------------
def identify_paper(axis: str, u, y, p: HeliParams, fs_hz: float = 50.0) -> AxisResult:
    """Section 4 as printed. u: the axis input (m for cyclic, rad for collective/tail); y: the measured output
    (rad; height up in m for heave)."""
    uh, yh, trims = _prepare(u, y, fs_hz)
    pf = PAPER_PREFILTERS[axis]
    uf, yf = pf.apply(uh, yh, fs_hz)
    n = 4 if axis == "heave" else 2
    fit = arx_fit(uf, yf, n=n, nb=n + 1, nk=0, ts=1.0 / fs_hz)
    y_sim, _ = simulate_with_initial_state(fit.tf, uh, yh, N_INIT)
    rms_all = rms(yh, simulate_with_initial_state(fit.tf, uh, yh, yh.size)[0])
    try:
        hc = d2c(fit.tf)
    except D2CError as exc:
        raise SysidDataError(f"{axis}: the identified H(z) has no continuous equivalent: {exc}") from None
    simp, notes = simplify_paper(hc, axis, uh, fs_hz)
    phys = _physical(axis, "paper", simp, p)
    return AxisResult(axis, "paper", fit.tf, hc, simp, phys, rms(yh, y_sim), y_sim, yh, uh, trims, notes,
                      pf.describe(), rms_all)


def _physical(axis: str, structure: str, tf: TF, p: HeliParams) -> dict:
    if axis in ("roll", "pitch"):
        ax = cyclic_axis(p, axis)
        key = "i_xx_kg_m2" if axis == "roll" else "i_yy_kg_m2"
        if structure == "paper":
            gain = tf.num[-1]
            pole = tf.den[1]               # s (s + a)
            est = inertia_from_paper_tf(ax, gain, pole)
            return {key: est["mean"], f"{key}_from_gain": est["from_gain"], f"{key}_from_pole": est["from_pole"],
                    "gain": gain, "pole_per_s": pole, "steady_rate_gain": gain / pole}
        gain, a1, a0 = tf.num[0], tf.den[1], tf.den[2]
        est = inertia_from_flybar_tf(ax, gain, a1, a0)
        poles = np.roots([1.0, a1, a0])
        return {key: est["from_gain"], f"{key}_from_gain": est["from_gain"], f"{key}_from_a0": est["from_a0"],
                f"{key}_from_a1": est["from_a1"], f"{key}_mean_gain_a0": est["mean"], "gain": gain, "a1": a1,
                "a0": a0, "pole_re": float(poles[0].real), "pole_im": float(abs(poles[0].imag)),
                "pole_abs": float(abs(poles[0])), "steady_rate_gain": gain / (ax.tau * a0)}
    if axis == "yaw":
        gain, pole = tf.num[-1], tf.den[1]
        return dict(yaw_from_tf(p, gain, pole), gain=gain)
    return heave_from_tf(tf)


# ---------------------------------------------------------------------------------------------------------
# flybar-aware / physical structure, output error
# ---------------------------------------------------------------------------------------------------------
def _structure(axis: str, p: HeliParams):
    """(parameter names, theta -> continuous TF, nominal theta, log-parametrised mask)."""
    if axis in ("roll", "pitch"):
        ax = cyclic_axis(p, axis)
        it = 1.0 / ax.tau
        nom = ax.tf_flybar()
        return (("gain", "a1", "a0"),
                lambda th: TF([th[0], th[0] * it], [1.0, th[1], th[2], 0.0]),
                np.array([nom.num[0], nom.den[1], nom.den[2]]), np.array([True, True, True]))
    if axis == "yaw":
        nom = yaw_tf(p)
        return (("gain", "pole_per_s"), lambda th: TF([th[0]], [1.0, th[1], 0.0]),
                np.array([nom.num[-1], nom.den[1]]), np.array([True, True]))
    # heave: K1, K2 and K3 identified; the collective mode (K5, K6 of eq. 19, about 12 Hz) is fixed at the
    # params' values because a pilot's stick puts almost nothing there (docs/sysid.md); K4 = K6 (unit gain)
    k5, k6 = p.k5_per_s, p.k6_per_s2
    return (("k1_per_s", "k2_per_s2", "k3_per_s2"),
            lambda th: heave_tf(th[0], th[1], th[2] * k6, k5, k6),
            np.array([0.1, 0.0, heave_k3(p)]), np.array([False, False, True]))


def _oe_linear(hd: TF, uf: np.ndarray, yf: np.ndarray, ones_f: np.ndarray):
    """Forced response and the linear part: initial state (free-response basis) and a constant input offset
    (response to the filtered constant ones_f), by least squares over all points. Returns (residual, x0, offset)."""
    forced = forced_response(hd, uf)
    basis = np.column_stack([free_response_basis(hd, yf.size), forced_response(hd, ones_f)])
    coef = _small_lstsq(basis, yf - forced)
    return yf - forced - basis @ coef, coef[:-1], float(coef[-1])


def _small_lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares for a tall matrix with few columns: scaled normal equations (a k x k solve, cheap),
    falling back to lstsq when they are ill-conditioned."""
    sc = np.sqrt(np.einsum("ij,ij->j", a, a))
    sc[sc == 0] = 1.0
    an = a / sc
    g = an.T @ an
    if np.linalg.cond(g) < 1e10:
        return np.linalg.solve(g, an.T @ b) / sc
    return np.linalg.lstsq(a, b, rcond=None)[0]


def oe_fit(build, theta0, logmask, uf, yf, ones_f, ts):
    """Output error: theta minimising |y - (G(theta) (u + c) + free response)|^2; the initial state and the
    input offset c (eq. 29's trim is only the mean of the input) by linear least squares at every
    evaluation (variable projection)."""
    def unpack(z):
        th = z.copy()
        with np.errstate(over="ignore"):
            th[logmask] = np.exp(z[logmask])
        return th

    big = 1e3 * (np.abs(yf).max() + 1.0)

    def resid(z):
        th = unpack(z)
        if not np.all(np.isfinite(th)):
            return np.full(yf.size, big)
        try:
            with np.errstate(all="raise"):
                r = _oe_linear(c2d(build(th), ts), uf, yf, ones_f)[0]
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return np.full(yf.size, big)
        return r if np.all(np.isfinite(r)) else np.full(yf.size, big)

    z0 = theta0.astype(float).copy()
    z0[logmask] = np.log(np.maximum(theta0[logmask], 1e-9))
    sol = least_squares(resid, z0, method="lm", x_scale="jac", max_nfev=400)
    return unpack(sol.x), sol


def identify_flybar(axis: str, u, y, p: HeliParams, fs_hz: float = 50.0, theta0=None,
                    paper: AxisResult | None = None) -> AxisResult:
    """The physical structure with the flybar lag (roll/pitch), by output error; see the module docstring.
    theta0: start values (default: from the paper-structure ARX where it is usable, else the params' nominal)."""
    uh, yh, trims = _prepare(u, y, fs_hz)
    ts = 1.0 / fs_hz
    names, build, nominal, logmask = _structure(axis, p)
    pf = PAPER_PREFILTERS[axis].matched()
    uf, yf = pf.apply(uh, yh, fs_hz)
    ones_f = pf.input.apply(np.ones_like(uh), fs_hz) if pf.input else np.ones_like(uh)
    if theta0 is None:
        theta0 = _start_from_arx(axis, uh, yh, p, fs_hz, nominal, paper)
    theta, sol = oe_fit(build, np.asarray(theta0, float), logmask, uf, yf, ones_f, ts)
    hc = build(theta)
    hd = c2d(hc, ts)
    offset = _oe_linear(hd, uf, yf, ones_f)[2]
    trims["input_offset_fit"] = offset
    y_sim, _ = simulate_with_initial_state(hd, uh + offset, yh, N_INIT)
    rms_all = rms(yh, simulate_with_initial_state(hd, uh + offset, yh, yh.size)[0])
    phys = _physical(axis, "flybar", hc, p)
    if axis == "heave":
        phys = dict(zip(names, map(float, theta)))
        phys.update(k3k4_per_s4=phys["k3_per_s2"] * p.k6_per_s2, k5_per_s=p.k5_per_s, k6_per_s2=p.k6_per_s2,
                    note="K5, K6 fixed at the params' values (not identifiable from pilot inputs)")
    notes = [f"output-error fit, {sol.nfev} evaluations, cost {sol.cost:.4g}; start " +
             ", ".join(f"{n}={v:.4g}" for n, v in zip(names, theta0))]
    return AxisResult(axis, "flybar", hd, hc, hc, phys, rms(yh, y_sim), y_sim, yh, uh, trims, notes, pf.describe(),
                      rms_all)


def _start_from_arx(axis, uh, yh, p, fs_hz, nominal, paper=None):
    """Start values from the paper pipeline where it gives a usable (stable, right-signed) model."""
    try:
        r = paper if paper is not None else identify_paper(axis, uh, yh, p, fs_hz)
    except (SysidDataError, D2CError, np.linalg.LinAlgError):
        return nominal
    ph = r.physical
    if axis in ("roll", "pitch"):
        ax = cyclic_axis(p, axis)
        k2, a2 = ph["gain"], ph["pole_per_s"]
        if not (k2 > 0 and a2 > 0):
            return nominal
        # same control power and steady rate gain as the 2nd-order fit, nominal flybar lag
        a0 = a2 / ax.tau
        return np.array([k2, 1.0 / ax.tau + a2 * ax.d_rotor / ax.damping, a0])
    if axis == "yaw":
        if ph["gain"] > 0 and ph["pole_per_s"] > 0:
            return np.array([ph["gain"], ph["pole_per_s"]])
        return nominal
    return nominal


def identify(axis: str, u, y, p: HeliParams, structure: str = "both", fs_hz: float = 50.0,
             delta_o_rad: float | None = None) -> dict:
    """Both structures (or one) for one axis: {'paper': AxisResult, 'flybar': AxisResult}.
    delta_o_rad (yaw only): the collective held during the session; then K_m follows from the yaw trim,
    K_m delta_o = M_delta_psi delta_psi_trim (section 4.2, eq. 23: the motor torque the tail cancels)."""
    if axis not in AXIS_NAMES:
        raise ValueError(f"axis must be one of {AXIS_NAMES}, got {axis!r}")
    todo = STRUCTURES if structure == "both" else (structure,)
    out = {}
    for s in todo:
        if s not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES} or 'both', got {s!r}")
        if s == "paper":
            out[s] = identify_paper(axis, u, y, p, fs_hz)
        else:
            out[s] = identify_flybar(axis, u, y, p, fs_hz, paper=out.get("paper"))
    if axis == "yaw" and delta_o_rad:
        for r in out.values():
            # equilibrium tail pitch: eq. 29's mean, corrected by the fitted input offset where there is one
            psi_trim = r.trims["input"] - r.trims.get("input_offset_fit", 0.0)
            r.physical["delta_psi_trim_rad"] = psi_trim
            r.physical["k_m_n_m_per_deg"] = p.m_delta_psi_n_m_per_deg * psi_trim / delta_o_rad
    return out


def predict(result: AxisResult, u: np.ndarray, y: np.ndarray, fs_hz: float = 50.0, mode: str = "paper"):
    """Fig. 13: the single-axis model's output for another session's input, after eq. 29.
    mode 'paper': initial state by least squares on the first 50 points (the paper's protocol);
    'all': initial state and a constant input offset by least squares over all points (an integrating model
    otherwise turns any trim error of eq. 29 into a ramp). Returns (y_sim, rms)."""
    uh, _ = remove_trim(np.asarray(u, float))
    yh, _ = remove_trim(np.asarray(y, float))
    hd = result.discrete if result.structure == "paper" else c2d(result.continuous, 1.0 / fs_hz)
    if mode == "paper":
        y_sim, _ = simulate_with_initial_state(hd, uh, yh, N_INIT)
    elif mode == "all":
        r = _oe_linear(hd, uh, yh, np.ones_like(uh))[0]
        y_sim = yh - r
    else:
        raise ValueError(f"mode must be 'paper' or 'all', got {mode!r}")
    return y_sim, rms(yh, y_sim)


def truth(p: HeliParams, axis: str) -> dict:
    """The values the simulator used, in the keys of AxisResult.physical."""
    if axis in ("roll", "pitch"):
        ax = cyclic_axis(p, axis)
        key = "i_xx_kg_m2" if axis == "roll" else "i_yy_kg_m2"
        pol = ax.tf_flybar().poles
        pol = pol[np.argmax(np.abs(pol.imag))]
        return {key: ax.inertia, "pole_per_s": ax.damping / ax.inertia, "pole_re": float(pol.real),
                "pole_im": float(abs(pol.imag)), "pole_abs": float(abs(pol)), "steady_rate_gain": ax.m_delta / ax.damping}
    if axis == "yaw":
        return {"i_zz_kg_m2": p.i_zz_kg_m2, "k_g_n_m_s_per_rad": p.k_g_n_m_s_per_rad,
                "pole_per_s": p.k_g_n_m_s_per_rad / p.i_zz_kg_m2, "k_m_n_m_per_deg": p.k_m_n_m_per_deg}
    # inflow "none" (lambda = 0, the paper's simulation): thrust does not depend on the climb speed and the
    # drag is quadratic, so the linear K1 and K2 of eq. 33 are zero; ground effect is off by default
    return {"k1_per_s": 0.0, "k2_per_s2": 0.0, "k3_per_s2": heave_k3(p), "k3k4_per_s4": heave_k3(p) * p.k4_per_s2,
            "k5_per_s": p.k5_per_s, "k6_per_s2": p.k6_per_s2}

