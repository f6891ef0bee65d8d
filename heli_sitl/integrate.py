"""Fixed-step RK4 of the complete model, compiled (numba, cached on disk), single vehicle and batches.

Inputs are held over each step (zero-order hold). After each step the rotor azimuth is wrapped to [0, 2 pi) and
the per-revolution flybar tracker (the paper's Simulink method, section 3.6) is updated: the peak of beta within a
revolution is found where beta_dot changes sign from + to - (azimuth interpolated linearly), and at the end of
the revolution the largest peak becomes the held (beta_max, xi_max) for the next revolution.
"""
from __future__ import annotations

import math

import numpy as np
from heli_sitl.jit import njit
from numba import prange

from .model import N_AUX, derivative_core
from .state import N_OUT, N_STATE, S

_BETA, _BETAD, _XI = S["beta"], S["beta_dot"], S["xi"]
TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _post_step(x, beta_prev, betad_prev, xi_prev, aux, rotating, dt):
    """Wrap xi; per-revolution tracker: aux = (held beta_max, held xi_max, peak max, its xi, sample max, its xi).
    A peak belongs to the revolution that holds its interpolated azimuth, so a peak near xi = 0 is never
    counted twice or lost at the wrap."""
    xi = x[_XI]
    wrapped = xi >= TWO_PI
    if rotating:
        peak = -1e301
        xi_peak = 0.0
        bd = x[_BETAD]
        if betad_prev > 0.0 and bd <= 0.0:
            f = betad_prev / (betad_prev - bd)              # fraction of the step where beta_dot = 0
            peak = beta_prev + 0.5 * betad_prev * f * dt    # beta_dot linear over the step
            xi_peak = xi_prev + f * (xi - xi_prev)
        if peak > -1e300 and xi_peak < TWO_PI and peak > aux[2]:
            aux[2] = peak
            aux[3] = xi_peak
        b = x[_BETA]
        if not wrapped and b > aux[4]:
            aux[4] = b
            aux[5] = xi
        if wrapped:
            # beta_max = max over the revolution (section 3.6): the larger of the interior peaks and the samples
            # (the samples matter when beta is still falling from a peak of the previous revolution)
            if aux[2] >= aux[4] and aux[2] > -1e300:
                aux[0] = aux[2]
                aux[1] = aux[3]
            elif aux[4] > -1e300:
                aux[0] = aux[4]
                aux[1] = aux[5]
            aux[2] = -1e301
            aux[4] = b
            aux[5] = xi - TWO_PI
            if peak > -1e300 and xi_peak >= TWO_PI:
                aux[2] = peak
                aux[3] = xi_peak - TWO_PI
    if wrapped or xi < 0.0:
        x[_XI] = xi - TWO_PI * math.floor(xi / TWO_PI)


@njit(cache=True, inline="always")
def _rk4_step(x, u, d, w, pv, opt, aux, dt, k1, k2, k3, k4, xt, scratch, y_row, store, rotating):
    """One RK4 step in place; when store, y_row gets the outputs at the step's start state."""
    nx = x.shape[0]
    if store:
        derivative_core(x, u, d, w, pv, opt, aux, k1, y_row, True)
    else:
        derivative_core(x, u, d, w, pv, opt, aux, k1, scratch, False)
    for j in range(nx):
        xt[j] = x[j] + 0.5 * dt * k1[j]
    derivative_core(xt, u, d, w, pv, opt, aux, k2, scratch, False)
    for j in range(nx):
        xt[j] = x[j] + 0.5 * dt * k2[j]
    derivative_core(xt, u, d, w, pv, opt, aux, k3, scratch, False)
    for j in range(nx):
        xt[j] = x[j] + dt * k3[j]
    derivative_core(xt, u, d, w, pv, opt, aux, k4, scratch, False)
    beta_prev, betad_prev, xi_prev = x[_BETA], x[_BETAD], x[_XI]
    h6 = dt / 6.0
    for j in range(nx):
        x[j] = x[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    _post_step(x, beta_prev, betad_prev, xi_prev, aux, rotating, dt)


@njit(cache=True)
def rk4_run(x0, U, D, W, pv, opt, aux, dt, X, Y, every):
    """Advance len(U) RK4 steps from x0. Row k of X/Y holds step k*every (and the last row the end state).
    aux (N_AUX,) is the per-revolution tracker, updated in place. Returns the end state."""
    n = U.shape[0]
    nx = x0.shape[0]
    x = x0.copy()
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xt = np.empty(nx)
    scratch = np.empty(Y.shape[1])
    rotating = opt[0] == 0
    row = 0
    for i in range(n):
        store = (i % every) == 0
        if store:
            for j in range(nx):
                X[row, j] = x[j]
        _rk4_step(x, U[i], D[i], W[i], pv, opt, aux, dt, k1, k2, k3, k4, xt, scratch, Y[row], store, rotating)
        if store:
            row += 1
    # end state and its outputs (inputs of the last step still in force)
    last = n - 1 if n > 0 else 0
    for j in range(nx):
        X[row, j] = x[j]
    if n > 0:
        derivative_core(x, U[last], D[last], W[last], pv, opt, aux, k1, Y[row], True)
    return x


@njit(cache=True)
def rk4_hold(x, u, d, w, pv, opt, aux, dt, n, y_end):
    """The live loop's step: n RK4 steps with the inputs held, x updated in place, y_end = outputs at the end.
    Returns False (and leaves x untouched) when an input is not finite."""
    for j in range(u.shape[0]):
        if not math.isfinite(u[j]):
            return False
    for j in range(d.shape[0]):
        if not math.isfinite(d[j]):
            return False
    for j in range(3):
        if not math.isfinite(w[j]):
            return False
    nx = x.shape[0]
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xt = np.empty(nx)
    scratch = np.empty(y_end.shape[0])
    rotating = opt[0] == 0
    for _ in range(n):
        _rk4_step(x, u, d, w, pv, opt, aux, dt, k1, k2, k3, k4, xt, scratch, scratch, False, rotating)
    derivative_core(x, u, d, w, pv, opt, aux, k1, y_end, True)
    return True


@njit(cache=True)
def rk4_batch(X0, U, D, W, PV, opt, AUX, dt, X, Y, every):
    """M vehicles: vehicle m runs exactly rk4_run(X0[m], U[m], D[m], W[m], PV[m], ...)."""
    for m in range(X0.shape[0]):
        rk4_run(X0[m], U[m], D[m], W[m], PV[m], opt, AUX[m], dt, X[m], Y[m], every)


@njit(cache=True, parallel=True)
def rk4_batch_parallel(X0, U, D, W, PV, opt, AUX, dt, X, Y, every):
    """rk4_batch with the vehicles spread over numba's threads. Each vehicle is one call of the same compiled
    rk4_run on its own rows (no shared state, no reduction), so every vehicle is bit for bit the serial one."""
    for m in prange(X0.shape[0]):
        rk4_run(X0[m], U[m], D[m], W[m], PV[m], opt, AUX[m], dt, X[m], Y[m], every)


def n_rows(n_steps: int, every: int) -> int:
    """Rows stored by rk4_run for n_steps at stride `every` (the start of each stored step plus the end)."""
    return (n_steps + every - 1) // every + 1 if n_steps > 0 else 1


def new_aux() -> np.ndarray:
    aux = np.zeros(N_AUX)
    aux[2] = -1e301
    aux[4] = -1e301
    return aux


__all__ = ["rk4_run", "rk4_hold", "rk4_batch", "rk4_batch_parallel", "n_rows", "new_aux", "N_STATE", "N_OUT"]
