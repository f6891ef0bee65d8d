"""serve's defaults for hand flying: the inflow choice (and why), and the compile notice of a first start."""
from __future__ import annotations

import io
import math
import time

import numpy as np
import pytest

from heli_sitl.compile_notice import compiling
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import S
from sitl_helpers import build


@pytest.mark.network
def test_hand_flying_defaults_to_descent_inflow_autopilots_to_the_papers():
    got = {}
    for argv in (("--autopilot", "none"), ("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0"),
                 ("--autopilot", "none", "--inflow", "none")):
        s = build(*argv, "--gcs", "none")
        try:
            got[argv] = s.sim.options.inflow
        finally:
            s.close()
    assert list(got.values()) == ["descent", "none", "none"]


def _climb_after(inflow: str, extra_collective_deg: float, t_s: float) -> tuple[float, float]:
    p = load_params()
    o = SimOptions(flybar="averaged", inflow=inflow, rotor="governor", ground=False)
    trim = hover_trim(p, o)
    sim = Simulator(p, o)
    sim.reset(trim.state.copy())
    d = trim.delta.copy()
    d[0] += math.radians(extra_collective_deg)
    n = int(round(0.01 / sim.dt))
    for _ in range(int(round(t_s / 0.01))):
        out = sim.step(d, n=n, throttle=1.0)
    return -float(out.state[S["vz"]]), math.degrees(trim.delta[0])


def test_why_descent_inflow_the_paper_model_has_no_heave_damping():
    """10 % of throttle stick above hover is +1.7 deg of collective on params/rc/mode2.toml's curve (1.25 ->
    5.5 deg over 50 -> 75 %). With the paper's lambda = 0 nothing opposes the climb: 19 m/s after 5 s (what a
    pilot found "very twitchy"). With lambda = -nu (descent) the climb rate feeds back into the blade's angle of
    attack, as on a real rotor: about 1 m/s, the order of momentum theory's (uniform) 1.4 m/s, while the hover
    collective stays the paper's (the RC map's centre still hovers)."""
    v_none, c_none = _climb_after("none", 1.7, 5.0)
    v_desc, c_desc = _climb_after("descent", 1.7, 5.0)
    v_unif, c_unif = _climb_after("uniform", 1.7, 5.0)
    assert v_none > 15.0
    assert 0.5 < v_desc < 2.0 and 0.5 < v_unif < 3.0
    assert c_desc == pytest.approx(c_none, abs=1e-9) and c_unif > c_none + 3.0


def test_compile_notice_speaks_only_when_it_takes_long():
    out = io.StringIO()
    with compiling("x", out=out, first_after_s=0.05, every_s=0.1):
        time.sleep(0.35)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("heli-sitl: compiling x (numba; the first start")
    assert any("still compiling" in ln for ln in lines[1:-1])
    assert lines[-1].startswith("heli-sitl: compiled in 0.")
    quiet = io.StringIO()
    with compiling("x", out=quiet, first_after_s=0.5):
        pass
    assert quiet.getvalue() == ""
