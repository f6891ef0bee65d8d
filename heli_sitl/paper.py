"""The paper's simulation experiments (Kim & Tilbury 2004): Fig. 6 (roll-moment pulse with and without the
flybar), Fig. 9 (pitch input and the flybar tilt beta_max sin xi_max), Fig. 14 (pitch then yaw input: the
angle reversal) and Fig. 15's point (the linearised hover model shows almost none of that coupling).

Each function returns plain arrays so tests, the CLI and missions use the same runs.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .linear import linearize
from .model import SimOptions
from .params import HeliParams, load_params
from .sim import Trajectory, hover_trim, Simulator
from .state import O, S


@dataclasses.dataclass(frozen=True)
class Fig14Result:
    t: np.ndarray                 # (N+1,) s
    euler_nonlinear: np.ndarray   # (N+1, 3) rad
    euler_linear: np.ndarray      # (N+1, 3) rad, linear hover model driven by the same inputs
    delta: np.ndarray             # (N, 4)
    theta_at_1p5_deg: float
    final_phi_deg: float
    final_theta_deg: float
    final_psi_deg: float
    linear_final_phi_deg: float
    linear_final_theta_deg: float

    def table(self) -> str:
        return "\n".join([
            "Fig. 14 (nonlinear) / Fig. 15 point (linearised about hover), same inputs:",
            f"  theta at t = 1.5 s          : {self.theta_at_1p5_deg:7.2f} deg (from Table III: about 46)",
            f"  final phi, theta, psi       : {self.final_phi_deg:7.2f} {self.final_theta_deg:7.2f} "
            f"{self.final_psi_deg:7.2f} deg (paper: phi near 45, theta near 0, psi about 90)",
            f"  linear model final phi,theta: {self.linear_final_phi_deg:7.2f} {self.linear_final_theta_deg:7.2f} deg "
            f"(no angle reversal)",
        ])


def fig14(p: HeliParams | None = None, options: SimOptions | None = None, *, d_theta_m: float = 0.0045,
          yaw_deg: float = 90.0, duration_s: float = 4.0) -> Fig14Result:
    """From hover: delta_theta = 4.5 mm above trim for 1 s (t = 0..1 s), then a tail-pitch step for 1 s
    (t = 1.5..2.5 s) sized to yaw about `yaw_deg` (steady yaw rate M_delta_psi d_psi / K_g), all else at trim.
    Started high (z = -200 m) so the ground plays no part; lambda = 0 as the paper."""
    p = p or load_params()
    options = options or SimOptions(flybar="rotating")
    trim = hover_trim(p, options, z=-200.0)
    dt = options.step_s
    n = int(round(duration_s / dt))
    t = np.arange(n) * dt
    delta = np.tile(trim.delta, (n, 1))
    delta[(t >= 0.0) & (t < 1.0), 2] += d_theta_m
    rate = math.radians(yaw_deg) / 1.0
    d_psi = rate * p.k_g_n_m_s_per_rad / p.m_delta_psi_n_m_per_rad
    delta[(t >= 1.5) & (t < 2.5), 3] += d_psi
    sim = Simulator(p, options)
    sim.reset(trim.state)
    traj = sim.run(delta)
    # the linear hover model (averaged flybar, same trim), same inputs, sampled at the same dt
    lin_opts = options.replace(flybar="averaged" if options.flybar == "rotating" else options.flybar, ground=False)
    lin_trim = hover_trim(p, lin_opts, z=-200.0)
    lm = linearize(p, lin_opts, lin_trim.state, lin_trim.delta)
    xl = lm.simulate(dt, delta - trim.delta + lin_trim.delta)
    e = traj.x[:, [S["phi"], S["theta"], S["psi"]]]
    el = xl[:, [S["phi"], S["theta"], S["psi"]]]
    k15 = int(round(1.5 / dt))
    deg = np.degrees
    return Fig14Result(traj.t, e, el, delta, float(deg(e[k15, 1])), float(deg(e[-1, 0])), float(deg(e[-1, 1])),
                       float(deg(e[-1, 2])), float(deg(el[-1, 0])), float(deg(el[-1, 1])))


@dataclasses.dataclass(frozen=True)
class Fig6Result:
    t: np.ndarray
    p_with: np.ndarray      # roll rate with the flybar, rad/s
    p_without: np.ndarray   # flybar removed (beta = 0)
    phi_with: np.ndarray
    phi_without: np.ndarray


def fig6(p: HeliParams | None = None, *, moment_n_m: float = 0.5, pulse_s: float = 0.1, duration_s: float = 2.0,
         flybar: str = "rotating") -> Fig6Result:
    """Roll-moment pulse on the roll stand, with the flybar and without (beta = 0, the paper's Fig. 6)."""
    p = p or load_params()
    res = {}
    for key, fb in (("with", flybar), ("without", "none")):
        o = SimOptions(flybar=fb, stand="roll", dt=0.001)
        trim = hover_trim(p, o)
        n = int(round(duration_s / o.step_s))
        t = np.arange(n) * o.step_s
        m = np.zeros((n, 3))
        m[t < pulse_s, 0] = moment_n_m
        sim = Simulator(p, o)
        sim.reset(trim.state)
        traj = sim.run(np.tile(trim.delta, (n, 1)), moment_b=m)
        res[key] = traj
    return Fig6Result(res["with"].t, res["with"].x[:, S["p"]], res["without"].x[:, S["p"]],
                      res["with"].x[:, S["phi"]], res["without"].x[:, S["phi"]])


@dataclasses.dataclass(frozen=True)
class Fig9Result:
    t: np.ndarray
    d_theta: np.ndarray        # pilot input above trim, m
    tilt: np.ndarray           # beta_max sin xi_max (= C), rad
    theta: np.ndarray


def fig9(p: HeliParams | None = None, *, d_theta_m: float = 0.002, duration_s: float = 2.0,
         flybar: str = "rotating") -> Fig9Result:
    """A pitch doublet on the pitch stand: the flybar-disc tilt beta_max sin xi_max lags and opposes the input."""
    p = p or load_params()
    o = SimOptions(flybar=flybar, stand="pitch")
    trim = hover_trim(p, o)
    n = int(round(duration_s / o.step_s))
    t = np.arange(n) * o.step_s
    d = np.zeros(n)
    d[(t >= 0.2) & (t < 0.7)] = d_theta_m
    d[(t >= 0.7) & (t < 1.2)] = -d_theta_m
    delta = np.tile(trim.delta, (n, 1))
    delta[:, 2] += d
    sim = Simulator(p, o)
    sim.reset(trim.state)
    traj = sim.run(delta)
    return Fig9Result(traj.t[:-1], d, traj.y[:-1, O["fb_c_used"]], traj.x[:-1, S["theta"]])


def traj_named(traj: Trajectory):
    return traj.named_x, traj.named_y
