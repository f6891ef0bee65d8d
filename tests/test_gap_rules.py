"""The evidence rules (docs/gap.md, section 3b), each with the numbers it must give: parameters a log cannot see
are held at their null value (not fitted to a search bound), the evidence statistic, and what a log could have
detected. Seeds are from the tuning half (bench_gap.py's report half is for the quoted figures)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from heli_sitl.gap import diagnose as dmod  # noqa: E402
from heli_sitl.gap.data import GapData  # noqa: E402
from heli_sitl.gap.diagnose import Diagnoser  # noqa: E402
from heli_sitl.testing.generator import generate  # noqa: E402
from heli_sitl.logs.flightlog import read_flight_log  # noqa: E402
from heli_sitl.params import load_params  # noqa: E402

P = load_params()


def _bounded(dg):
    return [(c.name, p.name) for c, th in dg.parts for p, v in zip(c.params, th) if p.at_search_bound(float(v))]


@pytest.mark.slow
def test_a_sensor_bias_the_stand_cannot_see_is_held_not_fitted(tmp_path):
    """On the roll stand a roll-angle bias is removed from the initial state and added back to the prediction: the
    prediction does not change, so the parameter has no gradient and used to drift to its +-0.5 rad search bound,
    which withheld the whole candidate ("unexplained (best candidate sensor_bias at its bound)"). It is held at 0;
    the rate bias, which the roll damping makes visible, is fitted and named."""
    g = generate(["sensor_bias"], stand="roll", seed=100, duration_s=30.0)
    data = GapData.from_log(read_flight_log(g.write(tmp_path / "bias_roll.csv")))
    d = Diagnoser(data, P)
    dg = d.run()
    assert ("sensor_bias", ("bias_phi",)) in d.pinned, d.pinned
    assert dg.groups and dg.groups[0] == ["sensor_bias"], dg.answer
    fit = dg.accepted[0]
    assert fit.param_names == ("bias_p",)
    true_p = g.truth["sensor_bias"]["bias"]["p"]
    assert abs(float(fit.theta[0]) - true_p) < 0.002, (fit.theta, true_p)
    assert _bounded(dg) == []
    assert any("bias_phi held at no effect" in n for n in dg.notes)


def test_evidence_statistic_on_segment_costs_of_unequal_size():
    """A right effect removes each segment's gap by a similar factor; when one manoeuvre segment holds most of the
    gap, the differences' t statistic is set by that segment (below 2 here although every segment improved), the
    log ratios' is not. A candidate that only reshuffles noise passes neither."""
    rng = np.random.default_rng(3)
    floor = 200.0 + rng.normal(0.0, 5.0, 10)
    gap = floor * np.array([2.0, 5.0, 1.0, 100.0, 3.0, 8.0, 2.0, 30.0, 4.0, 2.0])   # 1-100 x the floor
    before = floor + gap
    after = floor + 0.1 * gap
    d = before - after
    t_diff = d.mean() / (d.std(ddof=1) / np.sqrt(len(d)))
    assert t_diff < 2.0
    z = dmod._evidence_z(before, after)
    assert z > 2.0 * dmod._z_two(dmod.EVIDENCE_Z), z
    noise_only = floor * np.exp(rng.normal(0.0, 0.02, 10))
    assert dmod._evidence_z(floor, noise_only) < dmod._z_two(dmod.EVIDENCE_Z)


def test_three_tests_are_judged_at_a_third_of_the_level_each():
    """Bonferroni: the largest of three tests at the one-sided level of 2 standard errors (2.28 %) needs 2.43 each
    (2.28 for two); at 4 standard errors, 4.25."""
    assert dmod.N_TESTS == 3
    assert dmod._z_two(2.0) == pytest.approx(2.4284, abs=1e-3)
    assert dmod._z_two(2.0, 2) == pytest.approx(2.2776, abs=1e-3)
    assert dmod._z_two(4.0) == pytest.approx(4.2528, abs=1e-3)


def test_an_effect_seen_in_a_few_segments_is_evidence():
    """Ground effect near the ground, a lag in the manoeuvres: the hypothesis changes the prediction in two of nine
    held-out segments and leaves the others alone. Both segment t statistics stay below the level (seven segments
    of scatter about zero); the slope of the residual on the prediction change (cluster-robust over the segments)
    is far above it. A prediction change unrelated to the residual is no evidence."""
    rng = np.random.default_rng(5)
    K, n, nch = 9, 90, 2
    segk = np.repeat(np.arange(K), n)
    noise = rng.standard_normal((K * n, nch))
    delta = np.zeros((K * n, nch))
    t = np.arange(n) / 50.0
    for k in (2, 6):
        delta[segk == k] = 3.0 * np.column_stack([np.sin(4 * t), np.cos(3 * t)])
    r_after = noise
    r_before = noise + delta
    cost = lambda r: np.bincount(segk, weights=np.sum(r * r, axis=1), minlength=K)   # noqa: E731
    c0, c1 = cost(r_before), cost(r_after)
    level = dmod._z_two(dmod.EVIDENCE_Z)
    assert dmod._evidence_z(c0, c1) < level                  # the two segment tests alone
    assert dmod._evidence_z(c0, c1, r_before, r_after, segk) > 2.0 * level
    # a hypothesis whose change has nothing to do with the residual: no evidence however large the change
    unrelated = r_before - 0.5 * rng.standard_normal((K * n, nch))
    assert dmod._evidence_z(c0, cost(unrelated), r_before, unrelated, segk) < level


@pytest.mark.slow
def test_a_lag_of_the_cyclic_servos_alone_is_named_in_truth2_free_flight(tmp_path):
    """A lag of one servo group: a 44 ms first-order lag of truth2's two cyclic servos (free flight, tuning seed
    701) used to read "unexplained" at 3.8x the noise level (evidence 1.6 standard errors: one manoeuvre segment
    held most of the gap). It is named servo_bandwidth first, by the cyclic-only lag, with tau within 5 ms."""
    from benchmarks.truth2 import generate as generate2
    g = generate2(["cyclic_lag"], stand="free", seed=701, duration_s=40.0, noise="low")
    dg = Diagnoser(GapData.from_log(read_flight_log(g.write(tmp_path / "cyc.csv"))), P).run()
    assert dg.groups and dg.groups[0][0] == "servo_bandwidth", dg.answer
    f = dg.accepted[0]
    assert f.candidate in ("servo_lag1_cyclic", "servo_slew_cyclic"), f.candidate
    assert abs(float(f.theta[0]) - 1e-3 * g.truth["cyclic_lag"]["tau_ms"]) < 0.005, (f.theta, g.truth)
    assert _bounded(dg) == []


def test_the_low_snr_reading_credits_only_a_no_effect_with_a_larger_stated_size():
    """bench_gap's low-SNR reading (benchmarks/truth2/lowsnr.py): a "no effect" on a 40 ms delay log counts only
    when the stated detectable delay is above 40 ms; never an "unexplained", a wrong name, or an effect without a
    stated size of its form."""
    from benchmarks.truth2.lowsnr import credited, true_sizes
    base = {"source": "truth2", "labels": ["servo_delay"], "stand": "roll", "verdict": "no effect",
            "truth": {"servo_delay": {"delay_ms": 40.0}}, "detectable": {"servo_delay_s": 0.055}}
    assert credited(base)
    assert not credited({**base, "detectable": {"servo_delay_s": 0.035}})
    assert not credited({**base, "detectable": {}})
    assert not credited({**base, "verdict": "unexplained"})
    assert not credited({**base, "verdict": "effect"})
    assert not credited({**base, "labels": []})
    # an inertia scaled by 0.7 is a factor 1.43: the stated (up or down) change must exceed 43 %, per axis in free
    # flight
    inert = {"source": "truth2", "labels": ["inertia"], "stand": "free", "verdict": "no effect",
             "truth": {"inertia": {"scale": 0.7, "which": "iyy"}},
             "detectable": {"inertia_change": 0.2, "inertia_change_yy": 0.5}}
    assert true_sizes("truth2", "inertia", inert["truth"], "free") == {"inertia_change_yy": pytest.approx(3 / 7)}
    assert credited(inert)
    assert not credited({**inert, "detectable": {"inertia_change": 0.5, "inertia_change_yy": 0.4}})
    # heli_sitl's generator: latency in seconds, the inertia factor on all three axes
    assert true_sizes("heli", "sensor_latency", {"sensor_latency": {"latency_s": 0.05}}, "free") == {
        "servo_delay_s": 0.05}
    assert true_sizes("heli", "param_off", {"param_off": {"inertia_factor": 1.4}}, "pitch") == {
        "inertia_change": pytest.approx(0.4)}
    # no stated size of the form: no credit
    assert true_sizes("truth2", "servo_2nd", {"servo_2nd": {"wn_rad_s": 30.0, "zeta": 0.6}}, "roll") == {}
    assert true_sizes("truth2", "wind", {"wind": {"wind_n": 2.0}}, "free") == {}


@pytest.mark.slow
def test_detectable_sizes_per_inertia_axis_dead_zone_and_wind(tmp_path):
    """The stated detectable sizes of a truth2 effect-free free-flight log (tuning seed 5): one inertia axis alone
    is a smaller change than all three together, so its detectable factor is at least as large; the dead zones
    and the steady wind are stated inside their ladders."""
    from benchmarks.truth2 import generate as generate2
    g = generate2([], stand="free", seed=5, duration_s=40.0, noise="low")
    d = Diagnoser(GapData.from_log(read_flight_log(g.write(tmp_path / "free.csv"))), P)
    det = d.detectable(d.cost([], d.test))
    assert {"servo_delay_s", "servo_lag_s", "inertia_change", "inertia_change_xx", "inertia_change_yy",
            "inertia_change_zz", "deadband_cyclic_m", "deadband_tail_rad", "wind_m_s"} <= set(det), det
    for ax in ("xx", "yy", "zz"):
        assert det[f"inertia_change_{ax}"] >= det["inertia_change"], det
    assert 0.0 < det["wind_m_s"] < 15.0
    assert 0.0 < det["deadband_cyclic_m"] < 1.5e-3 and 0.0 < det["deadband_tail_rad"] < 0.064
    assert 0.0 < det["servo_delay_s"] < 0.05, det


def test_a_latency_takes_its_initial_state_from_a_window_about_its_own_time():
    """Under a sensor latency tau the state at t0 is what was measured at t0 + tau: its initial-state fit must be
    the one the measurement-time hypothesis would make about t0 + tau (the window shifted with it), so that the
    initial state's noise does not depend on tau. Evaluating the tau = 0 fit later instead moved the point towards
    its window's centre, the initial-state noise variance fell by a quarter at 65 ms, and at 2 deg noise a
    latency lowered the held-out cost of any log. Check: a log whose measurements are those of another, 3 rows
    (60 ms) later, gives at tau = 0 the initial states the first gives at tau = 60 ms."""
    from heli_sitl.gap.candidates import Case
    from heli_sitl.gap.engine import Engine
    rng = np.random.default_rng(5)
    n, k = 1500, 3
    t = np.arange(n) * 0.02
    d = np.tile([0.5, 0.0, 0.0, 0.0], (n, 1))
    phi = 0.05 * np.sin(0.7 * t) + rng.normal(0.0, 0.02, n)      # noisy: the smoothing fit, not interpolation
    p = 0.035 * np.cos(0.7 * t) + rng.normal(0.0, 0.05, n)
    a = Engine(GapData.from_arrays(t, d, {"phi": phi, "p": p}, stand="roll"), P, dt=0.01)
    b = Engine(GapData.from_arrays(t[:-k], d[:-k], {"phi": phi[k:], "p": p[k:]}, stand="roll"), P, dt=0.01)
    a.set_segments(3.0)
    b.set_segments(3.0)
    assert not a.quiet.any()
    seg = np.arange(min(len(a.starts), len(b.starts)) - 1)
    u = a.inputs(Case())
    xa = a.initial_states(Case(latency_s=k * 0.02), seg, u, a.options)
    xb = b.initial_states(Case(), seg, b.inputs(Case()), b.options)
    from heli_sitl.state import S
    for name in ("phi", "p"):
        np.testing.assert_allclose(xa[:, S[name]], xb[:, S[name]], rtol=0, atol=1e-9)


def test_the_delay_latency_pair_is_ordered_by_the_stated_rule():
    """Servo delay and sensor latency are the same system in (command, measurement) data, so their order in a
    named group is a stated rule: the servo delay first unless the latency's held-out cost is lower beyond the
    structural tie rule (paired over segments and TIE_STRUCTURAL relative); other members keep their place."""
    from types import SimpleNamespace as NS
    rng = np.random.default_rng(2)
    base = 100.0 + rng.normal(0.0, 10.0, 12)

    def item(effect, cand, scale):
        return (NS(effect=effect, candidate=cand, test_cost=float((base * scale).sum())), None, None)

    def order(lat_scale, first="sensor_latency"):
        fits = {"sensor_latency": item("sensor_latency", "sensor_latency", lat_scale),
                "servo_delay": item("servo_delay", "servo_delay", 1.0),
                "servo_bandwidth": item("servo_bandwidth", "servo_lag1", 1.02)}
        seq = [first] + [e for e in ("servo_bandwidth", "sensor_latency", "servo_delay") if e != first]
        tied = [fits[e] for e in seq]
        seg_cost = {f[0].candidate: base * (lat_scale if f[0].effect == "sensor_latency" else
                                            1.02 if f[0].effect == "servo_bandwidth" else 1.0) for f in tied}
        return [f[0].effect for f in dmod._delay_pair_first(tied, seg_cost)]

    # equal costs (the latency is replayed as the delay): the servo delay goes first
    assert order(1.0) == ["servo_delay", "sensor_latency", "servo_bandwidth"]
    # lower by 10 %: within the structural tie (15 %), still the convention
    assert order(0.90)[0] == "servo_delay"
    # lower by 30 % and significantly: the data's order stays
    assert order(0.70) == ["sensor_latency", "servo_bandwidth", "servo_delay"]
    # a group led by something else is left as it is
    assert order(1.0, first="servo_bandwidth")[0] == "servo_bandwidth"


def test_a_sensor_latency_is_replayed_as_the_servo_delay_of_the_same_tau():
    """y(t) = x(t - tau) of x' = f(x, u(t)) is z' = f(z, u(t - tau)) for the measured state z: the latency
    candidate's hypothesis is the servo delay's, so the two leave the same held-out cost on any log."""
    from heli_sitl.gap.candidates import SensorLatency, ServoDelay, build_case
    g = generate(["sensor_latency"], stand="roll", seed=104, duration_s=20.0)
    d = Diagnoser(GapData.from_arrays(g.t_s, g.delta, g.meas, stand="roll"), P)
    th = np.array([0.05])
    c_lat = build_case([(SensorLatency(), th)], d.engine.ctx)
    c_del = build_case([(ServoDelay(), th)], d.engine.ctx)
    assert c_lat.latency_s == 0.0 and c_lat.delay_s == pytest.approx(0.05)
    assert d.cost([(SensorLatency(), th)], d.test) == d.cost([(ServoDelay(), th)], d.test)
    assert c_del.delay_s == c_lat.delay_s
