"""Ground-station link over real UDP sockets: telemetry content and rates, RC override flying the model,
sender checks and expiry, and MAVProxy (headless) detecting a helicopter."""
from __future__ import annotations

import os
import re
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from heli_sitl.sim import hover_trim  # noqa: E402
from heli_sitl.state import S  # noqa: E402
from sitl_helpers import build, process_output, reap  # noqa: E402

pytestmark = pytest.mark.network


class GcsClient:
    """A ground station on a free UDP port (the sim's udpout target), speaking through pymavlink's codec."""

    def __init__(self, sysid=255):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        self.sim_addr = None
        self.msgs: list = []
        self.received = 0         # valid frames taken, whatever msgs.clear() removed since

    def drain(self):
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            self.sim_addr = addr
            got = [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            self.received += len(got)
            self.msgs += got

    def sync(self, link, limit_s: float = 10.0):
        """Drain until every frame the sim's link has sent (its own tx counter) has come, or limit_s of wall
        time: loopback UDP loses nothing here, but a loaded kernel may hand a datagram over late."""
        t_end = time.monotonic() + limit_s
        while True:
            self.drain()
            if self.received >= link.counters.tx_msgs or time.monotonic() > t_end:
                return
            select.select([self.sock], [], [], 0.05)

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.sim_addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def override_msg(self, roll=1500, pitch=1500, throttle=1500, yaw=1500, target=1):
        return self.mav.rc_channels_override_encode(target, 1, roll, pitch, throttle, yaw, 65535, 65535, 65535, 65535)

    def override(self, **sticks):
        self.send(self.override_msg(**sticks))

    def of(self, t):
        return [m for m in self.msgs if m.get_type() == t]

    def close(self):
        self.sock.close()


def gcs_served(client, *extra):
    return build("--gcs", f"udpout:127.0.0.1:{client.port}", "--pacing", "afap", "--sensor-profile", "ideal",
                 *extra)


def start(s, c, run_s: float = 0.02):
    """Run the sim run_s and take what it sent: the client learns the sim's address."""
    s.loop.run(run_s)
    c.sync(s.extra["gcs"].link)


def exchange(s, c, msg, run_s: float = 0.1, limit_s: float = 10.0):
    """Send msg to the sim; run its loop until its GCS link has read the datagram (at most limit_s of wall time:
    an afap loop runs 0.1 s of sim time in a few ms, and a loaded kernel may hand the datagram over later), then
    run_s more of sim time, and take every frame the sim sent."""
    link = s.extra["gcs"].link
    before = link.counters.rx_bytes
    c.send(msg)
    t_end = time.monotonic() + limit_s
    s.loop.run(until=lambda f: link.counters.rx_bytes > before or time.monotonic() > t_end)
    s.loop.run(run_s)
    c.sync(link)


def test_telemetry_messages_and_rates():
    c = GcsClient()
    s = gcs_served(c)
    try:
        for _ in range(20):
            s.loop.run(0.1)
            c.drain()
        z = s.sim.state[S["z"]]
    finally:
        s.close()
        c.close()
    hb = c.of("HEARTBEAT")
    assert len(hb) == 2 and hb[0].type == mavlink2.MAV_TYPE_HELICOPTER
    assert hb[0].get_srcSystem() == 1 and hb[0].get_srcComponent() == 1
    assert len(c.of("ATTITUDE")) == 40 and len(c.of("GLOBAL_POSITION_INT")) == 40      # 20 Hz over 2 s
    assert len(c.of("LOCAL_POSITION_NED")) == 40 and len(c.of("VFR_HUD")) == 40
    assert len(c.of("GPS_RAW_INT")) == 20                                               # the GPS rate
    for t in ("SYS_STATUS", "HOME_POSITION", "EXTENDED_SYS_STATE"):
        assert len(c.of(t)) == 2, t
    g = c.of("GLOBAL_POSITION_INT")[-1]
    assert g.lat == round(47.397742e7) and g.lon == round(8.545594e7)
    assert g.relative_alt == round(-z * 1000) and g.alt == round((488.0 - z) * 1000)
    assert c.of("LOCAL_POSITION_NED")[-1].z == pytest.approx(z, abs=1e-6)
    assert c.of("VFR_HUD")[-1].alt == pytest.approx(488.0 - z, abs=1e-3) and c.of("VFR_HUD")[-1].throttle == 0
    assert c.of("GPS_RAW_INT")[-1].fix_type == 3
    assert c.of("HOME_POSITION")[-1].latitude == round(47.397742e7)
    assert c.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    assert c.of("SYS_STATUS")[-1].onboard_control_sensors_present & mavlink2.MAV_SYS_STATUS_SENSOR_GPS


def fly_roll_stick(roll_us: int) -> float:
    """Start in hover, hold neutral sticks (throttle mid ~ hover collective) 0.3 s, then roll stick for 0.4 s;
    returns the change of phi (rad), all through RC_CHANNELS_OVERRIDE over UDP."""
    c = GcsClient()
    s = gcs_served(c, "--flybar", "averaged")
    try:
        trim = hover_trim(s.sim.params, s.sim.options)
        s.sim.reset(trim.state)
        s.loop.run(0.02)
        c.drain()
        for _ in range(3):
            c.override()
            s.loop.run(0.1)
            c.drain()
        phi0 = s.sim.state[S["phi"]]
        for _ in range(4):
            c.override(roll=roll_us)
            s.loop.run(0.1)
            c.drain()
        assert s.loop.last_command.source == "gcs-rc"
        return s.sim.state[S["phi"]] - phi0
    finally:
        s.close()
        c.close()


def test_rc_override_moves_the_helicopter_as_the_sticks_say():
    right = fly_roll_stick(1700)
    neutral = fly_roll_stick(1500)
    left = fly_roll_stick(1300)
    print(f"phi change over 0.4 s: right {np.degrees(right):.1f}, neutral {np.degrees(neutral):.1f}, "
          f"left {np.degrees(left):.1f} deg")
    assert right - neutral > np.radians(5.0)      # right roll stick -> phi grows
    assert left - neutral < -np.radians(5.0)
    assert abs((right - neutral) + (left - neutral)) < 0.2 * abs(right - neutral)   # symmetric


def test_rc_sender_check_target_check_and_expiry():
    c = GcsClient(sysid=42)
    s = gcs_served(c, "--rc-timeout", "0.5")
    gcs = s.extra["gcs"]
    try:
        start(s, c)
        exchange(s, c, c.override_msg(throttle=1800))
        assert gcs.counters.rc_wrong_sender == 1 and s.loop.last_command.source == "default"
        c.mav.srcSystem = 255
        exchange(s, c, c.override_msg(throttle=1800, target=7))             # addressed to another vehicle
        assert gcs.counters.rc_wrong_target == 1 and s.loop.last_command.source == "default"
        exchange(s, c, c.override_msg(throttle=1800))
        assert s.loop.last_command.source == "gcs-rc" and s.loop.last_command.throttle == 1.0
        pwm = gcs.rc_pwm(s.loop.t_us * 1e-6)
        assert pwm[:4].tolist() == [1500, 1500, 1800, 1500]
        s.loop.run(0.6)                                   # RC loss: failsafe (collective down) after 0.5 s
        assert s.loop.last_command.source == "gcs-rc-failsafe" and s.loop.last_command.throttle == 0.0
        s.loop.run(2.5)                                   # channels expire 3 s after the last frame
        assert gcs.rc_pwm(s.loop.t_us * 1e-6) is None and gcs.counters.rc_expired == 1
        exchange(s, c, c.mav.rc_channels_encode(0, 4, 1500, 1500, 1600, 1500, *([65535] * 14), 255))
        assert gcs.counters.rc_channels_msgs == 1 and s.loop.last_command.source == "gcs-rc"
        assert s.links[0].counters.rx_rejected == 2
    finally:
        s.close()
        c.close()


def run_until_peer_speaks(s, link, after_s: float, limit_s: float = 30.0) -> None:
    """Run the loop until the link has taken a first message from its peer, then ``after_s`` more (at most
    ``limit_s`` in all): MAVProxy's start-up alone takes seconds on a loaded machine."""
    t0 = time.monotonic()
    t_up = None

    def done(_frame) -> bool:
        nonlocal t_up
        now = time.monotonic()
        if t_up is None and link.counters.rx_msgs:
            t_up = now
        return (t_up is not None and now - t_up > after_s) or now - t0 > limit_s
    s.loop.run(until=done)


def _mavproxy() -> Path | None:
    p = Path(sys.executable).parent / "mavproxy.py"
    return p if p.exists() else None


@pytest.mark.slow
def test_mavproxy_headless_detects_a_helicopter(tmp_path):
    exe = _mavproxy()
    if exe is None:
        msg = ("MAVProxy is not installed in the venv: pip install --no-deps 'MAVProxy>=1.8.70,<1.9' pyserial "
               "(see docs/bridge.md)")
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    s = build("--gcs", f"udpout:127.0.0.1:{port}", "--pacing", "realtime")
    proc = subprocess.Popen([sys.executable, str(exe), f"--master=udpin:127.0.0.1:{port}",
                             f"--state-basedir={tmp_path}", "--default-modules=link,mode", "--nowait"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            cwd=tmp_path, text=True)
    try:
        run_until_peer_speaks(s, s.links[0], 4.0)
        proc.stdin.write("status HEARTBEAT\n")
        proc.stdin.flush()
        t0 = time.monotonic()
        s.loop.run(until=lambda f: time.monotonic() - t0 > 1.5)
        proc.stdin.write("exit\n")
        proc.stdin.flush()
        out = process_output(proc)
    finally:
        reap(proc)
        s.close()
    assert "Detected vehicle 1:1" in out, out
    assert "online system 1" in out, out
    assert "HEARTBEAT {type : 4," in out, out                  # MAV_TYPE_HELICOPTER as MAVProxy sees it


def test_serve_command_runs_and_reports(tmp_path):
    """`heli-sitl serve` as a user runs it: status line (sim time, real-time factor, link state, messages/s) on
    stderr, counters at exit; a bad argument is a one-line error with exit status 2."""
    c = GcsClient()
    try:
        r = subprocess.run([sys.executable, "-m", "heli_sitl.cli", "serve", "--gcs", f"udpout:127.0.0.1:{c.port}",
                            "--duration", "1.5", "--status-hz", "4"], capture_output=True, text=True, timeout=60,
                           cwd=Path(__file__).resolve().parent.parent)
        c.drain()
    finally:
        c.close()
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.replace("\r", "\n").splitlines() if ln.startswith("t ")]
    assert len(lines) >= 3
    last = lines[-1]
    rtf = [float(re.search(r"rtf\s+([0-9.]+)", ln).group(1)) for ln in lines[1:]]
    assert 0.8 < float(np.median(rtf)) < 1.2, lines                  # paced in real time (a line can be off
    #                                                                   on a loaded machine; the median is not)
    assert "gcs: up" in last and "out" in last and "/s" in last and "rej 0" in last
    assert "stopped at t = 1.500 s after 375 frames" in r.stderr
    assert len(c.of("HEARTBEAT")) >= 1 and c.of("HEARTBEAT")[0].type == mavlink2.MAV_TYPE_HELICOPTER
    bad = subprocess.run([sys.executable, "-m", "heli_sitl.cli", "serve", "--gcs", "udpin:0.0.0.0:0",
                          "--duration", "0.1"], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parent.parent)
    assert bad.returncode == 2 and "requires MAVLink 2 signing" in bad.stderr
    assert "Traceback" not in bad.stderr
