"""heli-sitl sweep (Table II parameters over a design, docs/scale.md): the design, batched flights against
`run`, tables, bad input."""
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.special import ndtr

from heli_sitl.cli import main as cli_main
from heli_sitl.missions import load_mission, run_mission
from heli_sitl.params import load_params
from heli_sitl.sweep import (Axis, Plan, SweepError, _with_overrides, draw_samples, fly_chunk, make_axes,
                             parse_vary, run_in_process, unit_design)

FIG14 = Path(__file__).resolve().parent.parent / "missions" / "fig14_angle_reversal.toml"
P = load_params()


def test_table2_axes_are_the_papers_standard_deviations():
    axes = {a.name: a for a in make_axes(P, "table2")}
    # Table II: I_xx 0.137 +- 0.0228, I_yy 0.221 +- 0.0478, K_6 5760 +- 302 (params/ikarus_eco.toml [uncertainty])
    assert (axes["i_xx_kg_m2"].a, axes["i_xx_kg_m2"].b) == (0.137, 0.0228)
    assert (axes["i_yy_kg_m2"].a, axes["i_yy_kg_m2"].b) == (0.221, 0.0478)
    assert (axes["k6_per_s2"].a, axes["k6_per_s2"].b) == (5760.0, 302.0)
    assert len(axes) == 9
    # a --vary range replaces that parameter's Table II axis
    ax2 = {a.name: a for a in make_axes(P, "table2", "uniform", ["i_xx_kg_m2=0.12:0.16"])}
    assert ax2["i_xx_kg_m2"].kind == "range" and ax2["i_yy_kg_m2"].kind == "uniform"


def test_sample_distributions():
    n = 20000
    normal = Axis("i_yy_kg_m2", "normal", 0.221, 0.0478)
    uni = Axis("i_yy_kg_m2", "uniform", 0.221, 0.0478)
    v = draw_samples([normal, uni], n, "random", 3)
    assert abs(v[:, 0].mean() - 0.221) < 4 * 0.0478 / math.sqrt(n)
    assert abs(v[:, 0].std() / 0.0478 - 1) < 0.03               # truncation at 4 sigma: -0.1 % of sigma
    assert np.all(np.abs(v[:, 0] - 0.221) <= 4 * 0.0478)
    assert abs(v[:, 1].std() / 0.0478 - 1) < 0.03
    assert np.all(np.abs(v[:, 1] - 0.221) <= math.sqrt(3) * 0.0478)
    # the truncated normal puts ndtr(-1) of its mass below mean - sigma (less the 4-sigma tail)
    frac = np.mean(v[:, 0] < 0.221 - 0.0478)
    assert abs(frac - (ndtr(-1) - ndtr(-4)) / (1 - 2 * ndtr(-4))) < 0.01


def test_lhs_and_grid_designs():
    axes = [Axis("a", "range", 0, 1), Axis("b", "range", 0, 1), Axis("c", "normal", 0, 1)]
    u = unit_design(axes, 50, "lhs", 1)
    for j in range(3):                                      # one point in each of the 50 strata of every axis
        assert sorted(np.floor(u[:, j] * 50).astype(int)) == list(range(50))
    g = unit_design(axes, 30, "grid", 1)                    # floor(sqrt(30)) = 5 points per range: 25
    assert g.shape == (25, 3)
    assert sorted(set(np.round(g[:, 0], 12))) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert len({(a, b) for a, b in np.round(g[:, :2], 12)}) == 25
    with pytest.raises(SweepError, match="--grid needs"):
        unit_design([Axis("c", "normal", 0, 1)], 10, "grid", 0)


@pytest.mark.parametrize("text,msg", [("i_xx_kg_m2=0.16:0.12", "empty range"), ("i_xx_kg_m2=0.1:0.1", "empty range"),
                                      ("i_xx_kg_m2=0.1", "expected NAME=LO:HI"), ("i_xx=a:b", "must be numbers")])
def test_parse_vary_rejects(text, msg):
    with pytest.raises(SweepError, match=msg):
        parse_vary(text)


def test_batched_sweep_flies_what_run_flies_and_seed_repeats():
    m = load_mission(FIG14)
    axes = make_axes(P, "table2")
    s = draw_samples(axes, 5, "random", 11)
    plan = Plan.build(m, [a.name for a in axes])
    r1 = run_in_process(plan, s, chunk=2, seed=11)
    # every check value equals `heli-sitl run` of the mission with the sample's values, bit for bit
    for i in (0, 3):
        ref = run_mission(_with_overrides(m, plan.overrides(s[i])))
        assert np.array_equal([c.value for c in ref.checks], r1.values[i])
        assert [c.passed for c in ref.checks] == list(r1.passed[i])
    assert np.ptp(r1.values[:, 1]) > 0.1                   # the samples really differ (yaw turn)
    r2 = run_in_process(plan, draw_samples(axes, 5, "random", 11), chunk=5, threads=1, seed=11)
    assert r1.table().equals(r2.table())                   # same seed, other chunking and threads: same table
    r3 = run_in_process(plan, draw_samples(axes, 5, "random", 12), chunk=5, seed=12)
    assert not np.array_equal(r1.values, r3.values)


def test_sample_that_cannot_be_flown_is_a_row_with_its_reason(tmp_path):
    m = load_mission(FIG14)
    plan = Plan.build(m, ["i_xx_kg_m2"])
    res = fly_chunk(plan, 0, np.array([[0.137], [-1.0]]))
    assert res.errors[0] == "" and "i_xx_kg_m2" in res.errors[1] and "> 0" in res.errors[1]
    assert np.all(np.isnan(res.values[1])) and not res.passed[1].any()


def test_cli_sweep_writes_table_and_plots_same_seed_same_file(tmp_path, capsys):
    args = [str(FIG14), "--uncertainty", "table2", "uniform", "--samples", "6", "--seed", "4", "--scheduler",
            "inprocess", "--no-progress"]
    assert cli_main(["sweep", *args, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "pitch reaches ~46 deg at 1.5 s" in out and "all checks" in out
    t = pq.read_table(tmp_path / "a" / "samples.parquet")
    assert t.num_rows == 6 and "value: yaw turns ~90 deg" in t.column_names and "k6_per_s2" in t.column_names
    assert (tmp_path / "a" / "histograms.png").stat().st_size > 10000
    assert (tmp_path / "a" / "worst.png").stat().st_size > 10000
    summary = (tmp_path / "a" / "summary.csv").read_text()
    assert "pass_rate" in summary and "q95" in summary
    assert cli_main(["sweep", *args, "--out", str(tmp_path / "b"), "--no-plots", "--chunk", "4"]) == 0
    assert pq.read_table(tmp_path / "b" / "samples.parquet").equals(t)
    assert (tmp_path / "a" / "samples.csv").read_bytes() == (tmp_path / "b" / "samples.csv").read_bytes()


@pytest.mark.parametrize("extra,msg", [
    (["--vary", "i_xx_kgm2=0.1:0.2"], "unknown parameter 'i_xx_kgm2'"),
    (["--vary", "i_xx_kg_m2=0.2:0.1"], "empty range"),
    (["--vary", "i_xx_kg_m2=-0.1:0.2"], "must be > 0"),
    (["--uncertainty", "table3"], "the one table known is 'table2'"),
    (["--uncertainty", "table2", "cauchy"], "normal or uniform"),
    (["--samples", "0", "--uncertainty", "table2"], "at least one sample"),
    ([], "nothing to vary"),
])
def test_cli_bad_input_is_one_line_and_exit_2(extra, msg, capsys, tmp_path):
    rc = cli_main(["sweep", str(FIG14), "--scheduler", "inprocess", "--out", str(tmp_path), *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: ") and msg in err and err.count("\n") == 1
    assert not (tmp_path / "samples.parquet").exists()
