"""The one parameter table (the fields of heli_sitl.params.HeliParams): the TOML schema, the checks, to_toml,
the vector layout and to_vector all come from it, and adding a parameter is one line (docs/model.md,
"Adding a parameter"): the test adds that line to a copy of params.py and uses the result."""
from __future__ import annotations

import dataclasses
import importlib.util
import inspect
import re
import sys
import tomllib
import typing
from pathlib import Path

import numpy as np
import pytest

import heli_sitl.params as params
from heli_sitl.params import HeliParams, ParamsError, load_params, to_vector

NEW_ROW = '    servo_tau_s: float = param("effects", NONNEG, "servo_tau", default=0.0)\n'


def test_heli_params_is_a_plain_typed_dataclass():
    """Fields written in the source (so type checkers and editors see them), typed float."""
    src = inspect.getsource(HeliParams)
    assert "m_kg: float = param(" in src and "make_dataclass" not in inspect.getsource(params)
    hints = typing.get_type_hints(HeliParams)
    assert all(hints[k] is float for k in params.FIELDS)


def test_schema_and_checks_come_from_the_table_and_match_the_shipped_file():
    data = tomllib.loads(params.DEFAULT_PATH.read_text())
    file_schema = {s: tuple(t) for s, t in data.items() if s not in ("meta", "uncertainty")}
    # same sections, same keys in the same order; a key the file leaves out has a default (a new row with
    # default= needs no edit of the shipped file: docs/model.md, "Adding a parameter")
    assert tuple(file_schema) == tuple(params.SCHEMA)
    for section, keys in params.SCHEMA.items():
        assert file_schema[section] == tuple(k for k in keys if k in file_schema[section])
        assert all(k in params.DEFAULTS for k in keys if k not in file_schema[section]), section
    for f in dataclasses.fields(HeliParams):
        if f.name in params.FIELDS:
            assert params.KEY_SECTION[f.name] == f.metadata["section"]
            assert (f.name in params.POSITIVE) == f.metadata["rule"].positive


def test_vector_entries_are_the_table_values_and_the_derived_ones():
    p = load_params()
    v = to_vector(p)
    for f in dataclasses.fields(HeliParams):
        vec = f.metadata.get("vec")
        if vec:
            assert v[params.PV[vec]] == getattr(p, f.name)
    assert v[params.PV["omega_nom"]] == p.omega_rad_s and v[params.PV["l8_l9"]] == p.l8_m / p.l9_m
    assert len(set(params.PV_FIELDS)) == params.N_PV == v.size


@pytest.fixture
def params_plus():
    """params.py with NEW_ROW added after the last row of the table, imported as a module of its own."""
    src = Path(params.__file__).read_text()
    anchor = re.search(r"^    pitch_relief_rad_per_n: float = .*\n", src, re.M)
    assert anchor
    src = src[:anchor.end()] + NEW_ROW + src[anchor.end():]
    spec = importlib.util.spec_from_loader("heli_sitl_params_plus", loader=None)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod          # dataclasses looks the module up
    try:
        exec(compile(src, "params_plus.py", "exec"), mod.__dict__)
        yield mod
    finally:
        del sys.modules[spec.name]


def test_adding_a_parameter_is_one_line(params_plus, tmp_path):
    m = params_plus
    assert m.SCHEMA["effects"][-1] == "servo_tau_s" and m.N_PV == params.N_PV + 1
    p = m.load_params()                           # the shipped file does not have it: the default applies
    assert p.servo_tau_s == 0.0
    q = p.replace(servo_tau_s=0.02)
    assert m.to_vector(q)[m.PV["servo_tau"]] == 0.02
    # every other entry of the vector is unchanged, bit for bit
    old = to_vector(load_params())
    new = m.to_vector(p)
    assert all(new[m.PV[n]].tobytes() == old[params.PV[n]].tobytes() for n in params.PV_FIELDS)
    with pytest.raises(m.ParamsError, match=r"key 'servo_tau_s' must be >= 0, got -1"):
        p.replace(servo_tau_s=-1)
    # written out and read back
    path = tmp_path / "plus.toml"
    path.write_text(q.to_toml())
    assert "servo_tau_s = 0.02" in path.read_text() and m.load_params(path) == q
    # the unchanged module refuses the key it does not know
    with pytest.raises(ParamsError, match="unknown key 'effects.servo_tau_s'"):
        load_params(path)


def test_a_required_key_is_still_required(tmp_path):
    text = params.DEFAULT_PATH.read_text()
    path = tmp_path / "no_mass.toml"
    path.write_text(re.sub(r"^m_kg = .*\n", "", text, flags=re.M))
    with pytest.raises(ParamsError, match=r"missing key\(s\) rigid_body\.m_kg"):
        load_params(path)
    assert np.isfinite(to_vector(load_params())).all()
