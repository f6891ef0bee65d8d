"""Real ArduPilot flies the simulator out of the box: arducopter-heli (ArduPilot SITL, ``--model JSON``) started with
the shipped params/ardupilot/heli.parm against ``heli-sitl serve --autopilot ardupilot``; over MAVLink
(pymavlink): arm, rotor interlock, take off to 5 m in GUIDED, hover 30 s, move 5 m north, land, disarm.

Asserted: hover x/y standard deviation < 0.1 m, roll and pitch within 1 deg rms of their hover mean, the move
reached within 1 m, disarmed on the ground. Printed: those figures and the real-time factor of the whole loop.

    HELI_ARDUPILOT_BIN=/path/to/build/sitl/bin/arducopter-heli \\
        python -m pytest -s tests/integration/test_ardupilot.py

Optional: HELI_ARDUPILOT_SPEEDUP (ArduPilot's --speedup, default 10). Without HELI_ARDUPILOT_BIN it skips.
"""
from __future__ import annotations

import itertools
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
PARM = REPO / "params" / "ardupilot" / "heli.parm"
HOME = (47.397742, 8.545594, 488.0)
GUIDED, LAND = 4, 9
IGNORE = 65535          # RC_CHANNELS_OVERRIDE: leave this channel alone

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _binary() -> Path:
    b = os.environ.get("HELI_ARDUPILOT_BIN")
    if not b:
        pytest.skip("HELI_ARDUPILOT_BIN is not set: point it to an arducopter-heli binary (ArduPilot built with "
                    "`./waf configure --board sitl && ./waf heli`, see docs/ardupilot.md) to fly real ArduPilot")
    p = Path(b)
    if not (p.is_file() and os.access(p, os.X_OK)):
        pytest.fail(f"HELI_ARDUPILOT_BIN={b}: not an executable file")
    return p


_PORT_CALLS = itertools.count()


def _free_port(kind=socket.SOCK_DGRAM, span=1) -> int:
    """A port p with p .. p + span - 1 free (TCP and UDP) on 127.0.0.1."""
    rng = np.random.default_rng([os.getpid(), kind, span, next(_PORT_CALLS)])
    for _ in range(200):
        p = int(rng.integers(20000, 60000))
        socks = []
        try:
            for q in range(p, p + span):
                for k in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    s = socket.socket(socket.AF_INET, k)
                    socks.append(s)
                    s.bind(("127.0.0.1", q))
            return p
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port")


class Vehicle:
    """The ground-station side, through pymavlink's mavutil (the reference codec)."""

    def __init__(self, port: int, wall_timeout_s: float = 120.0):
        from pymavlink import mavutil
        self.mavutil = mavutil
        deadline = time.monotonic() + wall_timeout_s
        while True:
            try:
                self.m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                                    source_component=190, autoreconnect=False)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        hb = self.m.wait_heartbeat(timeout=wall_timeout_s)
        assert hb is not None, "no HEARTBEAT from ArduPilot"
        self.sys, self.comp = self.m.target_system, self.m.target_component
        self.t_boot_s = 0.0
        self.pos = None         # (x, y, z) NED m
        self.att = None         # (roll, pitch) rad
        self.armed = False
        self.landed_state = 0
        self.mode = None
        self.texts: list[str] = []
        self._log_pos: list = []
        self._log_att: list = []
        self.rc8 = 1000         # motor interlock channel (RC8_OPTION 32): low = rotor off
        self._rc_sent = 0.0
        for msg_id in (30, 32, 245):        # ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE at 25 Hz
            self.command(511, msg_id, 40000, wait=False)

    def command(self, cmd, *params, wait=True, timeout_s=5.0):
        p = list(params) + [0] * (7 - len(params))
        self.m.mav.command_long_send(self.sys, self.comp, cmd, 0, *p)
        if not wait:
            return None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            ack = self.pump(0.1, want="COMMAND_ACK")
            if ack is not None and ack.command == cmd:
                return ack.result
        return None

    def pump(self, timeout_s=0.1, want=None):
        """Read messages for up to timeout_s of wall time; keep the latest state; return the first `want`."""
        end = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            if now - self._rc_sent > 0.05:      # RC override: sticks centred, collective low, interlock rc8
                self._rc_sent = now
                self.m.mav.rc_channels_override_send(self.sys, self.comp, 1500, 1500, 1100, 1500, IGNORE, IGNORE,
                                                     IGNORE, self.rc8)
            msg = self.m.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - now)))
            if msg is None and time.monotonic() < end:
                continue
            if msg is None:
                return None
            t = msg.get_type()
            if hasattr(msg, "time_boot_ms"):
                self.t_boot_s = max(self.t_boot_s, msg.time_boot_ms * 1e-3)
            if t == "LOCAL_POSITION_NED":
                self.pos = (msg.x, msg.y, msg.z)
                self._log_pos.append((msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.z))
            elif t == "ATTITUDE":
                self.att = (msg.roll, msg.pitch)
                self._log_att.append((msg.time_boot_ms * 1e-3, msg.roll, msg.pitch))
            elif t == "HEARTBEAT" and msg.type != self.mavutil.mavlink.MAV_TYPE_GCS:
                self.armed = bool(msg.base_mode & self.mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if msg.custom_mode != self.mode:
                    print(f"[{self.t_boot_s:7.1f} s] mode {msg.custom_mode} armed {self.armed}", flush=True)
                self.mode = msg.custom_mode
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = msg.landed_state
            elif t == "STATUSTEXT":
                self.texts.append(msg.text)
            if want is not None and t == want:
                return msg
            if time.monotonic() >= end:
                return None

    def start_logs(self):
        self._log_pos, self._log_att = [], []

    def wait(self, cond, sim_s, what, wall_s=None):
        """Pump until cond() (sim time from time_boot_ms); fail naming `what` and ArduPilot's last words."""
        t0 = self.t_boot_s
        wall_end = time.monotonic() + (wall_s if wall_s is not None else 60.0 + 10.0 * sim_s)
        while not cond():
            self.pump(0.05)
            if self.t_boot_s - t0 > sim_s or time.monotonic() > wall_end:
                raise AssertionError(f"{what}: not within {sim_s} s of sim time; ArduPilot said: "
                                     f"{self.texts[-8:]}")

    def set_mode(self, mode, sim_s=10.0):
        """Ask for the mode once a second of sim time until ArduPilot is in it (GUIDED needs a position)."""
        t0, wall_end = self.t_boot_s, time.monotonic() + 60.0 + 10.0 * sim_s
        while self.mode != mode:
            assert time.monotonic() < wall_end, f"mode {mode}: no answer in wall time: {self.texts[-8:]}"
            self.command(176, self.mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, wait=False)
            t1 = self.t_boot_s
            try:
                self.wait(lambda: self.mode == mode or self.t_boot_s - t1 > 1.0, 2.0, f"mode {mode}")
            except AssertionError:
                pass
            if self.t_boot_s - t0 > sim_s:
                raise AssertionError(f"mode {mode} refused for {sim_s} s of sim time: {self.texts[-8:]}")

    def goto(self, x, y, z):
        self.m.mav.set_position_target_local_ned_send(0, self.sys, self.comp, 1, 0b0000111111111000,
                                                      x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)


def test_ardupilot_flies_takeoff_hover_move_land(tmp_path):
    ap_bin = _binary()
    speedup = float(os.environ.get("HELI_ARDUPILOT_SPEEDUP", "10"))
    json_port = _free_port()
    base_port = _free_port(span=8)
    rc_port = _free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    sim_log = open(tmp_path / "serve.log", "w")
    ap_log = open(tmp_path / "ardupilot.log", "w")
    sim = subprocess.Popen([sys.executable, "-m", "heli_sitl.cli", "serve", "--autopilot", "ardupilot",
                            "--ardupilot-port", str(json_port), "--ardupilot-params", str(PARM), "--gcs", "none",
                            "--status-hz", "0", "--home", ",".join(str(v) for v in HOME)],
                           cwd=tmp_path, env=env, stdout=sim_log, stderr=subprocess.STDOUT)
    ap = subprocess.Popen([str(ap_bin), "--model", "JSON", "--speedup", str(speedup), "--wipe",
                           "--defaults", str(PARM), "--home", ",".join(str(v) for v in HOME) + ",0",
                           "--base-port", str(base_port), "--rc-in-port", str(rc_port),
                           "--sim-address", "127.0.0.1", "--sim-port-out", str(json_port),
                           "--sim-port-in", str(_free_port())],
                          cwd=tmp_path, stdout=ap_log, stderr=subprocess.STDOUT)
    figures = {}
    try:
        v = Vehicle(base_port)
        # pre-arm checks pass once the EKF has GPS; then arm in GUIDED and turn the rotor on
        v.set_mode(GUIDED, sim_s=300.0)
        end = v.t_boot_s + 120.0
        while not v.armed:
            assert v.t_boot_s < end, f"ArduPilot did not arm within 120 s of sim time: {v.texts[-8:]}"
            v.command(400, 1)                                   # MAV_CMD_COMPONENT_ARM_DISARM
            v.pump(1.0)
        v.rc8 = 2000                                            # motor interlock on: the rotor spools up
        # take off: ArduPilot refuses NAV_TAKEOFF until the rotor is at speed (H_RSC_RUNUP_TIME)
        end = v.t_boot_s + 120.0
        while v.command(22, 0, 0, 0, 0, 0, 0, 5.0) != 0:        # MAV_CMD_NAV_TAKEOFF to 5 m
            assert v.t_boot_s < end, f"takeoff refused for 120 s: {v.texts[-8:]}"
            if v.mode != GUIDED:
                v.set_mode(GUIDED, sim_s=20.0)
            v.pump(1.0)
        v.wait(lambda: v.pos is not None and v.pos[2] < -4.7, 40, "climb to 5 m")
        t_settle = v.t_boot_s
        v.wait(lambda: v.t_boot_s - t_settle > 8.0, 20, "settle")
        # hover 30 s
        x0, y0, _ = v.pos
        v.start_logs()
        wall0, sim0 = time.monotonic(), v.t_boot_s
        v.wait(lambda: v.t_boot_s - sim0 >= 30.0, 40, "hover 30 s")
        rtf = (v.t_boot_s - sim0) / (time.monotonic() - wall0)
        pos = np.array(v._log_pos)
        att = np.array(v._log_att)
        figures["hover_x_std_m"] = float(np.std(pos[:, 1]))
        figures["hover_y_std_m"] = float(np.std(pos[:, 2]))
        figures["hover_z_mean_m"] = float(np.mean(pos[:, 3]))
        figures["roll_rms_deg"] = float(np.degrees(np.std(att[:, 1])))
        figures["pitch_rms_deg"] = float(np.degrees(np.std(att[:, 2])))
        figures["roll_mean_deg"] = float(np.degrees(np.mean(att[:, 1])))
        figures["pitch_mean_deg"] = float(np.degrees(np.mean(att[:, 2])))
        figures["hover_samples"] = len(pos)
        figures["realtime_factor"] = rtf
        # move 5 m north; once within 1 m, 5 s to settle, then the largest error over a 5 s hold
        target = (x0 + 5.0, y0, -5.0)
        v.goto(*target)
        v.wait(lambda: math.dist(v.pos, target) < 1.0, 30, "reach the 5 m move")
        t_reach = v.t_boot_s
        v.wait(lambda: v.t_boot_s - t_reach > 5.0, 10, "settle at the target")
        v.start_logs()
        t_hold = v.t_boot_s
        v.wait(lambda: v.t_boot_s - t_hold > 5.0, 10, "hold at the target")
        held = np.array(v._log_pos)[:, 1:]
        figures["move_error_m"] = float(np.max(np.linalg.norm(held - np.array(target), axis=1)))
        figures["move_error_ned_m"] = tuple(round(float(e), 3) for e in held[-1] - np.array(target))
        # land and disarm
        v.set_mode(LAND)
        v.wait(lambda: not v.armed, 60, "land and disarm")
        v.pump(1.0)
        figures["landed_z_m"] = float(v.pos[2])
        figures["landed_state"] = v.landed_state
    finally:
        print("\nArduPilot flight figures: " + ", ".join(f"{k}={val:.4g}" if isinstance(val, float) else
                                                         f"{k}={val}" for k, val in figures.items()))
        for p in (ap, sim):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (ap, sim):
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        sim_log.close()
        ap_log.close()
        print(f"logs in {tmp_path}\nserve: " + (tmp_path / "serve.log").read_text()[-1500:])
        print("ArduPilot: " + (tmp_path / "ardupilot.log").read_text(errors="replace")[-1500:])
    assert figures["hover_x_std_m"] < 0.1 and figures["hover_y_std_m"] < 0.1, figures
    assert figures["roll_rms_deg"] < 1.0 and figures["pitch_rms_deg"] < 1.0, figures
    assert abs(figures["hover_z_mean_m"] + 5.0) < 0.5, figures
    assert figures["move_error_m"] < 1.0, figures
    assert figures["landed_z_m"] > -0.3 and figures["landed_state"] in (0, 1), figures
