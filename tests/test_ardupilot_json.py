"""ArduPilot JSON interface over real UDP: binary servo packets in, replies as ArduPilot's parser wants them."""
from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from autopilot_bridge.ardupilot_json import MAGIC_16, MAGIC_32, encode_state_json
from autopilot_bridge.serve import DEFAULT_ARDUPILOT_PARAMS
from autopilot_bridge.swashplate import H_SW_TYPE, ArduPilotSwash, load_ardupilot_parm
from autopilot_bridge.testing import parse_reply
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.swashplate import DEG
from heli_sitl.state import S
from sitl_helpers import ClientThread, build

pytestmark = pytest.mark.network

REQUIRED = ("timestamp", "imu", "position", "velocity", "quaternion")


def shipped_swash(kind=None):
    """A fresh servo map of the shipped params/ardupilot/heli.parm (what serve uses by default)."""
    params = load_ardupilot_parm(DEFAULT_ARDUPILOT_PARAMS)
    if kind is not None:
        params["H_SW_TYPE"] = H_SW_TYPE[kind]
    return ArduPilotSwash.from_ardupilot_params(params, str(DEFAULT_ARDUPILOT_PARAMS))


def ap_served(*extra):
    return build("--autopilot", "ardupilot", "--ardupilot-port", "0", "--gcs", "none", "--sensor-profile", "ideal",
                 *extra)


class FakeArduPilot:
    """ArduPilot's side of SIM_JSON: send <HHI16H> servo packets, block on each reply (with a timeout)."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.addr = ("127.0.0.1", port)
        self.count = 0

    def send(self, pwm, count=None, rate=250, magic=MAGIC_16):
        if count is None:
            self.count += 1
            count = self.count
        n = 16 if magic == MAGIC_16 else 32
        p = [int(round(v)) for v in list(pwm)[:n]] + [1500] * (n - len(list(pwm)[:n]))
        self.sock.sendto(struct.pack(f"<HHI{n}H", magic, rate, count, *p), self.addr)

    def exchange(self, pwm, count=None, rate=250, magic=MAGIC_16):
        self.send(pwm, count, rate, magic)
        data, _ = self.sock.recvfrom(65536)
        return data

    def close(self):
        self.sock.close()


def run_client(s, fn):
    """Run the ArduPilot stand-in in a thread while the loop runs; it stops the loop when done (the loop
    would otherwise wait, in lockstep, for a packet that is not coming)."""
    def body():
        try:
            return fn()
        finally:
            s.loop.stop()

    th = ClientThread(body)
    th.start()
    s.loop.run(until=lambda f: f.t_s > 60.0)
    return th.join_checked(10)


def test_replies_are_what_ardupilots_parser_accepts():
    s = ap_served()
    try:
        ap = FakeArduPilot(s.extra["ardupilot"].local_port)
        swash = ArduPilotSwash("H3_120")
        pwm = swash.delta_to_pwm(np.zeros(4), 0.0)
        try:
            replies = run_client(s, lambda: [ap.exchange(pwm) for _ in range(200)])
        finally:
            ap.close()
        z = s.sim.state[S["z"]]
        c = s.extra["ardupilot"].counters
    finally:
        s.close()
    docs = []
    for r in replies:
        assert r.startswith(b"\n") and r.endswith(b"\n") and b" " not in r
        d = parse_reply(r)
        for k in REQUIRED:
            assert k in d
        assert set(d["imu"]) == {"gyro", "accel_body"}
        docs.append(d)
    ts = np.array([d["timestamp"] for d in docs])
    assert np.all(np.diff(ts) > 0)
    assert np.allclose(np.diff(ts[5:]), 0.001)          # one 1 ms frame per servo packet, in lockstep
    # the timestamp step is ArduPilot's gyro sample interval: its pre-arm check wants >= 1.8 x 400 Hz
    assert 1.0 / np.diff(ts[5:]).max() >= 1.8 * 400
    last = docs[-1]
    assert last["imu"]["accel_body"][2] == pytest.approx(-s.sim.params.g_m_s2, abs=1e-6)   # at rest
    assert last["position"][2] == pytest.approx(z, abs=1e-9)
    assert last["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-9)
    assert c.rx_packets == 200 and c.tx_replies == 200 and c.rejects == 0


# In a fresh process (the compiled functions a process has called know their signatures, loaded from the
# cache or not): what numba dispatchers of the package gain a signature while ArduPilot (0.3 s) or the PX4 test
# autopilot (1.2 s) flies after serve.build, with a ground station listening (telemetry, GPS frames at 10 Hz).
_COMPILED_AFTER_BUILD = r"""
import gc, json, socket, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from numba.core.registry import CPUDispatcher
from sitl_helpers import ClientThread, build
from test_ardupilot_json import FakeArduPilot, run_client
from autopilot_bridge.swashplate import ArduPilotSwash
from px4_test_autopilot import Px4TestAutopilot

def signatures():
    return {f"{d.py_func.__module__}.{d.py_func.__qualname__}": len(d.signatures) for d in gc.get_objects()
            if isinstance(d, CPUDispatcher) and d.py_func.__module__.split(".")[0] in ("heli_sitl", "autopilot_bridge")}

gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
gcs.bind(("127.0.0.1", 0))
kind = sys.argv[2]
s = build("--autopilot", kind, "--ardupilot-port", "0", "--px4", "tcpin:127.0.0.1:0",
          "--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}")
before = signatures()
if kind == "ardupilot":
    ap = FakeArduPilot(s.extra["ardupilot"].local_port)
    ap.sock.settimeout(600.0)                 # a compile here may take long: this says which, not how long
    pwm = ArduPilotSwash("H3_120").delta_to_pwm(np.zeros(4), 0.0)
    run_client(s, lambda: [ap.exchange(pwm) for _ in range(300)])
else:                                         # 300 sensors at 250 Hz: 1.2 s, the boot, GPS frames, lockstep
    pilot = Px4TestAutopilot(s.extra["px4"].link.local_port, max_sensors=300)
    pilot.connect()
    pilot.sock.settimeout(600.0)
    th = ClientThread(lambda: pilot.run(timeout_s=600.0))
    th.start()
    s.loop.run(until=lambda f: not th.is_alive() or f.t_s > 60.0)
    assert th.join_checked(10).sensors == 300
after = signatures()
s.close()
print(json.dumps(sorted(k for k, n in after.items() if n > before.get(k, 0))))
"""


@pytest.mark.parametrize("kind", ["ardupilot", "px4"])
def test_serve_compiles_nothing_once_it_serves(kind):
    """serve.build compiles (or loads) every kernel of the flight before it returns: a compile between a servo
    packet and its reply stalls ArduPilot (its 1 s resend) and, on a fresh checkout under load, outlasted this
    file's 5 s client timeout (main: the GPS kernel compiled at the first GPS frame, 0.1 s into the flight,
    1.4 s at load 8 with only it uncached)."""
    tests = Path(__file__).resolve().parent
    r = subprocess.run([sys.executable, "-c", _COMPILED_AFTER_BUILD, str(tests), kind], capture_output=True,
                       text=True, timeout=600, cwd=tests.parent)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1]) == [], r.stdout


def test_resend_restart_and_bad_packets():
    s = ap_served()
    br = s.extra["ardupilot"]
    try:
        ap = FakeArduPilot(br.local_port)
        pwm = ArduPilotSwash("H3_120").delta_to_pwm(np.zeros(4), 0.0)

        def script():
            out = [ap.exchange(pwm) for _ in range(20)]
            out.append(ap.exchange(pwm, count=ap.count))        # a resend: same frame_count
            ap.sock.sendto(b"\x00" * 40, ap.addr)               # wrong magic
            ap.sock.sendto(b"\x1a\x48" * 7, ap.addr)            # wrong size
            ap.count = 3                                        # ArduPilot restarted: frame_count drops
            out += [ap.exchange(pwm) for _ in range(10)]
            out += [ap.exchange(pwm, magic=MAGIC_32) for _ in range(5)]   # the 32-channel packet
            return out

        replies = run_client(s, script)
        ap.close()
    finally:
        s.close()
    ts = [json.loads(r)["timestamp"] for r in replies]
    assert ts[20] == ts[19]                       # the resend was answered again without stepping
    assert all(b > a for a, b in zip(ts[20:], ts[21:]))     # time keeps increasing through the restart
    c = br.counters
    assert c.rx_resends == 1 and c.rx_restarts == 1 and c.rx_bad_magic == 1 and c.rx_bad_size == 1


@pytest.mark.parametrize("kind", ["H3_120", "H3_140", "H1"])
def test_servo_packets_fly_the_model_like_a_direct_run(kind):
    """ArduPilot's servo outputs for the hover trim, as whole microseconds through the socket, move the model
    exactly as the same commands stepped directly (cross-check of the two paths); and it stays near hover."""
    s = ap_served("--swash", kind, "--flybar", "averaged", "--sensor-hz", "250")
    try:
        trim = hover_trim(s.sim.params, s.sim.options)
        s.sim.reset(trim.state)
        swash = shipped_swash(kind)
        pwm = np.round(swash.delta_to_pwm(trim.delta, 1.0))
        ap = FakeArduPilot(s.extra["ardupilot"].local_port)
        replies = run_client(s, lambda: [ap.exchange(pwm) for _ in range(125)])   # 0.5 s
        ap.close()
        frames_before_lock = s.loop.stats.frames - s.loop.stats.lockstep_frames
        substeps = s.loop.substeps
    finally:
        s.close()
    direct = Simulator(s.sim.params, s.sim.options)
    direct.reset(trim.state)
    delta, throttle = shipped_swash(kind).pwm_to_delta(pwm)
    for _ in range(frames_before_lock):  # frames run (real time) before the first packet: default command
        direct.step(np.zeros(4), n=substeps, throttle=0.0)
    for _ in range(125):
        out = direct.step(delta, n=substeps, throttle=throttle)
    d = parse_reply(replies[-1])
    assert d["position"] == pytest.approx(list(out.state[:3]), abs=2e-9)
    assert d["timestamp"] == pytest.approx(out.t, abs=1e-9)
    assert abs(d["position"][2] - trim.state[S["z"]]) < 0.2 and max(abs(v) for v in d["imu"]["gyro"]) < 0.2


def test_encode_state_json_exact_text():
    x = np.zeros(21)
    x[S["x"]], x[S["y"]], x[S["z"]] = 1.0, -2.5, -3.0
    x[S["vx"]] = 0.5
    text = encode_state_json(1.25, x, [0.0, 0.0, -9.8], [0.1, 0.0, 0.0])
    assert text == (b'\n{"timestamp":1.25,"imu":{"gyro":[0.1,0.0,0.0],"accel_body":[0.0,0.0,-9.8]},'
                    b'"position":[1.0,-2.5,-3.0],"velocity":[0.5,0.0,0.0],"quaternion":[1.0,0.0,0.0,0.0]}\n')
    nan = encode_state_json(math.nan, x, [math.inf, 0, 0], [0, 0, 0])
    assert b"nan" not in nan.lower() and b"inf" not in nan.lower()


def test_lost_ardupilot_releases_the_clock():
    t = [0.0]
    s = ap_served()
    br = s.extra["ardupilot"]
    br.clock = lambda: t[0]
    try:
        ap = FakeArduPilot(br.local_port)
        pwm = ArduPilotSwash("H3_120").delta_to_pwm(np.zeros(4), 0.0)
        run_client(s, lambda: [ap.exchange(pwm) for _ in range(5)])
        assert br.holds_clock() and br.counters.lost == 0
        t[0] = 5.0                      # no packet for 5 s of the injected clock
        s.loop.run(max_frames=3)
        assert not br.holds_clock() and br.counters.lost == 1
        ap.close()
    finally:
        s.close()


def test_a_slow_frame_of_the_sim_does_not_lose_its_ardupilot():
    """The lost timeout counts ArduPilot's silence, not the sim's own time between a packet and its reply. A
    frame that takes longer than lost_timeout_s (a kernel compiled on first use with a cold cache did this in CI:
    the loop let go of the clock and stepped real-time frames) keeps the lockstep: one 1 ms frame per packet."""
    t = [0.0]
    s = ap_served()
    br = s.extra["ardupilot"]
    br.clock = lambda: t[0]
    command, calls = br.command, [0]

    def slow_command(t_s):
        calls[0] += 1
        if calls[0] in (20, 21, 40):
            t[0] += 5.0             # this frame took 5 s of the bridge's clock, 5x lost_timeout_s
        return command(t_s)

    br.command = slow_command
    rest = ArduPilotSwash("H3_120").delta_to_pwm(np.zeros(4), 0.0)
    try:
        ap = FakeArduPilot(br.local_port)
        try:
            replies = run_client(s, lambda: [ap.exchange(rest) for _ in range(60)])
        finally:
            ap.close()
    finally:
        s.close()
    assert calls[0] > 40 and br.counters.lost == 0
    ts = np.array([json.loads(r)["timestamp"] for r in replies])
    assert np.allclose(np.diff(ts[5:]), 0.001)


def test_a_second_local_socket_is_refused_while_the_owner_flies():
    """Only the ArduPilot peer steers the model: valid servo packets from another local socket neither step nor
    steer it and get no reply; they are counted. Once the owner is lost (a restarted ArduPilot sends from a new port) the next
    valid sender takes the port over."""
    t = [0.0]
    s = ap_served()
    br = s.extra["ardupilot"]
    br.clock = lambda: t[0]
    swash = shipped_swash()
    rest = swash.delta_to_pwm(np.zeros(4), 0.0)
    full = swash.delta_to_pwm(np.array([10 * DEG, 0.005, 0.005, 15 * DEG]), 1.0)
    try:
        owner = FakeArduPilot(br.local_port)
        stranger = FakeArduPilot(br.local_port)
        stranger.sock.settimeout(0.3)

        def script():
            first = [owner.exchange(rest) for _ in range(20)]
            answered = 0
            for _ in range(10):
                try:
                    stranger.exchange(full)
                    answered += 1
                except socket.timeout:
                    pass
            after = [owner.exchange(rest) for _ in range(10)]
            return first, answered, after

        first, answered, after = run_client(s, script)
        cmd = br.command(0.0)
        c = br.counters
        assert answered == 0 and c.rx_refused_peer == 10 and c.peer_changes == 0
        ts = [json.loads(r)["timestamp"] for r in first + after]
        assert np.allclose(np.diff(ts[5:]), 0.001)              # only the owner's 30 packets stepped
        np.testing.assert_allclose(cmd.delta, shipped_swash().pwm_to_delta(np.round(rest))[0], atol=1e-12)
        assert cmd.throttle == 0.0
        # the owner goes silent past lost_timeout_s: the port is free again
        t[0] = 5.0
        s.loop.run(max_frames=2)
        assert not br.holds_clock() and c.lost == 1
        stranger.sock.settimeout(5.0)
        run_client(s, lambda: [stranger.exchange(rest) for _ in range(3)])
        assert c.peer_changes == 1 and br.peer == stranger.sock.getsockname()
        owner.close()
        stranger.close()
    finally:
        s.close()


def test_a_full_queue_of_strangers_does_not_drop_the_owners_packets():
    """A flood from other local sockets fills the port's receive buffer; the owner's next packet is still
    answered (its packets queue on a socket of their own), and the kernel's drops are counted. With one socket
    for all, the owner's packet was dropped with the flood's (ArduPilot then stalls 1 s and resends)."""
    s = ap_served()
    br = s.extra["ardupilot"]
    rest = shipped_swash().delta_to_pwm(np.zeros(4), 0.0)
    try:
        owner = FakeArduPilot(br.local_port)
        owner.sock.settimeout(2.0)
        first = run_client(s, lambda: [owner.exchange(rest) for _ in range(5)])
        br.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)      # room for a few datagrams
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(200):            # the loop is not polling: the queue fills (datagrams of the owner's size,
            stranger.sendto(b"\xfe" * 40, ("127.0.0.1", br.local_port))   # so that the owner's cannot squeeze in)
        owner.send(rest)                                                    # into the full queue, or its own
        s.loop.run(max_frames=1)            # lockstep: waits for the packet (1 s, then the owner is lost)
        try:
            after = [owner.sock.recvfrom(65536)[0]] + run_client(s, lambda: [owner.exchange(rest) for _ in range(2)])
        except socket.timeout:
            after = None
        assert after is not None, "the owner's packet was lost behind the strangers' flood"
        time.sleep(br.stranger_period_s * 1.5)      # the strangers' turn (read at most every stranger_period_s)
        br.poll(0.0)
        c = br.counters
        ts = [json.loads(r)["timestamp"] for r in first + after]
        assert np.allclose(np.diff(ts), 0.001)                              # stepped once per packet, in order
        assert c.rx_refused_peer >= 1 and c.peer_changes == 0 and c.lost == 0
        if br._drops0 is not None:                                          # Linux: the kernel's drops counted
            assert c.rx_refused_peer + c.rx_refused_dropped == 200
        stranger.close()
        owner.close()
    finally:
        s.close()


def test_bind_beyond_loopback_names_the_cli_flag(capsys):
    """Errors name the CLI flag a user can set, not an internal argument (`allow_remote` is no CLI flag)."""
    from autopilot_bridge import serve
    from sitl_helpers import serve_args
    rc = serve.main(serve_args("--autopilot", "ardupilot", "--ardupilot-host", "0.0.0.0", "--ardupilot-port", "0",
                               "--gcs", "none", "--duration", "0.01"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "--ardupilot-host 0.0.0.0" in err[0] and "--ardupilot-allow-remote" in err[0]
    assert "allow_remote" not in err[0].replace("--ardupilot-allow-remote", "")
    s = ap_served("--ardupilot-host", "0.0.0.0", "--ardupilot-allow-remote")
    try:
        assert s.extra["ardupilot"].local_port > 0
    finally:
        s.close()
