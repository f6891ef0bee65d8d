"""Replay reproduces the live run exactly, for every log format; tlog write -> read round trips; bad logs give
clear errors or counted rejects."""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

from heli_sitl.logs.dataflash import dataflash_input_streams
from heli_sitl.logs.flightlog import DELTA_COLS, read_flight_log, write_flight_log
from heli_sitl.logs.tlog import TlogWriter, mavlink2, read_tlog, tlog_input_streams
from heli_sitl.logs.ulog import ulog_input_streams
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.rc import load_rc_map
from heli_sitl.replay import ReplayError, load_schedule, replay, resample, zoh_index
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import S
from heli_sitl.swashplate import ArduPilotSwash, Px4HeliMixer
from heli_sitl.testing.logwriters import DataFlashWriter, write_dataflash_rc, write_ulog_rc

P = load_params()
OPT = SimOptions(flybar="averaged")     # 4 ms steps
TRIM = hover_trim(P, OPT)
RC_MAP = load_rc_map()
T0_US = 1_700_000_000_000_000           # a Unix-epoch origin, as QGC writes


def rc_rows(n=60, period_us=20_000, seed=0):
    """RC frames at 50 Hz around the hover trim: integer pulse widths, a roll/pitch/yaw wiggle."""
    rng = np.random.default_rng(seed)
    base = np.round(RC_MAP.delta_to_pwm(TRIM.delta)).astype(int)
    pwm = np.tile(base, (n, 1))
    pwm[:, 0] += rng.integers(-40, 41, n)
    pwm[:, 1] += rng.integers(-40, 41, n)
    pwm[:, 3] += rng.integers(-20, 21, n)
    t_us = T0_US + period_us * np.arange(n) + rng.integers(-300, 300, n) * (np.arange(n) > 0)
    return t_us, pwm


def live_run(t_rows_s, commands, sim_options=OPT, x0=None):
    """The live loop's way: step by step, the newest frame received by the step's start is in force."""
    sim = Simulator(P, sim_options)
    sim.reset(TRIM.state if x0 is None else x0)
    n = int(np.floor((t_rows_s[-1] - t_rows_s[0]) / sim.dt + 1e-6))
    xs = [sim.state]
    j = 0
    current = commands(0)
    for k in range(n):
        t = t_rows_s[0] + k * sim.dt
        while j + 1 < len(t_rows_s) and t_rows_s[j + 1] <= t + 1e-9:
            j += 1
            current = commands(j)
        delta, thr = current
        xs.append(sim.step(delta, throttle=thr).state)
    return np.array(xs)


def rc_command(pwm):
    def f(j):
        r = RC_MAP.pwm_to_delta(pwm[j].astype(float))
        return r.delta, r.throttle
    return f


def test_zoh_timing_convention():
    t_rows = np.array([0.0, 0.010, 0.0125, 0.020])
    steps = 0.004 * np.arange(6)            # 0, 4, 8, 12, 16, 20 ms
    assert zoh_index(t_rows, steps, 0.004).tolist() == [0, 0, 0, 1, 2, 3]
    # a row exactly on a step start is in force from that step (microsecond rounding tolerated)
    assert zoh_index(np.array([0.0, 0.008 - 1e-10]), steps, 0.004).tolist() == [0, 0, 1, 1, 1, 1]


def test_csv_delta_replay_equals_live_and_rewrites_exactly(tmp_path):
    rng = np.random.default_rng(1)
    n = 40
    t = np.cumsum(np.r_[0.0, rng.uniform(0.005, 0.03, n - 1)])   # non-uniform rows
    d = np.tile(TRIM.delta, (n, 1)) + rng.normal(0, [0.002, 0.0005, 0.0005, 0.01], (n, 4))
    write_flight_log(tmp_path / "in.csv", t, {c: d[:, i] for i, c in enumerate(DELTA_COLS)}, {})
    sched = load_schedule(tmp_path / "in.csv")
    res = replay(sched, P, OPT, x0=TRIM.state, csv_out=tmp_path / "out.csv")
    live = live_run(t, lambda j: (d[j], 1.0))
    assert res.x.shape == live.shape and np.array_equal(res.x, live)
    assert abs(res.x[-1, S["phi"]] - TRIM.state[S["phi"]]) > 1e-4    # the inputs did move the helicopter
    # the written log replays to the same trajectory, bit for bit
    back = read_flight_log(tmp_path / "out.csv")
    assert np.array_equal(back.outputs["phi_rad"], res.x[:, S["phi"]])
    res2 = replay(load_schedule(tmp_path / "out.csv"), P, OPT, x0=TRIM.state)
    assert np.array_equal(res2.x, res.x)
    # initial state from the log's first measured row
    res3 = replay(load_schedule(tmp_path / "out.csv"), P, OPT)
    assert np.array_equal(res3.x[:, S["phi"]], res.x[:, S["phi"]])


@pytest.mark.parametrize("beta_max_method", ["demod", "per_rev"])
def test_rotating_flybar_replay_in_blocks_equals_live(tmp_path, beta_max_method):
    """The rotating flybar carries a per-revolution tracker between calls: blocks must not disturb it."""
    from heli_sitl.loop import ManualClock
    opt = SimOptions(flybar="rotating", beta_max_method=beta_max_method)
    trim = hover_trim(P, opt)
    rng = np.random.default_rng(5)
    t = 0.02 * np.arange(20)
    d = np.tile(trim.delta, (20, 1)) + rng.normal(0, [0.002, 0.0005, 0.0005, 0.01], (20, 4))
    write_flight_log(tmp_path / "r.csv", t, {c: d[:, i] for i, c in enumerate(DELTA_COLS)}, {})
    res = replay(load_schedule(tmp_path / "r.csv"), P, opt, x0=trim.state, pacing="realtime", clock=ManualClock(),
                 block_s=0.037)
    assert np.array_equal(res.x, live_run(t, lambda j: (d[j], 1.0), opt, trim.state))


def test_csv_rc_replay_with_rc_map(tmp_path):
    t_us, pwm = rc_rows()
    t = (t_us - t_us[0]) * 1e-6
    write_flight_log(tmp_path / "rc.csv", t, {f"rc{i + 1}_us": pwm[:, i] for i in range(8)}, {},
                     meta={"rc_map": str(RC_MAP_PATH)})
    sched = load_schedule(tmp_path / "rc.csv")
    assert "RC map" in sched.source
    res = replay(sched, P, OPT, x0=TRIM.state)
    assert np.array_equal(res.x, live_run(t, rc_command(pwm)))


RC_MAP_PATH = os.path.join(os.path.dirname(__file__), "..", "params", "rc", "mode2.toml")


def _write_tlog_ours(path, t_us, pwm):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(path) as w:
        for k in range(len(t_us)):
            ch = [int(v) for v in pwm[k]] + [65535] * (18 - pwm.shape[1])
            msg = mavlink2.MAVLink_rc_channels_message(int(k * 20), pwm.shape[1], *ch, 255)
            w.write(msg.pack(mav), int(t_us[k]))
            hb = mavlink2.MAVLink_heartbeat_message(4, 12, 0, 0, 0, 3)
            w.write(hb.pack(mav), int(t_us[k]) + 5)     # other traffic in between is ignored


def test_tlog_replay_equals_live_ours_and_pymavlink(tmp_path):
    from pymavlink import mavutil
    t_us, pwm = rc_rows()
    t = (t_us - t_us[0]) * 1e-6
    live = live_run(t, rc_command(pwm))
    ours = tmp_path / "ours.tlog"
    _write_tlog_ours(ours, t_us, pwm[:, :8])
    res = replay(load_schedule(ours), P, OPT, x0=TRIM.state)
    assert np.array_equal(res.x, live)
    # the same records written through pymavlink's own log file object
    theirs = tmp_path / "pymavlink.tlog"
    mlog = mavutil.mavlogfile(str(theirs), write=True)
    for k in range(len(t_us)):
        ch = [int(v) for v in pwm[k, :8]] + [65535] * 10
        mlog.write(struct.pack(">Q", int(t_us[k])) + mlog.mav.rc_channels_encode(k * 20, 8, *ch, 255).pack(mlog.mav))
    mlog.close()
    res2 = replay(load_schedule(theirs), P, OPT, x0=TRIM.state)
    assert np.array_equal(res2.x, live)


def test_tlog_round_trip_and_pymavlink_reads_ours(tmp_path):
    from pymavlink import mavutil
    path = tmp_path / "rt.tlog"
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink2.MAVLink_hil_actuator_controls_message(1000 * k, [0.01 * k] * 16, 129, 1) for k in range(5)]
    msgs += [mavlink2.MAVLink_servo_output_raw_message(7, 0, *([1100 + k for k in range(8)]), *([0] * 8))]
    msgs += [mavlink2.MAVLink_rc_channels_override_message(1, 1, 1600, 65535, 0, *([65535] * 5), *([0] * 10))]
    times = [T0_US + 4000 * k for k in range(len(msgs))]
    with TlogWriter(path) as w:
        for m, t in zip(msgs, times):
            w.write(m.pack(mav), t)
    data = read_tlog(path)
    assert data.t_us == times and data.rejected == 0
    assert [m.get_type() for m in data.messages] == [m.get_type() for m in msgs]
    assert data.messages[3].controls[0] == pytest.approx(0.03, abs=1e-7) and data.messages[3].mode == 129
    # pymavlink's reader sees the same messages at the same times
    conn = mavutil.mavlink_connection(str(path))
    seen = []
    while (m := conn.recv_match()) is not None:
        seen.append((round(m._timestamp * 1e6), m.get_type()))
    conn.close()
    assert seen == [(t, m.get_type()) for t, m in zip(times, msgs)]
    streams = tlog_input_streams(path)
    assert set(streams) == {"actuator_norm", "servo_us", "rc_override_us"}
    assert streams["actuator_norm"].values.shape == (5, 16)
    assert np.allclose(streams["actuator_norm"].t_s, 0.004 * np.arange(5))
    ov = streams["rc_override_us"].values[0]
    assert ov[0] == 1600 and np.isnan(ov[1]) and ov[2] == -1 and np.isnan(ov[8])


def _px4_controls(mixer, n, seed, delta=None):
    """n float32 control vectors around the mixer's image of the hover trim (Motor1 at 1.0)."""
    c_trim = mixer.delta_to_actuators(TRIM.delta if delta is None else delta, 1.0)
    rng = np.random.default_rng(seed)
    c = np.tile(c_trim, (n, 1))
    used = [mixer.ch_tail, *mixer.ch_swash.tolist()]
    c[:, used] += rng.normal(0, 0.01, (n, len(used)))
    return c.astype(np.float32)


def _write_hil_actuator_tlog(path, t_us, controls, modes=None):
    mav = mavlink2.MAVLink(None)
    with TlogWriter(path) as w:
        for k in range(len(t_us)):
            mode = 129 if modes is None else int(modes[k])
            w.write(mavlink2.MAVLink_hil_actuator_controls_message(k, controls[k].tolist(), mode, 1).pack(mav),
                    int(t_us[k]))


def test_tlog_actuator_replay_equals_live(tmp_path):
    """HIL_ACTUATOR_CONTROLS (float32 on the wire) through the PX4 mixer of params/px4_heli.toml."""
    mixer = Px4HeliMixer.from_toml()
    n = 50
    u32 = _px4_controls(mixer, n, seed=2)
    t_us = T0_US + 4000 * np.arange(n)          # one per 4 ms loop step, as PX4 lockstep answers
    _write_hil_actuator_tlog(tmp_path / "act.tlog", t_us, u32)
    sched = load_schedule(tmp_path / "act.tlog")
    assert sched.source.startswith("HIL_ACTUATOR_CONTROLS via PX4 mixer") and "px4_heli.toml" in sched.source
    res = replay(sched, P, OPT, x0=TRIM.state)
    t = (t_us - t_us[0]) * 1e-6
    live = live_run(t, lambda j: mixer.actuators_to_delta(u32[j].astype(float)))
    assert np.array_equal(res.x, live)
    assert abs(res.x[-1, S["phi"]] - TRIM.state[S["phi"]]) > 1e-5    # the controls did move the helicopter


def test_px4_actuator_replay_gives_the_bridge_mixers_delta(tmp_path):
    """Cross-check: a replayed HIL_ACTUATOR_CONTROLS .tlog gives exactly the delta and throttle that the live
    link's mixer (autopilot_bridge.swashplate.Px4HeliMixer, as autopilot_bridge.px4_hil calls it) gives for the
    same controls; a disarmed row gives throttle 0, a non-finite row is rejected and the previous row held;
    a user mixer file (tail servo airframe) is honoured."""
    from autopilot_bridge.swashplate import Px4HeliMixer as BridgeMixer
    from autopilot_bridge.swashplate import load_px4_mixer
    assert BridgeMixer is Px4HeliMixer                      # one implementation, re-exported
    n = 30
    t_us = T0_US + 20_000 * np.arange(n)
    for airframe, mixer_file in ((10, None), (11, "tail_servo.toml")):
        bridge = load_px4_mixer(CA_AIRFRAME=airframe)
        path = None
        if mixer_file is not None:
            path = tmp_path / mixer_file
            text = (Path(__file__).parent.parent / "params" / "px4_heli.toml").read_text()
            path.write_text(text.replace("CA_AIRFRAME = 10", "CA_AIRFRAME = 11"))
        u32 = _px4_controls(bridge, n, seed=airframe)
        modes = np.full(n, 129)
        modes[20:24] = 1                                     # disarmed for four rows
        u32[10, 3] = np.nan                                  # a row the link rejects
        _write_hil_actuator_tlog(tmp_path / "x.tlog", t_us, u32, modes)
        sched = load_schedule(tmp_path / "x.tlog", actuator_map=path)
        assert sched.rejected == 1 and len(sched.t_s) == n - 1
        keep = [k for k in range(n) if k != 10]
        assert np.array_equal(sched.t_s, ((t_us - t_us[0]) * 1e-6)[keep])
        for j, k in enumerate(keep):
            d, thr = bridge.actuators_to_delta(np.clip(u32[k].astype(float), -1.0, 1.0))
            assert np.array_equal(sched.delta[j], d)
            assert sched.throttle[j] == (0.0 if 20 <= k < 24 else thr) and thr == 1.0
    # the tail servo airframe reads channel 2 as a servo: 5 deg at 0, 10 deg per unit (px4_heli.toml)
    assert sched.delta[0, 3] == pytest.approx(np.radians(5.0 + 10.0 * float(u32[0, 1])), abs=1e-12)


def test_ardupilot_servo_pwm_replay_gives_the_bridge_swash_delta(tmp_path):
    """SERVO_OUTPUT_RAW (.tlog) and RCOU (DataFlash .bin) go through ArduPilotSwash.pwm_to_delta, the live JSON
    link's mixing: same delta, same throttle (servo 8 RSC, interlock), and replay equals live, for H3_120 (default)
    and H3_140 (selected)."""
    from autopilot_bridge.swashplate import ArduPilotSwash as BridgeSwash
    n = 40
    rng = np.random.default_rng(7)
    t_us = 5_000_000 + 20_000 * np.arange(n)
    for kind in ("H3_120", "H3_140"):
        bridge = BridgeSwash(kind)
        pwm = np.tile(np.round(bridge.delta_to_pwm(TRIM.delta, 1.0)), (n, 1)).astype(int)
        pwm[:, :4] += rng.integers(-15, 16, (n, 4))
        pwm[30:, 7] = 1100                                   # interlock off: throttle 0
        mav = mavlink2.MAVLink(None)
        with TlogWriter(tmp_path / "s.tlog") as w:
            for k in range(n):
                w.write(mavlink2.MAVLink_servo_output_raw_message(k, 0, *pwm[k, :16].tolist()).pack(mav),
                        int(t_us[k]))
        write_dataflash_rc(tmp_path / "s.bin", t_us, rcou_us=pwm[:, :14])
        want = [bridge.pwm_to_delta(pwm[k].astype(float)) for k in range(n)]
        assert want[0][1] == pytest.approx(1.0) and want[-1][1] == 0.0
        for f, src in (("s.tlog", "SERVO_OUTPUT_RAW"), ("s.bin", "RCOU")):
            sched = load_schedule(tmp_path / f, swash=None if kind == "H3_120" else kind)
            assert sched.source == f"{src} via ArduPilot {kind} swashplate"
            for k in range(n):
                assert np.array_equal(sched.delta[k], want[k][0]) and sched.throttle[k] == want[k][1]
    res = replay(sched, P, OPT, x0=TRIM.state)
    live = live_run((t_us - t_us[0]) * 1e-6, lambda j: want[j])
    assert np.array_equal(res.x, live)
    with pytest.raises(ReplayError, match="swash must be one of H3_120, H3_140, H1"):
        load_schedule(tmp_path / "s.bin", swash="H4_90")


def test_ulog_actuator_outputs_through_px4_mixer(tmp_path):
    """actuator_outputs: PX4 SITL's normalised values and a real vehicle's PWM (1000..2000 us, PX4's output
    law inverted) both reach the delta the PX4 mixer gives; throttle reaches the governor model."""
    mixer = Px4HeliMixer.from_toml()
    n = 25
    u32 = _px4_controls(mixer, n, seed=9)[:, :8]
    t_us = 2_000_000 + 20_000 * np.arange(n)
    write_ulog_rc(tmp_path / "n.ulg", t_us, actuator_outputs=u32)
    sched = load_schedule(tmp_path / "n.ulg")
    assert sched.source.startswith("actuator_outputs via PX4 mixer")
    for k in range(n):
        d, thr = mixer.actuators_to_delta(np.r_[u32[k].astype(float), np.zeros(8)])
        assert np.array_equal(sched.delta[k], d) and sched.throttle[k] == thr
    # PWM: motors 1000 + 1000 u (Motor1, tail ESC), servos 1500 + 500 u
    pwm = np.where(np.isin(np.arange(8), [0, 1]), 1000.0 + 1000.0 * u32, 1500.0 + 500.0 * u32).round().astype(float)
    pwm[15:, 0] = 1000.0                                 # motor stopped: throttle 0
    write_ulog_rc(tmp_path / "p.ulg", t_us, actuator_outputs=pwm)
    sched = load_schedule(tmp_path / "p.ulg")
    assert sched.source.startswith("actuator_outputs via PX4 PWM -> PX4 mixer")
    c = np.zeros(16)
    c[:8] = [(pwm[3, i] - 1000.0) / 1000.0 if i < 2 else (pwm[3, i] - 1500.0) / 500.0 for i in range(8)]
    d, _ = mixer.actuators_to_delta(c)
    assert np.array_equal(sched.delta[3], d)
    assert sched.throttle[:15].tolist() == [1.0] * 15 and sched.throttle[15:].tolist() == [0.0] * 10
    gov = SimOptions(flybar="averaged", rotor="governor")
    trim = hover_trim(P, gov)
    res = replay(sched, P, gov, x0=trim.state)
    assert np.array_equal(res.x, live_run((t_us - t_us[0]) * 1e-6, lambda j: (sched.delta[j], sched.throttle[j]),
                                          gov, trim.state))
    om = S["omega_rotor"]
    assert res.x[-1, om] < 0.99 * trim.state[om]         # throttle 0 reached the governor: the rotor slows


def test_rc_override_layered_on_rc_channels(tmp_path):
    """RC_CHANNELS_OVERRIDE: a set channel overrides RC_CHANNELS, UINT16_MAX keeps the previous override,
    0 releases channel 1-8 back to the radio."""
    mav = mavlink2.MAVLink(None)
    path = tmp_path / "ov.tlog"
    rc = [1500, 1500, 1500, 1500, 1000, 1000, 1000, 1000]
    with TlogWriter(path) as w:
        for k in range(4):
            w.write(mavlink2.MAVLink_rc_channels_message(k, 8, *rc, *([65535] * 10), 255).pack(mav), 100_000 * k)
        w.write(mavlink2.MAVLink_rc_channels_override_message(1, 1, 1600, 65535, *([65535] * 6), *([0] * 10))
                .pack(mav), 50_000)
        w.write(mavlink2.MAVLink_rc_channels_override_message(1, 1, 65535, 1400, *([65535] * 6), *([0] * 10))
                .pack(mav), 150_000)
        w.write(mavlink2.MAVLink_rc_channels_override_message(1, 1, 0, 65535, *([65535] * 6), *([0] * 10))
                .pack(mav), 250_000)
    sched = load_schedule(path, source="rc")
    assert np.allclose(sched.t_s, [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3])
    assert sched.rc_us[:, 0].tolist() == [1500, 1600, 1600, 1600, 1600, 1500, 1500]
    assert sched.rc_us[:, 1].tolist() == [1500, 1500, 1500, 1400, 1400, 1400, 1400]
    assert sched.delta[1, 1] == pytest.approx(0.2 * 0.008) and sched.delta[5, 1] == 0.0   # 8 mm throw, 100 us


def test_dataflash_replay_equals_live(tmp_path):
    t_us, pwm = rc_rows(seed=3)
    t_us = t_us - T0_US + 5_000_000            # boot-relative microseconds
    write_dataflash_rc(tmp_path / "rc.bin", t_us, rcin_us=pwm[:, :8])
    streams = dataflash_input_streams(tmp_path / "rc.bin")
    assert np.array_equal(streams["rc_us"].values[:, :8], pwm[:, :8])
    res = replay(load_schedule(tmp_path / "rc.bin"), P, OPT, x0=TRIM.state)
    assert np.array_equal(res.x, live_run((t_us - t_us[0]) * 1e-6, rc_command(pwm)))


def test_ulog_replay_equals_live(tmp_path):
    t_us, pwm = rc_rows(seed=4)
    t_us = t_us - T0_US + 3_000_000
    write_ulog_rc(tmp_path / "rc.ulg", t_us, input_rc_us=pwm[:, :8])
    stream = ulog_input_streams(tmp_path / "rc.ulg")["rc_us"]          # read back by pyulog
    assert np.array_equal(stream.values[:, :8], pwm[:, :8]) and np.isnan(stream.values[:, 8:]).all()
    assert np.array_equal(np.round(stream.t_s * 1e6), t_us - t_us[0])
    res = replay(load_schedule(tmp_path / "rc.ulg"), P, OPT, x0=TRIM.state)
    assert np.array_equal(res.x, live_run((t_us - t_us[0]) * 1e-6, rc_command(pwm)))


def test_realtime_pacing_same_trajectory_and_paces_clock(tmp_path):
    from heli_sitl.loop import ManualClock
    t_us, pwm = rc_rows(n=30)
    _write_tlog_ours(tmp_path / "a.tlog", t_us, pwm[:, :8])
    sched = load_schedule(tmp_path / "a.tlog")
    fast = replay(sched, P, OPT, x0=TRIM.state)
    clock = ManualClock(100.0)
    ticks = []
    slow = replay(sched, P, OPT, x0=TRIM.state, pacing="realtime", clock=clock, speed=2.0, block_s=0.1,
                  progress=lambda done, total: ticks.append((done, clock.now())))
    assert np.array_equal(fast.x, slow.x)
    n_steps = len(fast.t) - 1
    assert clock.now() == pytest.approx(100.0 + n_steps * OPT.step_s / 2.0, abs=1e-9)
    assert len(ticks) == int(np.ceil(n_steps / 25))


def test_rrd_written_with_rc_channels(tmp_path):
    from rerun.chunk import RrdReader
    t_us, pwm = rc_rows(n=30)
    _write_tlog_ours(tmp_path / "a.tlog", t_us, pwm[:, :8])
    res = replay(load_schedule(tmp_path / "a.tlog"), P, OPT, x0=TRIM.state, rrd=tmp_path / "a.rrd")
    chunks = RrdReader(str(tmp_path / "a.rrd")).stream().filter(content="/rc/**").to_chunks()
    assert sum(c.num_rows for c in chunks) >= len(res.t) - 1


def test_corrupt_tlog_counts_rejects_and_resyncs(tmp_path):
    t_us, pwm = rc_rows(n=10)
    mav = mavlink2.MAVLink(None)
    recs = [bytearray(struct.pack(">Q", int(t)) + mavlink2.MAVLink_rc_channels_message(
        0, 8, *[int(v) for v in pwm[k, :8]], *([65535] * 10), 255).pack(mav)) for k, t in enumerate(t_us)]
    recs[0][8 + 12] ^= 0xFF                    # bad CRC in the first record's payload
    raw = b"".join(recs[:4]) + b"\x00\x13garbage\xfd" + b"".join(recs[4:])
    path = tmp_path / "c.tlog"
    path.write_bytes(raw[:-7])                 # and a truncated tail
    data = read_tlog(path)
    assert data.rejected == 2
    assert any("byte 0: rejected frame (invalid MAVLink CRC" in s for s in data.notes)
    assert any("truncated final record" in s for s in data.notes)
    assert any("skipped 10 byte(s) of garbage" in s for s in data.notes)
    assert data.t_us == [int(t) for t in t_us[1:9]]
    streams = tlog_input_streams(path)
    assert streams["rc_us"].rejected == 2 and np.array_equal(streams["rc_us"].values[:, :8], pwm[1:9, :8])


@pytest.mark.parametrize("suffix, content, pattern", [
    (".tlog", b"", r"x\.tlog: empty file"),
    (".tlog", b"hello world, not a tlog at all" * 3, r"x\.tlog: no valid MAVLink record"),
    (".bin", b"\x00\x01\x02", r"x\.bin: byte 0: not a DataFlash log"),
    (".ulg", b"NotULog" + bytes(20), r"x\.ulg: byte 0: not a ULog file"),
    (".txt", b"a", r"x\.txt: unknown log type"),
    (".csv", b"t_s,phi_rad\n0,1\n", r"x\.csv:1: no input columns"),
])
def test_bad_logs_name_the_file(tmp_path, suffix, content, pattern):
    p = tmp_path / f"x{suffix}"
    p.write_bytes(content)
    with pytest.raises(ReplayError, match=pattern):
        load_schedule(p)


def test_missing_stream_and_too_short(tmp_path):
    path = tmp_path / "hb.tlog"
    mav = mavlink2.MAVLink(None)
    with TlogWriter(path) as w:
        w.write(mavlink2.MAVLink_heartbeat_message(4, 12, 0, 0, 0, 3).pack(mav), 1)
    with pytest.raises(ReplayError, match=r"hb\.tlog: no RC input in the log"):
        load_schedule(path)
    with DataFlashWriter(tmp_path / "e.bin") as w:
        w.add_format(70, "BARO", "Qf", "TimeUS,Alt")
        w.write("BARO", 1, 2.0)
    with pytest.raises(ReplayError, match=r"e\.bin: no RCIN or RCOU"):
        load_schedule(tmp_path / "e.bin")
    write_flight_log(tmp_path / "s.csv", [0.0, 0.001], {c: [0.0, 0.0] for c in DELTA_COLS}, {})
    with pytest.raises(ReplayError, match="shorter than one step"):
        resample(load_schedule(tmp_path / "s.csv"), 0.004)


def test_px4_mixer_file_errors_name_file_and_key(tmp_path):
    mixer_text = (Path(__file__).parent.parent / "params" / "px4_heli.toml").read_text()
    n = 5
    _write_hil_actuator_tlog(tmp_path / "a.tlog", T0_US + 4000 * np.arange(n),
                             _px4_controls(Px4HeliMixer.from_toml(), n, seed=1))
    p = tmp_path / "m.toml"
    p.write_text(mixer_text + "\n[actuator_map]\nbogus = 1\n")
    with pytest.raises(ReplayError, match=r"m\.toml: unknown section '\[actuator_map\]'"):
        load_schedule(tmp_path / "a.tlog", actuator_map=p)
    p.write_text(mixer_text.replace("cyclic_m_per_unit = 0.008", "cyclic_m_per_unit = -1"))
    with pytest.raises(ReplayError, match=r"m\.toml: key 'physical.cyclic_m_per_unit' must be > 0"):
        load_schedule(tmp_path / "a.tlog", actuator_map=p)
    with pytest.raises(ReplayError, match=r"nope\.toml: cannot read mixer file"):
        load_schedule(tmp_path / "a.tlog", actuator_map=tmp_path / "nope.toml")
    # cyclic 4 mm per unit instead of 8: half the cyclic travel from the same controls
    p.write_text(mixer_text.replace("cyclic_m_per_unit = 0.008", "cyclic_m_per_unit = 0.004"))
    a = load_schedule(tmp_path / "a.tlog")
    b = load_schedule(tmp_path / "a.tlog", actuator_map=p)
    assert np.array_equal(b.delta[:, 1:3], a.delta[:, 1:3] / 2) and np.array_equal(b.delta[:, 0], a.delta[:, 0])


def test_tlog_reads_mavlink1_and_signed_frames(tmp_path):
    from pymavlink.dialects.v10 import ardupilotmega as mavlink1
    v1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    frame1 = mavlink1.MAVLink_rc_channels_raw_message(0, 0, *([1500] * 8), 255).pack(v1)
    assert frame1[0] == 0xFE
    v2 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v2.signing.secret_key = bytes(range(32))
    v2.signing.link_id = 1
    v2.signing.timestamp = 1
    v2.signing.sign_outgoing = True
    frame2 = mavlink2.MAVLink_rc_channels_message(0, 8, *([1600] * 8), *([65535] * 10), 255).pack(v2)
    assert frame2[0] == 0xFD and frame2[2] & 0x01            # signed: 13-byte signature appended
    plain = mavlink2.MAVLink_rc_channels_message(1, 8, *([1700] * 8), *([65535] * 10), 255).pack(mavlink2.MAVLink(None))
    with TlogWriter(tmp_path / "mix.tlog") as w:
        w.write(frame1, 10)
        w.write(frame2, 20)
        w.write(plain, 30)
    data = read_tlog(tmp_path / "mix.tlog")
    assert [m.get_type() for m in data.messages] == ["RC_CHANNELS_RAW", "RC_CHANNELS", "RC_CHANNELS"]
    assert data.t_us == [10, 20, 30] and data.rejected == 0
    rc = tlog_input_streams(tmp_path / "mix.tlog")["rc_us"]
    assert rc.values[:, 0].tolist() == [1600.0, 1700.0]
    with TlogWriter(tmp_path / "raw.tlog") as w:       # RC_CHANNELS_RAW alone is used as the RC input
        w.write(frame1, 10)
        w.write(mavlink1.MAVLink_rc_channels_raw_message(0, 0, *([1550] * 8), 255).pack(v1), 40)
    rc = tlog_input_streams(tmp_path / "raw.tlog")["rc_us"]
    assert rc.source == "RC_CHANNELS_RAW" and rc.values[:, 0].tolist() == [1500.0, 1550.0]
    assert np.isnan(rc.values[:, 8:]).all()
    with TlogWriter(tmp_path / "x.tlog") as w, pytest.raises(ValueError, match="not a MAVLink frame"):
        w.write(b"\x00" * 12, 0)


def test_cli_replay_actuator_options(tmp_path, capsys):
    """`heli-sitl replay`: --swash picks the ArduPilot swashplate, --servo-pwm px4 reads SERVO_OUTPUT_RAW through
    the PX4 mixer, --actuator-map names a px4_heli.toml-style file (a bad one: exit 2, the file in the message)."""
    from heli_sitl.cli import main as cli_main
    n = 30
    mav = mavlink2.MAVLink(None)
    pwm = np.round(ArduPilotSwash("H1").delta_to_pwm(TRIM.delta, 1.0)).astype(int)
    with TlogWriter(tmp_path / "s.tlog") as w:
        for k in range(n):
            w.write(mavlink2.MAVLink_servo_output_raw_message(k, 0, *pwm.tolist()).pack(mav), 20_000 * k)
    out = tmp_path / "o.csv"
    assert cli_main(["replay", str(tmp_path / "s.tlog"), "--swash", "H1", "--csv", str(out), "--no-progress"]) == 0
    assert "30 input rows from SERVO_OUTPUT_RAW via ArduPilot H1 swashplate" in capsys.readouterr().out
    d = read_flight_log(out).delta()
    assert np.array_equal(d[0], ArduPilotSwash("H1").pwm_to_delta(pwm.astype(float))[0])
    assert cli_main(["replay", str(tmp_path / "s.tlog"), "--servo-pwm", "px4", "--no-progress"]) == 0
    assert "SERVO_OUTPUT_RAW via PX4 PWM -> PX4 mixer" in capsys.readouterr().out
    (tmp_path / "bad.toml").write_text("[meta]\nformat = 'heli-px4-mixer/1'\n")
    assert cli_main(["replay", str(tmp_path / "s.tlog"), "--servo-pwm", "px4", "--actuator-map",
                     str(tmp_path / "bad.toml")]) == 2
    assert "bad.toml: missing section '[px4]'" in capsys.readouterr().err


def test_the_schedule_kind_says_where_delta_came_from(tmp_path):
    """The replay command picks the governor for an autopilot's outputs from the schedule's kind (not from
    the text of its source)."""
    from heli_sitl.replay import ScheduleKind
    t_us = np.arange(10) * 20_000
    pwm = np.full((10, 14), 1500.0)
    write_dataflash_rc(tmp_path / "rc.bin", t_us, rcin_us=pwm[:, :8], rcou_us=pwm)
    write_ulog_rc(tmp_path / "a.ulg", t_us, actuator_outputs=np.zeros((10, 8)))
    kinds = {"rc": load_schedule(tmp_path / "rc.bin", source="rc").kind,
             "servo": load_schedule(tmp_path / "rc.bin", source="actuators").kind,
             "px4": load_schedule(tmp_path / "a.ulg").kind}
    write_flight_log(tmp_path / "d.csv", t_us * 1e-6, {c: np.zeros(10) for c in DELTA_COLS})
    kinds["delta"] = load_schedule(tmp_path / "d.csv").kind
    assert kinds == {"rc": ScheduleKind.RC, "servo": ScheduleKind.ARDUPILOT_SWASH, "px4": ScheduleKind.PX4_MIXER,
                     "delta": ScheduleKind.DELTA}
    assert [k.from_autopilot for k in kinds.values()] == [False, True, True, False]


def test_stream_kinds_are_an_enum():
    from heli_sitl.logs.streams import InputStream, StreamKind
    s = InputStream("px4_pwm_us", [0.0, 0.02], np.zeros((2, 8)))
    assert s.kind is StreamKind.PX4_PWM_US and s.kind == "px4_pwm_us" and s.cleaned().kind is StreamKind.PX4_PWM_US
    with pytest.raises(ValueError, match="unknown kind 'pwm'"):
        InputStream("pwm", [0.0], np.zeros((1, 8)))
