"""Recovery of the simulator's own values from pilot-flown stand sessions with Polhemus noise (section 4)."""
import numpy as np
import pytest

from heli_sitl.params import load_params
from heli_sitl.sysid.arx import SysidDataError
from heli_sitl.testing.experiments import POLHEMUS_ANGLE_RMS_RAD, POLHEMUS_POS_RMS_M, stand_session
from heli_sitl.sysid.frequency import estimate_frf
from heli_sitl.sysid.pipeline import identify, truth
from heli_sitl.testing.study import bias_decomposition, coupled_check, recovery, summarise


@pytest.fixture(scope="module")
def p():
    return load_params()


@pytest.fixture(scope="module")
def sessions(p):
    return {ax: stand_session(p, ax, 40.0, np.random.default_rng(11)) for ax in ("roll", "pitch", "yaw", "heave")}


@pytest.fixture(scope="module")
def results(p, sessions):
    return {ax: identify(ax, s.u, s.y_meas, p, delta_o_rad=float(s.delta[0, 0])) for ax, s in sessions.items()}


def test_session_is_deterministic_and_noisy_as_polhemus(p, sessions):
    s = sessions["roll"]
    again = stand_session(p, "roll", 40.0, np.random.default_rng(11))
    assert np.array_equal(s.delta, again.delta) and np.array_equal(s.y_meas, again.y_meas)
    assert np.std(s.y_meas - s.y_true) == pytest.approx(POLHEMUS_ANGLE_RMS_RAD, rel=0.05)
    h = sessions["heave"]
    assert np.std(h.y_meas - h.y_true) == pytest.approx(POLHEMUS_POS_RMS_M, rel=0.05)
    assert s.t_s.size == 2000 and s.t_s[1] == pytest.approx(0.02)


def test_flybar_structure_recovers_the_sim_values(p, results):
    tr = {ax: truth(p, ax) for ax in results}
    assert results["roll"]["flybar"].physical["i_xx_kg_m2"] == pytest.approx(tr["roll"]["i_xx_kg_m2"], rel=0.10)
    assert results["pitch"]["flybar"].physical["i_yy_kg_m2"] == pytest.approx(tr["pitch"]["i_yy_kg_m2"], rel=0.10)
    y = results["yaw"]["flybar"].physical
    assert y["i_zz_kg_m2"] == pytest.approx(tr["yaw"]["i_zz_kg_m2"], rel=0.10)
    assert y["k_g_n_m_s_per_rad"] == pytest.approx(tr["yaw"]["k_g_n_m_s_per_rad"], rel=0.10)
    assert y["pole_per_s"] == pytest.approx(tr["yaw"]["pole_per_s"], rel=0.05)
    assert y["k_m_n_m_per_deg"] == pytest.approx(p.k_m_n_m_per_deg, rel=0.02)     # from the yaw trim
    assert results["roll"]["flybar"].physical["pole_abs"] == pytest.approx(tr["roll"]["pole_abs"], rel=0.10)
    assert results["heave"]["flybar"].physical["k3_per_s2"] == pytest.approx(tr["heave"]["k3_per_s2"], rel=0.05)
    # Table I: the output-error fit leaves the sensor noise
    for ax, r in results.items():
        noise = POLHEMUS_POS_RMS_M if ax == "heave" else POLHEMUS_ANGLE_RMS_RAD
        assert r["flybar"].rms_all == pytest.approx(noise, rel=0.15), ax


def test_rotating_flybar_session(p):
    """One case against the rotating-frame flybar (dt 1 ms): the averaged-flybar structure still recovers I_xx."""
    from heli_sitl.model import SimOptions
    s = stand_session(p, "roll", 40.0, np.random.default_rng(5), options=SimOptions(flybar="rotating", stand="roll",
                                                                                     dt=0.001))
    r = identify("roll", s.u, s.y_meas, p)["flybar"]
    assert r.physical["i_xx_kg_m2"] == pytest.approx(0.137, rel=0.10)
    assert r.rms_all == pytest.approx(POLHEMUS_ANGLE_RMS_RAD, rel=0.15)


def test_autopilot_loop_on_the_measurement(p, sessions):
    """Loop closed on the Polhemus output instead of the truth: the input now carries the sensor noise
    through the loop gain, and the flybar-aware structure still recovers I_xx."""
    import dataclasses
    from heli_sitl.testing.experiments import STYLES
    style = dataclasses.replace(STYLES["roll"], sees_measured=True)
    s = stand_session(p, "roll", 40.0, np.random.default_rng(11), style=style)
    from heli_sitl.testing.experiments import StandPilot
    kp = StandPilot(p, "roll", np.random.default_rng(0), style).kp
    # same seed, same excitation: the input differs by the loop gain times the 2 deg sensor noise
    d = s.u - sessions["roll"].u
    assert np.std(d) == pytest.approx(kp * POLHEMUS_ANGLE_RMS_RAD, rel=0.25)
    r = identify("roll", s.u, s.y_meas, p)["flybar"]
    assert r.physical["i_xx_kg_m2"] == pytest.approx(0.137, rel=0.10)


def test_paper_structure_bias_is_measured(p, results):
    # eq. 32 fitted the paper's way: the steady rate gain K/a comes out about half of the 181.5 rad/s per m,
    # the two inertia estimates (from K and from a) disagree by more than 1.5x (the paper averaged them),
    # the inertia is off by more than 15%, and the rms stays well above the sensor noise
    r = results["roll"]["paper"]
    ph = r.physical
    assert ph["steady_rate_gain"] < 0.75 * truth(p, "roll")["steady_rate_gain"]
    assert ph["i_xx_kg_m2_from_gain"] > 1.5 * ph["i_xx_kg_m2_from_pole"]
    assert abs(ph["i_xx_kg_m2"] / 0.137 - 1) > 0.15
    assert r.rms > 2 * POLHEMUS_ANGLE_RMS_RAD
    assert any("moved to the origin" in n for n in r.notes)


def test_bias_decomposition_structure_alone(p, tmp_path):
    # noise-free output error with eq. 32's structure: what is left is the 2nd-order-fit-to-3rd-order bias:
    # pole and gain both too high (docs/model.md), the inertia too low by about a third
    d = bias_decomposition(p, "roll", seed=2, duration_s=30.0)
    oe = d["oe2_true"]
    assert oe["pole_per_s"] > 1.2 * d["truth"]["pole_per_s"]
    assert oe["gain"] > 1.2 * d["truth"]["gain"]
    assert oe["inertia_mean"] < 0.85 * d["truth"]["inertia"]
    assert d["flybar"]["inertia_from_gain"] == pytest.approx(d["truth"]["inertia"], rel=0.1)
    from heli_sitl.sysid.report import Report
    rep = Report(tmp_path)
    rep.add_bias("roll", d)
    md = rep.save().read_text()
    assert f"| oe2_true | {oe['gain']:.4g} | {oe['pole_per_s']:.4g} |" in md


def test_coupled_check_rms_near_sensor_noise(p, results, tmp_path):
    rms, (roll, pitch), sims = coupled_check(p, {"roll": results["roll"], "pitch": results["pitch"]}, seed=3,
                                          duration_s=30.0)
    assert roll.y_true.std() > 3 * POLHEMUS_ANGLE_RMS_RAD and pitch.y_true.std() > 3 * POLHEMUS_ANGLE_RMS_RAD
    for ax in ("roll", "pitch"):
        assert rms[ax]["flybar"]["rms_all"] < 1.5 * POLHEMUS_ANGLE_RMS_RAD, (ax, rms)
        assert rms[ax]["paper"]["rms_all"] > rms[ax]["flybar"]["rms_all"]
    from heli_sitl.sysid.report import Report
    rep = Report(tmp_path)
    rep.add_coupled(rms, (roll, pitch), sims)
    rep.save()
    assert (tmp_path / "coupled.png").read_bytes()[:4] == b"\x89PNG"


def test_frequency_response_matches_the_fitted_model(results):
    r = results["roll"]["flybar"]
    frf = estimate_frf(r.u, r.y_meas)
    band = (frf.f_hz > 0.15) & (frf.f_hz < 1.0)
    assert np.all(frf.coherence[band] > 0.8)
    h = r.continuous.freqresp(2 * np.pi * frf.f_hz[band])
    assert np.median(np.abs(np.abs(frf.h[band]) / np.abs(h) - 1)) < 0.1


def test_pipeline_errors(p, sessions):
    s = sessions["roll"]
    with pytest.raises(SysidDataError, match="too little data"):
        identify("roll", s.u[:100], s.y_meas[:100], p)
    y = s.y_meas.copy()
    y[500] = np.nan
    with pytest.raises(SysidDataError, match="NaN"):
        identify("roll", s.u, y, p)
    with pytest.raises(SysidDataError, match="no excitation"):
        identify("roll", np.full_like(s.u, s.u[0]), s.y_meas, p)


@pytest.mark.slow
def test_ten_seed_study(p):
    """The 10-seed recovery of the issue (about 20 s here)."""
    rows, _ = recovery(p, ("roll", "pitch", "yaw"), range(10))
    summ = summarise(rows)
    for key, k, tol in (("roll/flybar", "i_xx_kg_m2", 0.10), ("pitch/flybar", "i_yy_kg_m2", 0.10),
                        ("yaw/flybar", "i_zz_kg_m2", 0.10), ("yaw/flybar", "k_g_n_m_s_per_rad", 0.10),
                        ("yaw/flybar", "pole_per_s", 0.05)):
        assert abs(summ[key][k]["mean_rel_err"]) < tol / 3, (key, k, summ[key][k])
        assert summ[key][k]["max_rel_err"] < tol, (key, k, summ[key][k])
    assert summ["roll/paper"]["pole_per_s"]["mean_rel_err"] > 0.2      # the paper structure's bias
    assert abs(summ["roll/paper"]["i_xx_kg_m2"]["mean_rel_err"]) > 0.15
    assert abs(summ["pitch/paper"]["i_yy_kg_m2"]["mean_rel_err"]) > 0.15
