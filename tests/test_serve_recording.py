"""`heli-sitl serve --tlog --rrd`: a lockstep flight with the PX4 test autopilot over real sockets, recorded; the
.tlog replayed through the model reproduces the live state trajectory bit for bit; the .rrd read back with
rerun.chunk.RrdReader holds every frame; SIGINT / SIGTERM close both files."""
from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from pymavlink import mavutil  # noqa: E402

from autopilot_bridge import serve  # noqa: E402
from heli_sitl.logs.tlog import read_tlog  # noqa: E402
from heli_sitl.model import SimOptions  # noqa: E402
from heli_sitl.replay import InputSchedule, load_schedule, replay  # noqa: E402
from heli_sitl.state import O, S  # noqa: E402
from px4_test_autopilot import Plan, Px4TestAutopilot  # noqa: E402
from sitl_helpers import ClientThread, build, serve_args  # noqa: E402

pytestmark = pytest.mark.network

REPO = Path(__file__).resolve().parent.parent
EPOCH_US = 1_700_000_000_000_000      # sitl_helpers.build's wall clock (1.7e9 s): the .tlog time origin
FRAME_US = 4000
T_END_S = 9.0                         # arm 0.5 s, spool-up 4 s, climb from 6.5 s: airborne at the end


def rerun_bin() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


def read_scalars(path, entity: str):
    """(sim_time ns (N,), values (N, k)) of one scalar entity, sorted by time."""
    chunks = RrdReader(str(path)).stream().filter(content=entity, has_timeline="sim_time").to_chunks()
    ts, vs = [], []
    for c in chunks:
        b = c.to_record_batch()
        ts.append(b.column("sim_time").cast(pa.int64()).to_numpy())
        flat = b.column("Scalars:scalars").flatten()
        while pa.types.is_list(flat.type) or pa.types.is_fixed_size_list(flat.type):
            flat = flat.flatten()
        vs.append(np.asarray(flat.to_numpy(zero_copy_only=False), dtype=float).reshape(c.num_rows, -1))
    if not ts:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 1))
    t, v = np.concatenate(ts), np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """9 s of sim time in lockstep with the test autopilot (a thread, TCP), a GCS link to a UDP socket; both
    recorded. Every frame's time, state, outputs and command source are kept from the loop itself."""
    d = tmp_path_factory.mktemp("serve_rec")
    tlog, rrd = d / "run.tlog", d / "run.rrd"
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs",
              f"udpout:127.0.0.1:{gcs_sock.getsockname()[1]}", "--tlog", str(tlog), "--rrd", str(rrd))
    frames = []
    try:
        px4 = s.extra["px4"]
        ap = Px4TestAutopilot(px4.link.local_port, plan=Plan())
        th = ClientThread(lambda: ap.run(until_landed=False, timeout_s=120))
        ap.connect()
        th.start()
        s.loop.on_frame = lambda f: frames.append((f.time_usec, f.state, f.step.out.copy(), f.command.source))
        w0 = time.perf_counter()
        s.loop.run(until=lambda f: f.t_s >= T_END_S - 1e-9 or not th.is_alive())
        wall = time.perf_counter() - w0
        assert th.is_alive(), "the test autopilot stopped before the end of the run"
        counts = {lk.name: (lk.counters.tx_msgs, lk.counters.rx_msgs) for lk in s.links}
        stats = s.loop.stats
    finally:
        s.close()           # closes the links (the autopilot sees EOF) and both recordings
        gcs_sock.close()
    th.join_checked(10)
    print(f"live run: {len(frames)} frames ({stats.lockstep_frames} lockstep) in {wall:.2f} s wall, "
          f"tlog {s.tlog.count} frames, rrd {s.recorder.frames} frames")
    return {"s": s, "frames": frames, "tlog": tlog, "rrd": rrd, "counts": counts, "stats": stats}


def test_tlog_holds_every_frame_with_sim_time_stamps(live):
    s, tlog = live["s"], live["tlog"]
    data = read_tlog(tlog)
    n = len(data.messages)
    assert data.rejected == 0 and data.unknown == 0
    # every frame sent and received on both links, nothing else: the links' own counters
    assert n == s.tlog.count == sum(tx + rx for tx, rx in live["counts"].values())
    types = Counter(m.get_type() for m in data.messages)
    n_frames = len(live["frames"])
    # frames before the first answer run on the loop's default command (PX4's rule: the sim sends sensors on its
    # own until the first actuator message); the test autopilot boots like PX4 (45 sensors unanswered), and how
    # many more depends on when its first answer lands
    n_default = sum(1 for f in live["frames"] if f[3] == "default")
    assert 46 <= n_default <= 55
    assert types["HIL_SENSOR"] == n_frames                     # sent by the sim, one per frame
    # received: one answer per lockstep frame, each answering the sensor message of the frame before, and the
    # answers to older sensors at the end of the boot (they do not step)
    pc = s.extra["px4"].counters
    assert types["HIL_ACTUATOR_CONTROLS"] == n_frames - n_default + pc.actuator_stale + pc.actuator_unsolicited
    assert pc.actuator_stale + pc.actuator_unsolicited <= 5
    assert types["ATTITUDE"] >= 170 and types["HEARTBEAT"] >= 18   # GCS telemetry (20 Hz), heartbeats both ways
    # timestamps: the start wall time + sim time. A sensor message is stamped with its own time_usec; a lockstep
    # answer is stamped with the sim time of the poll that took it: the time of the sensor it answers
    t, sens = data.of_type("HIL_SENSOR")
    assert [int(v) - EPOCH_US for v in t] == [m.time_usec for m in sens] == [f[0] for f in live["frames"]]
    t, act = data.of_type("HIL_ACTUATOR_CONTROLS")
    assert np.all(np.diff(t)[n_default + 5:] == FRAME_US)  # lockstep: one answer per frame
    assert [int(v) - EPOCH_US for v in t] == [m.time_usec for m in act]
    assert np.all(np.diff(np.asarray(data.t_us, dtype=np.int64)) >= 0)
    # pymavlink's own tlog reader reads the same number of messages
    mlog = mavutil.mavlink_connection(str(tlog))
    got = Counter()
    while (m := mlog.recv_match()) is not None:
        got[m.get_type()] += 1
    mlog.close()
    assert sum(got.values()) == n and got == types


def test_tlog_replay_reproduces_the_live_trajectory_exactly(live):
    """The HIL_ACTUATOR_CONTROLS of the .tlog, through heli_sitl.replay (PX4 mixer, zero-order hold, the same
    compiled RK4), give the live states bit for bit at every frame.

    Timing: the answer to the sensor message of time t arrives while the loop waits at t; the loop applies it to
    the step [t, t + 4 ms). The .tlog stamps it t, and replay holds a row from its time on: the same step. The
    first answer arrives after one or a few frames run on the loop's default command (not in the file), so the
    replay starts from the live state at the first answer's time. The last answer
    (stamped 8.996 s) drove the last step; replay's duration_s holds it for that frame too."""
    frames = live["frames"]
    times = np.array([f[0] for f in frames])
    sched = load_schedule(live["tlog"])                              # source auto: the actuator outputs
    data = read_tlog(live["tlog"])
    t_act, _ = data.of_type("HIL_ACTUATOR_CONTROLS")
    # before lockstep starts two answers can land in one poll (same stamp): the reader keeps the last, which is
    # the one the live link applied, and counts the other as rejected
    n_same = int(np.sum(np.diff(np.asarray(t_act, dtype=np.int64)) == 0))
    assert sched.source.startswith("HIL_ACTUATOR_CONTROLS") and sched.rejected == n_same
    assert len(sched.t_s) == len(t_act) - n_same
    t_first = int(t_act[0]) - EPOCH_US
    j0 = int(np.nonzero(times == t_first)[0][0])
    # a frame is reported at the end of its step: the frame stamped t_first still ran on the default command,
    # every later one on the autopilot's answers
    assert all(f[3] == "default" for f in frames[:j0 + 1]) and all(f[3] == "px4" for f in frames[j0 + 1:])
    s = live["s"]
    opt = SimOptions(flybar="rotating", rotor="governor")    # serve's defaults
    res = replay(sched, s.sim.params, opt, x0=frames[j0][1], duration_s=(times[-1] - t_first) * 1e-6)
    per_frame = FRAME_US // 1000                             # 1 ms RK4 steps, 4 per frame
    x_rep = res.x[::per_frame]
    x_live = np.array([f[1] for f in frames[j0:]])
    assert x_rep.shape == x_live.shape == (len(frames) - j0, len(S))
    err = np.abs(x_rep - x_live).max()
    print(f"replay of {len(sched.t_s)} actuator rows over {res.t[-1]:.3f} s: max |x_replay - x_live| = {err:.3g}")
    assert np.array_equal(x_rep, x_live)
    # the run is not trivial: the rotor spun up under the governor and the helicopter left the ground
    assert x_live[-1, S["omega_rotor"]] > 100.0 and (-x_live[:, S["z"]]).max() > 0.5
    # ... and the comparison sees the timing: the same rows applied one frame early give another trajectory
    early = InputSchedule(sched.t_s[:-1], sched.delta[1:], sched.throttle[1:], "one frame early", sched.path)
    res2 = replay(early, s.sim.params, opt, x0=frames[j0][1], duration_s=(times[-1] - t_first) * 1e-6)
    assert np.abs(res2.x[::per_frame] - x_live).max() > 1e-6


def test_rrd_holds_every_frame_and_the_beta_max_values(live):
    frames, rrd = live["frames"], live["rrd"]
    r = subprocess.run([rerun_bin(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    t_ns, beta_max = read_scalars(rrd, "/flybar/beta_max")
    live_t_ns = np.array([f[0] for f in frames], dtype=np.int64) * 1000
    live_bm = np.array([f[2][O["beta_max"]] for f in frames])
    assert len(t_ns) == len(frames) == live["s"].recorder.frames
    assert np.abs(t_ns - live_t_ns).max() <= 1          # float seconds -> integer ns (Rerun truncates)
    assert np.array_equal(beta_max[:, 0], live_bm) and np.abs(live_bm).max() > 0   # bit for bit, not all zero
    t_pos, pos = read_scalars(rrd, "/state/position")
    assert len(t_pos) == len(frames)
    assert np.array_equal(pos, np.array([f[1][[S["x"], S["y"], S["z"]]] for f in frames]))
    # extra channels: actuator outputs while PX4 drives (all frames but the first), IMU every frame, GPS at
    # 10 Hz, link counters on the first frame and then at 2 Hz of sim time
    t_a, motor = read_scalars(rrd, "/actuators/0")
    n_default = sum(1 for f in frames if f[3] == "default")
    assert len(t_a) == len(frames) - n_default and motor[:, 0].max() > 0.9     # Motor1: spooled up
    assert len(read_scalars(rrd, "/sensors/accel_z_m_s2")[0]) == len(frames)
    assert len(read_scalars(rrd, "/gps/lat_deg")[0]) == 90
    t_c, rx = read_scalars(rrd, "/link/px4/rx_msgs")
    assert np.array_equal(t_c, np.array([4] + list(range(500, 9001, 500))) * 1_000_000)
    assert rx[-1, 0] <= live["counts"]["px4"][1] and rx[-1, 0] > 2000
    _, rej = read_scalars(rrd, "/link/px4/rx_rejects")
    assert np.all(rej == 0)


def test_serve_stops_on_sigint_and_sigterm_with_closed_recordings(tmp_path):
    """The command itself in two processes (real time, GCS telemetry to a UDP port): SIGINT to one, SIGTERM to
    the other; both exit 0 and leave a verified .rrd and a readable .tlog."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    procs = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            name = sig.name.lower()
            cmd = [sys.executable, "-m", "heli_sitl.cli", "serve", "--gcs", f"udpout:127.0.0.1:{sock.getsockname()[1]}",
                   "--status-hz", "0", "--tlog", str(tmp_path / f"{name}.tlog"), "--rrd", str(tmp_path / f"{name}.rrd")]
            procs[sig] = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)
        for sig, p in procs.items():
            line = p.stderr.readline()                      # printed when the loop starts
            while line.startswith("heli-sitl: "):           # the compile notice of a slow (first) start
                line = p.stderr.readline()
            assert line.startswith("heli-sitl serve: autopilot=none"), line
        t_end = time.monotonic() + 20.0                     # running: the .tlog is flushed every 0.25 s of wall
        while time.monotonic() < t_end and any((tmp_path / f"{sig.name.lower()}.tlog").stat().st_size < 1000
                                               for sig in procs):
            time.sleep(0.05)
        time.sleep(0.5)
        for sig, p in procs.items():
            p.send_signal(sig)
        outs = {sig: p.communicate(timeout=30) for sig, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        sock.close()
    for sig, p in procs.items():
        name = sig.name.lower()
        err = outs[sig][1]
        assert p.returncode == 0, err
        assert "stopped at t =" in err and "tlog:" in err and "rrd:" in err
        r = subprocess.run([rerun_bin(), "rrd", "verify", str(tmp_path / f"{name}.rrd")], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        # nothing lost at the stop: the files hold what the command says it recorded
        n_tlog = int(re.search(r"tlog: (\d+) frames", err).group(1))
        n_frames = int(re.search(r"rrd: (\d+) frames", err).group(1))
        data = read_tlog(tmp_path / f"{name}.tlog")
        assert data.rejected == 0 and len(data.messages) == n_tlog
        assert Counter(m.get_type() for m in data.messages)["ATTITUDE"] >= 5        # >= 0.25 s of telemetry
        t_ns, _ = read_scalars(tmp_path / f"{name}.rrd", "/flybar/beta_max")
        assert len(t_ns) == n_frames >= 60 and t_ns[-1] == pytest.approx(n_frames * FRAME_US * 1000, abs=1)


def test_bad_recording_path_is_a_clear_error_and_opens_nothing(tmp_path, capsys):
    missing = tmp_path / "no_such_dir" / "run.rrd"
    args = serve_args("--gcs", "none", "--rrd", str(missing))
    assert serve.main(args) == 2
    err = capsys.readouterr().err
    assert "--rrd" in err and "no_such_dir" in err and "does not exist" in err
    args = serve_args("--gcs", "none", "--tlog", str(tmp_path / "x.tlog"), "--rrd", str(tmp_path / "x.tlog"))
    assert serve.main(args) == 2
    assert "same file" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_ardupilot_servo_outputs_are_recorded(tmp_path):
    """ArduPilot JSON (not MAVLink: nothing for the .tlog) -> the .rrd holds the servo outputs of every packet
    that drove a frame, and the link counters."""
    from autopilot_bridge.swashplate import ArduPilotSwash
    from test_ardupilot_json import FakeArduPilot, run_client

    rrd = tmp_path / "ap.rrd"
    s = build("--autopilot", "ardupilot", "--ardupilot-port", "0", "--gcs", "none", "--rrd", str(rrd))
    sources = []
    try:
        ap = FakeArduPilot(s.extra["ardupilot"].local_port)
        pwm = ArduPilotSwash("H3_120").delta_to_pwm(np.array([0.02, 0.001, -0.002, 0.05]), 0.3)
        s.loop.on_frame = lambda f: sources.append(f.command.source)
        run_client(s, lambda: [ap.exchange(pwm) for _ in range(100)])
        ap.close()
    finally:
        s.close()
    n_ap = sources.count("ardupilot")
    assert n_ap >= 99
    t, v = read_scalars(rrd, "/actuators/servo1_us")
    assert len(t) == n_ap and np.all(v[:, 0] == round(pwm[0]))
    t8, v8 = read_scalars(rrd, "/actuators/servo8_us")
    assert np.all(v8[:, 0] == round(pwm[7]))
    _, pk = read_scalars(rrd, "/link/ardupilot/rx_packets")
    assert pk[0, 0] <= 1 and np.all(np.diff(pk[:, 0]) >= 0) and len(read_scalars(rrd, "/flybar/beta_max")[0]) == len(sources)


def test_sigkill_loses_at_most_half_a_second(tmp_path):
    """`serve --rrd --tlog` in real time, killed with SIGKILL: the .rrd is a readable prefix that ends within
    0.5 s of sim time of the kill (the status line, 50 Hz, says where the loop was), the .tlog parses."""
    import threading

    from rerun.error_utils import RerunWarning

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    rrd, tlog = tmp_path / "k.rrd", tmp_path / "k.tlog"
    cmd = [sys.executable, "-m", "heli_sitl.cli", "serve", "--gcs", f"udpout:127.0.0.1:{sock.getsockname()[1]}",
           "--status-hz", "50", "--tlog", str(tlog), "--rrd", str(rrd)]
    p = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE)
    last = [None]

    def reader():
        buf = b""
        while True:
            chunk = p.stderr.read1(4096)
            if not chunk:
                return
            buf = (buf + chunk)[-4096:]
            found = re.findall(rb"\rt +([0-9.]+) s \|", buf)
            if found:
                last[0] = float(found[-1])

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end and (last[0] is None or last[0] < 1.5):
            time.sleep(0.01)
        t_kill = last[0]
        p.kill()
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
        sock.close()
    th.join(5)
    p.stderr.close()
    assert t_kill is not None and t_kill >= 1.5
    with pytest.warns(RerunWarning, match="no footer"):
        t_ns, _ = read_scalars(rrd, "/flybar/beta_max")
    lost = t_kill - t_ns[-1] * 1e-9
    print(f"SIGKILL at sim t >= {t_kill:.3f} s: .rrd ends at {t_ns[-1] * 1e-9:.3f} s, lost <= {lost:.3f} s")
    assert len(t_ns) > 0 and lost <= 0.5
    data = read_tlog(tlog)                  # flushed every 0.25 s of wall time: a prefix, maybe a cut last record
    assert data.rejected <= 1 and (data.t_us[-1] - data.t_us[0]) * 1e-6 >= t_kill - 0.05 - 0.5
