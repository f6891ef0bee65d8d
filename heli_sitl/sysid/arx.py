"""Section 4 of Kim & Tilbury (2004): trim removal (eq. 29), ARX by direct least squares, the initial state by
least squares on the first 50 points, and the simulated-versus-measured rms error of Table I.

ARX model (discrete, sample time Ts):

    y(k) + a1 y(k-1) + ... + an y(k-n) = b0 u(k-nk) + b1 u(k-nk-1) + ... + b_{nb-1} u(k-nk-nb+1)

The paper's "two poles and two zeros" is n = 2, nb = 3, nk = 0 (H(z) = (b0 z^2 + b1 z + b2)/(z^2 + a1 z + a2)).
With the flight-log timing (a row's input holds from t_k to t_k+1) the physical delay is nk = 1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .convert import TF


class SysidDataError(ValueError):
    """Data that cannot be identified from: too short, NaN, no excitation, missing channel."""


def check_signal(name: str, x: np.ndarray, min_len: int) -> np.ndarray:
    """A finite 1-D float array of at least min_len samples, or a SysidDataError naming the signal."""
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise SysidDataError(f"{name}: expected a 1-D signal, got shape {x.shape}")
    if x.size < min_len:
        raise SysidDataError(f"{name}: too little data: {x.size} samples, need at least {min_len}")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise SysidDataError(f"{name}: {bad.size} non-finite value(s) (NaN/inf), first at sample {bad[0]}")
    return x


def remove_trim(x: np.ndarray) -> tuple[np.ndarray, float]:
    """Eq. 29: X_hat = X_c - mean(X_c); returns (X_hat, trim)."""
    trim = float(np.mean(x))
    return x - trim, trim


@dataclass(frozen=True)
class ArxFit:
    tf: TF                 # discrete TF (dt = Ts)
    theta: np.ndarray      # [a1..an, b0..b_{nb-1}]
    residual_rms: float    # one-step (equation-error) residual rms
    cond: float            # condition number of the regressor matrix
    n: int
    nb: int
    nk: int


def arx_regressors(u: np.ndarray, y: np.ndarray, n: int, nb: int, nk: int):
    """Regressor matrix Phi and target Y of the ARX equation, rows k = k0..N-1."""
    k0 = max(n, nk + nb - 1)
    N = y.size
    rows = np.arange(k0, N)
    cols = [-y[rows - i] for i in range(1, n + 1)] + [u[rows - nk - j] for j in range(nb)]
    return np.column_stack(cols), y[rows]


def arx_fit(u: np.ndarray, y: np.ndarray, n: int, nb: int, nk: int, ts: float) -> ArxFit:
    """Direct least squares for the ARX coefficients; SysidDataError if the data cannot determine them."""
    min_len = 10 * (n + nb) + max(n, nk + nb)
    u = check_signal("input", u, min_len)
    y = check_signal("output", y, min_len)
    if u.size != y.size:
        raise SysidDataError(f"input and output lengths differ ({u.size} vs {y.size})")
    if np.std(u) <= 1e-12 * max(1.0, np.abs(u).max()):
        raise SysidDataError("input has no excitation (constant after trim removal): nothing to identify")
    if np.std(y) <= 1e-12 * max(1.0, np.abs(y).max()):
        raise SysidDataError("output does not move (constant): nothing to identify")
    phi, target = arx_regressors(u, y, n, nb, nk)
    scale = np.abs(phi).max(axis=0)
    scale[scale == 0] = 1.0
    phin = phi / scale
    ev = np.linalg.eigvalsh(phin.T @ phin)          # squared singular values (a small matrix: cheap)
    cond = float(np.sqrt(ev[-1] / ev[0])) if ev[0] > 0 else np.inf
    if not np.isfinite(cond) or cond > 1e10:
        raise SysidDataError(f"regressors are (nearly) rank deficient (condition {cond:.3g}): the input does not "
                             "excite the model's order; use a richer input or a lower order")
    theta = np.linalg.lstsq(phin, target, rcond=None)[0] / scale
    res = target - phi @ theta
    a = np.concatenate([[1.0], theta[:n]])
    b = np.concatenate([np.zeros(nk), theta[n:]])           # b(z) in powers of z^-1 starting at z^0
    # H(z) = (b0 z^-nk + ...)/(1 + a1 z^-1 + ...): multiply by z^m, m = max degree
    m = max(n, nk + nb - 1)
    num = np.concatenate([b, np.zeros(m + 1 - b.size)])
    den = np.concatenate([a, np.zeros(m + 1 - a.size)])
    return ArxFit(TF(num, den, ts), theta, float(np.sqrt(np.mean(res ** 2))), cond, n, nb, nk)


def forced_response(tf: TF, u: np.ndarray) -> np.ndarray:
    """Zero-initial-state response of a discrete TF to u."""
    from scipy.signal import lfilter
    return lfilter(tf.num_padded(), tf.den, u)


def free_response_basis(tf: TF, n_samples: int) -> np.ndarray:
    """(n_samples, order) free responses of the filter state (lfilter's transposed direct form II), one per
    unit initial state: y_free = basis @ x0 spans every initial condition of the (minimal) model."""
    from scipy.signal import lfilter
    b, a = tf.num_padded(), tf.den
    zeros = np.zeros(n_samples)
    eye = np.eye(tf.order)
    return np.column_stack([lfilter(b, a, zeros, zi=eye[i])[0] for i in range(tf.order)])


def simulate_with_initial_state(tf: TF, u: np.ndarray, y: np.ndarray, n_init: int = 50):
    """Paper, Fig. 12: simulate the model from the input, with the initial state by least squares on the
    first n_init points of the measured output. Returns (y_sim, x0)."""
    forced = forced_response(tf, u)
    if tf.order == 0:
        return forced, np.zeros(0)
    basis = free_response_basis(tf, y.size)
    k = min(n_init, y.size)
    x0 = np.linalg.lstsq(basis[:k], y[:k] - forced[:k], rcond=None)[0]
    return forced + basis @ x0, x0


def rms(a: np.ndarray, b: np.ndarray) -> float:
    """Root mean square of a - b (Table I)."""
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))
