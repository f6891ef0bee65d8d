"""`heli-sitl identify`: flight-log round trip, report files, --params-out, clear errors."""
import json

import numpy as np
import pytest

from heli_sitl.cli import main
from heli_sitl.logs.flightlog import read_flight_log, write_flight_log
from heli_sitl.params import load_params
from heli_sitl.testing.experiments import stand_session
from heli_sitl.sysid.pipeline import identify


@pytest.fixture(scope="module")
def yaw_log(tmp_path_factory):
    p = load_params()
    s = stand_session(p, "yaw", 30.0, np.random.default_rng(21))
    path = tmp_path_factory.mktemp("log") / "yaw.csv"
    s.to_flight_log(path)
    return path, s, p


def test_log_round_trip_gives_the_same_identification(yaw_log, tmp_path, capsys):
    path, s, p = yaw_log
    log = read_flight_log(path)
    assert log.meta["stand"] == "yaw"
    assert np.allclose(log.outputs["psi_rad"], s.y_meas, rtol=0, atol=1e-12)
    direct = identify("yaw", s.u, s.y_meas, p)["flybar"].physical
    out = tmp_path / "id.toml"
    rep = tmp_path / "rep"
    assert main(["identify", str(path), "--report", str(rep), "--params-out", str(out)]) == 0
    q = load_params(out)
    # the CSV keeps ~1e-9 of each value; the output-error optimiser stops at its tolerance (~1e-6 here)
    assert q.i_zz_kg_m2 == pytest.approx(direct["i_zz_kg_m2"], rel=1e-4)
    assert q.k_g_n_m_s_per_rad == pytest.approx(direct["k_g_n_m_s_per_rad"], rel=1e-4)
    assert q.i_zz_kg_m2 == pytest.approx(p.i_zz_kg_m2, rel=0.1)
    assert q.i_xx_kg_m2 == p.i_xx_kg_m2                # untouched
    data = json.loads((rep / "identified.json").read_text())
    assert data["identified"]["i_zz_kg_m2"] == pytest.approx(q.i_zz_kg_m2, rel=1e-12)
    md = (rep / "report.md").read_text()
    assert "yaw_time.png" in md and "yaw_bode.png" in md
    for name in ("yaw_time.png", "yaw_bode.png"):
        assert (rep / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_writes_params_with_uncertainty(tmp_path, capsys):
    out = tmp_path / "p.toml"
    assert main(["identify", "--simulate", "roll", "--seeds", "2", "--duration", "30", "--params-out", str(out)]) == 0
    q = load_params(out)
    assert q.i_xx_kg_m2 == pytest.approx(0.137, rel=0.1)
    assert 0 < q.uncertainty["i_xx_kg_m2"] < 0.02
    assert "i_xx_kg_m2 =" in capsys.readouterr().out


def test_log_errors_are_clear(yaw_log, tmp_path, capsys):
    path, s, p = yaw_log
    # a log lacking the needed output channel
    bad = tmp_path / "noyaw.csv"
    inputs = {c: s.delta[:, i] for i, c in enumerate(("delta_o_rad", "delta_phi_m", "delta_theta_m", "delta_psi_rad"))}
    write_flight_log(bad, s.t_s, inputs, {"phi_rad": s.y_meas}, meta={"stand": "yaw"})
    assert main(["identify", str(bad)]) == 2
    assert "missing output column 'psi_rad'" in capsys.readouterr().err
    # NaN in the output
    nan = tmp_path / "nan.csv"
    y = s.y_meas.copy()
    y[40] = np.nan
    write_flight_log(nan, s.t_s, inputs, {"psi_rad": y}, meta={"stand": "yaw"})
    assert main(["identify", str(nan)]) == 2
    assert "NaN" in capsys.readouterr().err
    # no excitation
    flat = tmp_path / "flat.csv"
    inputs2 = dict(inputs, delta_psi_rad=np.full(s.t_s.size, 0.08))
    write_flight_log(flat, s.t_s, inputs2, {"psi_rad": s.y_meas}, meta={"stand": "yaw"})
    assert main(["identify", str(flat)]) == 2
    assert "no excitation" in capsys.readouterr().err
    # too little data
    short = tmp_path / "short.csv"
    write_flight_log(short, s.t_s[:60], {k: v[:60] for k, v in inputs.items()}, {"psi_rad": s.y_meas[:60]},
                     meta={"stand": "yaw"})
    assert main(["identify", str(short)]) == 2
    assert "too little data" in capsys.readouterr().err
    # non-uniform time
    jitter = tmp_path / "jitter.csv"
    t = s.t_s.copy()
    t[100:] += 0.005
    write_flight_log(jitter, t, inputs, {"psi_rad": s.y_meas}, meta={"stand": "yaw"})
    assert main(["identify", str(jitter)]) == 2
    assert "not uniformly sampled" in capsys.readouterr().err
    # no stand in the sidecar
    nostand = tmp_path / "nostand.csv"
    write_flight_log(nostand, s.t_s, inputs, {"psi_rad": s.y_meas}, meta={"stand": "free"})
    assert main(["identify", str(nostand)]) == 2
    assert "pass --axis" in capsys.readouterr().err
    assert main(["identify", "--simulate", "spin"]) == 2
    assert "unknown axis" in capsys.readouterr().err
