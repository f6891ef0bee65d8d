"""Missions: every file in missions/ passes its own checks; the input generators give exact values; a mission's
flight log replays to the same trajectory; bad files give errors naming file, key and line; the CLI exit codes."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from heli_sitl.cli import main as cli_main
from heli_sitl.missions import (MissionError, load_mission, plan_waypoints, run_mission, run_plan, signal,
                                write_run_csv)
from heli_sitl.replay import load_schedule, replay

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
TOMLS = sorted(MISSIONS.glob("*.toml"))
PLANS = sorted(MISSIONS.glob("*.plan"))


def test_the_required_missions_exist():
    names = {p.stem for p in TOMLS}
    assert {"fig6_roll_disturbance", "fig9_pitch_flybar", "fig14_angle_reversal", "hover_trim",
            "takeoff_hover_land", "stand_roll", "stand_pitch", "stand_yaw", "stand_heave"} <= names
    assert len(PLANS) >= 2
    for p in TOMLS:
        assert load_mission(p).data.get("checks"), f"{p.name} has no checks"


@pytest.mark.parametrize("path", TOMLS, ids=[p.stem for p in TOMLS])
def test_every_mission_passes(path):
    res = run_mission(path)
    failed = [f"{c.name}: {c.text}" for c in res.checks if not c.passed]
    assert not failed, failed
    assert len(res.checks) >= 3


@pytest.mark.slow
@pytest.mark.parametrize("path", PLANS, ids=[p.stem for p in PLANS])
def test_every_qgc_plan_flies(path):
    data = json.loads(path.read_text())
    assert data["fileType"] == "Plan" and data["mission"]["firmwareType"] == 12      # PX4
    assert data["mission"]["vehicleType"] == 4                                        # MAV_TYPE_HELICOPTER
    res = run_plan(path)
    assert res.passed, [c.text for c in res.checks if not c.passed]


def test_plan_waypoints_geometry():
    wps = plan_waypoints(MISSIONS / "px4_square.plan")
    pts = np.array([w["pos_ned"] for w in wps])
    assert pts[0] == pytest.approx([0.0, 0.0, -2.0])                   # takeoff to 2 m above home
    assert pts[1] == pytest.approx([4.0, 0.0, -2.0], abs=1e-3)          # 4 m north (geodetic round trip)
    assert pts[2] == pytest.approx([4.0, 4.0, -2.0], abs=1e-3)
    assert pts[-1] == pytest.approx([0.0, 0.0, 0.0], abs=1e-3)          # land at home


def _write(tmp_path, text, name="m.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_input_generators_exact(tmp_path):
    p = _write(tmp_path, """
[mission]
duration_s = 2.0
command_rate_hz = 50
[options]
flybar = "none"
stand = "roll"
[base]
delta = [0.02, 0.0, 0.0, 0.08]
[[inputs]]
channel = "delta_phi"
type = "3211"
t_s = 0.2
pulse_s = 0.1
amplitude = 0.001
[[inputs]]
channel = "delta_theta"
type = "chirp"
t_s = 0.0
duration_s = 1.0
f0_hz = 1.0
f1_hz = 3.0
amplitude = 0.002
[[inputs]]
channel = "delta_psi"
type = "hold"
t_s = 1.0
duration_s = 0.5
value = 0.1
[[checks]]
signal = "phi_deg"
op = "final"
above = -1000
""")
    run = run_mission(p).runs["main"]
    dphi = signal(run, "delta_phi_mm")
    t = run.t
    # 3-2-1-1: +3 units, -2, +1, -1 of 0.1 s from 0.2 s
    for t_probe, v in [(0.1, 0.0), (0.25, 1.0), (0.45, 1.0), (0.55, -1.0), (0.65, -1.0), (0.75, 1.0),
                       (0.85, -1.0), (0.95, 0.0)]:
        assert dphi[np.searchsorted(t, t_probe)] == pytest.approx(v, abs=1e-12), t_probe
    # chirp sampled at the 50 Hz command rate, held between samples: value at command sample k = A sin(phase)
    tc = 0.02 * 7
    expect = 0.002 * np.sin(2 * np.pi * (1.0 * tc + 0.5 * 2.0 * tc ** 2))
    k = np.searchsorted(t, tc + 0.01)
    assert run.delta[k, 2] == pytest.approx(expect, abs=1e-15)
    assert run.delta[np.searchsorted(t, 1.2), 3] == 0.1 and run.delta[np.searchsorted(t, 1.6), 3] == 0.08


def test_mission_log_replays_exactly(tmp_path):
    """The runner and replay are two paths to the same steps: a stand session logged at its command rate replays
    to the same trajectory (a pilot, stick noise and random excitation included)."""
    p = _write(tmp_path, (MISSIONS / "stand_pitch.toml").read_text().replace("duration_s = 40.0", "duration_s = 6.0"))
    res = run_mission(p)
    run = res.runs["main"]
    csv = write_run_csv(tmp_path / "pitch.csv", res.mission, run)
    sched = load_schedule(csv)
    rep = replay(sched, run.params, run.options, x0=run.x[0])
    assert sched.log.meta["stand"] == "pitch"
    assert np.array_equal(rep.x, run.x)
    # and the same seed gives the same run, bit for bit
    assert np.array_equal(run_mission(p).runs["main"].x, run.x)


BAD = [
    ("[mission]\nduration_s = 1\n[mision]\nx = 1\n", r"m\.toml:3: key 'mision': unknown key"),
    ("[mission]\nduration = 1\n", r"m\.toml:2: key 'mission.duration': unknown key"),
    ("[mission]\nname = 'x'\n", r"m\.toml: key 'mission.duration_s': missing"),
    ("[mission]\nduration_s = -1\n", r"m\.toml:2: key 'mission.duration_s': must be > 0"),
    ("[mission]\nduration_s = 1\n[[inputs]]\nchannel = 'delta_phi'\ntype = 'step'\namplitud = 1\n",
     r"m\.toml:6: key 'inputs\[0\]\.amplitud': unknown key"),
    ("[mission]\nduration_s = 1\n[[inputs]]\nchannel = 'roll'\ntype = 'step'\n",
     r"m\.toml:4: key 'inputs\[0\]\.channel': must be one of delta_o"),
    ("[mission]\nduration_s = 1\n[options]\nflybar = 'wobbly'\n", r"m\.toml:3: key 'options': SimOptions\.flybar"),
    ("[mission]\nduration_s = 1\n[options]\nflybars = 'none'\n", r"m\.toml:4: key 'options\.flybars': unknown option"),
    ("[mission]\nduration_s = 1\n[params]\ni_xx = 0.2\n", r"m\.toml:3: key 'params': override: unknown key 'i_xx'"),
    ("[mission]\nduration_s = 1\n[[checks]]\nsignal = 'phi'\nop = 'maximum'\nbelow = 1\n",
     r"m\.toml:5: key 'checks\[0\]\.op': must be one of"),
    ("[mission]\nduration_s = 1\n[[checks]]\nsignal = 'phi'\nop = 'max'\napprox = 1\n",
     r"m\.toml: key 'checks\[0\]\.tol': missing"),
    ("[mission]\nduration_s = 1\n[initial]\nfrom = 'sky'\n", r"m\.toml:4: key 'initial\.from': must be trim"),
    ("[mission]\nduration_s = 1\n[initial.state]\nphii = 0.1\n", r"m\.toml:4: key 'initial\.state\.phii'"),
    ("[mission]\nduration_s = 1\n[[disturbances]]\ntype = 'moment'\nvalue = [1, 2]\n",
     r"m\.toml:5: key 'disturbances\[0\]\.value': must be a list of 3 numbers"),
    ("[mission]\nduration_s = 1\n[pilot]\nrate = 5\n", r"m\.toml:4: key 'pilot\.rate': unknown key"),
    ("[mission\nduration_s = 1\n", r"m\.toml:1: not valid TOML"),
]


@pytest.mark.parametrize("text, pattern", BAD)
def test_bad_mission_files_name_file_key_line(tmp_path, text, pattern):
    with pytest.raises(MissionError, match=pattern):
        load_mission(_write(tmp_path, text))


def test_check_errors_at_evaluation(tmp_path):
    base = "[mission]\nduration_s = 0.1\n[options]\nflybar = 'none'\n"
    with pytest.raises(MissionError, match=r"key 'checks\[0\]\.signal': unknown signal 'phy'"):
        run_mission(_write(tmp_path, base + "[[checks]]\nsignal = 'phy'\nop = 'max'\nbelow = 1\n"))
    v = "[variants.a]\noptions = { flybar = 'none' }\n[variants.b]\noptions = { flybar = 'averaged' }\n"
    with pytest.raises(MissionError, match=r"name a variant \('a:phi'\)"):
        run_mission(_write(tmp_path, base + v + "[[checks]]\nsignal = 'phi'\nop = 'max'\nbelow = 1\n"))


def test_cli_run_exit_codes_and_outputs(tmp_path, capsys):
    from rerun.chunk import RrdReader
    rrd = tmp_path / "h.rrd"
    csv = tmp_path / "h.csv"
    assert cli_main(["run", str(MISSIONS / "hover_trim.toml"), "--rrd", str(rrd), "--csv", str(csv),
                     "--variant", "rotating"]) == 0
    out = capsys.readouterr().out
    assert out.count("PASS  ") == 8 and "FAIL" not in out and out.rstrip().endswith("8 of 8 checks passed")
    rec = RrdReader(str(rrd)).stream().filter(content="/**", has_timeline="sim_time").to_chunks()
    assert sum(c.num_rows for c in rec) > 0
    assert np.isclose(load_schedule(csv).log.outputs["z_m"], -2.0).all()
    failing = _write(tmp_path, "[mission]\nduration_s = 0.2\n[options]\nflybar = 'none'\n"
                               "[[checks]]\nname = 'impossible'\nsignal = 'alt_m'\nop = 'final'\nabove = 100\n")
    assert cli_main(["run", str(failing)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  impossible" in out and "0 of 1 checks passed" in out
    assert cli_main(["run", str(_write(tmp_path, "[mission]\nduration_s = 1\nbogus = 2\n", "b.toml"))]) == 2
    assert "b.toml:3: key 'mission.bogus'" in capsys.readouterr().err


def test_cli_replay(tmp_path, capsys):
    from heli_sitl.logs.flightlog import DELTA_COLS, write_flight_log
    from heli_sitl.model import SimOptions
    from heli_sitl.params import load_params
    from heli_sitl.sim import hover_trim
    trim = hover_trim(load_params(), SimOptions(flybar="averaged"))
    t = np.arange(0, 1.0, 0.02)
    write_flight_log(tmp_path / "l.csv", t, {c: np.full(t.size, trim.delta[i]) for i, c in enumerate(DELTA_COLS)})
    assert cli_main(["replay", str(tmp_path / "l.csv"), "--flybar", "averaged", "--csv", str(tmp_path / "o.csv"),
                     "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "50 input rows from delta columns" in out and "245 steps of 4 ms" in out
    back = load_schedule(tmp_path / "o.csv").log
    assert np.max(np.abs(back.outputs["z_m"] + 2.0)) < 1e-9        # hover from trim stays put
    (tmp_path / "bad.csv").write_text("t_s,delta_o_rad\n0,1\n")
    assert cli_main(["replay", str(tmp_path / "bad.csv")]) == 2
    assert "bad.csv:1: missing column 'delta_phi_m'" in capsys.readouterr().err
