"""The gap diagnosis' vocabulary (heli_sitl.gap.kinds): verdicts as a string enum, servo forms as dataclasses that
the engine applies exactly as it applied the older tagged tuples."""
from __future__ import annotations

import json

import numpy as np
import pytest

from heli_sitl.gap.candidates import Case
from heli_sitl.gap.data import GapData
from heli_sitl.gap.engine import Engine
from heli_sitl.gap.kinds import Lag1, Lag2, Slew1, Verdict, servo_spec
from heli_sitl.params import load_params


def test_verdict_members_are_their_strings():
    assert Verdict.EFFECT == "effect" and Verdict("no effect") is Verdict.NO_EFFECT
    assert json.dumps({"v": Verdict.UNEXPLAINED}) == '{"v": "unexplained"}'
    with pytest.raises(ValueError):
        Verdict("maybe")


def test_servo_spec_reads_tagged_tuples_and_names_bad_ones():
    assert servo_spec(("lag1", 0.04)) == Lag1(0.04)
    assert servo_spec(("lag2", 30.0, 0.6, (False, True, True, False))) == Lag2(30.0, 0.6, (False, True, True, False))
    assert servo_spec(("slew1", 0.03, 0.02, 0.8)) == Slew1(0.03, 0.02, 0.8)
    for bad, frag in ((("lag3", 0.1), "lag3"), (("lag2", 30.0), "takes 2"), ("lag1", "expected")):
        with pytest.raises(ValueError, match=frag):
            servo_spec(bad)


def test_engine_applies_dataclass_and_tuple_specs_alike():
    rng = np.random.default_rng(0)
    t = np.arange(500) * 0.02
    delta = np.cumsum(rng.standard_normal((500, 4)), axis=0) * np.array([0.002, 2e-5, 2e-5, 0.002])
    data = GapData.from_arrays(t, delta, {"phi": 0.01 * rng.standard_normal(500), "p": rng.standard_normal(500)},
                               stand="roll")
    eng = Engine(data, load_params(), dt=0.01)
    mask = (False, True, True, False)
    for tup, dc in ((("lag1", 0.04), Lag1(0.04)), (("lag2", 25.0, 0.5, mask), Lag2(25.0, 0.5, mask)),
                    (("slew1", 0.03, 0.001, 0.5), Slew1(0.03, 0.001, 0.5)), (("lag1", 0.05, mask), Lag1(0.05, mask))):
        a = eng.inputs(Case(servo=[tup]))
        b = eng.inputs(Case(servo=[dc]))
        assert np.array_equal(a, b)
        assert not np.array_equal(a, eng.inputs(Case()))           # the servo changed the commands
        if dc.mask is not None:
            assert np.array_equal(a[:, 0], eng.u_grid[:, 0]) and np.array_equal(a[:, 3], eng.u_grid[:, 3])
