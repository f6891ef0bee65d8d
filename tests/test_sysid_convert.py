"""d2c (matrix logarithm, ZOH) against c2d, and the paper's printed H(z) of section 4.1."""
import numpy as np
import pytest

from heli_sitl.sysid.convert import TF, D2CError, c2d, d2c, minreal, tf_close

TS = 0.02


def _cont(poles, num):
    return TF(num, np.real(np.poly(poles)))


@pytest.mark.parametrize("name,poles,num", [
    ("stable real", [-2.0, -7.0], [0.3, 1.0, 5.0]),
    ("oscillatory", [-1.0 + 5j, -1.0 - 5j], [2.0, 40.0]),
    ("near-zero continuous pole (z = 0.99998)", [-1e-3, -4.0], [1.0, 3.0]),
    ("integrator (z = 1)", [0.0, -6.84], [1241.0]),
    ("near-zero discrete pole (z = 1e-3)", [np.log(1e-3) / TS, -3.0], [1.0, 30.0]),
    ("third order, flybar roll", [0.0, -7.13 + 5.68j, -7.13 - 5.68j], [1241.5, 15073.6]),
])
def test_d2c_inverts_c2d(name, poles, num):
    hc = _cont(poles, num)
    back = d2c(c2d(hc, TS))
    assert tf_close(back, hc) < 1e-9, (name, str(back), str(hc))


def _freq_err(a: TF, b: TF) -> float:
    w = np.linspace(0.01, np.pi / TS * 0.999, 400)
    ha, hb = a.freqresp(w), b.freqresp(w)
    return float(np.max(np.abs(ha - hb)) / np.max(np.abs(hb)))


def test_negative_real_pole_error_and_pair():
    hd = TF([1.0, 0.3], np.real(np.poly([0.9, -0.5])), TS)
    with pytest.raises(D2CError, match="negative real.*no real matrix logarithm"):
        d2c(hd)
    hc = d2c(hd, negative_real="pair")
    # the pair sits at +-j pi/Ts with real part log(0.5)/Ts
    pair = hc.poles[np.abs(hc.poles.imag) > 1]
    assert np.allclose(np.sort(pair.imag), [-np.pi / TS, np.pi / TS], rtol=1e-9)
    assert np.allclose(pair.real, np.log(0.5) / TS, rtol=1e-9)
    back = c2d(hc, TS)
    assert back.order == 3            # (z + 0.5) cancels: ZOH of the pair collapses to the one pole
    assert _freq_err(back, hd) < 1e-9
    assert tf_close(minreal(back), hd) < 1e-8


def test_pole_at_zero_has_no_logarithm():
    with pytest.raises(D2CError, match="z = 0"):
        d2c(TF([1.0], [1.0, -0.5, 0.0], TS))


def test_c2d_of_paper_continuous_reproduces_printed_hz():
    # section 4.1: continuous roll and pitch TFs -> H_phi(z) = 0.559 z^2/(z^2 - 1.81 z + 0.816),
    # H_theta(z) = 0.234 z^2/(z^2 - 1.92 z + 0.922)
    roll = c2d(TF([0.559, 45.8, 1540.0], [1.0, 10.2, 4.85]), TS)
    pitch = c2d(TF([0.234, 18.2, 610.0], [1.0, 4.04, 0.946]), TS)
    assert round(roll.num[0], 3) == 0.559 and round(pitch.num[0], 3) == 0.234
    # the other numerator terms are below the printed resolution of the leading one (absent in print)
    assert np.all(np.abs(roll.num[1:]) < 0.0015) and np.all(np.abs(pitch.num[1:]) < 0.0015)
    assert round(roll.den[1], 2) == -1.81 and round(pitch.den[1], 2) == -1.92
    assert round(pitch.den[2], 3) == 0.922
    # roll's z^0 term: c2d gives 0.81546, printed 0.816. det(Ad) = exp(-a1 Ts) exactly, so it depends only on
    # the printed 10.2, itself rounded: over 10.15..10.25 it spans 0.81465..0.81628, which holds 0.816.
    assert abs(roll.den[2] - 0.816) < 0.001
    lo, hi = np.exp(-10.25 * TS), np.exp(-10.15 * TS)
    assert lo < 0.816 < hi
    assert c2d(TF([1.0], [1.0, 10.25, 4.85]), TS).den[2] == pytest.approx(lo, rel=1e-12)


def test_d2c_of_printed_hz_gives_printed_numerators_not_the_slow_pole():
    # the direction that is well conditioned: d2c(printed H(z)) -> numerators within 1%
    for hz, num in (((0.559, 1.81, 0.816), (0.559, 45.8, 1540.0)), ((0.234, 1.92, 0.922), (0.234, 18.2, 610.0))):
        b0, a1, a2 = hz
        hc = d2c(TF([b0, 0.0, 0.0], [1.0, -a1, a2], TS))
        assert np.allclose(hc.num, num, rtol=0.01), str(hc)
    # ... while the slow pole is ill-conditioned: the unrounded c2d of the paper's continuous TF has it at the
    # printed -0.503, the 3-digit H(z) puts it at -2.04 (4x), for coefficient changes below 0.25%
    exact = c2d(TF([0.559, 45.8, 1540.0], [1.0, 10.2, 4.85]), TS)
    p_exact = d2c(exact).poles
    p_print = d2c(TF([0.559, 0, 0], [1.0, -1.81, 0.816], TS)).poles
    slow_e, slow_p = p_exact[np.argmin(np.abs(p_exact))], p_print[np.argmin(np.abs(p_print))]
    assert slow_e.real == pytest.approx(-0.503, abs=0.005)   # -0.500 from the rounded 10.2, 4.85
    assert slow_p.real == pytest.approx(-2.04, abs=0.01)
    assert np.max(np.abs(exact.den - [1.0, -1.81, 0.816]) / [1.0, 1.81, 0.816]) < 0.0025
