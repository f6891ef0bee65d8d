"""Flight log v1 CSV: write -> read round trip (bit for bit) and every error names file and line/column."""
from __future__ import annotations

import json

import numpy as np
import pytest

from heli_sitl.logs.flightlog import (DELTA_COLS, FORMAT, FlightLogError, read_flight_log, sidecar_path,
                                      write_flight_log)


def _sample(rng, n=50):
    t = np.cumsum(rng.uniform(0.001, 0.03, n))  # non-uniform, strictly increasing
    inputs = {c: rng.normal(0, 0.01, n) for c in DELTA_COLS}
    inputs["rc3_us"] = np.round(rng.uniform(1000, 2000, n))
    outputs = {"phi_rad": rng.normal(0, 1, n), "z_m": rng.normal(-2, 1, n) * 1e-7}
    outputs["phi_rad"][3] = np.nan  # a sensor that did not sample this row
    extra = {"temp_c": rng.normal(20, 1, n)}
    return t, inputs, outputs, extra


def test_round_trip_bit_exact(tmp_path):
    rng = np.random.default_rng(1)
    t, inputs, outputs, extra = _sample(rng)
    path = write_flight_log(tmp_path / "f.csv", t, inputs, outputs,
                            meta={"stand": "roll", "rc_map": "params/rc/x.toml", "note": "hi"}, extra=extra)
    log = read_flight_log(path)
    assert np.array_equal(log.t_s, t)
    assert set(log.inputs) == set(inputs) and set(log.outputs) == set(outputs) and set(log.extra) == {"temp_c"}
    for k in inputs:
        assert np.array_equal(log.inputs[k], inputs[k])
    for k in outputs:
        assert np.array_equal(log.outputs[k], outputs[k], equal_nan=True)
    assert np.isnan(log.outputs["phi_rad"][3])
    assert np.array_equal(log.extra["temp_c"], extra["temp_c"])
    assert np.array_equal(log.delta(), np.column_stack([inputs[c] for c in DELTA_COLS]))
    rc = log.rc_us()
    assert rc.shape == (50, 16) and np.array_equal(rc[:, 2], inputs["rc3_us"]) and np.isnan(rc[:, 0]).all()
    side = json.loads(sidecar_path(path).read_text())
    assert side["format"] == FORMAT and side["stand"] == "roll" and side["params"] == "params/ikarus_eco.toml"
    assert side["rc_map"] == "params/rc/x.toml" and side["note"] == "hi"
    assert log.meta["stand"] == "roll" and log.meta["note"] == "hi"
    assert sidecar_path(path).name == "f.json"


def test_no_sidecar_defaults_and_unknown_columns_kept(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("# comment line\nt_s,rc1_us,weird,z_m\n0,1500,7,\n0.5,1600,8,-1.5\n\n")
    log = read_flight_log(p)
    assert log.meta == {"format": FORMAT, "stand": "free"}
    assert np.array_equal(log.t_s, [0.0, 0.5])
    assert np.array_equal(log.inputs["rc1_us"], [1500.0, 1600.0])
    assert np.array_equal(log.extra["weird"], [7.0, 8.0])
    assert np.isnan(log.outputs["z_m"][0]) and log.outputs["z_m"][1] == -1.5
    assert not log.has_delta and log.has_rc


GOOD_HEADER = "t_s,delta_o_rad,delta_phi_m,delta_theta_m,delta_psi_rad,phi_rad\n"


@pytest.mark.parametrize("text, pattern", [
    (GOOD_HEADER + "0,0,0,0,0,0\n0.1,0,0,0\n", r"g\.csv:3: truncated row: 4 fields, the header has 6"),
    (GOOD_HEADER + "0,0,0,0,0,0\n0.1,0,0,0,0,0,9\n", r"g\.csv:3: corrupt row: 7 fields"),
    ("delta_o_rad,delta_phi_m,delta_theta_m,delta_psi_rad\n0,0,0,0\n", r"g\.csv:1: missing time column 't_s'"),
    (GOOD_HEADER + "0,0,0,0,0,0\n0.2,0,0,0,0,0\n0.1,0,0,0,0,0\n", r"g\.csv:4: non-monotonic time: t_s = 0.1 after 0.2"),
    (GOOD_HEADER + "0,0,0,0,0,0\n0.0,0,0,0,0,0\n", r"g\.csv:3: non-monotonic time"),
    (GOOD_HEADER + "0,0,abc,0,0,0\n", r"g\.csv:2: column 'delta_phi_m': non-numeric value 'abc'"),
    (GOOD_HEADER + "0,0,0,0,0,x1\n", r"g\.csv:2: column 'phi_rad': non-numeric value 'x1'"),
    (GOOD_HEADER + "0,0,,0,0,0\n", r"g\.csv:2: empty value in column 'delta_phi_m'"),
    (GOOD_HEADER + "0,0,nan,0,0,0\n", r"g\.csv:2: column 'delta_phi_m': value 'nan' is not finite"),
    ("t_s,phi_rad\n0,0\n", r"g\.csv:1: no input columns"),
    ("t_s,delta_o_rad,delta_phi_m,delta_theta_m\n0,0,0,0\n", r"g\.csv:1: missing column 'delta_psi_rad'"),
    ("t_s,rc1_us,rc1_us\n0,1,1\n", r"g\.csv:1: duplicate column 'rc1_us'"),
    ("", r"g\.csv: empty file"),
    ("t_s,rc1_us\n", r"g\.csv: no data rows"),
    ("\n# t_s,rc1_us\n\nt_s,rc1_us\n0,\"15\n", r"g\.csv:5: corrupt CSV"),
])
def test_errors_name_file_and_line(tmp_path, text, pattern):
    p = tmp_path / "g.csv"
    p.write_text(text)
    with pytest.raises(FlightLogError, match=pattern):
        read_flight_log(p)


def test_binary_and_missing_file(tmp_path):
    p = tmp_path / "b.csv"
    p.write_bytes(b"t_s,rc1_us\n0,\xff\xfe\x00\x01\n")
    with pytest.raises(FlightLogError, match=r"b\.csv: not a text file"):
        read_flight_log(p)
    with pytest.raises(FlightLogError, match=r"nope\.csv: cannot open"):
        read_flight_log(tmp_path / "nope.csv")


def test_bad_sidecar(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("t_s,rc1_us\n0,1500\n")
    sidecar_path(p).write_text('{"format": "heli-flight-log/1",\n "stand": "moon"}')
    with pytest.raises(FlightLogError, match=r"s\.json: key 'stand' is 'moon'"):
        read_flight_log(p)
    sidecar_path(p).write_text('{"format": \n')
    with pytest.raises(FlightLogError, match=r"s\.json:2: invalid JSON"):
        read_flight_log(p)


def test_writer_rejects_bad_input_and_leaves_no_file(tmp_path):
    p = tmp_path / "w.csv"
    d = {c: np.zeros(3) for c in DELTA_COLS}
    with pytest.raises(FlightLogError, match="non-monotonic time at row 2"):
        write_flight_log(p, [0.0, 1.0, 1.0], d, {})
    with pytest.raises(FlightLogError, match="'phi' is not an output column"):
        write_flight_log(p, [0.0, 1.0, 2.0], d, {"phi": np.zeros(3)})
    with pytest.raises(FlightLogError, match="missing input column 'delta_psi_rad'"):
        write_flight_log(p, [0.0, 1.0, 2.0], {c: np.zeros(3) for c in DELTA_COLS[:3]}, {})
    with pytest.raises(FlightLogError, match=r"column 'z_m': shape \(2,\)"):
        write_flight_log(p, [0.0, 1.0, 2.0], d, {"z_m": np.zeros(2)})
    assert list(tmp_path.iterdir()) == []


def test_spreadsheet_export_bom_and_crlf(tmp_path):
    p = tmp_path / "x.csv"
    p.write_bytes("\ufefft_s,rc1_us, rc2_us \r\n0,1500,1400\r\n0.02,1510,1400\r\n".encode("utf-8"))
    log = read_flight_log(p)
    assert np.array_equal(log.t_s, [0.0, 0.02]) and np.array_equal(log.inputs["rc1_us"], [1500.0, 1510.0])
    assert np.array_equal(log.inputs["rc2_us"], [1400.0, 1400.0])      # names are stripped
