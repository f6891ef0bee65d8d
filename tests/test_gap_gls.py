"""The initial states' noise in the held-out cost: generalised least squares (Engine.build_state_whitening).

Each segment starts from a local fit of noisy measurements, so a perfect model's weighted residual is n - Q e
(n the scored rows' noise, e the fit's noise in its own standard deviations, Q the prediction's sensitivity to
it) with covariance C = I + Q Q'. The engine scores C^-1/2 r. Three checks with known answers:
* Q Q' against the covariance of the prediction under re-drawn noise through the engine's own initial-state
  refit (`Engine._redraw`: it never uses the perturbation directions, so it is a second route to the same
  matrix);
* the SVD whitening against a dense Cholesky solve of r' C^-1 r;
* a perfect model's whitened mean square, over independent noise draws on a noise-free flight, is one noise
  variance a cell, and the engine's floor estimate agrees with it.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from heli_sitl.gap.candidates import Case
from heli_sitl.gap.data import GapData
from heli_sitl.gap.engine import INIT_WINDOWS_S, Engine
from heli_sitl.params import load_params
from heli_sitl.testing.generator import generate
from heli_sitl.testing.generator.fly import NOISE

P = load_params()
HI = 2.0 / 0.3      # the generator's NOISE is the 0.3 deg level: this is the paper's 2 deg


def _engine(g, meas, scale: float, seg_len_s: float = 2.0) -> Engine:
    data = GapData.from_arrays(g.t_s, g.delta, meas, stand="free")
    data = dataclasses.replace(data, noise={c: scale * NOISE[c] for c in g.meas})   # the sigmas drawn with
    eng = Engine(data, P, dt=0.01)
    eng.init_window = INIT_WINDOWS_S[0]
    eng.set_segments(seg_len_s)
    return eng


def _blocks(eng: Engine, seg) -> list:
    off, out = 0, []
    for i in seg:
        n = len(eng.seg_rows[i])
        out.append((int(i), slice(off * len(eng.channels), (off + n) * len(eng.channels))))
        off += n
    return out


def test_the_sensitivity_matches_the_predictions_spread_under_redrawn_noise():
    """d, the change of the nominal prediction (in sigmas) when the noise is re-drawn and the initial states
    refitted, has covariance Q Q' (Q = U S V'), but for what Q leaves out: the flybar history, which the measured
    rates drive (its noise is in the floor's Monte Carlo, not whitened), and the model's small nonlinearity. So
    per segment (a) d lies in the span of U but for a few per cent, (b) z = S^-1 U' d has unit variance in every
    direction the whitening acts on (s >= 1; below, 1/s magnifies what Q leaves out): E|z|^2 = the number of
    such directions, whatever their sizes, and (c) E|d|^2 = trace(Q Q'). 48 draws. Measured: 2.4 % of |d|^2
    outside the span, E|z|^2 1.15 x the 100 directions (+- 0.05: what Q leaves out, magnified by 1/s^2 where
    s is near 1), E|d|^2 within 0.4 % of the trace. A direction left out fails (a); scales off by a quarter
    fail (b)."""
    g = generate([], stand="free", seed=400, duration_s=24.0, noise_scale=0.0)
    rng = np.random.default_rng(11)
    meas = {c: v + HI * NOISE[c] * rng.standard_normal(len(v)) for c, v in g.meas.items()}
    eng = _engine(g, meas, HI)
    eng.build_state_whitening()
    seg = np.arange(len(eng.starts))
    blocks = _blocks(eng, seg)
    sv = {i: np.sqrt(1.0 / (1.0 - eng._white[i][1]) ** 2 - 1.0) for i, _ in blocks}
    big = {i: v >= 1.0 for i, v in sv.items()}
    dof = sum(int(b.sum()) for b in big.values())
    tr = sum(float(np.sum(v ** 2)) for v in sv.values())
    zz, dd, out = [], [], []
    for _ in range(48):
        _, d, ok = eng._redraw(rng)
        d = np.where(ok, d, 0.0).ravel()
        z2 = o2 = 0.0
        for i, sl in blocks:
            U = eng._white[i][0]
            c = U.T @ d[sl]
            z2 += float(np.sum((c / sv[i])[big[i]] ** 2))
            o2 += float(np.sum((d[sl] - U @ c) ** 2))
        zz.append(z2)
        dd.append(float(d @ d))
        out.append(o2)
    zz, dd, out = np.array(zz), np.array(dd), np.array(out)
    se_z = float(np.std(zz, ddof=1)) / math.sqrt(len(zz))
    se_d = float(np.std(dd, ddof=1)) / math.sqrt(len(dd))
    print(f"{dof} directions: E|z|^2 {zz.mean():.1f} +- {se_z:.1f}; E|d|^2 {dd.mean():.1f} +- {se_d:.1f} against "
          f"trace {tr:.1f}; outside the span {out.mean() / dd.mean():.4f} of |d|^2")
    assert dof >= 50 and tr > 100.0            # a large part of the cost here
    assert out.mean() < 0.05 * dd.mean()       # (a)
    assert 0.9 * dof < zz.mean() < 1.25 * dof and 3.0 * se_z < 0.2 * dof     # (b), able to see 20 %
    assert abs(dd.mean() - tr) < 3.0 * se_d    # (c)


def test_the_svd_whitening_equals_a_dense_solve():
    """|C^-1/2 r|^2 from the thin SVD equals r' (I + Q Q')^-1 r from a Cholesky factor of the dense C, per
    segment, for residuals of a few hypotheses."""
    g = generate([], stand="free", seed=401, duration_s=16.0, noise_scale=0.0)
    rng = np.random.default_rng(5)
    meas = {c: v + HI * NOISE[c] * rng.standard_normal(len(v)) for c, v in g.meas.items()}
    eng = _engine(g, meas, HI)
    seg = np.arange(len(eng.starts))
    cases = [Case(), Case(delay_s=0.03), Case(input_offset=(0.0, 0.01, 0.0, 0.0))]
    raw = eng.residuals(cases, seg)
    eng.build_state_whitening()
    white = eng.residuals(cases, seg)
    checked = 0
    for i, sl in _blocks(eng, seg):
        U, a = eng._white[i]
        s2 = 1.0 / (1.0 - a) ** 2 - 1.0
        C = np.eye(U.shape[0]) + (U * s2) @ U.T
        Lc = np.linalg.cholesky(C)
        for k in range(len(cases)):
            z = np.linalg.solve(Lc, raw[k, sl])
            assert np.isclose(white[k, sl] @ white[k, sl], z @ z, rtol=1e-9, atol=1e-9)
            checked += 1
    assert checked == 3 * len(seg) and len(seg) >= 6


def test_a_perfect_models_whitened_cost_is_one_noise_variance_a_cell():
    """Known answer: 8 independent 2 deg noise draws on one noise-free, effect-free free flight of the replay's
    own model. Unwhitened, a perfect model leaves well over 1.8 noise variances a cell (the initial states'
    noise through an unstable hover); whitened it leaves 1 (less the long window's small bias, taken from the
    noise-free replay, and the cross term: the window reaches into the first scored rows), and the engine's
    floor estimate from each noisy log agrees with the real value within 3 combined standard errors."""
    g = generate([], stand="free", seed=400, duration_s=30.0, noise_scale=0.0)
    e0 = _engine(g, g.meas, HI)
    e0.build_state_whitening()
    seg0 = np.nonzero(e0.seg_ok)[0]
    bias = float(np.mean(e0.residuals([Case()], seg0)[0] ** 2))
    rng = np.random.default_rng(21)
    raw, act, est = [], [], []
    for k in range(8):
        meas = {c: v + HI * NOISE[c] * rng.standard_normal(len(v)) for c, v in g.meas.items()}
        eng = _engine(g, meas, HI)
        seg = np.nonzero(eng.seg_ok)[0]
        raw.append(float(np.mean(eng.residuals([Case()], seg)[0] ** 2)))
        eng.build_state_whitening()
        act.append(float(np.mean(eng.residuals([Case()], seg)[0] ** 2)) - bias)
        eng.set_noise_weights(eng.noise_expectation(np.random.default_rng(100 + k)))
        est.append(eng.noise_ms)
    raw, act, est = np.array(raw), np.array(act), np.array(est)
    se = float(np.std(act, ddof=1)) / math.sqrt(len(act))
    assert raw.mean() > 1.8
    assert bias < 0.1
    assert abs(act.mean() - 1.0) < max(3.0 * se, 0.03), (act.mean(), se)

    se_pair = float(np.std(est - act, ddof=1)) / math.sqrt(len(act))
    assert abs(est.mean() - act.mean()) < max(3.0 * se_pair, 0.02), (est.mean(), act.mean(), se_pair)
    print(f"raw {raw.mean():.3f}, whitened real {act.mean():.3f} +- {se:.3f}, estimate {est.mean():.3f} "
          f"(per log {est.min():.3f}-{est.max():.3f}), bias {bias:.3f}")
    assert np.all(np.abs(est - 1.0) < 0.2)
