"""Recordings written by heli_sitl.recording, read back with rerun.chunk.RrdReader (the real codec, real files)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader
from rerun.error_utils import RerunWarning
from scipy.spatial.transform import Rotation

from heli_sitl.commands.view import find_viewer
from heli_sitl.frames import quat_from_euler
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.recording import CORE_VIEWS, SERIES, VIEW_3D, Recorder, RecordingError
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import EULER, N_OUT, N_STATE, O, POS, S

REPO = Path(__file__).resolve().parent.parent


class FrozenClock:
    """Wall clock that only moves when told to."""

    def __init__(self, step: float = 0.0):
        self.t = 0.0
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def read_column(path, entity: str, component: str = "Scalars:scalars"):
    """(sim_time ns int64 (N,), values (N, k)) of one entity, rows sorted by time, and the chunk count."""
    chunks = RrdReader(str(path)).stream().filter(content=entity, has_timeline="sim_time").to_chunks()
    ts, vs = [], []
    for c in chunks:
        b = c.to_record_batch()
        ts.append(b.column("sim_time").cast(pa.int64()).to_numpy())
        col = b.column(component)
        flat = col.flatten()
        while pa.types.is_list(flat.type) or pa.types.is_fixed_size_list(flat.type):
            flat = flat.flatten()
        vs.append(np.asarray(flat.to_numpy(zero_copy_only=False), dtype=float).reshape(c.num_rows, -1))
    if not ts:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 1)), 0
    t = np.concatenate(ts)
    v = np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order], len(chunks)


@pytest.fixture(scope="module")
def fig14_run():
    """Hover trim, then the Fig. 14 pitch input (delta_theta + 4.5 mm for 1 s), averaged flybar, 2 s at 4 ms."""
    p = load_params()
    opt = SimOptions(flybar="averaged")
    trim = hover_trim(p, opt)
    sim = Simulator(p, opt)
    sim.reset(trim.state)
    n = 500
    delta = np.tile(trim.delta, (n, 1))
    delta[50:300, 2] += 0.0045
    traj = sim.run(delta)
    return p, opt, trim, delta, traj


def test_log_per_step_round_trip_beta_max(tmp_path, fig14_run):
    """The live path: sim.step then rec.log each step; every beta_max sample comes back, bit for bit."""
    p, opt, trim, delta, traj = fig14_run
    sim = Simulator(p, opt)
    sim.reset(trim.state)
    path = tmp_path / "live.rrd"
    ts, bm, pos, eul = [], [], [], []
    with Recorder(path, recording_id="live", params=p, clock=FrozenClock()) as rec:
        for k in range(delta.shape[0]):
            out = sim.step(delta[k])
            rec.log(out.t, out.state, out.out, delta[k], extra={"rc/ch2_us": 1500.0 + 1e5 * (delta[k, 2] - trim.delta[2])})
            ts.append(out.t)
            bm.append(out.beta_max)
            pos.append(out.state[POS])
            eul.append(out.state[EULER])
    ts, bm = np.array(ts), np.array(bm)
    assert np.max(bm) > 0.01  # the pitch input really moves the flybar
    t_ns, v, n_chunks = read_column(path, "/flybar/beta_max")
    assert t_ns.shape == (500,)
    assert np.array_equal(v[:, 0], bm)
    assert np.array_equal(t_ns, np.round(ts * 1e9).astype(np.int64))
    # 2 s of sim time in 0.25 s blocks (the frozen wall clock never forces one)
    assert n_chunks == rec.blocks_sent == 8
    _, v_pos, _ = read_column(path, "/state/position")
    assert np.array_equal(v_pos, np.array(pos))
    # the quaternion is R_IB: frames.quat_from_euler, and scipy's intrinsic ZYX agrees
    _, q, _ = read_column(path, "/state/quaternion")
    eul = np.array(eul)
    assert np.allclose(q, [quat_from_euler(*e) for e in eul], atol=1e-15)
    sp = Rotation.from_euler("ZYX", eul[:, ::-1]).as_quat()  # x, y, z, w
    sp = np.where(sp[:, 3:] < 0, -sp, sp)
    assert np.allclose(q[:, [1, 2, 3, 0]], sp, atol=1e-12)
    # the 3D pose carries the same numbers (quaternion as x, y, z, w, float32 in Rerun)
    _, tr, _ = read_column(path, "/world/heli", "Transform3D:translation")
    assert np.allclose(tr, np.array(pos), atol=1e-6 * (1 + np.abs(np.array(pos))))
    _, rc, _ = read_column(path, "/rc/ch2_us")
    assert rc.shape == (500, 1) and rc[100, 0] == pytest.approx(1950.0) and rc[400, 0] == pytest.approx(1500.0)


def test_log_block_equals_log(tmp_path, fig14_run):
    """Two paths, one file content: log_block of the trajectory == log of each row."""
    p, _, _, delta, traj = fig14_run
    t, x, y = traj.t[1:], traj.x[1:], traj.y[1:]
    link = np.where(np.arange(500) % 50 == 0, np.arange(500) // 50, np.nan)  # a 5 Hz counter, NaN = no sample
    with Recorder(tmp_path / "a.rrd", params=p) as ra:
        ra.log_block(t, x, y, delta, extra={"link/rx_bad": link})
    with Recorder(tmp_path / "b.rrd", params=p, clock=FrozenClock()) as rb:   # sends spread, 2 per log()
        for k in range(500):
            rb.log(t[k], x[k], y[k], delta[k], extra={"link/rx_bad": link[k]})
            if k in (63, 64):  # block 1 (t 0.004..0.256 s) is due at k = 63: 2 transforms, 19 series and
                # the link channel; 2 of these 22 go out per log() call
                assert rb.sends_per_log == 2
                assert rb.blocks_sent == 1 and len(rb._jobs) == 2 + len(SERIES) + 1 - 2 * (k - 62)
    for ent in ("/flybar/beta_max", "/flybar/a", "/flybar/c", "/state/euler", "/commands/delta_theta",
                "/rotor/thrust", "/rotor/moments", "/link/rx_bad"):
        ta, va, _ = read_column(tmp_path / "a.rrd", ent)
        tb, vb, _ = read_column(tmp_path / "b.rrd", ent)
        assert np.array_equal(ta, tb) and np.array_equal(va, vb), ent
    _, vl, _ = read_column(tmp_path / "a.rrd", "/link/rx_bad")
    assert vl[:, 0].tolist() == list(range(10))  # NaN rows dropped, 10 samples kept
    _, vb, _ = read_column(tmp_path / "a.rrd", "/flybar/beta_max")
    assert np.array_equal(vb[:, 0], y[:, O["beta_max"]])
    _, vd, _ = read_column(tmp_path / "a.rrd", "/commands/delta_theta")
    assert vd[60, 0] - vd[10, 0] == pytest.approx(0.0045, abs=1e-15)


def test_blueprint_views_and_coordinates(tmp_path, fig14_run):
    p, _, _, delta, traj = fig14_run
    path = tmp_path / "bp.rrd"
    with Recorder(path, params=p) as rec:
        rec.log_block(traj.t[1:], traj.x[1:], traj.y[1:], delta,
                      extra={"rc/ch1_us": np.full(500, 1500.0), "actuators/0": np.zeros(500),
                             "commands/throttle": np.ones(500)})
    reader = RrdReader(str(path))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    views = {}
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        b = c.to_record_batch()
        if "ViewBlueprint:display_name" in b.schema.names:
            views[b.column("ViewBlueprint:display_name").to_pylist()[-1][0]] = \
                b.column("ViewBlueprint:class_identifier").to_pylist()[-1][0]
    expected = {VIEW_3D: "3D", **{name: "TimeSeries" for name in CORE_VIEWS}, "rc": "TimeSeries",
                "actuators": "TimeSeries", "commands+": "TimeSeries"}   # an extra under an own group: 'commands+'
    assert views == expected
    assert {"attitude", "rates", "position", "flybar", "commands"} <= set(views)
    # NED: the world is right-handed with z down
    world = reader.stream().filter(content="/world", is_static=True).to_chunks()
    xyz = world[0].to_record_batch().column("ViewCoordinates:xyz").to_pylist()[0][0]
    assert xyz == [d.value for d in rr.ViewCoordinates.RIGHT_HAND_Z_DOWN.coordinates]
    assert xyz[2] == 2  # ViewDir.Down: z down, as NED
    # every series entity got data, and only the sim_time timeline exists (no wall-clock log_time)
    for ent in SERIES:
        t_ns, v, _ = read_column(path, "/" + ent)
        assert t_ns.shape == (500,), ent
    for c in reader.stream().to_chunks():
        assert "log_time" not in c.to_record_batch().schema.names


def test_rotor_disc_tilt_follows_flybar(tmp_path):
    """The rotor frame is tilted by -gain*A about x_B and -gain*C about y_B (section 3.6 sign of the moments)."""
    x = np.zeros(N_STATE)
    y = np.zeros(N_OUT)
    y[O["fb_a_used"]], y[O["fb_c_used"]] = 0.01, 0.0
    y2 = y.copy()
    y2[O["fb_a_used"]], y2[O["fb_c_used"]] = 0.0, -0.02
    path = tmp_path / "tilt.rrd"
    p = load_params()
    with Recorder(path, params=p, tilt_gain=5.0) as rec:
        rec.log(0.0, x, y, np.zeros(4))
        rec.log(0.1, x, y2, np.zeros(4))
    _, q, _ = read_column(path, "/world/heli/rotor", "Transform3D:quaternion")   # x, y, z, w
    assert np.allclose(q[0], [np.sin(-0.025), 0, 0, np.cos(-0.025)], atol=1e-7)
    assert np.allclose(q[1], [0, np.sin(0.05), 0, np.cos(0.05)], atol=1e-7)
    _, hub, _ = read_column(path, "/world/heli/rotor", "Transform3D:translation")
    assert np.allclose(hub[0], [-p.l_r_m, 0.0, -p.h_r_m], atol=1e-7)


def test_wall_clock_bounds_a_block(tmp_path):
    """block_s of sim time is large, the wall clock moves 0.1 s per call: a block is sent every 4 steps
    (waits of 0.0, 0.1, 0.2, 0.3 s: the fourth reaches block_wall_s = 0.25)."""
    clock = FrozenClock(step=0.1)
    path = tmp_path / "wall.rrd"
    x, y = np.zeros(N_STATE), np.zeros(N_OUT)
    with Recorder(path, block_s=100.0, clock=clock) as rec:
        for k in range(10):
            y[O["beta_max"]] = 0.001 * k
            rec.log(0.004 * k, x, y, np.zeros(4))
        assert rec.blocks_sent == 2 and rec.rows_sent == 8
    chunks = RrdReader(str(path)).stream().filter(content="/flybar/beta_max", has_timeline="sim_time").to_chunks()
    assert sorted(c.num_rows for c in chunks) == [2, 4, 4]


def test_two_recorders_in_one_process_stay_apart(tmp_path):
    x, y = np.zeros(N_STATE), np.zeros(N_OUT)
    ra = Recorder(tmp_path / "a.rrd", recording_id="A")
    rb = Recorder(tmp_path / "b.rrd", recording_id="B")
    for k in range(5):
        y[O["beta_max"]] = 1.0
        ra.log(0.01 * k, x, y, np.zeros(4))
        y[O["beta_max"]] = 2.0
        rb.log(0.01 * k, x, y, np.zeros(4))
    y[O["beta_max"]] = 2.0
    rb.log(0.05, x, y, np.zeros(4))
    ra.close()
    rb.close()
    _, va, _ = read_column(tmp_path / "a.rrd", "/flybar/beta_max")
    _, vb, _ = read_column(tmp_path / "b.rrd", "/flybar/beta_max")
    assert va[:, 0].tolist() == [1.0] * 5 and vb[:, 0].tolist() == [2.0] * 6
    assert RrdReader(str(tmp_path / "a.rrd")).recordings()[0].recording_id == "A"


@pytest.mark.skipif(find_viewer() is None and not os.environ.get("CI"),
                    reason="the rerun CLI (from the rerun-sdk wheel) is not installed")  # CI: must run
def test_closed_file_passes_rrd_verify(tmp_path, fig14_run):
    p, _, _, delta, traj = fig14_run
    path = tmp_path / "v.rrd"
    with Recorder(path, params=p) as rec:
        rec.log_block(traj.t[1:], traj.x[1:], traj.y[1:], delta)
    res = subprocess.run([find_viewer(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr


def test_bad_input_is_named(tmp_path):
    x, y = np.zeros(N_STATE), np.zeros(N_OUT)
    with pytest.raises(RecordingError, match="folder"):
        Recorder(tmp_path / "missing" / "r.rrd")
    with pytest.raises(RecordingError, match="block_s"):
        Recorder(tmp_path / "r0.rrd", block_s=0.0)
    rec = Recorder(tmp_path / "r.rrd")
    with pytest.raises(RecordingError, match=r"x \(21,\), y \(26,\), delta \(4,\); got \(20,\)"):
        rec.log(0.0, x[:20], y, np.zeros(4))
    with pytest.raises(RecordingError, match="t_s must be finite"):
        rec.log(float("nan"), x, y, np.zeros(4))
    with pytest.raises(RecordingError, match="'state/euler'"):
        rec.log(0.0, x, y, np.zeros(4), extra={"state/euler": 1.0})
    with pytest.raises(RecordingError, match=r"extra\['rc/ch1_us'\] must be a number, got 'high'"):
        rec.log(0.0, x, y, np.zeros(4), extra={"rc/ch1_us": "high"})
    with pytest.raises(RecordingError, match="'ch1'"):
        rec.log(0.0, x, y, np.zeros(4), extra={"ch1": 1.0})
    with pytest.raises(RecordingError, match=r"extra\['rc/ch1_us'\] has shape \(3,\), expected \(2,\)"):
        rec.log_block([0.0, 0.1], np.zeros((2, N_STATE)), np.zeros((2, N_OUT)), np.zeros((2, 4)),
                      extra={"rc/ch1_us": np.zeros(3)})
    with pytest.raises(RecordingError, match=r"expected x \(2, 21\)"):
        rec.log_block([0.0, 0.1], np.zeros((3, N_STATE)), np.zeros((2, N_OUT)), np.zeros((2, 4)))
    rec.close()
    assert rec.rows_sent == 0  # a refused call logs nothing, not even its valid parts
    rec.close()  # twice is fine
    with pytest.raises(RecordingError, match="after close"):
        rec.log(0.0, x, y, np.zeros(4))


WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from heli_sitl.recording import Recorder
    from heli_sitl.state import N_STATE, N_OUT, O
    x, y = np.zeros(N_STATE), np.zeros(N_OUT)
    rec = Recorder(sys.argv[1], block_s=0.25, block_wall_s=0.25)
    dt = 0.004
    t0 = time.monotonic()
    k = 0
    while True:                      # a real-time loop, 4 ms steps, until killed
        t = k * dt
        y[O["beta_max"]] = t
        rec.log(t, x, y, np.zeros(4))
        print(f"{t:.3f}", flush=True)
        k += 1
        time.sleep(max(0.0, t0 + k * dt - time.monotonic()))
""")


@pytest.mark.slow
def test_sigkill_loses_at_most_half_a_second(tmp_path):
    """Killed at sim t = 1.78 s, 4 ms before the block that started at 1.536 s is due: the worst case of the
    block policy (about 0.25 s lost), plus whatever the file writer still held."""
    path = tmp_path / "killed.rrd"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env,
                            cwd=str(REPO))
    t_last = -1.0
    deadline = time.monotonic() + 60
    try:
        for line in proc.stdout:
            t_last = float(line)
            if t_last >= 1.78 or time.monotonic() > deadline:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert t_last >= 1.78
    proc.stdout.close()
    # a valid prefix without footer (the reader says so): stream() reads it
    with pytest.warns(RerunWarning, match="no footer"):
        t_ns, v, _ = read_column(path, "/flybar/beta_max")
    assert t_ns.size > 0
    t_end = t_ns[-1] * 1e-9
    print(f"killed at sim t = {t_last:.3f} s, file ends at {t_end:.3f} s: lost {t_last - t_end:.3f} s")
    assert t_last - 0.5 <= t_end <= t_last + 0.1, (t_last, t_end)
    assert np.allclose(v[:, 0], t_ns * 1e-9, atol=1e-9)        # what is there is right
    assert np.array_equal(np.diff(t_ns), np.full(t_ns.size - 1, 4_000_000))  # and has no holes


FORGETFUL = textwrap.dedent("""
    import sys
    import numpy as np
    from heli_sitl.recording import Recorder
    from heli_sitl.state import N_STATE, N_OUT, O
    x, y = np.zeros(N_STATE), np.zeros(N_OUT)
    rec = Recorder(sys.argv[1], block_s=10.0, block_wall_s=10.0)   # nothing sent before exit
    for k in range(30):
        y[O["beta_max"]] = k
        rec.log(0.004 * k, x, y, np.zeros(4))
    # no close(): the interpreter exits normally
""")


@pytest.mark.skipif(find_viewer() is None and not os.environ.get("CI"),
                    reason="the rerun CLI (from the rerun-sdk wheel) is not installed")  # CI: must run
def test_normal_exit_without_close_keeps_everything(tmp_path):
    path = tmp_path / "forgot.rrd"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    subprocess.run([sys.executable, "-c", FORGETFUL, str(path)], check=True, env=env, cwd=str(REPO), timeout=60)
    _, v, _ = read_column(path, "/flybar/beta_max")
    assert v[:, 0].tolist() == [float(k) for k in range(30)]
    res = subprocess.run([find_viewer(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
