"""Bounded nonlinear least squares for the candidates, with every model evaluation batched.

`fit(resid_batch, lo, hi, starts)`: resid_batch maps (P, k) parameter sets to (P, R) weighted residuals (one
compiled simulate_batch call for all P sets and all segments). Levenberg-Marquardt on the parameters scaled to
[0, 1] by their bounds; per iteration one batched call gives the forward-difference Jacobian and another the
trial steps for several damping values. Confidence intervals from the Gauss-Newton covariance, inflated by the
residuals' integrated autocorrelation (segment residuals are not white).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FitResult:
    theta: np.ndarray           # (k,) fitted parameters
    cost: float                 # sum of squared weighted residuals on the training segments
    cost0: float                # the same at the first start (before fitting)
    ci95: np.ndarray            # (k,) half-widths of the 95 % confidence intervals (inf where unidentified)
    identified: np.ndarray      # (k,) bool: the data constrain this parameter
    n_eval: int                 # number of model evaluations (parameter sets)
    n_iter: int


def _autocorr_factor(r: np.ndarray, nch: int = 1, max_lag: int = 50) -> float:
    """1 + 2 sum of the residual autocorrelation over rows (mean over channels): a variance inflation for
    correlated residuals. r is flattened (rows, nch)."""
    rr = r.reshape(-1, nch)
    facs = []
    for c in range(nch):
        x = rr[:, c] - rr[:, c].mean()
        v = float(x @ x)
        if v <= 0 or x.size < 4 * max_lag:
            continue
        s = 0.0
        for lag in range(1, max_lag):
            rho = float(x[:-lag] @ x[lag:]) / v
            if rho < 0.05:
                break
            s += rho
        facs.append(1.0 + 2.0 * s)
    return float(np.mean(facs)) if facs else 1.0


def fit(resid_batch, lo, hi, starts, max_iter: int = 12, fd: float = 2e-3, tol: float = 1e-4,
        nch: int = 1) -> FitResult:
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    span = hi - lo
    k = lo.size
    to_theta = lambda z: lo + span * np.clip(z, 0.0, 1.0)       # noqa: E731
    S0 = np.clip((np.atleast_2d(starts) - lo) / span, 0.0, 1.0)
    n_eval = 0
    R = resid_batch(to_theta(S0))
    n_eval += len(S0)
    costs = np.einsum("ij,ij->i", R, R)
    best = int(np.argmin(costs))
    z, r, cost = S0[best].copy(), R[best], float(costs[best])
    cost_first = float(costs[0])
    mu = 1e-2
    it = 0
    J = None
    for it in range(1, max_iter + 1):
        # forward differences (backward at the upper bound), all columns in one batch
        steps = np.where(z + fd <= 1.0, fd, -fd)
        Z = np.repeat(z[None], k, axis=0) + np.diag(steps)
        RJ = resid_batch(to_theta(Z))
        n_eval += k
        J = ((RJ - r[None]) / steps[:, None]).T                  # (R, k) in scaled units
        g = J.T @ r
        H = J.T @ J
        dH = np.diag(H).copy()
        dH[dH <= 0] = 1.0
        trials = []
        for m in (mu * 0.1, mu, mu * 10.0, mu * 100.0):
            try:
                dz = -np.linalg.solve(H + m * np.diag(dH) + 1e-12 * np.eye(k), g)
            except np.linalg.LinAlgError:
                continue
            trials.append((m, np.clip(z + dz, 0.0, 1.0)))
        if not trials:
            break
        RT = resid_batch(to_theta(np.array([t for _, t in trials])))
        n_eval += len(trials)
        ct = np.einsum("ij,ij->i", RT, RT)
        j = int(np.argmin(ct))
        if ct[j] < cost:
            rel = (cost - ct[j]) / max(cost, 1e-300)
            z, r, cost = trials[j][1], RT[j], float(ct[j])
            mu = max(trials[j][0] * 0.3, 1e-6)
            if rel < tol:
                break
        else:
            mu *= 100.0
            if mu > 1e6:
                break
    theta = to_theta(z)
    ci = np.full(k, np.inf)
    ident = np.zeros(k, dtype=bool)
    if J is not None:
        H = J.T @ J
        dof = max(r.size - k, 1)
        s2 = cost / dof * _autocorr_factor(r, nch)
        ident = np.diag(H) > 1e-9 * max(np.max(np.diag(H)), 1e-300)
        if np.any(ident):
            sub = np.ix_(ident, ident)
            try:
                cov = np.linalg.pinv(H[sub]) * s2
                ci[ident] = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0)) * span[ident]
            except np.linalg.LinAlgError:
                pass
    return FitResult(theta=theta, cost=cost, cost0=cost_first, ci95=ci, identified=ident, n_eval=n_eval,
                     n_iter=it)
