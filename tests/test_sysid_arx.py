"""ARX least squares, trim removal (eq. 29), initial state, prefilters, simplifications, data errors."""
import numpy as np
import pytest
from scipy.signal import lfilter

from heli_sitl.sysid.arx import (SysidDataError, arx_fit, free_response_basis, remove_trim,
                                 simulate_with_initial_state)
from heli_sitl.sysid.convert import TF, c2d
from heli_sitl.sysid.prefilter import PAPER_PREFILTERS, Butter
from heli_sitl.sysid.simplify import simplify_paper

TS = 0.02


def _plant():
    return c2d(TF([1241.5, 15073.6], [1.0, 14.26, 83.07, 0.0]), TS)     # third-order roll, integrator


def test_arx_recovers_a_noise_free_discrete_model_exactly():
    rng = np.random.default_rng(3)
    hd = c2d(TF([30.0], [1.0, 12.0, 2.0]), TS)
    u = rng.standard_normal(2000)
    y = lfilter(hd.num_padded(), hd.den, u)
    fit = arx_fit(u, y, n=2, nb=3, nk=0, ts=TS)
    assert np.allclose(fit.tf.den, hd.den, atol=1e-10)
    assert np.allclose(fit.tf.num_padded(), hd.num_padded(), atol=1e-10)
    assert fit.residual_rms < 1e-10


def test_initial_state_by_least_squares_on_50_points():
    hd = _plant()
    rng = np.random.default_rng(4)
    u = rng.standard_normal(500) * 1e-3
    x0 = np.array([0.2, -0.1, 0.05])
    basis = free_response_basis(hd, u.size)
    y = lfilter(hd.num_padded(), hd.den, u) + basis @ x0
    y_sim, x0_hat = simulate_with_initial_state(hd, u, y, 50)
    assert np.allclose(x0_hat, x0, rtol=1e-6)
    assert np.max(np.abs(y_sim - y)) < 1e-9


def test_trim_removal_eq29():
    x = np.array([1.0, 2.0, 3.0, 6.0])
    xh, trim = remove_trim(x)
    assert trim == 3.0 and np.allclose(xh, [-2.0, -1.0, 0.0, 3.0])


def test_butterworth_cutoffs_of_the_paper():
    fs = 50.0
    for axis, f in PAPER_PREFILTERS.items():
        for b in (f.input, f.output):
            if b is None:
                continue
            h = b.tf(fs).freqresp(np.array([2 * np.pi * b.cutoff_hz]))
            assert abs(h[0]) == pytest.approx(2 ** -0.5, rel=1e-9), (axis, str(b))
    assert PAPER_PREFILTERS["roll"].input is None and PAPER_PREFILTERS["roll"].output == Butter(1, 1.5)
    assert PAPER_PREFILTERS["heave"].input == Butter(3, 5.0) and PAPER_PREFILTERS["heave"].output == Butter(1, 10.0)


def test_matched_prefilter_leaves_the_model_unchanged_output_only_does_not():
    hd = c2d(TF([30.0], [1.0, 12.0, 2.0]), TS)
    u = np.random.default_rng(5).standard_normal(3000)
    u[0] = 0.0           # at rest at the start: the filters' steady-state start is then the zero state
    y = lfilter(hd.num_padded(), hd.den, u)
    pf = PAPER_PREFILTERS["yaw"]
    uf, yf = pf.matched().apply(u, y, 50.0)
    fit = arx_fit(uf, yf, 2, 3, 0, TS)
    assert np.allclose(fit.tf.den, hd.den, atol=1e-6)
    uo, yo = pf.apply(u, y, 50.0)                       # output only: the filter leaks into the model
    fit_o = arx_fit(uo, yo, 2, 3, 0, TS)
    assert np.max(np.abs(fit_o.tf.den - hd.den)) > 1e-3


def test_simplifications_of_the_paper_roll_model():
    simp, notes = simplify_paper(TF([0.559, 45.8, 1540.0], [1.0, 10.2, 4.85]), "roll")
    assert simp.num == pytest.approx([1540.0])
    assert simp.den == pytest.approx([1.0, 9.7, 0.0], abs=1e-9)      # the -0.5 pole moved to the origin
    assert "s = -0.5 moved to the origin" in notes[0]
    assert "dropped" in notes[1] and "dB" in notes[1]


def test_bad_data_gives_clear_errors():
    rng = np.random.default_rng(6)
    u, y = rng.standard_normal(500), rng.standard_normal(500)
    with pytest.raises(SysidDataError, match="too little data"):
        arx_fit(u[:20], y[:20], 2, 3, 0, TS)
    yb = y.copy()
    yb[123] = np.nan
    with pytest.raises(SysidDataError, match="non-finite.*sample 123"):
        arx_fit(u, yb, 2, 3, 0, TS)
    with pytest.raises(SysidDataError, match="no excitation"):
        arx_fit(np.full(500, 0.3), y, 2, 3, 0, TS)
