"""A real PX4 SITL flies the helicopter out of the box: HELI_PX4_BUILD=<PX4 build dir> (the folder that holds
bin/px4 and etc/, e.g. PX4-Autopilot/build/px4_sitl_default).

The test does what docs/px4.md tells a user to do, and nothing else: the shipped airframe file
params/px4/22001_heli_sitl goes into (a copy of) the build's etc/init.d-posix/airframes/, PX4 starts with
PX4_SIM_MODEL=heli_sitl and connects to `heli-sitl serve --autopilot px4` (lockstep); no parameter is set by
hand. Everything else goes over MAVLink with pymavlink, as a ground station would: arm, take off to 5 m, hover
30 s, move 5 m north, land, and wait for PX4 to disarm on the ground.

Figures: the hover's x/y standard deviation of PX4's own position estimate (LOCAL_POSITION_NED, the hold)
< 0.1 m; the true position (the sim's ground-truth telemetry on its GCS link, a separate system id) also
follows the simulated GPS error (jMAVSim profile: a 0.3 m Gauss-Markov walk), so its spread is bounded by that
0.3 m; attitude: rms of the true roll and pitch about their hover mean (the trim: the fuselage hangs 1.5 deg
to the side against the tail rotor's thrust) < 1 deg; the move reached within 1 m (truth); disarmed with the
skids on the ground (truth). Prints the figures and the lockstep real-time factor (sim time / wall time over
the flight).
"""
from __future__ import annotations

import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

pytestmark = [pytest.mark.network, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
AIRFRAME = ROOT / "params" / "px4" / "22001_heli_sitl"
SIM_SYSID = 200             # the sim's ground-truth telemetry; PX4 is MAV_SYS_ID = instance + 1
TAKEOFF_M, MOVE_M, HOVER_S = 5.0, 5.0, 30.0
WALL_LIMIT_S = 900.0


def _build_dir() -> Path:
    d = os.environ.get("HELI_PX4_BUILD")
    if not d:
        pytest.skip("HELI_PX4_BUILD is not set: point it at a PX4 SITL build folder (the one with bin/px4 and "
                    "etc/, e.g. PX4-Autopilot/build/px4_sitl_default after `make px4_sitl_default`)")
    p = Path(d)
    if not (p / "bin" / "px4").is_file() or not (p / "etc" / "init.d-posix" / "rcS").is_file():
        pytest.fail(f"HELI_PX4_BUILD={d}: no bin/px4 or etc/init.d-posix/rcS there (not a px4_sitl build folder)")
    return p


def _free(port: int, kind=socket.SOCK_STREAM) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _instance() -> int:
    """A PX4 instance whose ports are free: sim TCP 4560+i, MAVLink UDP 14540+i (API), 14580+i, 18570+i."""
    for i in range(3, 10):
        if _free(4560 + i) and all(_free(p, socket.SOCK_DGRAM) for p in (14540 + i, 14580 + i, 18570 + i)):
            return i
    pytest.skip("no free PX4 instance ports (4563..4569 / 14543..14549)")


class Truth:
    """The sim's ground-truth telemetry (LOCAL_POSITION_NED, ATTITUDE at 20 Hz; time_boot_ms = sim time)."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        self.pos: list = []          # (t_s, n, e, d)
        self.att: list = []          # (t_s, phi, theta, psi)
        self._stop = False
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while not self._stop:
            m = self.conn.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != SIM_SYSID:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                self.pos.append((m.time_boot_ms * 1e-3, m.x, m.y, m.z))
            else:
                self.att.append((m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))

    @property
    def t(self) -> float:
        return self.pos[-1][0] if self.pos else 0.0

    def last(self):
        return self.pos[-1] if self.pos else (0.0, 0.0, 0.0, 0.0)

    def close(self):
        self._stop = True
        self.th.join(2)
        self.conn.close()


class Gcs:
    """PX4's API link (PX4 sends from 14580+i to 14540+i): heartbeats at 1 Hz, commands, state."""

    def __init__(self, port: int, px4_sysid: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
        self.sysid = px4_sysid
        self.armed = False
        self.mode = ""
        self.acks: dict = {}
        self.texts: list = []
        self.home_amsl_m = None
        self.lat_lon = None
        self.est: list = []          # PX4's LOCAL_POSITION_NED: (t_boot_s, x, y, z)
        self._stop = False
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        next_hb = 0.0
        while not self._stop:
            now = time.monotonic()
            if now >= next_hb and self.conn.port is not None:
                try:
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, 0)
                except OSError:
                    pass
                next_hb = now + 1.0
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != self.sysid:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4:
                self.armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = mavutil.mode_string_v10(m)
            elif t == "COMMAND_ACK":
                self.acks[m.command] = m.result
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
            elif t == "HOME_POSITION":
                self.home_amsl_m = m.altitude * 1e-3
            elif t == "GLOBAL_POSITION_INT":
                self.lat_lon = (m.lat * 1e-7, m.lon * 1e-7)
            elif t == "LOCAL_POSITION_NED":
                self.est.append((m.time_boot_ms * 1e-3, m.x, m.y, m.z))

    def command(self, cmd: int, *params: float, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(cmd, None)
        self.conn.mav.command_long_send(self.sysid, 1, cmd, confirmation, *p)

    def command_ack(self, cmd: int, *params: float, timeout_s: float = 8.0, retry_s: float = 1.5):
        """Send a COMMAND_LONG and wait for its COMMAND_ACK; without one after retry_s, send it again with the
        next confirmation number, as ground stations do (MAVLink's command protocol): once in a while an ack
        did not come within 5 s on this loaded machine. None if no ack came within timeout_s."""
        t_end = time.monotonic() + timeout_s
        attempt = 0
        while time.monotonic() < t_end:
            self.command(cmd, *params, confirmation=attempt)
            t_retry = min(t_end, time.monotonic() + retry_s)
            while time.monotonic() < t_retry:
                if cmd in self.acks:
                    return self.acks[cmd]
                time.sleep(0.05)
            attempt = min(attempt + 1, 255)
        return None

    def close(self):
        self._stop = True
        self.th.join(2)
        self.conn.close()


def _wait(cond, timeout_s: float, what: str, logs) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        for p, name in logs:
            if p.poll() is not None:
                raise AssertionError(f"{name} exited ({p.returncode}) while waiting for {what}")
        time.sleep(0.1)
    raise AssertionError(f"timed out ({timeout_s:.0f} s wall) waiting for {what}")


def _tail(path: Path, n: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def test_real_px4_flies_the_helicopter(tmp_path):
    build = _build_dir()
    inst = _instance()
    sim_port, api_port = 4560 + inst, 14540 + inst
    truth_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    truth_sock.bind(("127.0.0.1", 0))
    truth_port = truth_sock.getsockname()[1]
    truth_sock.close()
    # docs/px4.md step 1: the airframe file into the build's airframes folder (here a copy of etc/)
    etc = tmp_path / "etc"
    shutil.copytree(build / "etc", etc, symlinks=True)
    shutil.copy(AIRFRAME, etc / "init.d-posix" / "airframes" / AIRFRAME.name)
    rootfs = tmp_path / "rootfs"
    rootfs.mkdir()
    sim_log, px4_log = tmp_path / "serve.log", tmp_path / "px4.log"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # docs/px4.md step 2: the sim
    sim_out, px4_out = open(sim_log, "w"), open(px4_log, "w")
    sim = subprocess.Popen([sys.executable, "-m", "heli_sitl.cli", "serve", "--autopilot", "px4",
                            "--px4", f"tcpin:127.0.0.1:{sim_port}", "--gcs", f"udpout:127.0.0.1:{truth_port}",
                            "--gcs-sysid", str(SIM_SYSID), "--status-hz", "0.5"],
                           cwd=ROOT, env=env, stdout=sim_out, stderr=subprocess.STDOUT)
    truth = Truth(truth_port)
    gcs = px4 = None
    try:
        _wait(lambda: not _free(sim_port), 120, "the sim's PX4 port", [(sim, "heli-sitl serve")])
        # docs/px4.md step 3: PX4 with the airframe, nothing else
        px4_env = dict(os.environ, PX4_SIM_MODEL="heli_sitl")
        px4 = subprocess.Popen([str(build / "bin" / "px4"), "-d", "-i", str(inst), "-w", str(rootfs), str(etc)],
                               cwd=rootfs, env=px4_env, stdout=px4_out, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL)
        procs = [(sim, "heli-sitl serve"), (px4, "px4")]
        gcs = Gcs(api_port, inst + 1)
        _wait(lambda: gcs.mode != "" and gcs.home_amsl_m is not None and gcs.lat_lon is not None, 300,
              "PX4's heartbeat and home position", procs)
        w0, s0 = time.monotonic(), truth.t
        # arm (retried until PX4's pre-flight checks pass: the estimator settles first)
        t_end = time.monotonic() + 300
        while gcs.command_ack(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
            assert time.monotonic() < t_end, f"PX4 refused to arm: {gcs.texts[-10:]}"
            time.sleep(1.0)
        assert gcs.command_ack(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                               gcs.home_amsl_m + TAKEOFF_M) == 0
        z_ground_est = gcs.est[-1][3] if gcs.est else 0.0
        _wait(lambda: gcs.est and z_ground_est - gcs.est[-1][3] > TAKEOFF_M - 0.3, 300, "the climb to 5 m", procs)
        t_settle = truth.t + 8.0                      # let the takeoff's overshoot die out
        e_settle = gcs.est[-1][0] + 8.0               # the same instant on PX4's clock (lockstep: sim time)
        _wait(lambda: truth.t > t_settle + HOVER_S, 600, "the 30 s hover", procs)
        pos, att, est = np.array(truth.pos), np.array(truth.att), np.array(gcs.est)
        hv = pos[(pos[:, 0] >= t_settle) & (pos[:, 0] <= t_settle + HOVER_S)]
        ha = att[(att[:, 0] >= t_settle) & (att[:, 0] <= t_settle + HOVER_S)]
        he = est[(est[:, 0] >= e_settle) & (est[:, 0] <= e_settle + HOVER_S)]
        x_std, y_std = float(np.std(he[:, 1])), float(np.std(he[:, 2]))
        xt_std, yt_std = float(np.std(hv[:, 1])), float(np.std(hv[:, 2]))
        alt_est = float(z_ground_est - np.mean(he[:, 3]))
        alt_true = float(-np.mean(hv[:, 3]))
        roll_mean, pitch_mean = (math.degrees(float(np.mean(ha[:, k]))) for k in (1, 2))
        roll_rms, pitch_rms = (math.degrees(float(np.std(ha[:, k]))) for k in (1, 2))
        n0, e0 = float(np.mean(hv[:, 1])), float(np.mean(hv[:, 2]))
        # move 5 m north (DO_REPOSITION at the same altitude)
        lat, lon = gcs.lat_lon
        dlat = math.degrees(MOVE_M / 6378137.0)
        assert gcs.command_ack(mavutil.mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat + dlat, lon,
                               gcs.home_amsl_m + TAKEOFF_M) == 0
        target = (n0 + MOVE_M, e0)

        def dist() -> float:
            _, n, e, _ = truth.last()
            return math.hypot(n - target[0], e - target[1])

        t_move = truth.t
        _wait(lambda: dist() < 1.0 and truth.t > t_move + 10.0, 300, "the 5 m move", procs)
        moved = dist()
        # land; PX4 disarms by itself on the ground (COM_DISARM_LAND)
        assert gcs.command_ack(mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                               math.nan) == 0
        _wait(lambda: not gcs.armed, 300, "the landing and PX4's disarm", procs)
        time.sleep(1.0)
        alt_end = -truth.last()[3]
        rtf = (truth.t - s0) / (time.monotonic() - w0)
    except BaseException:
        print(f"--- serve log\n{_tail(sim_log)}\n--- px4 log\n{_tail(px4_log, 80)}")
        raise
    finally:
        for p in (px4, sim):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        truth.close()
        if gcs is not None:
            gcs.close()
        sim_out.close()
        px4_out.close()
    print(f"\nPX4 {build}: hover {HOVER_S:.0f} s at {alt_est:.2f} m above home (PX4's estimate; true CG height "
          f"{alt_true:.2f} m): x std {x_std:.3f} m, y std {y_std:.3f} m (PX4's estimate; true {xt_std:.3f} / "
          f"{yt_std:.3f} m with the GPS error), roll {roll_mean:.2f} deg mean {roll_rms:.2f} deg rms, pitch "
          f"{pitch_mean:.2f} deg mean {pitch_rms:.2f} deg rms; 5 m move reached within {moved:.2f} m; disarmed at "
          f"{alt_end:.2f} m (CG height on the skids 0.22 m); lockstep real-time factor {rtf:.2f}")
    assert abs(alt_est - TAKEOFF_M) < 0.5
    assert x_std < 0.1 and y_std < 0.1
    assert xt_std < 0.3 and yt_std < 0.3
    assert roll_rms < 1.0 and pitch_rms < 1.0
    assert moved < 1.0
    assert alt_end < 0.5                       # the CG rests about 0.2 m above the ground on the skids
