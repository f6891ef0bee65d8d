"""The shipped PX4 helicopter setup (params/px4/): the airframe file, the QGC parameter file and the sim's own
mixer file (params/px4_heli.toml) say the same thing, and the values that follow from the model agree with it.
The flight with a real PX4 is tests/integration/test_px4.py."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.sim import hover_trim
from heli_sitl.swashplate import interpolate_n, load_px4_mixer

ROOT = Path(__file__).resolve().parent.parent
AIRFRAME = ROOT / "params" / "px4" / "22001_heli_sitl"
QGC = ROOT / "params" / "px4" / "heli_sitl.params"
MIXER = ROOT / "params" / "px4_heli.toml"


def airframe_params() -> dict:
    out = {}
    for line in AIRFRAME.read_text().splitlines():
        if line.startswith("param set-default "):
            _, _, name, value = line.split()
            assert name not in out, f"{name} set twice"
            out[name] = float(value)
    return out


def qgc_params() -> dict:
    out = {}
    for line in QGC.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        sysid, compid, name, value, ptype = line.split("\t")
        assert (sysid, compid) == ("1", "1") and ptype in ("6", "9")
        if ptype == "6":
            assert value == str(int(value))
        out[name] = float(value)
    return out


def test_airframe_file_is_a_posix_airframe():
    text = AIRFRAME.read_text()
    assert text.startswith("#!/bin/sh\n") and "@type Helicopter" in text
    assert ". ${R}etc/init.d/rc.heli_defaults" in text          # PX4's helicopter defaults first
    # PX4 finds it by PX4_SIM_MODEL: the file name is <autostart id>_<model name>
    num, name = AIRFRAME.name.split("_", 1)
    assert num.isdigit() and name == "heli_sitl"


def test_airframe_and_parameter_file_hold_the_same_values():
    assert airframe_params() == qgc_params()


def test_airframe_matches_the_sims_mixer_file():
    af = airframe_params()
    px4 = tomllib.loads(MIXER.read_text())["px4"]
    for key, value in px4.items():
        if key.startswith("CA_SP0_") and key[-1].isdigit() and int(key[-1]) >= af["CA_SP0_COUNT"]:
            continue                                 # unused servo slots
        if key.startswith("CA_SV_CS"):
            assert value == 0.0                      # no trims: PX4's default, not set by the airframe
            continue
        assert af[key] == pytest.approx(value), key
    assert af["CA_AIRFRAME"] == 10 and af["MAV_TYPE"] == 4 and af["CA_SP0_COUNT"] == 3
    assert (af["CA_SP0_ANG0"], af["CA_SP0_ANG1"], af["CA_SP0_ANG2"]) == (0, 140, 220)
    mixer = load_px4_mixer(MIXER)
    funcs = {int(af[f"PWM_MAIN_FUNC{i}"]): i - 1 for i in range(1, 6)}   # function -> 0-based channel
    assert funcs[101] == mixer.ch_motor1 and funcs[102] == mixer.ch_tail
    assert [funcs[201], funcs[202], funcs[203]] == list(mixer.ch_swash)


def test_hover_thrust_and_tail_feed_forward_follow_from_the_model():
    """MPC_THR_HOVER through PX4's collective curve and the mixer's physical scaling gives the model's hover
    collective (sim.hover_trim, the paper's lambda = 0); CA_HELI_YAW_TH_S at full throttle is the tail ESC
    command that holds the hover yaw trim."""
    af = airframe_params()
    mixer = load_px4_mixer(MIXER)
    trim = hover_trim(load_params(), SimOptions(rotor="governor"))
    d_o, d_psi = float(trim.delta[0]), float(trim.delta[3])
    curve = np.array([af[f"CA_HELI_PITCH_C{i}"] for i in range(5)])
    coll_deg = mixer.phys["collective_zero_deg"] + interpolate_n(af["MPC_THR_HOVER"], curve) \
        * mixer.phys["collective_deg_per_unit"]
    assert coll_deg == pytest.approx(math.degrees(d_o), abs=0.15)
    motor2 = (math.degrees(d_psi) / mixer.phys["tail_esc_full_deg"]) ** (1 / mixer.phys["tail_esc_exponent"])
    assert af["CA_HELI_YAW_TH_S"] * interpolate_n(1.0, [af[f"CA_HELI_THR_C{i}"] for i in range(5)]) \
        == pytest.approx(motor2, abs=0.03)
