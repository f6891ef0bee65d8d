"""Issue 12's evidence rules, each with the numbers it must give: parameters a log cannot see are held at their null
value (not fitted to a search bound), the evidence statistic, and what a log could have detected. Seeds are from
the tuning half (bench_gap.py's report half is for the quoted figures)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from heli_sitl.gap import diagnose as dmod  # noqa: E402
from heli_sitl.gap.data import GapData  # noqa: E402
from heli_sitl.gap.diagnose import Diagnoser  # noqa: E402
from heli_sitl.gap.generator import generate  # noqa: E402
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


def test_two_tests_are_judged_at_half_the_level_each():
    """Bonferroni: the larger of two tests at the one-sided level of 2 standard errors (2.28 %) needs 2.28 each;
    at 4 standard errors, 4.16."""
    assert dmod._z_two(2.0) == pytest.approx(2.2776, abs=1e-3)
    assert dmod._z_two(4.0) == pytest.approx(4.1611, abs=1e-3)
