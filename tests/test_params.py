"""params/*.toml loading: every Table III value, and each class of bad file gives an error naming file, key, value."""
import math
import re

import pytest

from heli_sitl.params import DEFAULT_PATH, ParamsError, load_params

TEXT = DEFAULT_PATH.read_text()


def test_table_iii_values_and_unit_conversions():
    p = load_params()
    assert (p.m_kg, p.i_xx_kg_m2, p.i_yy_kg_m2, p.i_zz_kg_m2) == (1.36, 0.137, 0.221, 0.0323)
    assert (p.l1_m, p.l9_m, p.r1_m, p.r2_m, p.c2_m, p.i_f_kg_m2) == (0.0190, 0.0266, 0.15, 0.21, 0.038, 0.00128)
    assert (p.alpha1, p.alpha2, p.alpha3, p.alpha4) == (0.0, 3.0, 0.3, 1.0)
    assert p.k_m_n_m_per_rad == pytest.approx(0.178 * 180 / math.pi)
    assert p.m_delta_psi_n_m_per_rad == pytest.approx(0.0474 * 180 / math.pi)
    assert p.omega_rad_s == pytest.approx(1190 * 2 * math.pi / 60)
    assert p.uncertainty["i_xx_kg_m2"] == 0.0228 and p.uncertainty["k6_per_s2"] == 302.0
    assert p.replace(i_xx_kg_m2=0.2).i_xx_kg_m2 == 0.2


def test_to_toml_round_trip(tmp_path):
    p = load_params().replace(i_yy_kg_m2=0.25)
    f = tmp_path / "x.toml"
    f.write_text(p.to_toml())
    q = load_params(f)
    assert q == p and q.uncertainty == p.uncertainty


def _write(tmp_path, text):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize("edit,pattern", [
    (lambda t: t.replace("m_kg = 1.36", "m_kg = 1.36\nmass_kg = 2.0"), r"bad\.toml.*unknown key 'rigid_body\.mass_kg' = 2\.0"),
    (lambda t: t.replace("i_zz_kg_m2 = 0.0323         # Table III\n", ""), r"bad\.toml.*missing key.*rigid_body\.i_zz_kg_m2"),
    (lambda t: t.replace("m_kg = 1.36", "m_kg = -1.36"), r"bad\.toml.*'rigid_body\.m_kg' must be > 0, got -1\.36"),
    (lambda t: t.replace("i_xx_kg_m2 = 0.137", "i_xx_kg_m2 = 0.0"), r"bad\.toml.*'rigid_body\.i_xx_kg_m2' must be > 0, got 0\.0"),
    (lambda t: t.replace("c_m = 0.044", "c_m = nan"), r"bad\.toml.*'main_rotor\.c_m' has non-finite value nan"),
    (lambda t: t.replace("r_m = 0.508", "r_m = inf"), r"bad\.toml.*'main_rotor\.r_m' has non-finite value inf"),
    (lambda t: t.replace("m_kg = 1.36", 'm_kg = "heavy"'), r"bad\.toml.*'rigid_body\.m_kg' must be a number, got 'heavy'"),
    (lambda t: t + "\n[rotor]\nx = 1\n", r"bad\.toml.*unknown section '\[rotor\]'"),
    (lambda t: t.replace("[rigid_body]", "[rigid_body"), r"bad\.toml:\d+: not valid TOML"),
])
def test_bad_params_file_errors(tmp_path, edit, pattern):
    f = _write(tmp_path, edit(TEXT))
    with pytest.raises(ParamsError, match=pattern):
        load_params(f)


def test_bad_override_and_missing_file(tmp_path):
    with pytest.raises(ParamsError, match=r"override: key 'i_yy_kg_m2' must be > 0, got -1"):
        load_params().replace(i_yy_kg_m2=-1)
    with pytest.raises(ParamsError, match=r"unknown key 'inertia'"):
        load_params().replace(inertia=1.0)
    with pytest.raises(ParamsError, match=re.escape(str(tmp_path / "none.toml"))):
        load_params(tmp_path / "none.toml")
