"""The compiled PX4 frame loop (autopilot_bridge.px4_frames) against the checked Python loop: the same lockstep
session over a real socket, run once with the compiled frames on and once off, sends the same bytes, ends in the
same state, random generator, counters, sequence numbers and loop statistics, and gives the same command every
frame; the client also sends what the kernel must hand back to Python (a rejected answer, a HEARTBEAT, garbage,
a stale answer, a SET_MESSAGE_INTERVAL, answers read together). The boot, restart and skipped-sensor tests of
the PX4-faithful test autopilot run both ways in tests/test_px4_hil.py."""
from __future__ import annotations

import math
import socket
import threading

import numpy as np
import pytest

from autopilot_bridge import px4_frames as F
from heli_sitl import jit
from heli_sitl.loop import CommandLog, MonotonicClock
from px4_test_autopilot import pack_actuator_controls, read_plain_frames
from pymavlink.dialects.v20 import common as mavlink2
from sitl_helpers import build

pytestmark = pytest.mark.network

FRAMES = 1500


def _client(sock: socket.socket, got: bytearray, ready: threading.Event) -> None:
    """A strict lockstep peer: answers each HIL_SENSOR with controls that are a function of it (so any
    difference in what the sim sends shows in the flight), and now and then sends something else first."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = bytearray()
    n = 0

    def send(b: bytes) -> None:
        sock.sendall(b)
        mav.seq = (mav.seq + 1) % 256

    send(pack_actuator_controls(mav, 0, [0.0] * 16, 1, 1))  # before the sim's first poll: lockstep from frame 1
    ready.set()
    while True:
        try:
            data = sock.recv(65536)
        except OSError:
            return
        if not data:
            return
        got += data
        buf += data
        while len(buf) >= 12:
            msgs, used = read_plain_frames(bytes(buf))
            if not used:
                if len(buf) < 12 + buf[1]:
                    break
                del buf[:12 + buf[1] + (13 if buf[2] & 1 else 0)]     # HEARTBEAT, HIL_GPS, COMMAND_ACK
                continue
            del buf[:used]
            for m in msgs:
                if m.get_type() != "HIL_SENSOR":
                    continue
                n += 1
                t = m.time_usec
                ctrl = [min(1.0, 0.2 + n / 500), 0.3, 0.01 * (m.zacc + 9.8), -0.02 + 1e-3 * m.xgyro,
                        1.4 if n % 3 else 0.9] + [0.0] * 10 + [-3.0 if n % 11 == 0 else 0.0]
                mode = 129 if n > 40 else 1
                if n % 97 == 0:            # a stale answer first (an older sensor's stamp): controls, no step
                    send(pack_actuator_controls(mav, t - 4000, ctrl, mode, 1))
                if n % 131 == 0:           # a rejected one (a NaN control): the Python framing counts it
                    send(pack_actuator_controls(mav, t, [math.nan] + ctrl[1:], mode, 1))
                if n % 151 == 0:
                    send(mav.heartbeat_encode(mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                                              0).pack(mav))
                if n == 400:               # HIL_STATE_QUATERNION every frame from here (an ack comes back)
                    send(mav.command_long_encode(0, 0, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                 mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 4000, 0, 0, 0, 0,
                                                 0).pack(mav))
                junk = b"\x00garbage\xfd\x03" if n % 173 == 0 else b""   # garbage and a false frame start
                if n % 59 == 0:            # the answer and a second one in one write: one step, one unsolicited
                    sock.sendall(junk + pack_actuator_controls(mav, t, ctrl, mode, 1)
                                 + pack_actuator_controls(mav.__class__(None, 1, 1), t, ctrl, mode, 1))
                    mav.seq = (mav.seq + 1) % 256
                else:
                    sock.sendall(junk + pack_actuator_controls(mav, t, ctrl, mode, 1))
                    mav.seq = (mav.seq + 1) % 256


def _session(compiled: bool, array_log: bool = False):
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none")
    s.loop.compiled_frames = compiled
    px4 = s.extra["px4"]
    log = CommandLog() if array_log else []
    s.loop.command_log = log
    c = socket.create_connection(("127.0.0.1", px4.link.local_port), timeout=10.0)
    c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    got = bytearray()
    ready = threading.Event()
    th = threading.Thread(target=_client, args=(c, got, ready), daemon=True)
    th.start()
    try:
        assert ready.wait(10)
        assert type(s.loop.clock) is MonotonicClock
        s.loop.run(max_frames=FRAMES)
        assert s.loop.stats.lockstep_frames == FRAMES      # every frame stepped on an answer
        st = s.loop.stats
        out = dict(state=s.sim.state.tobytes(), t=s.sim.t, k=s.loop.k, rng=s.loop.sensors.rng.bit_generator.state,
                   bridge=px4.counters.as_dict(), link={k: v for k, v in px4.link.counters.as_dict().items()},
                   seq=(px4.link.mav.seq, px4.link.mav.total_packets_sent, px4.link.mav.total_bytes_sent),
                   hil={k: (v.tobytes() if isinstance(v, np.ndarray) else v) for k, v in px4.hil.__dict__.items()
                        if k != "msgs"},
                   stats=(st.frames, st.lockstep_frames, st.sim_t_s), last=s.loop.last_command,
                   frame=s.loop.last_frame,
                   cmds=log.array() if array_log else [(d.tobytes(), th_) for d, th_ in log],
                   kernel=(px4.frame_kernel.frames, list(px4.frame_kernel.events)))
    finally:
        s.close()
        th.join(10)
        c.close()
    out["bytes"] = bytes(got)
    return out


def test_compiled_frames_equal_the_python_loop_bit_for_bit():
    a, b = _session(True), _session(False)
    assert b["kernel"][0] == 0                             # off: every frame in Python
    frames, events = a["kernel"]
    assert frames >= 0.9 * FRAMES, a["kernel"]             # on: most frames compiled (GPS ones too) ...
    assert events[F.EV_RX] >= 10                           # ... and the odd reads handed to the Python framing
    # the HEARTBEAT frames too: a frame runs in Python only after a call that handed something back, and for the
    # connection's first HEARTBEAT
    assert FRAMES - frames <= sum(events) - events[F.EV_DONE] + 1, a["kernel"]
    hb = b"\xfd\x09\x00\x00"                             # a HEARTBEAT frame starts so (9 bytes of payload) ...
    assert a["bytes"].count(hb) >= FRAMES * 0.004          # ... once a second of sim time, in both runs' bytes
    # what the client got, byte for byte (HIL_SENSOR, HIL_STATE_QUATERNION, HIL_GPS, HEARTBEAT, COMMAND_ACK)
    assert len(a["bytes"]) > FRAMES * 60 and a["bytes"] == b["bytes"]
    for key in ("state", "t", "k", "rng", "bridge", "link", "seq", "hil", "stats", "cmds"):
        assert a[key] == b[key], key
    la, lb = a["last"], b["last"]
    assert (la.delta.tobytes(), la.throttle, la.source, la.armed) == (lb.delta.tobytes(), lb.throttle, lb.source,
                                                                    lb.armed)
    fa, fb = a["frame"], b["frame"]
    assert (fa.k, fa.time_usec, fa.telemetry, fa.state.tobytes(), fa.step.out.tobytes(), fa.imu.values.tobytes()) \
        == (fb.k, fb.time_usec, fb.telemetry, fb.state.tobytes(), fb.step.out.tobytes(), fb.imu.values.tobytes())
    c = a["bridge"]
    assert c["actuator_stale"] >= 10 and c["actuator_rejected"] >= 8 and c["actuator_unsolicited"] >= 20
    assert c["actuator_clamped"] > 100 and c["gps_sent"] >= 50
    assert a["link"]["rx_garbage"] >= 5 and a["hil"]["state_interval_us"] == 4000


def test_frame_loop_cache_follows_the_physics_sources():
    """run_frames inlines heli_sitl's integrator and IMU: its cache stamp covers their files (heli_sitl.jit with
    autopilot_bridge registered), so an edit of the physics recompiles it instead of running the old one."""
    files = {p.relative_to(jit.Path(F.__file__).resolve().parent.parent).as_posix() for p in jit.closure(F.__file__)}
    assert {"heli_sitl/integrate.py", "heli_sitl/sensors.py", "heli_sitl/loop.py", "heli_sitl/model.py",
            "autopilot_bridge/px4_kernels.py"} <= files



def _stuck_reader(compiled: bool):
    """A peer that answers (with a stamp of its own, which steps) but never reads: the sim's writes fill the
    socket buffers until a send is not taken whole; the Python send path's timeout then drops the peer."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none")
    s.loop.compiled_frames = compiled
    px4 = s.extra["px4"]
    px4.link.send_timeout_s = 0.2
    c = socket.socket()
    c.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32768)      # before connect: the window it offers
    c.settimeout(10.0)
    c.connect(("127.0.0.1", px4.link.local_port))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    stop = threading.Event()

    def answer():
        while not stop.is_set():
            try:
                c.sendall(pack_actuator_controls(mav, 1, [0.1] * 16, 129, 1))
            except OSError:
                return
            mav.seq = (mav.seq + 1) % 256
            stop.wait(0.0002)
    th = threading.Thread(target=answer, daemon=True)
    try:
        s.loop.step_frame()                                   # accept
        px4.link._peer.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        th.start()
        s.loop.on_checkpoint = lambda f: s.loop.stop() if px4.link.counters.disconnects or f.t_s > 120 else None
        s.loop.run()
        return px4, s.loop
    finally:
        stop.set()
        c.close()
        th.join(5)
        s.close()


def test_a_send_the_socket_does_not_take_whole_is_finished_by_the_python_send_path():
    for compiled in (True, False):
        px4, loop = _stuck_reader(compiled)
        lc, c = px4.link.counters, px4.counters
        assert lc.disconnects == 1 and lc.tx_dropped >= 1 and not px4.holds_clock(), compiled
        assert loop.stats.lockstep_frames >= 200, loop.stats.lockstep_frames
        # the dropped frame's sensor is not counted as sent, on the bridge and on the connection alike
        assert c.sensors_sent == px4.hil.n_sent < loop.stats.frames and lc.tx_msgs + lc.tx_dropped > c.sensors_sent
        if compiled:
            assert px4.frame_kernel.events[F.EV_SEND] == 1, px4.frame_kernel.events


def test_command_log_arrays_hold_every_frame_of_both_paths():
    """A CommandLog (the compiled loop hands it a call's commands as one block, the Python frame appends one
    pair) holds the same rows as the list log, for the session with the compiled loop and without it."""
    a, b = _session(True, array_log=True), _session(False, array_log=True)
    ref = _session(False)["cmds"]
    rows = np.array([np.append(np.frombuffer(d), t) for d, t in ref])
    assert a["kernel"][0] >= 0.9 * FRAMES and b["kernel"][0] == 0
    assert a["cmds"].shape == (FRAMES, 5) and a["cmds"].tobytes() == b["cmds"].tobytes() == rows.tobytes()


def test_a_second_client_while_the_compiled_loop_runs_is_refused_and_the_flight_goes_on():
    """A client knocking while the compiled loop flies the PX4-faithful test autopilot: the loop looks at the
    listener every transports.ACCEPT_PERIOD_S, hands the knock to Python (EV_LISTEN), the link refuses it
    (counted, closed), and the flight carries on in the compiled loop with the same autopilot."""
    from px4_test_autopilot import Px4TestAutopilot
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none")
    px4 = s.extra["px4"]
    kern = px4.frame_kernel
    port = px4.link.local_port
    ap = Px4TestAutopilot(port, max_sensors=4000)
    ap.connect()
    th = threading.Thread(target=lambda: ap.run(until_landed=False, timeout_s=60), daemon=True)
    th.start()
    knock: list = []

    def checkpoint(f):
        if kern.frames > 500 and not knock:
            knock.append((socket.create_connection(("127.0.0.1", port), timeout=5.0), kern.frames,
                          kern.events[F.EV_LISTEN]))
        if not th.is_alive() or f.t_s > 60:
            s.loop.stop()
    s.loop.on_checkpoint = checkpoint
    try:
        s.loop.run()
        c, frames_at_knock, listen_before = knock[0]
        try:
            assert c.recv(1) == b""                               # closed by the sim
        finally:
            c.close()
        assert px4.link.counters.refused_peers == 1 and px4.link.counters.connects == 1
        assert kern.events[F.EV_LISTEN] > listen_before
        assert kern.frames > frames_at_knock + 1000 and ap.log.answers > 3000      # the same flight goes on
    finally:
        th.join(10)
        s.close()
