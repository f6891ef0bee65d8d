"""The gap diagnosis on logs of the second truth source (benchmarks/truth2: the paper written apart from
heli_sitl), claims only with evidence, no named effect at a search bound, delay and latency as one group, and
what a log could have detected. Seeds are from the tuning half (the report half is for bench_gap.py's figures)."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.truth2 import generate as generate2  # noqa: E402
from benchmarks.truth2 import model as t2  # noqa: E402
from heli_sitl.gap.data import GapData  # noqa: E402
from heli_sitl.gap.diagnose import diagnose  # noqa: E402
from heli_sitl.logs.flightlog import read_flight_log  # noqa: E402
from heli_sitl.params import load_params  # noqa: E402

P = load_params()


def _diag(tmp_path, effects, stand, seed, noise="low", dur=None, params=None):
    g = generate2(list(effects), stand=stand, seed=seed, noise=noise, duration_s=dur)
    data = GapData.from_log(read_flight_log(g.write(tmp_path / f"{stand}_{seed}_{noise}.csv")))
    return g, diagnose(data, params or P)


def _bounded(dg):
    """(candidate, parameter) pairs of the final model fitted at a search bound."""
    return [(c.name, p.name) for c, th in dg.parts for p, v in zip(c.params, th) if p.at_search_bound(float(v))]


def test_truth2_hover_derivatives_match_heli_sitl():
    """Cross-check of two implementations at hover: the trim is an equilibrium of truth2, and its control
    derivatives (thrust per delta_o, roll moment per delta_phi, yaw moment per delta_psi, yaw damping) equal the
    ones heli_sitl's model computes from the same Table III (the truth is calibrated there; forms differ away)."""
    from heli_sitl.model import SimOptions, derivative
    from heli_sitl.params import to_vector
    from heli_sitl.sim import hover_trim
    from heli_sitl.state import S
    pv = t2.build_params()
    for stand, code in (("free", 0), ("yaw", 3)):
        x, u = t2.hover_trim(pv, stand, -1.5)
        dx = np.zeros(t2.NX)
        t2.deriv(x, u, pv, code, np.zeros(3), dx)
        acc = [dx[i] for i in (t2.VX, t2.VY, t2.VZ, t2.P, t2.Q, t2.R)]
        assert np.max(np.abs(acc)) < 1e-9, (stand, acc)
    x, u = t2.hover_trim(pv, "free", -1.5)
    opt = SimOptions(flybar="averaged", stand="free", ground=False)
    hs = hover_trim(P, opt, z=-1.5)
    assert abs(u[0] - hs.delta[0]) < 0.02 * hs.delta[0]
    assert abs(u[3] - hs.delta[3]) < 0.02 * hs.delta[3]

    def d_t2(i_out, k_in, e, code=0, state=None):
        xa = x.copy()
        ua, ub = u.copy(), u.copy()
        if state is None:
            ua[k_in] += e
            ub[k_in] -= e
            xb = x
        else:
            xa[state] += e
            xb = x.copy()
            xb[state] -= e
            ua = ub = u
        da, db = np.zeros(t2.NX), np.zeros(t2.NX)
        t2.deriv(xa, ua, pv, code, np.zeros(3), da)
        t2.deriv(xb, ub, pv, code, np.zeros(3), db)
        return (da[i_out] - db[i_out]) / (2 * e)

    pvh = to_vector(P)

    def d_hs(name, k_in, e, state=None):
        xa, xb = hs.state.copy(), hs.state.copy()
        ua, ub = hs.delta.copy(), hs.delta.copy()
        if state is None:
            ua[k_in] += e
            ub[k_in] -= e
        else:
            xa[S[state]] += e
            xb[S[state]] -= e
        return (derivative(pvh, opt, xa, ua)[0][S[name]] - derivative(pvh, opt, xb, ub)[0][S[name]]) / (2 * e)

    # thrust per delta_o acts through eq. 19 (theta_o); compare the static blade-pitch route: r' per delta_psi,
    # r' per r (yaw damping); p' per delta_phi (direct Bell input)
    for t2_out, name, k, e, st_t2, st_hs in ((t2.R, "r", 3, 1e-4, None, None), (t2.R, "r", None, 1e-3, t2.R, "r"),
                                             (t2.P, "p", 1, 1e-6, None, None)):
        a = d_t2(t2_out, k, e, state=st_t2)
        b = d_hs(name, k, e, state=st_hs)
        assert abs(a - b) < 0.01 * abs(b), (name, k, a, b)


@pytest.mark.slow
@pytest.mark.parametrize("stand,seed,noise", [("roll", 3, "low"), ("yaw", 4, "high"), ("free", 5, "low")])
def test_effect_free_truth2_logs_get_no_named_effect(tmp_path, stand, seed, noise):
    """The second source's effect-free logs carry a small model-form gap; the answer must be "no effect"
    or "unexplained", never an effect."""
    _, dg = _diag(tmp_path, (), stand, seed, noise)
    assert dg.verdict in ("no effect", "unexplained"), (dg.answer, [(f.candidate, f.gain) for f in dg.rounds[0][:3]])
    assert dg.named == []


@pytest.mark.slow
def test_no_named_effect_has_a_parameter_at_a_search_bound(tmp_path):
    """A nominal model whose roll inertia is 6x too large needs a re-fit scale below the search bound (0.25): the
    re-fit must not be named with its scale pinned there; the answer says so ("unexplained (best candidate ... at
    its bound)") or names something fitted inside its bounds."""
    wrong = P.replace(i_xx_kg_m2=6.0 * P.i_xx_kg_m2)
    _, dg = _diag(tmp_path, (), "roll", 6, "low", dur=30.0, params=wrong)
    assert _bounded(dg) == []
    assert all(not f.at_bound for f in dg.accepted)
    assert dg.verdict == "effect" or "at its bound" in dg.answer or dg.at_bound_best == ""
    if dg.verdict != "effect":
        assert dg.verdict == "unexplained" and "nominal_refit" in dg.answer, dg.answer


@pytest.mark.slow
def test_delay_and_latency_are_named_as_one_group(tmp_path):
    """A sensor latency (a 1 ms state history) is named together with the servo delay, flagged: nothing in
    (command, measurement) data separates them."""
    g, dg = _diag(tmp_path, ("sensor_latency",), "roll", 7, "low")
    assert dg.verdict == "effect"
    assert {"servo_delay", "sensor_latency"} <= set(dg.groups[0]), dg.groups
    assert any({a, b} == {"servo_delay", "sensor_latency"} for a, b, _ in dg.ambiguous)
    f = [f for f in dg.accepted if f.effect in ("servo_delay", "sensor_latency")][0]
    assert abs(float(f.theta[0]) - g.truth["sensor_latency"]["latency_ms"] * 1e-3) < 0.01
    assert _bounded(dg) == []


@pytest.mark.slow
def test_detectable_sizes_grow_with_the_noise(tmp_path):
    """At the paper's 2 deg noise the smallest delay, lag and inertia change the log could show are larger than
    at 0.3 deg, and finite; an effect-free answer says them."""
    _, lo = _diag(tmp_path, (), "pitch", 8, "low")
    _, hi = _diag(tmp_path, (), "pitch", 8, "high")
    for k in ("servo_delay_s", "servo_lag_s", "inertia_change"):
        assert math.isfinite(lo.detectable[k]) and lo.detectable[k] > 0
        assert hi.detectable[k] > 1.5 * lo.detectable[k], (k, lo.detectable, hi.detectable)
    assert any("smallest effects" in n for n in hi.notes)


def test_truth2_bad_arguments_are_one_line_errors():
    for kw in ({"stand": "heave"}, {"noise": "loud"}, {"effects": ["gremlin"]}, {"effects": ["wind"], "stand": "roll"}):
        with pytest.raises(ValueError) as e:
            generate2(**kw)
        assert "\n" not in str(e.value) and "truth2" in str(e.value)


def test_bench_gap_bad_noise_level_exits_2(capsys):
    from benchmarks import bench_gap
    assert bench_gap.main(["--noise", "loud", "--seeds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "loud" in err


def test_bench_gap_bad_label_and_empty_score_folder_exit_2(capsys, tmp_path):
    from benchmarks import bench_gap
    assert bench_gap.main(["--only", "gremlin", "--seeds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "gremlin" in err
    assert bench_gap.main(["--score", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no per-log results" in err


def test_bench_gap_scores_whole_seeds_and_compares_runs(tmp_path, capsys):
    """A run cut off part-way: --score keeps only the seeds whose every log finished (per source and noise), and
    --same-as counts a log whose answer moved."""
    import json
    from benchmarks import bench_gap
    jobs = bench_gap.truth2_jobs([1000], ["low"], 30.0, 40.0, "")
    rs = []
    for src, eff, stand, seed, *_ in jobs:
        lab = list(eff)
        rs.append({"source": src, "labels": lab, "effects": lab, "stand": stand, "seed": seed, "noise": "low",
                   "verdict": "unexplained", "answer": "unexplained", "named": [], "groups": [], "ambiguous": [],
                   "shrink": 0.0, "gap_shrink": 0.0, "remaining_gap": 0.0, "seg": 3.0, "time_s": 1.0, "fits": [],
                   "named_at_bound": [], "detectable": {}, "nominal_over_floor": 1.0, "truth": {}})
    extra = dict(rs[0], seed=rs[0]["seed"] + 1)                    # one log of seed 1001: a partial seed
    (tmp_path / "results").mkdir()
    for r in rs + [extra]:
        (tmp_path / "results" / (bench_gap.log_name(r) + ".json")).write_text(json.dumps(r))
    assert bench_gap.score_folder(tmp_path) == 0
    out = capsys.readouterr().out
    assert f"truth2 low seed 1000: {len(jobs)}/{len(jobs)} logs" in out
    assert "truth2 low seed 1001: 1/" in out and "(partial: left out)" in out
    assert f"scored: {len(jobs)} logs of whole seeds" in out
    assert bench_gap.same_as(rs, tmp_path) == 0
    moved = [dict(rs[0], answer="servo_delay")] + rs[1:]
    assert bench_gap.same_as(moved, tmp_path) == 1
