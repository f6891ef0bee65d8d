"""Candidate forms of the gap diagnosis: the governor's droop about the log's trim load (`rotor_droop_trim`) beside
the model's droop about no load (`rotor_droop`), and one inertia off (`inertia_xx` ...) beside the six-parameter
re-fit. Seeds are from the tuning half."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.truth2 import generate as generate2  # noqa: E402
from heli_sitl.gap.candidates import RotorDroop, RotorDroopTrim, build_case  # noqa: E402
from heli_sitl.gap.data import GapData  # noqa: E402
from heli_sitl.gap.diagnose import diagnose  # noqa: E402
from heli_sitl.gap.engine import Engine  # noqa: E402
from heli_sitl.logs.flightlog import read_flight_log  # noqa: E402
from heli_sitl.params import PV, load_params  # noqa: E402

P = load_params()


def _log(tmp_path, effects, seed, noise="low"):
    """A free flight of the second truth source (benchmarks/truth2)."""
    g = generate2(list(effects), stand="free", seed=seed, noise=noise)
    return g, GapData.from_log(read_flight_log(g.write(tmp_path / f"free_{seed}_{noise}.csv")))


def test_the_trim_droop_holds_the_rotor_speed_at_the_trim_load(tmp_path):
    """Held at the log's median collective the trim form's rotor settles at the nominal speed, and a collective
    step of +d settles droop K_m d below it; the no-load form settles droop K_m delta_o below the nominal speed
    at the trim load already (the static shift the trim form removes)."""
    _, data = _log(tmp_path, (), 1)
    eng = Engine(data, P)
    u_med = float(eng.ctx.u_median[0])
    tau, droop, step = 0.4, 50.0, 0.01
    n = int(round(8.0 / eng.h))
    d_o = np.r_[np.full(n, u_med), np.full(n, u_med + step)]
    omega, k_m = P.omega_rad_s, P.k_m_n_m_per_rad
    got = {}
    for cand in (RotorDroop(), RotorDroopTrim()):
        case = build_case([(cand, np.array([tau, droop]))], eng.ctx)
        got[cand.name] = eng._governor_history(d_o, eng.pvec(case), case.throttle_scale)
    trim, noload = got["rotor_droop_trim"], got["rotor_droop"]
    assert trim[n - 1] == pytest.approx(omega, rel=1e-9)
    assert trim[-1] == pytest.approx(omega - droop * k_m * step, rel=1e-6)
    assert noload[n - 1] == pytest.approx(omega - droop * k_m * u_med, rel=1e-9)
    assert omega - noload[n - 1] > 0.05 * omega          # a 5 %+ static shift at these values
    # the parameter vector is the same: only the set point moves
    pv_t = eng.pvec(build_case([(RotorDroopTrim(), np.array([tau, droop]))], eng.ctx))
    pv_n = eng.pvec(build_case([(RotorDroop(), np.array([tau, droop]))], eng.ctx))
    assert np.array_equal(pv_t, pv_n) and pv_t[PV["droop"]] == droop


@pytest.mark.slow
def test_a_droop_about_hover_is_named_rotor_droop(tmp_path):
    """The second source's droop (its own rotor-speed state, Omega_set = Omega0 (1 - k ((T / T_hover)^2 - 1)):
    none at hover) is named rotor_droop through the trim form; the no-load form explains little of it (fitting a
    droop there lowers the hover rotor speed). Its spool time constant is recovered within a factor of 2 (the
    forms differ: thrust squared against the model's motor torque)."""
    g, data = _log(tmp_path, ("rotor_droop",), 5)
    dg = diagnose(data, P)
    assert dg.verdict == "effect" and dg.groups[0][0] == "rotor_droop", dg.answer
    fit = dg.accepted[0]
    assert fit.candidate == "rotor_droop_trim"
    tau_true = g.truth["rotor_droop"]["tau_s"]
    assert 0.5 * tau_true < float(fit.theta[0]) < 2.0 * tau_true, (fit.theta, tau_true)
    refit = {f.candidate: f for f in dg.rounds[0] if not f.screened}
    if "rotor_droop" in refit:
        assert refit["rotor_droop"].test_cost > 2.0 * fit.test_cost


@pytest.mark.slow
def test_one_inertia_off_is_named_with_its_scale(tmp_path):
    """The second source with I_xx 1.30x (its own model: rotating flybar, its pilot) in free flight: named
    param_off through the one-axis form, the scale recovered within 0.05 and within its 95 % interval."""
    g, data = _log(tmp_path, ("inertia",), 3)
    assert g.truth["inertia"]["which"] == "ixx"
    dg = diagnose(data, P)
    assert dg.verdict == "effect" and dg.groups[0][0] == "param_off", dg.answer
    fit = dg.accepted[0]
    assert fit.candidate == "inertia_xx"
    s_true = g.truth["inertia"]["scale"]
    assert abs(float(fit.theta[0]) - s_true) < min(0.05, float(fit.ci95[0]) + 1e-9), (fit.theta, fit.ci95, s_true)
