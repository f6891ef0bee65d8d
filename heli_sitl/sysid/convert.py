"""Discrete <-> continuous transfer functions with a zero-order hold (Kim & Tilbury 2004, section 4).

The paper identifies a discrete transfer function by least squares and converts it "into state space form,
where the matrix logarithm method with zero-order hold is used to directly convert into the corresponding
continuous-time transfer function". With a ZOH input, the continuous pair (A, B) and the discrete pair
(Ad, Bd) are linked by one matrix exponential of the augmented matrix:

    expm([[A, B], [0, 0]] Ts) = [[Ad, Bd], [0, I]]                                (ZOH c2d)

so d2c is the matrix logarithm of the augmented discrete matrix, divided by Ts; C and D are unchanged.

A real matrix logarithm exists iff every negative-real eigenvalue has an even number of Jordan blocks of each
size. A transfer function's minimal (companion) realisation has one Jordan block per eigenvalue, so a
negative-real discrete pole has no real logarithm there, and a pole at z = 0 has no logarithm at all.
``d2c(..., negative_real="pair")`` realises each simple negative-real pole z = -c as the 2-D block -c I
(rotation by pi), whose real logarithm is log(c) I + (pi/Ts) J: a continuous pole pair a +- j pi/Ts with
a = log(c)/Ts, whose ZOH discretisation collapses back to the one pole (c2d(d2c(H)) = H).

Transfer functions are (num, den) in descending powers of s or z, numpy-style.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.signal as ssig


class D2CError(ValueError):
    """A discrete model with no real continuous ZOH equivalent; the message names the pole and why."""


@dataclass(frozen=True)
class TF:
    """A SISO transfer function: num, den in descending powers; dt None for continuous, else the sample time s."""

    num: np.ndarray
    den: np.ndarray
    dt: float | None = None

    def __post_init__(self):
        num = np.atleast_1d(np.asarray(self.num, dtype=float)).ravel()
        den = np.atleast_1d(np.asarray(self.den, dtype=float)).ravel()
        den = np.trim_zeros(den, "f")
        if den.size == 0:
            raise ValueError("transfer function: denominator is zero")
        num = np.trim_zeros(num, "f") if np.any(num) else np.zeros(1)
        if num.size > den.size:
            raise ValueError(f"transfer function: improper (numerator degree {num.size - 1} > denominator "
                             f"degree {den.size - 1})")
        lead = den[0]
        object.__setattr__(self, "num", num / lead)
        object.__setattr__(self, "den", den / lead)

    @property
    def order(self) -> int:
        return self.den.size - 1

    @property
    def poles(self) -> np.ndarray:
        return np.roots(self.den)

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(self.num) if self.num.size > 1 else np.zeros(0)

    def num_padded(self) -> np.ndarray:
        """Numerator padded with leading zeros to the denominator's length."""
        return np.concatenate([np.zeros(self.den.size - self.num.size), self.num])

    def freqresp(self, w_rad_s: np.ndarray) -> np.ndarray:
        """Complex response at angular frequencies w (rad/s); z = exp(j w dt) when discrete."""
        w = np.asarray(w_rad_s, dtype=float)
        x = np.exp(1j * w * self.dt) if self.dt else 1j * w
        return np.polyval(self.num, x) / np.polyval(self.den, x)

    def __str__(self) -> str:
        v = "z" if self.dt else "s"
        return f"({_poly_str(self.num, v)}) / ({_poly_str(self.den, v)})" + (f"  [Ts={self.dt:g} s]" if self.dt else "")


def _poly_str(c: np.ndarray, v: str) -> str:
    n = c.size - 1
    terms = []
    for i, a in enumerate(c):
        k = n - i
        if a == 0 and c.size > 1:
            continue
        pw = "" if k == 0 else (f" {v}" if k == 1 else f" {v}^{k}")
        terms.append(f"{a:.6g}{pw}")
    return " + ".join(terms).replace("+ -", "- ") if terms else "0"


def _tf2ss(tf: TF):
    """Controllable canonical realisation (A, B, C, D) of a proper SISO TF (monic den)."""
    n = tf.order
    num, den = tf.num_padded(), tf.den
    d = num[0]
    a = np.zeros((n, n))
    a[0, :] = -den[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    c = (num[1:] - d * den[1:]).reshape(1, n)
    return a, b, c, np.array([[d]])


def _ss2tf(a, b, c, d, dt) -> TF:
    """SISO (A, B, C, D) -> TF: den = det(sI - A), num = det(sI - A + B C) - den + D den."""
    d = float(np.asarray(d).ravel()[0])
    den = np.poly(a).real
    num = np.poly(a - b @ c).real - den + d * den
    return TF(_chop(num, den), den, dt)


def _chop(num: np.ndarray, den: np.ndarray, rel: float = 1e-13) -> np.ndarray:
    """Zero numerator coefficients that are rounding noise (relative to the largest coefficient)."""
    num = num.copy()
    sc = max(np.abs(num).max(), np.abs(den).max())
    num[np.abs(num) < rel * sc] = 0.0
    return num


def minreal(tf: TF, tol: float = 1e-6) -> TF:
    """Cancel pole-zero pairs closer than tol (relative): the minimal transfer function."""
    z, p = list(tf.zeros), list(tf.poles)
    if not z:
        return tf
    gain = tf.num[0]
    keep_z = []
    for zi in z:
        j = next((j for j, pj in enumerate(p) if abs(pj - zi) <= tol * max(1.0, abs(zi))), None)
        if j is None:
            keep_z.append(zi)
        else:
            p.pop(j)
    return TF(gain * np.poly(keep_z).real if keep_z else [gain], np.poly(p).real if p else [1.0], tf.dt)


def expm_small(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring with a degree-18 Taylor series (relative
    error ~1e-14 here). Pure numpy: scipy's expm calls threaded LAPACK, which costs milliseconds per tiny
    matrix on a loaded machine, and the output-error fit calls c2d hundreds of times."""
    n1 = float(np.abs(a).sum(axis=0).max())
    s = max(0, int(np.ceil(np.log2(n1 / 0.25)))) if n1 > 0 else 0
    x = a / 2.0 ** s
    e = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 19):
        term = term @ x / k
        e = e + term
    for _ in range(s):
        e = e @ e
    return e


def c2d(tf: TF, ts: float) -> TF:
    """ZOH discretisation: expm of the augmented matrix (see the module docstring)."""
    if tf.dt is not None:
        raise ValueError("c2d: transfer function is already discrete")
    if not ts > 0:
        raise ValueError(f"c2d: sample time must be > 0, got {ts!r}")
    if tf.order == 0:
        return TF(tf.num, tf.den, ts)
    a, b, c, d = _tf2ss(tf)
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n], m[:n, n:] = a, b
    e = expm_small(m * ts)
    return _ss2tf(e[:n, :n], e[:n, n:], c, d, ts)


def logm_small(a: np.ndarray) -> np.ndarray:
    """Principal logarithm of a small real matrix with no eigenvalue on the closed negative real axis, by
    inverse scaling and squaring: Denman-Beavers square roots until A^(1/2^k) is near I, then
    log = 2^k * 2 artanh((A - I)(A + I)^-1) as a series. Real in, real out; pure numpy (see expm_small)."""
    n = a.shape[0]
    eye = np.eye(n)
    y = a.astype(float).copy()
    k = 0
    while np.abs(y - eye).sum(axis=0).max() > 0.2:
        if k > 60:
            raise D2CError("d2c: matrix logarithm did not converge (eigenvalue near the negative real axis?)")
        z = eye.copy()
        for _ in range(100):                      # Denman-Beavers: y -> sqrt(A), z -> A^-1/2
            y_next = 0.5 * (y + np.linalg.inv(z))
            z = 0.5 * (z + np.linalg.inv(y))
            done = np.abs(y_next - y).max() <= 1e-15 * max(1.0, np.abs(y_next).max())
            y = y_next
            if done:
                break
        k += 1
    zz = (y - eye) @ np.linalg.inv(y + eye)
    z2 = zz @ zz
    term = zz.copy()
    acc = zz.copy()
    for j in range(1, 40):
        term = term @ z2
        acc = acc + term / (2 * j + 1)
        if np.abs(term).max() < 1e-18:
            break
    return 2.0 ** (k + 1) * acc


def _real_log_block(m: np.ndarray, ts: float, what: str) -> np.ndarray:
    """Real principal logarithm of the augmented matrix m, divided by ts; error if it is not real."""
    try:
        lg = logm_small(m)
    except (np.linalg.LinAlgError, D2CError):
        lg = np.asarray(sla.logm(m))
    scale = max(1.0, float(np.abs(lg).max()))
    if np.iscomplexobj(lg):
        if np.abs(lg.imag).max() > 1e-9 * scale:
            raise D2CError(f"d2c: {what}: the matrix logarithm is not real (imaginary part "
                           f"{np.abs(lg.imag).max():.3g})")
        lg = lg.real
    return lg / ts


def d2c(tf: TF, negative_real: str = "error", tol: float = 1e-9) -> TF:
    """Continuous equivalent of a discrete TF under zero-order hold, by the matrix logarithm (section 4).

    negative_real: "error" (default) raises D2CError for a negative-real pole (no real logarithm of the
    minimal realisation); "pair" maps each simple negative-real pole z = -c to a continuous pair
    log(c)/Ts +- j pi/Ts (the continuous model is then of higher order; c2d of it gives back the input).
    Unstable poles are allowed (|z| > 1 maps to Re s > 0); only z = 0 (no logarithm) and negative-real poles
    (no real one) are refused.
    """
    if tf.dt is None:
        raise ValueError("d2c: transfer function is continuous (dt is None)")
    ts = tf.dt
    if tf.order == 0:
        return TF(tf.num, tf.den, None)
    poles = tf.poles
    scale = max(1.0, float(np.abs(poles).max()))
    at_zero = poles[np.abs(poles) <= tol * scale]
    if at_zero.size:
        raise D2CError(f"d2c: discrete pole at z = {at_zero[0].real:.3g}: the logarithm of 0 does not exist "
                       "(a pure sample delay has no continuous ZOH equivalent; model the delay separately)")
    neg = poles[(np.abs(poles.imag) <= 1e-7 * np.abs(poles)) & (poles.real < 0)]
    if neg.size and negative_real == "error":
        raise D2CError(f"d2c: discrete pole at z = {neg[0].real:.6g} is negative real: no real matrix logarithm "
                       f"exists for it (it would be a continuous pole pair at +-j pi/Ts = +-j{np.pi / ts:.4g} rad/s); "
                       "pass negative_real='pair' to accept that pair, or resample")
    if negative_real not in ("error", "pair"):
        raise ValueError(f"d2c: negative_real must be 'error' or 'pair', got {negative_real!r}")
    if not neg.size:
        a, b, c, d = _tf2ss(tf)
        n = a.shape[0]
        m = np.zeros((n + 1, n + 1))
        m[:n, :n], m[:n, n:], m[n, n] = a, b, 1.0
        lg = _real_log_block(m, ts, str(tf))
        return _ss2tf(lg[:n, :n], lg[:n, n:], c, d, None)
    return _d2c_modal(tf, ts)


def _d2c_modal(tf: TF, ts: float) -> TF:
    """d2c through a real modal (partial-fraction) realisation; simple poles only; negative-real -> pairs."""
    r, p, k = ssig.residue(tf.num_padded(), tf.den)
    # residue() returns the direct term k for a proper TF with equal degrees
    d = float(k[0].real) if len(k) else 0.0
    order = np.argsort(p.real + 1e-3 * p.imag)
    r, p = r[order], p[order]
    if np.min(np.abs(p[:, None] - p[None, :]) + np.eye(p.size) * 1e9) < 1e-6 * max(1.0, np.abs(p).max()):
        raise D2CError("d2c: repeated poles together with a negative-real pole: not supported")
    blocks_a, blocks_b, blocks_c = [], [], []
    used = np.zeros(p.size, bool)
    for i in range(p.size):
        if used[i]:
            continue
        used[i] = True
        pi_, ri = p[i], r[i]
        if abs(pi_.imag) <= 1e-7 * abs(pi_):
            x = pi_.real
            if x < 0:   # z = -c: 2-D block -c I, B = [r, 0], C = [1, 0]; real log: log c I + (pi/Ts) J
                c = -x
                lam = np.log(c) / ts
                a_c = np.array([[lam, np.pi / ts], [-np.pi / ts, lam]])
                ad = -c * np.eye(2)
                bd = np.array([[ri.real], [0.0]])
                b_c = a_c @ np.linalg.solve(ad - np.eye(2), bd)   # Bd = (expm(A Ts) - I) A^-1 B
                blocks_a.append(a_c), blocks_b.append(b_c), blocks_c.append(np.array([[1.0, 0.0]]))
            else:
                m = np.array([[x, ri.real], [0.0, 1.0]])
                lg = _real_log_block(m, ts, f"pole z={x:.6g}")
                blocks_a.append(lg[:1, :1]), blocks_b.append(lg[:1, 1:]), blocks_c.append(np.array([[1.0]]))
        else:
            j = next(jj for jj in range(p.size) if not used[jj] and abs(p[jj] - np.conj(pi_)) < 1e-6 * abs(pi_))
            used[j] = True
            # real 2-D block of the pair: state [Re x, Im x] of the mode x' = p x + u, y = 2 Re(r x)
            ad = np.array([[pi_.real, -pi_.imag], [pi_.imag, pi_.real]])
            m = np.zeros((3, 3))
            m[:2, :2], m[0, 2], m[2, 2] = ad, 1.0, 1.0
            lg = _real_log_block(m, ts, f"pole pair z={pi_:.6g}")
            blocks_a.append(lg[:2, :2]), blocks_b.append(lg[:2, 2:])
            blocks_c.append(np.array([[2.0 * ri.real, -2.0 * ri.imag]]))
    a = sla.block_diag(*blocks_a)
    b = np.vstack(blocks_b)
    c = np.hstack(blocks_c)
    return _ss2tf(a, b, c, np.array([[d]]), None)


def tf_close(a: TF, b: TF, rtol: float = 1e-9) -> float:
    """Largest coefficient difference between two TFs (monic den), relative to their largest coefficient."""
    if a.order != b.order:
        return np.inf
    na, nb = a.num_padded(), b.num_padded()
    sc = max(np.abs(np.concatenate([na, nb, a.den, b.den])).max(), 1e-300)
    return float(max(np.abs(na - nb).max(), np.abs(a.den - b.den).max()) / sc)
