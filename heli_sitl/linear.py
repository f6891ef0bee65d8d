"""The model linearised about an operating point (section 4's "linearized around the hover condition" and
section 5's linear hover model, Fig. 15): central-difference Jacobians of the compiled derivative."""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg

from .model import SimOptions, derivative
from .params import HeliParams, to_vector
from .state import COMMANDS, N_STATE, S, STATE_FIELDS

INPUTS = COMMANDS


def active_states(options: SimOptions) -> list[str]:
    """States that move under these options (the others have identically zero derivative)."""
    names = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r"]
    if options.flybar == "rotating":
        names += ["beta", "beta_dot"]
    elif options.flybar == "averaged":
        names += ["fb_a", "fb_c"]
    names += ["theta_o", "theta_o_dot"]
    if options.rotor == "governor":
        names.append("omega_rotor")
    if options.inflow == "dynamic":
        names.append("lambda_i")
    stand_free = {"roll": ("phi", "p"), "pitch": ("theta", "q"), "yaw": ("psi", "r"), "heave": ("z", "vz")}
    if options.stand in stand_free:
        rigid = set(names[:12])
        names = [n for n in names if n not in rigid or n in stand_free[options.stand]]
    return names


@dataclasses.dataclass(frozen=True)
class LinearModel:
    """xdot = A (x - x0) + B (u - u0) over the named states (A: (n, n), B: (n, 4))."""
    A: np.ndarray
    B: np.ndarray
    x0: np.ndarray          # full state (N_STATE,) of the operating point
    u0: np.ndarray          # (4,)
    states: tuple[str, ...]

    def index(self, name: str) -> int:
        return self.states.index(name)

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def discretize(self, dt: float):
        """Zero-order-hold (Ad, Bd) via the matrix exponential of [[A, B], [0, 0]] dt."""
        n, m = self.B.shape
        M = np.zeros((n + m, n + m))
        M[:n, :n] = self.A
        M[:n, n:] = self.B
        E = scipy.linalg.expm(M * dt)
        return E[:n, :n], E[:n, n:]

    def simulate(self, dt: float, delta_seq) -> np.ndarray:
        """States (N+1, N_STATE) for inputs held dt each; states outside the model stay at x0."""
        delta_seq = np.asarray(delta_seq, dtype=float)
        Ad, Bd = self.discretize(dt)
        idx = [S[n] for n in self.states]
        out = np.tile(self.x0, (len(delta_seq) + 1, 1))
        z = np.zeros(len(idx))
        for k, u in enumerate(delta_seq):
            z = Ad @ z + Bd @ (u - self.u0)
            out[k + 1, idx] += z
        return out


def linearize(p: HeliParams, options: SimOptions, x0, delta0, states: list[str] | None = None,
              rel_step: float = 1e-6) -> LinearModel:
    """Jacobians of the full nonlinear derivative at (x0, delta0) by central differences."""
    pv = to_vector(p)
    x0 = np.asarray(x0, dtype=float)
    u0 = np.asarray(delta0, dtype=float)
    names = states or active_states(options)
    idx = [S[n] for n in names]
    if options.flybar == "rotating":
        raise ValueError("linearize the averaged flybar (the rotating one is periodic in xi)")
    A = np.empty((len(idx), len(idx)))
    B = np.empty((len(idx), 4))
    for j, k in enumerate(idx):
        h = rel_step * max(1.0, abs(x0[k]))
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        A[:, j] = (derivative(pv, options, xp, u0)[0][idx] - derivative(pv, options, xm, u0)[0][idx]) / (2 * h)
    for j in range(4):
        h = rel_step * max(1e-3, abs(u0[j]))
        up, um = u0.copy(), u0.copy()
        up[j] += h
        um[j] -= h
        B[:, j] = (derivative(pv, options, x0, up)[0][idx] - derivative(pv, options, x0, um)[0][idx]) / (2 * h)
    return LinearModel(A, B, x0.copy(), u0.copy(), tuple(names))


def quasi_steady(lm: LinearModel, fast: list[str]) -> LinearModel:
    """Eliminate fast states (set their derivative to zero: singular perturbation), e.g. the flybar tilt, which
    gives the quasi-steady flybar of eq. 32."""
    slow = [n for n in lm.states if n not in fast]
    s = [lm.index(n) for n in slow]
    f = [lm.index(n) for n in fast]
    A11, A12, A21, A22 = lm.A[np.ix_(s, s)], lm.A[np.ix_(s, f)], lm.A[np.ix_(f, s)], lm.A[np.ix_(f, f)]
    B1, B2 = lm.B[s], lm.B[f]
    K = np.linalg.solve(A22, np.hstack([A21, B2]))
    return LinearModel(A11 - A12 @ K[:, :len(s)], B1 - A12 @ K[:, len(s):], lm.x0, lm.u0, tuple(slow))


__all__ = ["LinearModel", "linearize", "quasi_steady", "active_states", "INPUTS", "STATE_FIELDS", "N_STATE"]
