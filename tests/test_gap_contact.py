"""Ground contact is not scored by the gap diagnosis (heli_sitl.gap.engine.Engine._contact_cut).

heli_sitl's own effect-free 60 s free flight of the tuning half's seed 403 at the paper's 2 deg noise touches down
twice (the pilot's low waypoints, 0.4 m, and its noisy view of the height). Scored, the two touchdowns' segments
carried most of the held-out cost above the floor, and a nominal re-fit (I_xx, I_yy at 2.3x) was named: a false
claim on the source whose model is the replay's own. The skids' clearance is computed here a second way (scipy's
rotation of the four skid points, a running median instead of a mean) to check which segments the engine cuts.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation

from heli_sitl.gap.data import GapData, GapInputError
from heli_sitl.gap.diagnose import Diagnoser
from heli_sitl.gap.engine import CONTACT_SMOOTH_S, Engine
from heli_sitl.gap.kinds import Verdict
from heli_sitl.params import load_params
from heli_sitl.testing.generator import generate

HIGH = 2.0 / 0.3          # the benchmark's 2 deg noise scale (benchmarks/bench_gap.py NOISE_SCALE)


@pytest.fixture(scope="module")
def touchdown_log():
    g = generate([], stand="free", seed=403, duration_s=60.0, noise_scale=HIGH)
    return GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free", source="heli_none_free_high_403")


def _clearance_scipy(p, z, phi, theta, psi):
    """Lowest skid point's height above z = 0 (NED), by scipy's rotation (body -> NED, yaw-pitch-roll)."""
    pts = np.array([[sx, sy, p.skid_z_m] for sx in (p.skid_x_m, -p.skid_x_m) for sy in (p.skid_y_m, -p.skid_y_m)])
    rot = Rotation.from_euler("ZYX", np.column_stack([psi, theta, phi]))
    down = np.stack([rot.apply(q)[:, 2] for q in pts], axis=1)
    return np.min(-z[:, None] - down, axis=1)


def test_touchdowns_are_cut_out_of_the_scoring(touchdown_log, monkeypatch, tmp_path):
    p = load_params()
    d = Diagnoser(touchdown_log, p)
    eng = d.engine
    cut = np.nonzero(eng.seg_contact)[0]
    assert len(cut) >= 2, cut
    # a second reading of the data: scipy's rotation of the skid points, a running median over the same window
    m = touchdown_log.meas
    k = int(round(CONTACT_SMOOTH_S / touchdown_log.dt_row_s))
    med = median_filter(_clearance_scipy(p, m["z"], m["phi"], m["theta"], m["psi"]), size=k, mode="nearest")
    t = touchdown_log.t_s
    t0 = eng.t_grid[eng.starts]
    in_seg = [(t >= a - 1e-9) & (t <= a + eng.seg_len_s + 1e-9) for a in t0]
    lowest = np.array([np.min(med[w]) for w in in_seg])
    assert np.all(lowest[cut] <= 0.01), lowest[cut]                 # cut: the data touch there
    assert not np.any(lowest[~eng.seg_contact] <= -0.01), lowest     # kept whole: they do not
    for i in cut:                        # a cut segment keeps rows up to its first touch, within the readings' 2 cm
        ts, ms = t[in_seg[i]], med[in_seg[i]]
        near, deep = ts[np.argmax(ms <= 0.01)], ts[np.argmax(ms <= -0.01)] if np.any(ms <= -0.01) else np.inf
        rows = eng.seg_rows[i]
        end = t[rows[-1]] if len(rows) else -np.inf
        assert end < deep, (i, near, deep, end)                       # nothing kept deep in contact
        assert len(rows) == 0 or end >= near - 0.2, (i, near, deep, end)  # nor cut while clearly in the air
    assert eng.contact_rows > 0
    dg = d.run()
    assert dg.verdict in (Verdict.NO_EFFECT, Verdict.UNEXPLAINED) and not dg.named, dg.answer
    assert np.allclose(dg.contact_t0_s, t0[cut])
    assert any(n.startswith(f"ground contact: {len(cut)} of {len(t0)} segments cut") for n in dg.notes), dg.notes
    # the report says the same: diagnosis.json's fields and report.md's line
    import json
    from heli_sitl.gap.report import write_report
    from heli_sitl.gap.residuals import analyse
    write_report(d, dg, analyse(eng), tmp_path, source="heli_none_free_high_403")
    js = json.loads((tmp_path / "diagnosis.json").read_text())
    assert np.allclose(js["ground_contact_segments_t0_s"], t0[cut]) and js["ground_contact_rows_left_out"] == \
        eng.contact_rows
    assert f"Ground contact: {len(cut)} of {len(t0)} segments cut" in (tmp_path / "report.md").read_text()

    # the same log with the rule taken out: the touchdowns are scored whole, they hold the heaviest segments,
    # and an effect is named (the false claim)
    monkeypatch.setattr(Engine, "_contact_cut", lambda self, t0: None)
    d0 = Diagnoser(touchdown_log, p)
    assert not d0.engine.seg_contact.any()
    every = np.arange(len(d0.engine.starts))
    cost = d0.seg_costs([], every)
    _, segk = d0.engine._rows(every)
    per_cell = cost / (np.bincount(segk, minlength=len(every)) * len(d0.engine.channels))
    assert np.max(per_cell[cut]) > 5.0 * np.median(np.delete(per_cell, cut)), per_cell
    dg0 = d0.run()
    assert dg0.verdict == Verdict.EFFECT and dg0.named, dg0.answer


def test_a_log_on_the_ground_throughout_is_refused(tmp_path, capsys):
    """Resting on the skids with the rotor idle: every segment is in contact, and the diagnosis says so (the CLI:
    one line naming the file, exit 2)."""
    p = load_params()
    n = 1500
    t = np.arange(n) * 0.02
    rng = np.random.default_rng(5)
    z_rest = -p.skid_z_m + p.m_kg * p.g_m_s2 / (4.0 * p.k_n_per_m)
    meas = {c: 0.005 * rng.standard_normal(n) for c in ("x", "y", "phi", "theta", "psi", "p", "q", "r",
                                                        "vx", "vy", "vz")}
    meas["z"] = z_rest + 0.005 * rng.standard_normal(n)
    data = GapData.from_arrays(t, np.zeros((n, 4)), meas, stand="free", source="on_the_ground.csv")
    with pytest.raises(GapInputError, match="on_the_ground.csv: .* segments have the skids on the ground from"):
        Diagnoser(data, p)
    from heli_sitl.cli import main
    from heli_sitl.logs.flightlog import write_flight_log
    from heli_sitl.gap.data import STATE_TO_OUTPUT
    path = write_flight_log(tmp_path / "on_the_ground.csv", t,
                            {n: np.zeros(n_rows) for n, n_rows in zip(("delta_o_rad", "delta_phi_m", "delta_theta_m",
                                                                        "delta_psi_rad"), [n] * 4)},
                            {STATE_TO_OUTPUT[c]: v for c, v in meas.items()}, {"stand": "free"})
    capsys.readouterr()
    rc = main(["gap", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "on_the_ground.csv" in err[0] and "skids on the ground" in err[0], err
    # a stand has no ground: the same numbers on the roll rig flag nothing
    eng = Engine(GapData.from_arrays(t, np.zeros((n, 4)), {"phi": meas["phi"], "p": meas["p"]}, stand="roll"), p)
    eng.set_segments(2.0)
    assert not eng.seg_contact.any()
