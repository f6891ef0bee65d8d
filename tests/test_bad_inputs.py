"""Every command on the bad-input corpus (tests/data/bad/): a non-zero exit, no traceback, and one message that
names the file, the line or key, and the value. Most cases call the CLI's main() in-process (the same exit
code and text as the console script, without a numba import per case); a few run the real console script.

The corpus: binary garbage, empty and truncated files, NaN/inf, huge values, wrong types, unknown keys, one row,
time gaps, non-physical commands. The cases that need a simulated log or a real .rrd build it here,
deterministically (fixed inputs, no randomness)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

import heli_sitl
from heli_sitl.cli import main as cli_main

BAD = Path(__file__).resolve().parent / "data" / "bad"
REPO = Path(heli_sitl.__file__).resolve().parent.parent      # the code under test (and its params/)


def run_cli(argv, capsys):
    """(exit status, stderr + stdout) of `heli-sitl ARGV` in-process; an exception escaping main() is a
    traceback the user would see, so it fails the test with its type and message."""
    capsys.readouterr()
    try:
        rc = cli_main([str(a) for a in argv])
    except SystemExit as exc:       # argparse usage errors
        rc = exc.code
    except BaseException as exc:    # noqa: BLE001 - what the user would get as a traceback
        pytest.fail(f"traceback: {type(exc).__name__}: {str(exc)[:300]}")
    out = capsys.readouterr()
    return rc, out.err + out.out


def check(argv, capsys, *fragments, status=2):
    rc, text = run_cli(argv, capsys)
    assert "Traceback" not in text
    assert rc == status, f"exit {rc}, expected {status}; output:\n{text}"
    for f in fragments:
        assert str(f) in text, f"{f!r} not in the message:\n{text}"
    return text


# ------------------------------------------------------------------------------------------------ fixtures
def _write_roll_log(path: Path, sidecar: dict, blank_phi_row: int | None = None) -> Path:
    """A 12 s roll-stand log flown by the simulator (50 Hz, +-2 mm roll-cyclic doublets): identify and gap
    accept it as it is; the cases below spoil one thing about it."""
    from heli_sitl.logs.flightlog import write_flight_log
    from heli_sitl.model import SimOptions
    from heli_sitl.params import load_params
    from heli_sitl.sim import Simulator, hover_trim
    p = load_params()
    opt = SimOptions(flybar="averaged", stand="roll")
    trim = hover_trim(p, opt)
    sim = Simulator(p, opt)
    sim.reset(np.array(trim.state))
    n, every = 3000, 5                      # 4 ms steps, logged every 5th: 50 Hz
    d = np.tile(np.array(trim.delta, float), (n, 1))
    k = np.arange(n)
    d[:, 1] += 0.002 * np.where((k // 250) % 2 == 0, 1.0, -1.0) * ((k // 125) % 3 != 2)
    tr = sim.run(d)
    sl = slice(0, n, every)
    from heli_sitl.state import S
    t = 0.004 * k[sl]
    phi = tr.x[:n, S["phi"]][sl].copy()
    if blank_phi_row is not None:
        phi[blank_phi_row] = np.nan         # an empty cell: a sample not taken
    cols = ("delta_o_rad", "delta_phi_m", "delta_theta_m", "delta_psi_rad")
    inputs = {c: d[sl, i] for i, c in enumerate(cols)}
    write_flight_log(path, t - t[0], inputs, {"phi_rad": phi}, meta={"stand": "roll"})
    path.with_suffix(".json").write_text(json.dumps(sidecar))     # the sidecar as the case needs it
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_logs")
    side = {"format": "heli-flight-log/1", "stand": "roll"}
    return {
        "ok": _write_roll_log(d / "roll_ok.csv", side),
        "missing_params": _write_roll_log(d / "roll_missing_params.csv", dict(side, params="nosuch_params.toml")),
        "blank_phi": _write_roll_log(d / "roll_blank_phi.csv", side, blank_phi_row=37),
        "dir": d,
    }


@pytest.fixture(scope="module")
def params_files(tmp_path_factory):
    """The packaged params with one key misspelt, and with one value NaN."""
    d = tmp_path_factory.mktemp("bad_params")
    text = (REPO / "params" / "ikarus_eco.toml").read_text()
    assert "m_kg =" in text and "i_xx_kg_m2 =" in text
    (d / "unknown_key.toml").write_text(text.replace("m_kg =", "mass_kg =", 1))
    lines = text.splitlines()
    i = next(j for j, ln in enumerate(lines) if ln.strip().startswith("i_xx_kg_m2 ="))
    lines[i] = "i_xx_kg_m2 = nan"
    (d / "nan_value.toml").write_text("\n".join(lines) + "\n")
    return d


@pytest.fixture(scope="module")
def rrds(tmp_path_factory):
    """A real recording, cut in half, and cut to its first 16 bytes (the stream header only)."""
    from heli_sitl.recording import Recorder
    from heli_sitl.state import N_OUT, N_STATE
    d = tmp_path_factory.mktemp("bad_rrd")
    n = 2000
    t = 0.004 * np.arange(n)
    x = np.zeros((n, N_STATE))
    x[:, 0] = np.sin(t)
    with Recorder(d / "good.rrd") as rec:
        rec.log_block(t, x, np.zeros((n, N_OUT)), np.zeros((n, 4)))
    raw = (d / "good.rrd").read_bytes()
    (d / "truncated.rrd").write_bytes(raw[:len(raw) // 2])
    (d / "header_only.rrd").write_bytes(raw[:16])
    return d


# ------------------------------------------------------------------------------------------------ run
RUN_CASES = [
    ("garbage.toml", ("garbage.toml:2", "not a text file", "0x80")),
    ("garbage.plan", ("garbage.plan:2", "not a text file", "0x80")),
    ("empty.toml", ("empty.toml", "missing table [mission]")),
    ("empty.plan", ("empty.plan:1", "invalid JSON")),
    ("truncated.toml", ("truncated.toml:5", "not valid TOML")),
    ("truncated.plan", ("truncated.plan", "invalid JSON")),
    ("wrong_type.plan", ("wrong_type.plan", "mission.items[0].params[4]", "'abc'")),
    ("huge_duration.toml", ("huge_duration.toml:3", "mission.duration_s", "1e+15", "memory")),
    ("tiny_dt.toml", ("tiny_dt.toml:3", "mission.duration_s", "1e-09", "memory")),
    ("huge_disturbance.toml", ("huge_disturbance.toml:7", "disturbances[0].value", "1e+300", "diverged")),
    ("nan_duration.toml", ("nan_duration.toml:3", "mission.duration_s", "nan")),
    ("wrong_type.toml", ("wrong_type.toml:3", "mission.duration_s", "'five'")),
    ("unknown_key.toml", ("unknown_key.toml:3", "mission.duraton_s", "unknown key")),
    ("collective_1000.toml", ("collective_1000.toml:6", "base.delta", "delta_o = 1000", "not physical")),
    ("hold_1000.toml", ("hold_1000.toml:5", "inputs[0]", "delta_o = 1000", "t = 0.500 s", "not physical")),
    ("check_window_text.toml", ("check_window_text.toml:7", "checks[0].window[0]", "'a'")),
    ("check_signal_number.toml", ("check_signal_number.toml:4", "checks[0].signal", "got 5")),
    ("input_seed_text.toml", ("input_seed_text.toml:7", "inputs[0].seed", "'x'")),
    ("pilot_gain_huge.toml", ("pilot_gain_huge.toml:3", "pilot.gains", "1e+300")),
    ("variant_options_number.toml", ("variant_options_number.toml:4", "variants.a.options", "got 5")),
]


@pytest.mark.parametrize("name,fragments", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_run(name, fragments, capsys):
    check(["run", BAD / name, "--no-progress"], capsys, *fragments)


# ------------------------------------------------------------------------------------------------ replay
REPLAY_CASES = [
    (["collective_1000.csv"], ("collective_1000.csv:12", "delta_o_rad", "'1000'", "not physical")),
    (["inf_output.csv"], ("inf_output.csv:12", "phi_rad", "'inf'", "not finite")),
    (["nan_input.csv"], ("nan_input.csv:9", "delta_o_rad", "'nan'", "not finite")),
    (["gap_years.csv"], ("gap_years.csv", "1e+09 s", "line 3", "memory")),
    (["huge_time.csv"], ("huge_time.csv", "1e+300 s", "line 2", "memory")),
    (["garbage.csv"], ("garbage.csv", "not a text file")),
    (["empty.csv"], ("empty.csv", "empty file")),
    (["header_only.csv"], ("header_only.csv", "no data rows", "line 1")),
    (["one_row.csv"], ("one_row.csv", "spans 0 s", "shorter than one step")),
    (["truncated.csv"], ("truncated.csv:22", "truncated row", "3 fields")),
    (["wrong_type.csv"], ("wrong_type.csv:7", "delta_o_rad", "'abc'")),
    (["nonmonotonic.csv"], ("nonmonotonic.csv:12", "non-monotonic", "0.1")),
    (["bad_sidecar.csv"], ("bad_sidecar.json:2", "invalid JSON")),
    (["unknown_stand.csv"], ("unknown_stand.json", "key 'stand'", "'upside-down'")),
    (["rc_only.csv", "--params", BAD / "garbage.toml"], ("garbage.toml:2", "not a text file")),
    (["rc_only.csv", "--rc-map", BAD / "garbage.toml"], ("garbage.toml:2", "not a text file")),
    (["rc_only.csv", "--duration", "nan"], ("--duration", "'nan'")),
    (["rc_only.csv", "--duration", "-1"], ("--duration", "'-1'")),
]


@pytest.mark.parametrize("argv,fragments", REPLAY_CASES, ids=[" ".join(map(str, c[0])) for c in REPLAY_CASES])
def test_replay(argv, fragments, capsys):
    check(["replay", BAD / argv[0], *argv[1:], "--no-progress"], capsys, *fragments)


def test_replay_sidecar_naming_a_missing_params_file(logs, capsys):
    check(["replay", logs["missing_params"], "--no-progress"], capsys, "roll_missing_params.json",
          "key 'params'", "nosuch_params.toml")


# ------------------------------------------------------------------------------------------------ identify
def test_identify_garbage_params(capsys):
    check(["identify", "--simulate", "roll", "--params", BAD / "garbage.toml"], capsys, "garbage.toml:2",
          "not a text file")


def test_identify_params_unknown_key_and_nan(params_files, capsys):
    check(["identify", "--simulate", "roll", "--params", params_files / "unknown_key.toml"], capsys,
          "unknown_key.toml", "mass_kg")
    check(["identify", "--simulate", "roll", "--params", params_files / "nan_value.toml"], capsys,
          "nan_value.toml", "i_xx_kg_m2", "nan")


def test_identify_uses_the_sidecars_params_like_replay_and_gap(logs, capsys):
    # the sidecar names a params file that does not exist: all three commands refuse alike
    check(["identify", logs["missing_params"]], capsys, "roll_missing_params.json", "key 'params'",
          "nosuch_params.toml")
    # a sidecar that names no params: identify runs on the default params and says so
    text = check(["identify", logs["ok"]], capsys, status=0)
    assert "no params named" in text and "ikarus_eco.toml" in text


def test_identify_blank_output_cell_is_named_by_line_and_column(logs, capsys):
    # data row 37 (0-based) is file line 39: the header is line 1
    check(["identify", logs["blank_phi"]], capsys, "roll_blank_phi.csv:39", "column 'phi_rad'", "t_s = 0.74")


def test_identify_report_dir_not_left_behind_on_bad_input(tmp_path, capsys):
    rep = tmp_path / "report"
    check(["identify", BAD / "collective_1000.csv", "--axis", "roll", "--report", rep], capsys,
          "collective_1000.csv:12", "'1000'")
    check(["identify", BAD / "inf_output.csv", "--axis", "roll", "--report", rep], capsys, "inf_output.csv:12")
    assert not rep.exists()


def test_identify_duration_argument(capsys):
    check(["identify", "--simulate", "roll", "--duration", "inf"], capsys, "--duration", "'inf'")


# ------------------------------------------------------------------------------------------------ gap
@pytest.mark.parametrize("seg", ["nan", "inf", "0", "-3"])
def test_gap_segment_argument(seg, logs, capsys):
    check(["gap", logs["ok"], "--segment", seg], capsys, "--segment", f"'{seg}'")


@pytest.mark.parametrize("argv,fragments", [
    (["inf_output.csv"], ("inf_output.csv:12", "phi_rad", "'inf'")),
    (["collective_1000.csv"], ("collective_1000.csv:12", "delta_o_rad", "'1000'")),
    (["gap_years.csv"], ("gap_years.csv",)),
    (["garbage.csv"], ("garbage.csv", "not a text file")),
    (["inf_output.csv", "--params", BAD / "garbage.toml"], ("inf_output.csv:12",)),
], ids=["inf-output", "collective-1000", "gap-years", "garbage", "inf-and-garbage-params"])
def test_gap(argv, fragments, capsys):
    check(["gap", BAD / argv[0], *argv[1:]], capsys, *fragments)


def test_gap_garbage_params(logs, capsys):
    check(["gap", logs["ok"], "--params", BAD / "garbage.toml"], capsys, "garbage.toml:2", "not a text file")


# ------------------------------------------------------------------------------------------------ view
@pytest.mark.parametrize("name,fragments", [
    ("empty.rrd", ("empty.rrd", "empty file")),
    ("garbage.rrd", ("garbage.rrd", "not a readable .rrd", "RRF2")),
    ("missing.rrd", ("missing.rrd", "no such file")),
])
def test_view_corpus(name, fragments, tmp_path, capsys):
    check(["view", BAD / name, "--screenshot", tmp_path / "never.png", "--timeout", "5"], capsys, *fragments)
    assert not (tmp_path / "never.png").exists()


def test_view_cut_recordings(rrds, capsys):
    check(["view", rrds / "truncated.rrd", "--screenshot", rrds / "t.png"], capsys, "truncated.rrd",
          "exceeds file size")
    check(["view", rrds / "header_only.rrd", "--screenshot", rrds / "h.png"], capsys, "header_only.rrd",
          "No recording")
    check(["view", rrds / "good.rrd", "--timeout", "nan"], capsys, "--timeout", "'nan'")


# ------------------------------------------------------------------------------------------------ serve
@pytest.mark.parametrize("flag,value", [("--duration", "nan"), ("--duration", "inf"), ("--duration", "-5"),
                                        ("--duration", "0"), ("--rc-timeout", "nan"), ("--status-hz", "nan"),
                                        ("--status-hz", "-1")])
def test_serve_arguments(flag, value, capsys):
    check(["serve", "--gcs", "none", "--duration", "0.01", flag, value], capsys, flag, f"'{value}'")


@pytest.mark.parametrize("flag", ["--params", "--rc-map", "--px4-mixer"])
def test_serve_garbage_toml(flag, capsys):
    check(["serve", "--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--duration", "0.1",
           flag, BAD / "garbage.toml"], capsys, "garbage.toml:2", "not a text file")


def test_serve_unresolvable_udpout_host(capsys):
    check(["serve", "--gcs", "udpout:no-such-host.invalid:14550", "--duration", "0.1"], capsys,
          "--gcs udpout:no-such-host.invalid:14550")


# ------------------------------------------------------------------------------------------------ fig14
def test_fig14_garbage_params(tmp_path, capsys):
    check(["fig14", "--params", BAD / "garbage.toml", "--out", tmp_path / "f"], capsys, "garbage.toml:2",
          "not a text file")
    assert not (tmp_path / "f").exists()
    (tmp_path / "file").write_text("")
    check(["fig14", "--out", tmp_path / "file" / "sub"], capsys, "--out", "file/sub", "cannot create")


# ------------------------------------------------------------------------------------------------ real processes
@pytest.mark.parametrize("argv,fragment", [
    (["run", BAD / "garbage.toml"], "garbage.toml:2"),
    (["replay", BAD / "collective_1000.csv"], "collective_1000.csv:12"),
    (["serve", "--duration", "nan"], "--duration"),
], ids=["run-garbage", "replay-collective", "serve-nan"])
def test_console_script(argv, fragment):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "heli_sitl.cli", *map(str, argv)], capture_output=True, text=True,
                       timeout=120, env=env, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert fragment in r.stderr
    assert fragment in r.stderr.strip().splitlines()[-1]      # one line says it (after argparse's usage)


# ------------------------------------------------------------------------------------------------ writer
def test_flight_log_writer_streams(tmp_path):
    """The CSV writer never holds the whole text: its peak allocation stays well under the file's size (it
    formats a few thousand rows at a time; before, every row was a string in one list: a 686,000-row replay
    ran out of memory)."""
    from heli_sitl.logs.flightlog import DELTA_COLS, OUTPUT_COLS, read_flight_log, write_flight_log
    n = 60_000
    t = 0.004 * np.arange(n)
    ins = {c: np.full(n, 0.01) for c in DELTA_COLS}
    outs = {c: np.sin(t + i) for i, c in enumerate(OUTPUT_COLS)}
    outs["x_m"][5] = np.nan                                 # an empty cell survives the pieces
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    path = write_flight_log(tmp_path / "long.csv", t, ins, outs)
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    size = path.stat().st_size
    assert peak < size / 4, f"peak {peak} bytes while writing a {size}-byte file"
    back = read_flight_log(path)
    assert len(back) == n and np.isnan(back.outputs["x_m"][5])
    np.testing.assert_array_equal(back.outputs["y_m"], outs["y_m"])


def test_replay_notes_a_time_gap(tmp_path, capsys):
    """A gap longer than the RC failsafe timeout replays (the command is held) but is named, with its line."""
    from heli_sitl.logs.flightlog import DELTA_COLS, write_flight_log
    t = np.concatenate([0.02 * np.arange(50), 3.0 + 0.02 * np.arange(50)])     # 2.02 s without input after row 49
    trim = (0.0216, 0.0, 0.0, 0.0812)
    log = write_flight_log(tmp_path / "gap.csv", t, {c: np.full(t.size, v) for c, v in zip(DELTA_COLS, trim)})
    text = check(["replay", log, "--no-progress"], capsys, "1 time gap(s) longer than 0.5 s", "2.02 s",
                 "t = 0.98 s (line 51)", status=0)
    assert "replayed" in text
