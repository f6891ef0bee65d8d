"""heli_sitl.gap: bad input, the replay engine (timing, servo forms, delay), the fit, the residual analysis."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from heli_sitl.gap.candidates import Case, ServoDelay
from heli_sitl.gap.data import GapData, GapInputError
from heli_sitl.gap.diagnose import diagnose
from heli_sitl.gap.engine import Engine
from heli_sitl.gap.fit import fit
from heli_sitl.gap.kinds import Lag1, Lag2, Slew1
from heli_sitl.testing.generator import generate
from heli_sitl.params import load_params

P = load_params()


def _csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(f"{v:.6g}" for v in r) for r in rows) + "\n")
    return path


DELTA = ["delta_o_rad", "delta_phi_m", "delta_theta_m", "delta_psi_rad"]


def _run_cli(argv, capsys):
    from heli_sitl.cli import main
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


# --------------------------------------------------------------------------------------------------------
# bad input: a clear error naming what is missing or wrong
# --------------------------------------------------------------------------------------------------------
def test_log_without_inputs_is_refused(tmp_path, capsys):
    p = _csv(tmp_path / "noin.csv", ["t_s", "phi_rad"], [[0.02 * k, 0.0] for k in range(300)])
    rc, msg = _run_cli(["gap", str(p)], capsys)
    assert rc == 2
    assert "noin.csv" in msg and "no input columns" in msg
    with pytest.raises(GapInputError, match="no inputs"):
        GapData.from_arrays(np.arange(300) * 0.02, None, {"phi": np.zeros(300)})


def test_log_without_outputs_is_refused(tmp_path, capsys):
    p = _csv(tmp_path / "noout.csv", ["t_s"] + DELTA + ["battery_v"], [[0.02 * k, 0.02, 0, 0, 0.08, 11.1]
                                                                      for k in range(300)])
    rc, msg = _run_cli(["gap", str(p)], capsys)
    assert rc == 2
    assert "noout.csv" in msg and "no output column" in msg and "phi_rad" in msg


def test_stand_log_without_its_axis_is_refused():
    t = np.arange(400) * 0.02
    with pytest.raises(GapInputError, match=r"no output column.*phi_rad, p_rad_s"):
        GapData.from_arrays(t, np.zeros((400, 4)), {"theta_rad": np.zeros(400)}, stand="roll")


def test_short_log_is_refused(tmp_path, capsys):
    p = _csv(tmp_path / "short.csv", ["t_s"] + DELTA + ["phi_rad"], [[0.02 * k, 0.02, 0, 0, 0.08, 0.0]
                                                                    for k in range(60)])
    rc, msg = _run_cli(["gap", str(p)], capsys)
    assert rc == 2
    assert "too short: 60 rows over 1.18 s" in msg


def test_gap_in_time_is_refused_with_its_place():
    t = np.arange(500) * 0.02
    t[300:] += 1.0
    with pytest.raises(GapInputError, match=r"gap in time: 1.020 s between rows 299 and 300 \(t = 5.980 -> 7.000 s"):
        GapData.from_arrays(t, np.zeros((500, 4)), {"phi": np.zeros(500)})


def test_noise_estimate_of_white_noise():
    from heli_sitl.gap.data import robust_noise
    rng = np.random.default_rng(3)
    y = np.sin(np.arange(5000) * 0.01) + 0.01 * rng.standard_normal(5000)
    assert robust_noise(y) == pytest.approx(0.01, rel=0.05)


# --------------------------------------------------------------------------------------------------------
# the replay engine
# --------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def roll_log():
    g = generate([], stand="roll", seed=4, duration_s=16.0, noise_scale=0.0)
    return GapData.from_arrays(g.t_s, g.delta, g.meas, stand="roll")


def test_nominal_replay_reproduces_the_flown_model(roll_log):
    """Noise-free effect-free log: the multiple-shooting replay (10 ms RK4, flybar from the measured rates)
    matches the 4 ms generator run to a small fraction of a degree."""
    eng = Engine(roll_log, P, dt=0.01)
    eng.set_segments(2.0)
    _, r, _ = eng.residual_rows(Case(), np.arange(len(eng.starts)))
    rms = np.sqrt(np.nanmean(r ** 2, axis=0))
    spread = np.nanstd(eng.meas, axis=0)
    assert rms[0] < 2e-4 and rms[0] < 0.01 * spread[0]      # phi, rad
    assert rms[1] < 2e-3 and rms[1] < 0.02 * spread[1]      # p, rad/s


def test_a_diverging_hypothesis_scores_the_cap_not_zero():
    """A hypothesis whose replay blows up (eq. 19 made 1700x stiffer: far past RK4's limit at 10 ms) must score
    worst, not best: its non-finite predictions count RES_CAP sigmas per sample (they used to count 0)."""
    from heli_sitl.gap.engine import RES_CAP
    g = generate([], stand="heave", seed=4, duration_s=12.0, noise_scale=0.0)
    eng = Engine(GapData.from_arrays(g.t_s, g.delta, g.meas, stand="heave"), P, dt=0.01)
    eng.set_segments(2.0)
    seg = np.arange(len(eng.starts))
    stiff = Case(overrides={"k6_per_s2": 1e7, "k4_per_s2": 1e7})
    _, pred = eng.predict([stiff], seg)
    assert not np.all(np.isfinite(pred))                     # it really diverges
    r_nom, r_bad = eng.residuals([Case(), stiff], seg)
    assert np.all(np.isfinite(r_bad)) and np.max(np.abs(r_bad)) == RES_CAP
    assert r_bad @ r_bad > 1e3 * (r_nom @ r_nom)


def test_a_sensor_dropout_costs_its_segments_not_the_verdict():
    """phi and p missing for 3.2 s (NaN cells are legal flight-log v1): segments whose start has no samples
    near it, or only on one side (a cubic extrapolated), get no trustworthy initial state and are left out;
    the rest scores as without the dropout. Kept in, they leave ~100x the noise floor (an effect-free log read
    "unexplained")."""
    from heli_sitl.gap.diagnose import Diagnoser
    g = generate([], stand="free", seed=5, duration_s=30.0)
    meas = {c: v.copy() for c, v in g.meas.items()}
    gap = (g.t_s > 11.5) & (g.t_s < 14.7)
    meas["phi"][gap] = np.nan
    meas["p"][gap] = np.nan
    full = Diagnoser(GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free"), P, seg_len_s=2.0)
    drop = Diagnoser(GapData.from_arrays(g.t_s, g.delta, meas, stand="free"), P, seg_len_s=2.0)
    eng = drop.engine
    t0 = eng.t_grid[eng.starts]
    inside = (t0 > 11.6) & (t0 < 14.6)
    assert inside.sum() >= 1 and not eng.seg_ok[inside].any()
    used = np.concatenate([drop.train, drop.test])
    assert not np.isin(np.nonzero(~eng.seg_ok)[0], used).any()
    per_obs = lambda d, seg: d.cost([], seg) / d.engine.n_finite(seg)      # noqa: E731
    assert per_obs(drop, drop.test) < 1.25 * per_obs(full, drop.test)
    # the failure it prevents: the same segments with the excluded ones put back, at the long initial-state window
    # (the short one, chosen for both logs here, extrapolates less wildly from one side: 1.06x, not >10x)
    from heli_sitl.gap.engine import INIT_WINDOWS_S
    for d in (full, drop):
        d.engine.init_window = INIT_WINDOWS_S[0]
        d.engine.set_segments(d.engine.seg_len_s)
    test_all = np.arange(1, len(eng.starts), 2)             # every held-out segment, the excluded ones too
    assert per_obs(drop, test_all) > 10 * per_obs(full, test_all)


def test_a_slower_channel_is_not_a_dropout():
    """Position and velocity at 10 Hz in 50 Hz rows (NaN between): every segment keeps its start; the
    dropout rule measures each channel against its own sample interval."""
    g = generate([], stand="free", seed=5, duration_s=20.0)
    meas = {c: v.copy() for c, v in g.meas.items()}
    for c in ("x", "y", "z", "vx", "vy", "vz"):
        meas[c][np.arange(len(g.t_s)) % 5 != 0] = np.nan
    eng = Engine(GapData.from_arrays(g.t_s, g.delta, meas, stand="free"), P, dt=0.01)
    eng.set_segments(2.0)
    assert eng.seg_ok.all()
    meas["z"][(g.t_s > 8.0) & (g.t_s < 11.0)] = np.nan          # a real dropout still counts
    eng = Engine(GapData.from_arrays(g.t_s, g.delta, meas, stand="free"), P, dt=0.01)
    eng.set_segments(2.0)
    t0 = eng.t_grid[eng.starts]
    assert not eng.seg_ok[(t0 > 8.3) & (t0 < 10.7)].any() and eng.seg_ok[(t0 < 7.5) | (t0 > 11.5)].all()


def test_delay_is_a_shift_of_the_command(roll_log):
    eng = Engine(roll_log, P, dt=0.01)
    h = eng.h
    u3 = eng.inputs(Case(delay_s=3 * h))
    np.testing.assert_array_equal(u3[3:], eng.u_grid[:-3])
    u25 = eng.inputs(Case(delay_s=2.5 * h))
    np.testing.assert_allclose(u25[3:], 0.5 * (eng.u_grid[1:-2] + eng.u_grid[:-3]), atol=1e-15)


def test_first_and_second_order_servo_step_responses():
    t = np.arange(600) * 0.02
    d = np.zeros((600, 4))
    d[250:, 1] = 1e-3                                    # step at t = 5 s
    data = GapData.from_arrays(t, d, {"phi": np.zeros(600)}, stand="roll")
    eng = Engine(data, P, dt=0.01)
    k = np.arange(1, 100)
    i0 = int(round(5.0 / eng.h))
    # each RK4 step sees the servo output averaged over that step (the continuous response's mean)
    h, tau = eng.h, 0.05
    y1 = eng.inputs(Case(servo=[Lag1(tau)]))[i0 + k, 1] / 1e-3
    np.testing.assert_allclose(y1, 1.0 - tau / h * (np.exp(-k * h / tau) - np.exp(-(k + 1) * h / tau)), atol=1e-12)
    wn, z = 20.0, 0.5
    y2 = eng.inputs(Case(servo=[Lag2(wn, z)]))[i0 + k, 1] / 1e-3
    wd = wn * math.sqrt(1 - z * z)
    xg, wg = np.polynomial.legendre.leggauss(12)
    tt = (k[:, None] + 0.5 + 0.5 * xg[None, :]) * h                  # Gauss points inside each step
    exact = 1 - np.exp(-z * wn * tt) * (np.cos(wd * tt) + z / math.sqrt(1 - z * z) * np.sin(wd * tt))
    np.testing.assert_allclose(y2, exact @ wg / 2.0, atol=1e-10)


def test_rate_limited_servo_ramps_then_settles_like_its_lag():
    """servo_slew: a step far larger than rate * tau moves at exactly the rate limit, then (within the linear
    range) approaches like the first-order lag; with a loose limit it equals the plain lag to rounding."""
    t = np.arange(600) * 0.02
    d = np.zeros((600, 4))
    d[250:, 1] = 2e-3                                    # cyclic step 2 mm at t = 5 s
    d[250:, 3] = 0.2                                     # tail step 0.2 rad
    data = GapData.from_arrays(t, d, {"phi": np.zeros(600)}, stand="roll")
    eng = Engine(data, P, dt=0.01)
    i0 = int(round(5.0 / eng.h))
    tau, rate_c, rate_r = 0.02, 0.02, 1.0                # m/s, rad/s
    y = eng.inputs(Case(servo=[Slew1(tau, rate_c, rate_r)]))
    k = np.arange(1, 40)
    # slewing: 0.2 mm and 10 mrad per 10 ms step until the lag's own step (1 - a) * error falls below it; each
    # step sees the ramp's mean
    k5 = np.arange(5)
    np.testing.assert_allclose(y[i0 + k5, 1], rate_c * eng.h * (k5 + 0.5), rtol=1e-12)
    np.testing.assert_allclose(y[i0 + k5, 3], rate_r * eng.h * (k5 + 0.5), rtol=1e-12)
    assert np.all(np.diff(y[i0:i0 + 200, 1]) <= rate_c * eng.h + 1e-15)
    assert abs(y[i0 + 199, 1] - 2e-3) < 1e-9                # settled
    loose = eng.inputs(Case(servo=[Slew1(0.05, 1e3, 1e3)]))
    lag = eng.inputs(Case(servo=[Lag1(0.05)]))
    np.testing.assert_allclose(loose, lag, atol=1e-15)


def test_fit_recovers_a_delay_with_its_interval(roll_log):
    """Pseudo-measurements from an open-loop replay with a 47 ms delay plus white noise, refitted with 2 s
    multiple-shooting segments: the batched LM finds the delay and the 95 % interval covers it."""
    eng = Engine(roll_log, P, dt=0.01)
    eng.set_segments(None)                  # one continuous open-loop replay makes the "measurements"
    seg = np.arange(len(eng.starts))
    rows, pred = eng.predict([Case(delay_s=0.047)], seg)
    rng = np.random.default_rng(0)
    meas = eng.meas.copy()
    meas[rows] = pred[0] + rng.standard_normal(pred[0].shape) * np.array([0.003, 0.01])
    data = GapData.from_arrays(roll_log.t_s, roll_log.delta, {"phi": meas[:, 0], "p": meas[:, 1]}, stand="roll")
    eng = Engine(data, P, dt=0.01)
    eng.set_segments(2.0)
    seg = np.arange(len(eng.starts))
    c = ServoDelay()
    res = fit(lambda th: eng.residuals([Case(delay_s=float(x[0])) for x in th], seg), c.lo, c.hi, c.starts(),
              nch=2)
    assert res.theta[0] == pytest.approx(0.047, abs=0.003)
    assert abs(res.theta[0] - 0.047) <= res.ci95[0] + 1e-4
    assert 0 < res.ci95[0] < 0.01
    r0 = eng.residuals([Case()], seg)[0]
    assert res.cost < 0.5 * float(r0 @ r0)


def _at_chosen_window(eng: Engine, seg_len_s: float, rng) -> Engine:
    """Segments of seg_len_s, the floor, and the initial-state window chosen as the diagnosis chooses it (the
    floor then taken again through the chosen window), with the segment length held."""
    eng.set_segments(seg_len_s)
    eng.set_noise_weights(eng.noise_expectation(rng))
    if eng.choose_init_window(rng):
        eng.set_noise_weights(eng.noise_expectation(rng))
    return eng


def _noise_free_replay(g, scale: float, seg_len_s: float = 2.0) -> Engine:
    """The nominal replay of a noise-free log, weighted by the generator's sigmas x scale (so the noisy-channel
    initial-state fit is used): its residual is the initial-state fit's bias alone."""
    import dataclasses
    from heli_sitl.testing.generator.fly import NOISE
    data = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free")
    data = dataclasses.replace(data, noise={c: scale * NOISE[c] for c in g.meas})
    return _at_chosen_window(Engine(data, P, dt=0.01), seg_len_s, np.random.default_rng(3))


def _nominal_ms(eng: Engine) -> float:
    r = eng.residuals([Case()], np.nonzero(eng.seg_ok)[0])[0]
    return float(np.mean(r ** 2))


def test_the_initial_state_fit_bias_is_small_against_the_noise():
    """Each segment starts from a local cubic fit of the measurements; a window the flight's curvature outruns
    leaves a residual no noise explains. Known answer: a noise-free, effect-free free flight of the replay's own
    model leaves only that bias. At the window the engine chooses it must stay below a quarter of the noise-only
    floor (BIAS_SHARE: the "no effect" level is 1.5x the floor, the bias may use at most half of that margin,
    the rest is the realised cost's own spread) and below one noise variance, at 0.3 and at 2 deg. At 0.3 deg
    the long window's bias is 8.05 noise variances here (floor 3.0: the flight read "unexplained"), and the
    short window is chosen; at 2 deg the bias is (2/0.3)^2 times smaller in noise variances and the long window
    (less initial-state noise) is kept."""
    from heli_sitl.gap.engine import BIAS_SHARE, INIT_WINDOWS_S
    g = generate([], stand="free", seed=400, duration_s=40.0, noise_scale=0.0)
    lo, hi = _noise_free_replay(g, 1.0), _noise_free_replay(g, 2.0 / 0.3)
    assert lo.init_window == INIT_WINDOWS_S[1] and hi.init_window == INIT_WINDOWS_S[0]
    for eng in (lo, hi):
        bias = _nominal_ms(eng)
        assert bias < 1.0 and bias < BIAS_SHARE * eng.noise_ms, (eng.init_window, bias, eng.noise_ms)
    # the chosen long window's bias at 0.3 deg (not taken) is what the choice measured: well above its limit
    long_lo = lo.window_choice
    assert long_lo["extra_bias_long"] > 4.0 * BIAS_SHARE * long_lo["floor_long"]
    # the report says so (the long-window case is read back in test_report_round_trip)
    from heli_sitl.gap.report import init_window_dict, init_window_line
    iw = init_window_dict(lo)
    assert iw["taken"] == "short" and iw["window_s"] == [-INIT_WINDOWS_S[1][0], INIT_WINDOWS_S[1][1]]
    assert iw["extra_bias_long_ms"] == long_lo["extra_bias_long"] and iw["floor_taken_ms"] == lo.noise_ms
    assert iw["limit_ms"] == BIAS_SHARE * long_lo["floor_long"] and not iw["short_would_lose_segments"]
    assert f"{long_lo['extra_bias_long']:.2f} noise variances" in init_window_line(iw) and "is above" in \
        init_window_line(iw)
    # the bias scales as 1/sigma^2 (the same fit, the noise-free rows): the long window's at 2 deg is the 0.3 deg
    # one x (0.3/2)^2
    import dataclasses
    from heli_sitl.testing.generator.fly import NOISE
    data = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free")
    e1 = Engine(dataclasses.replace(data, noise={c: NOISE[c] for c in g.meas}), P, dt=0.01)
    e1.set_segments(2.0)
    assert _nominal_ms(hi) == pytest.approx(_nominal_ms(e1) * (0.3 / 2.0) ** 2, rel=0.05)


@pytest.mark.parametrize("scale", [2.0 / 0.3, 1.0])
def test_the_noise_floor_is_the_noise_only_expectation(scale):
    """The floor ("no effect" level, gap-above-noise shrink) against a Monte Carlo case whose answer is known: one
    noise-free effect-free free-flight trajectory of the replay's own model, R independent noise draws on it (the
    generator's sigmas x scale: 2 deg and 0.3 deg), and per draw the nominal model's real mean square over the
    scored rows, each log at the initial-state window the engine chooses for it. Their mean, less the chosen
    window's bias (the noise-free replay's mean square: the cross term has zero mean, the model being nearly
    linear in its initial state), is the noise-only expectation; the engine's estimate from each noisy log
    (re-drawn noise on top of the noise the log already carries, through the same window and fit) must agree
    with it within 3 combined standard errors. Counting the log's own noise twice would add the initial-state
    part once more (about 60 % of the floor here)."""
    import dataclasses
    from heli_sitl.testing.generator.fly import NOISE
    g = generate([], stand="free", seed=400, duration_s=40.0, noise_scale=0.0)
    from heli_sitl.gap.engine import INIT_WINDOWS_S
    bias = {}
    for w in INIT_WINDOWS_S:                          # each window's bias: the noise-free replay at that window
        e0 = _noise_free_replay(g, scale)
        e0.init_window = w
        e0.set_segments(2.0)
        bias[w] = _nominal_ms(e0)
    rng = np.random.default_rng(7)
    act, est = [], []
    for k in range(16):
        meas = {c: v + scale * NOISE[c] * rng.standard_normal(len(v)) for c, v in g.meas.items()}
        data = GapData.from_arrays(g.t_s, g.delta, meas, stand="free")
        # the sigmas the noise was drawn with: the floor is the expectation given sigma (the log's own estimate,
        # from second differences, reads ~6 % high at 0.3 deg, where the flight's own curvature is in them)
        data = dataclasses.replace(data, noise={c: scale * NOISE[c] for c in g.meas})
        eng = _at_chosen_window(Engine(data, P, dt=0.01), 2.0, np.random.default_rng(100 + k))
        act.append(_nominal_ms(eng) - bias[eng.init_window])
        est.append(eng.noise_ms)
    act, est = np.array(act), np.array(est)
    # paired over draws (a log and its own estimate share the window the log chose, which varies at 2 deg)
    se = float(np.std(est - act, ddof=1)) / math.sqrt(len(act))
    assert act.mean() > 1.8                         # the initial-state noise is a large part of the floor here
    assert abs(est.mean() - act.mean()) < 3.0 * se, (est.mean(), act.mean(), se, bias)
    # the comparison has the power to see the twice-counted floor (1 + 2 x the initial-state part: ~60 % high)
    assert 3.0 * se < 0.3 * act.mean()


def test_segment_length_is_the_predictability_horizon():
    """Free flight (unstable hover, integrating position): long segments are refused because re-drawing the
    sensor noise moves the prediction by more than 3 sigma; the longest length under that is chosen."""
    g = generate([], stand="free", seed=5, duration_s=41.0)
    free = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free")
    eng = Engine(free, P, dt=0.01)
    L, table = eng.choose_segment_length()
    assert L <= 3.0
    assert table[-1][0] == pytest.approx(L) and table[-1][1] < 3.0
    assert all(w >= 3.0 for _, w in table[:-1]) and len(table) >= 2
    # the noise floor: per channel the noise's own unit variance plus its effect through the initial states (the
    # cross term is below 0.5 %; 8 draws of ~1500 scored rows leave a sampling sd of ~1.3 %: 3 sd below 1 at most)
    assert np.all(eng.chan_ms >= 0.96) and eng.chan_ms.max() > 1.2
    assert eng.noise_ms == pytest.approx(np.mean(eng.chan_ms), rel=1e-12) and eng.noise_ms > 1.0
    # optional whitening (not the default: see docs/gap.md): a perfect model then leaves unit mean square
    eng.set_noise_weights(eng.chan_ms, whiten=True)
    assert eng.noise_ms == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(eng.chan_w, 1.0 / np.sqrt(eng.chan_ms))


# --------------------------------------------------------------------------------------------------------
# where: cross-correlation lag of a delay, bands
# --------------------------------------------------------------------------------------------------------
def test_residual_xcorr_peak_estimates_a_delay():
    from heli_sitl.gap.residuals import analyse
    g = generate(["servo_delay"], stand="roll", seed=6, duration_s=24.0)
    tau = g.truth["servo_delay"]["delay_s"]
    data = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="roll")
    eng = Engine(data, P, dt=0.01)
    eng.set_segments(3.0)
    w = analyse(eng)
    top = [x for x in w.xcorr if x["input"] == "delta_phi" and x["channel"] == "p"][0]
    assert 0.0 < top["peak_lag_s"] <= tau + 0.04
    assert abs(top["peak"]) > 0.3
    for c in eng.channels:
        assert sum(w.band_power[c]) == pytest.approx(1.0, abs=1e-9)
    assert w.rms_weighted["p"] > 2.0        # the delay shows well above the noise


def test_report_round_trip(tmp_path):
    """Diagnose, write the report, read diagnosis.json and gap.rrd back."""
    from rerun.chunk import RrdReader

    from heli_sitl.gap.diagnose import Diagnoser
    from heli_sitl.gap.report import write_report
    from heli_sitl.gap.residuals import analyse
    g = generate(["servo_delay"], stand="roll", seed=7, duration_s=20.0)
    data = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="roll")
    d = Diagnoser(data, P)
    dg = d.run()
    summ = write_report(d, dg, analyse(d.engine), tmp_path, source="roll.csv")
    js = json.loads((tmp_path / "diagnosis.json").read_text())
    assert js["named"] == dg.named and "servo_delay" in js["named"]
    assert js["effects"][0]["heldout_reduction"] > 0.5
    assert summ["shrink_pct"] == pytest.approx(dg.shrink_pct)
    md = (tmp_path / "report.md").read_text()
    assert "servo_delay" in md and "overlay.svg" in md
    # the replay's set-up read back: the initial-state window taken, what its choice measured, and the segment
    # ladder at that window, each equal to the engine's
    iw, wc = js["init_window"], d.engine.window_choice
    assert iw["window_s"] == [-d.engine.init_window[0], d.engine.init_window[1]]
    assert tuple(wc["window_s"]) == tuple(d.engine.init_window) and iw["taken"] == "long"
    assert iw["extra_bias_long_ms"] == wc["extra_bias_long"] and iw["floor_long_ms"] == wc["floor_long"]
    assert iw["pred_diff_ms"] == wc["pred_diff_ms"] and iw["noise_part_ms"] == wc["noise_part"]
    assert iw["chosen_at_segment_s"] == wc["seg_len_s"] and iw["floor_taken_ms"] == d.engine.noise_ms
    assert iw["extra_bias_long_ms"] == pytest.approx(iw["pred_diff_ms"] - iw["noise_part_ms"], rel=1e-12)
    assert js["segment_choice"] == [list(r) for r in dg.seg_table] and dg.seg_table
    assert js["segment_length_s"] == d.engine.seg_len_s
    line = [ln for ln in md.splitlines() if ln.startswith("Initial-state fit window")]
    assert len(line) == 1 and f"{wc['extra_bias_long']:.2f} noise variances" in line[0]
    for L, worst in dg.seg_table:
        assert f"| {L:.3g} | {worst:.2f} |" in md
    ht = (tmp_path / "report.html").read_text()
    assert f"{wc['extra_bias_long']:.2f} noise variances" in ht and f"<td>{dg.seg_table[-1][1]:.2f}</td>" in ht
    import xml.etree.ElementTree as ET
    assert ET.parse(tmp_path / "overlay.svg").getroot().tag.endswith("svg")
    assert (tmp_path / "overlay.svg").stat().st_size > 5000
    r = RrdReader(str(tmp_path / "gap.rrd"))
    seg = np.arange(len(d.engine.starts))
    n_pred = len(d.engine._rows(seg)[0])
    for ent in ("/gap_nominal/phi", "/gap_corrected/p", "/gap_measured/phi"):
        chunks = r.stream().filter(content=ent, has_timeline="sim_time").to_chunks()
        n = sum(c.num_rows for c in chunks)
        assert n == (n_pred if "measured" not in ent else len(data.t_s))


def test_jittered_time_stamps_replay(roll_log):
    """Rows need not be uniform: with +-20 % jitter (the command held per row) the replay still matches."""
    rng = np.random.default_rng(9)
    t = roll_log.t_s + rng.uniform(-0.004, 0.004, roll_log.t_s.size)
    t[0] = 0.0
    g = generate([], stand="roll", seed=4, duration_s=16.0, noise_scale=0.0)
    # re-sample the noise-free log at the jittered times (linear interpolation of the outputs)
    meas = {c: np.interp(t, g.t_s, v) for c, v in g.meas.items()}
    data = GapData.from_arrays(t, g.delta, meas, stand="roll")
    eng = Engine(data, P, dt=0.01)
    assert eng.every == 1
    eng.set_segments(2.0)
    _, r, _ = eng.residual_rows(Case(), np.arange(len(eng.starts)))
    assert np.sqrt(np.nanmean(r[:, 0] ** 2)) < 0.05 * np.nanstd(eng.meas[:, 0])


def test_cli_end_to_end(tmp_path, capsys):
    g = generate(["input_offset"], stand="pitch", seed=21, duration_s=20.0)
    path = g.write(tmp_path / "pitch.csv")
    rc, out = _run_cli(["gap", str(path), "--report", str(tmp_path / "rep")], capsys)
    assert rc == 0, out
    assert "which: input_offset" in out
    js = json.loads((tmp_path / "rep" / "diagnosis.json").read_text())
    assert js["verdict"] == "effect" and js["named"][0] == "input_offset"
    # the window taken, as the report has it
    a, b = js["init_window"]["window_s"]
    assert f"initial states: Initial-state fit window [{a:+.3g}, {b:+.3g}] s ({js['init_window']['taken']})" in out
    off = js["effects"][0]["params"]["d_delta_theta_m"]
    assert off["value"] == pytest.approx(g.truth["input_offset"]["offset"][2], rel=0.2)


def test_frequency_response_misfit_tells_a_delay_from_a_lag():
    """The tie-break statistic: residual power coherent with the commanded response. Analytic: a residual that
    is half the response leaves exactly 1/4 of its power; white noise leaves ~1/K of its own. Physics: the
    response of a 60 ms delay is fitted by the delay (nothing coherent left) and not by a first-order lag of the
    same low-frequency phase (tau = 60 ms): the lag's gain roll-off leaves a coherent residual, many jackknife
    standard errors above the delay's."""
    from scipy import signal as sps

    from heli_sitl.gap.diagnose import Diagnoser
    rng = np.random.default_rng(3)
    K, L, fs = 24, 100, 50.0
    segk = np.repeat(np.arange(K), L)
    s = rng.standard_normal((K * L, 1))
    S = Diagnoser._spec(s, segk)
    assert S.shape == (K, L // 2, 1)
    R_half = Diagnoser._spec(0.5 * s, segk)
    assert Diagnoser.fr_misfit_of(S, R_half) == pytest.approx(0.25 * np.sum(np.abs(S) ** 2), rel=1e-12)
    R_noise = Diagnoser._spec(rng.standard_normal((K * L, 1)), segk)
    assert Diagnoser.fr_misfit_of(S, R_noise) < 3.0 / K * np.sum(np.abs(R_noise) ** 2)
    # a band-limited command through a 60 ms delay (3 samples) is the "measured" response
    u = sps.lfilter(*sps.butter(2, 8.0 / (fs / 2)), rng.standard_normal(K * L + 50))
    tau = 0.06
    nom = u[50:].reshape(K, L)
    meas = u[50 - 3:-3].reshape(K, L)
    a = np.exp(-1.0 / (fs * tau))
    lag = sps.lfilter([1 - a], [1, -a], u)[50:].reshape(K, L)
    noise = 0.02 * rng.standard_normal((K, L))
    col = lambda x: x.reshape(-1, 1)
    S = Diagnoser._spec(col(nom), segk)
    R_delay = Diagnoser._spec(col(meas + noise - meas), segk)       # the delay hypothesis predicts meas exactly
    R_lag = Diagnoser._spec(col(meas + noise - lag), segk)
    assert Diagnoser.fr_misfit_of(S, R_lag) > 10 * Diagnoser.fr_misfit_of(S, R_delay)
    assert Diagnoser.fr_z(S, R_lag, R_delay) > 3.0
    assert Diagnoser.fr_z(S, R_delay, R_lag) < -3.0


def test_no_further_effect_is_sought_within_the_noise_floor():
    """Once the held-out mean square is within the "no effect" level (1.5x the noise floor) the search stops:
    one round only, so noise and model-form residue cannot be named as a second effect."""
    from heli_sitl.gap.diagnose import NOISE_LEVEL
    g = generate(["input_offset"], stand="pitch", seed=13, duration_s=24.0)
    dg = diagnose(GapData.from_arrays(g.t_s, g.delta, g.meas, stand="pitch"), P)
    assert dg.groups[0][0] == "input_offset"
    assert dg.test_cost_final <= NOISE_LEVEL * dg.noise_ms * dg.n_test_obs
    assert len(dg.rounds) == 1 and len(dg.accepted) == 1
