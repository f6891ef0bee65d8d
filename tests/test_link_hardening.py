"""Link hardening (links and lockstep): each test reproduces one defect over real sockets on
127.0.0.1, with pymavlink as the peers' codec.

1. TCP is a stream: an answer in two writes 30 ms apart is waited for (no stale-partial timer), and the status
   line keeps its rate while the loop waits.
2. The resync costs the same per byte for runs of 0xFD / 0xFE as for random bytes.
3. udpin keeps the first peer that speaks MAVLink (optionally from accepted system ids) and a real-time loop
   keeps up under a flood.
4. Signing replay protection survives bad frames and new UDP peers; the 1-minute future limit holds.
5. A keyless forged frame with timestamp 2^48-1 does not block correctly signed frames.
6. A UDP poll preempted past its time limit leaves the rest of the queue for the next poll and loses no frame.
7. The first PX4 TCP client keeps the port (``--px4-takeover`` lets the same host take it over).
"""
from __future__ import annotations

import bisect
import io
import re
import socket
import threading
import time

import numpy as np
import pytest

from pymavlink.dialects.v20 import common as mavlink2

from autopilot_bridge import codec
from autopilot_bridge.link import MavLink, signing_timestamp  # noqa: E402
from autopilot_bridge.serve import StatusLine  # noqa: E402
from sitl_helpers import ClientThread, build  # noqa: E402

pytestmark = pytest.mark.network

KEY = bytes(range(32))
WALL = 1.7e9


class Px4Client:
    """A PX4-like lockstep client: answers every HIL_SENSOR with one HIL_ACTUATOR_CONTROLS (lockstep flag).
    ``split(k)`` -> seconds: answer k goes out as two writes that far apart; ``delay(k)``: answer k waits."""

    def __init__(self, port: int, n_answers: int, split=lambda k: 0.0, delay=lambda k: 0.0):
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(5.0)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.n, self.split, self.delay = n_answers, split, delay
        self.answers = 0
        self.sensors = 0

    def answer(self, t_usec: int) -> None:
        buf = self.mav.hil_actuator_controls_encode(t_usec, [0.0] * 16, 0, 1).pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        k = self.answers
        if self.delay(k):
            time.sleep(self.delay(k))
        gap = self.split(k)
        if gap:
            half = len(buf) // 2
            self.sock.sendall(buf[:half])
            time.sleep(gap)
            self.sock.sendall(buf[half:])
        else:
            self.sock.sendall(buf)
        self.answers += 1

    def run(self) -> int:
        while self.answers < self.n:
            data = self.sock.recv(65536)
            if not data:
                break
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "HIL_SENSOR" and self.answers < self.n:
                    self.sensors += 1
                    self.answer(m.time_usec)
        self.sock.close()
        return self.answers


def _lockstep_run(n: int, watchdog_s: float, **client_kw):
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--sensor-profile", "ideal")
    px4 = s.extra["px4"]
    client = Px4Client(px4.link.local_port, n, **client_kw)
    th = ClientThread(client.run)
    th.start()
    dog = threading.Timer(watchdog_s, s.loop.stop)      # a deadlock ends here, not in a hung suite
    dog.start()
    try:
        s.loop.run(until=lambda f: px4.counters.actuator_msgs >= n)
    finally:
        dog.cancel()
        client.n = 0
        th.join(5)
    return s, px4, client


# ------------------------------------------------------------------------------------- 1. TCP stream
def test_answer_split_in_two_tcp_writes_30ms_apart_is_waited_for():
    """Every 5th answer arrives in two writes 30 ms apart (main: the half frame was dropped after 20 ms as a
    stale partial, the answer lost, the loop waited forever)."""
    s, px4, client = _lockstep_run(40, 15.0, split=lambda k: 0.03 if k % 5 == 2 else 0.0)
    try:
        lc = px4.link.counters
        assert px4.counters.actuator_msgs == 40, (px4.counters, lc)
        assert lc.rx_stale_partial == 0 and lc.rx_rejects == 0
        assert s.loop.stats.lockstep_frames >= 35
    finally:
        s.close()


def test_status_line_keeps_its_rate_while_lockstep_waits():
    """An answer that takes 1.2 s: a 10 Hz status line prints during the wait (main: only after frames)."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--sensor-profile", "ideal")
    px4 = s.extra["px4"]
    out = io.StringIO()
    status = StatusLine(s, 10.0, out=out)
    s.loop.on_frame = status.maybe_print
    s.loop.on_wait = status.maybe_print
    client = Px4Client(px4.link.local_port, 8, delay=lambda k: 1.2 if k == 4 else 0.0)
    th = ClientThread(client.run)
    th.start()
    dog = threading.Timer(15.0, s.loop.stop)
    dog.start()
    try:
        t0 = time.monotonic()
        s.loop.run(until=lambda f: px4.counters.actuator_msgs >= 8)
        wall = time.monotonic() - t0
    finally:
        dog.cancel()
        th.join(5)
        s.close()
    assert px4.counters.actuator_msgs == 8 and wall > 1.2
    lines = out.getvalue().count("\r")
    assert lines >= 8, out.getvalue()          # >= 10 Hz x 1.2 s of waiting, minus start-up slack


def test_tcp_half_frame_waits_however_long_the_rest_takes():
    """Parser level: half a frame, a pause far beyond any timer (0.3 s), the rest: one valid message."""
    srv = MavLink("tcpin:127.0.0.1:0")
    cli = socket.create_connection(("127.0.0.1", srv.local_port))
    try:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        buf = mav.hil_actuator_controls_encode(7, [0.25] * 16, 128, 1).pack(mav)
        cli.sendall(buf[:30])
        got = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:
            srv.wait_readable(0.01)
            got += srv.poll()
        cli.sendall(buf[30:])
        for _ in range(50):
            srv.wait_readable(0.01)
            got += srv.poll()
            if got:
                break
        assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS"] and got[0].time_usec == 7
        assert srv.counters.rx_rejects == 0
    finally:
        cli.close()
        srv.close()


# ------------------------------------------------------------------------------------- 2. linear resync
def _parse_cpu_s(data: bytes, reps: int = 3) -> float:
    best = float("inf")
    for _ in range(reps):
        srv = MavLink("udpin:127.0.0.1:0")
        try:
            t0 = time.process_time()
            srv._parse(data, [], True)
            best = min(best, time.process_time() - t0)
        finally:
            srv.close()
    return best


def test_resync_cost_of_fd_and_fe_runs_is_that_of_random_bytes():
    """A 65,507-byte datagram of 0xFE (main: 4.8 s of CPU, 44x random bytes) or 0xFD costs about what random
    bytes cost. CPU time, the best of 3; the 10x bound leaves room for a loaded machine (target 3x:
    benchmarks/bench_fuzz.py)."""
    rng = np.random.default_rng(1)
    rand = _parse_cpu_s(rng.bytes(65507))
    for name, data in (("0xFD", b"\xfd" * 65507), ("0xFE", b"\xfe" * 65507)):
        t = _parse_cpu_s(data)
        assert t < 10 * max(rand, 1e-3) and t < 0.5, (name, t, rand)


# --------------------------------------------------------------------------------- 3. udpin peer policy
class UdpPeer:
    def __init__(self, sysid: int, key: bytes | None = None, ts: int | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = ts
        self.got: list = []

    def pack(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def heartbeat(self) -> bytes:
        return self.pack(self.mav.heartbeat_encode(6, 8, 0, 0, 0))

    def drain(self) -> list:
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                return self.got
            self.got += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def close(self):
        self.sock.close()


def test_udpin_telemetry_stays_with_the_first_peer():
    """The GCS speaks first; a stranger then sends garbage and valid HEARTBEATs from another system id (main:
    telemetry followed the last sender). Telemetry stays with the GCS at the full rate; the stranger gets
    nothing; its datagrams are counted."""
    s = build("--gcs", "udpin:127.0.0.1:0", "--pacing", "afap", "--sensor-profile", "ideal")
    gcs, stranger = UdpPeer(255), UdpPeer(77)
    port = s.links[0].local_port
    try:
        gcs.sock.sendto(gcs.heartbeat(), ("127.0.0.1", port))
        s.loop.run(0.2)
        rng = np.random.default_rng(3)
        for i in range(50):
            stranger.sock.sendto(stranger.heartbeat() if i % 2 else rng.bytes(300), ("127.0.0.1", port))
            s.loop.run(0.02)
        s.loop.run(0.2)
        time.sleep(0.05)
        att_gcs = [m for m in gcs.drain() if m.get_type() == "ATTITUDE"]
        assert len(att_gcs) == pytest.approx(20 * 1.4, abs=2)       # 20 Hz for the whole 1.4 s
        assert stranger.drain() == []
        lc = s.links[0].counters
        assert lc.rx_foreign == 50 and lc.connects == 1 and lc.rx_msgs == 1
    finally:
        s.close()
        gcs.close()
        stranger.close()


def test_udpin_peer_from_accepted_sysids_only():
    """--gcs-peer-sysid 255: a sender of valid MAVLink from system 77 does not become the peer; the next one,
    from 255, does. Garbage never does."""
    s = build("--gcs", "udpin:127.0.0.1:0", "--gcs-peer-sysid", "255", "--pacing", "afap",
              "--sensor-profile", "ideal")
    other, gcs = UdpPeer(77), UdpPeer(255)
    port = s.links[0].local_port
    try:
        other.sock.sendto(b"\xfd\xfe" * 100, ("127.0.0.1", port))
        other.sock.sendto(other.heartbeat(), ("127.0.0.1", port))
        s.loop.run(0.2)
        assert not s.links[0].connected
        gcs.sock.sendto(gcs.heartbeat(), ("127.0.0.1", port))
        s.loop.run(0.2)
        time.sleep(0.05)
        assert s.links[0].connected and any(m.get_type() == "ATTITUDE" for m in gcs.drain())
        assert other.drain() == [] and s.links[0].counters.rx_foreign == 2
    finally:
        s.close()
        other.close()
        gcs.close()


def _flood(addr, stop: threading.Event, datagrams: list[bytes]) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    i = 0
    while not stop.is_set():
        try:
            sock.sendto(datagrams[i % len(datagrams)], addr)
        except OSError:
            pass
        i += 1
        if i % 8 == 0:
            time.sleep(0.0005)
    sock.close()


def test_realtime_loop_keeps_up_under_a_flood_from_the_peer():
    """The peer itself floods the udpin port with 0xFE datagrams of 65,507 bytes and valid frames for 2 s of a
    real-time run (main: each 0xFE datagram froze the loop ~5 s and the sim stayed behind wall time). The
    loop ends at most 0.5 s behind (flood benchmark: < 0.1 s target); the surplus is dropped and counted."""
    s = build("--gcs", "udpin:127.0.0.1:0", "--pacing", "realtime", "--sensor-profile", "ideal")
    gcs = UdpPeer(255)
    port = s.links[0].local_port
    stop = threading.Event()
    try:
        gcs.sock.sendto(gcs.heartbeat(), ("127.0.0.1", port))
        s.loop.run(0.1)
        # the flood comes from the peer's own address (the hard case: it cannot be refused as a stranger)
        frames = [gcs.heartbeat() for _ in range(200)]
        th = threading.Thread(target=_flood, args=(("127.0.0.1", port), stop,
                                                   [b"\xfe" * 65507, b"".join(frames)]), daemon=True)
        gcs.sock.close()
        th.start()
        t0 = time.monotonic()
        s.loop.run(2.0)
        wall = time.monotonic() - t0
        stop.set()
        th.join(5)
        lc = s.links[0].counters
        assert wall < 2.0 + 0.5, (wall, s.loop.realtime_lag_s(), lc)
        assert s.loop.realtime_lag_s() < 0.5
        assert lc.rx_bytes > 2_000_000
    finally:
        stop.set()
        s.close()


# ------------------------------------------------------------------------------------------- 4. signing
def _signed_server(clock=None):
    kw = {"clock": clock} if clock is not None else {}
    return MavLink("udpin:127.0.0.1:0", signing_key=KEY, wall_clock=lambda: WALL, **kw)


def _poll_all(link, n=20):
    got = []
    for _ in range(n):
        link.wait_readable(0.005)
        got += link.poll()
    return got


def test_replayed_signed_frame_is_refused_after_a_bad_frame():
    """A recorded signed HEARTBEAT, resent after a bad-CRC frame, three times (main: a fresh codec after any
    rejected frame forgot the stream timestamps and took the replay, 3/3)."""
    srv = _signed_server()
    peer = UdpPeer(255, KEY, signing_timestamp(WALL))
    try:
        rec = peer.heartbeat()
        bad = bytearray(peer.heartbeat())
        bad[-14] ^= 0xFF                      # CRC
        addr = ("127.0.0.1", srv.local_port)
        peer.sock.sendto(rec, addr)
        assert len(_poll_all(srv)) == 1
        for _ in range(3):
            peer.sock.sendto(bytes(bad), addr)
            peer.sock.sendto(rec, addr)
        assert _poll_all(srv) == []
        assert srv.counters.rx_bad_timestamp == 3 and srv.counters.rx_bad_crc == 3
        peer.sock.sendto(peer.heartbeat(), addr)          # a fresh frame of the same stream still goes
        assert len(_poll_all(srv)) == 1
    finally:
        srv.close()
        peer.close()


def test_replay_from_another_source_port_is_refused():
    """The recorded frame from a new address, once the first peer has timed out (main: a new codec per UDP
    peer took it, 4/4). The replayer does not become the peer either."""
    t = [0.0]
    srv = _signed_server(clock=lambda: t[0])
    peer = UdpPeer(255, KEY, signing_timestamp(WALL))
    replayers = [UdpPeer(1) for _ in range(4)]
    try:
        addr = ("127.0.0.1", srv.local_port)
        rec = peer.heartbeat()
        peer.sock.sendto(rec, addr)
        assert len(_poll_all(srv)) == 1
        t[0] += 10.0                                       # the peer is silent beyond peer_timeout_s
        for r in replayers:
            r.sock.sendto(rec, addr)
        assert _poll_all(srv) == []
        assert srv.counters.rx_bad_timestamp == 4 and srv.counters.connects == 1
    finally:
        srv.close()
        peer.close()
        for r in replayers:
            r.close()


def test_future_timestamp_limit_is_one_minute():
    """A correctly signed frame 61 s ahead of the local clock is refused (main: taken), 50 s ahead is taken."""
    srv = _signed_server()
    far = UdpPeer(255, KEY, signing_timestamp(WALL + 61.0))
    near = UdpPeer(254, KEY, signing_timestamp(WALL + 50.0))
    try:
        addr = ("127.0.0.1", srv.local_port)
        far.sock.sendto(far.heartbeat(), addr)
        assert _poll_all(srv) == [] and srv.counters.rx_bad_timestamp == 1
        near.sock.sendto(near.heartbeat(), addr)
        assert len(_poll_all(srv)) == 1
    finally:
        srv.close()
        far.close()
        near.close()


# ------------------------------------------------------------------------------------ 5. keyless denial
def test_keyless_forged_max_timestamp_does_not_block_signed_rc():
    """A frame with a valid CRC, the signed flag, timestamp 2^48-1 and a made-up signature, then 5 correctly
    signed RC overrides of the same stream: all 5 taken (main with pymavlink 2.4.50: 0/5)."""
    srv = _signed_server()
    peer = UdpPeer(255, KEY, signing_timestamp(WALL))
    forger = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    forger.signing.secret_key = bytes(32)               # not the key: the signature is wrong
    forger.signing.sign_outgoing = True
    forger.signing.timestamp = (1 << 48) - 1
    try:
        addr = ("127.0.0.1", srv.local_port)
        peer.sock.sendto(forger.rc_channels_override_encode(1, 1, *([1900] * 8)).pack(forger), addr)
        for _ in range(5):
            peer.sock.sendto(peer.pack(peer.mav.rc_channels_override_encode(1, 1, *([1500] * 8))), addr)
        got = _poll_all(srv)
        assert [m.chan1_raw for m in got] == [1500] * 5 and all(m._signed for m in got)
        assert srv.counters.rx_bad_signature == 1
    finally:
        srv.close()
        peer.close()


# ------------------------------------------------------------------------------ 6. a preempted UDP poll
def test_udp_poll_past_its_time_limit_defers_datagrams_and_drops_none():
    """A link clock 5 ms on at every look (the process preempted between any two looks, as on a loaded
    machine; the poll's limit is 1 ms): each poll reads one datagram and leaves the rest in the kernel, and every
    frame read is checked. Main: the time limit was also checked inside a datagram already read, so its frame
    was dropped as a flood (the signed-link test in test_robustness lost a HEARTBEAT or a stranger's reject
    about 1 run in 100, 1 in 200 under load); here 0 of 5 frames were checked."""
    t = [0.0]

    def preempted() -> float:
        t[0] += 0.005
        return t[0]

    srv = _signed_server(clock=preempted)
    plain, wrong = UdpPeer(255), UdpPeer(255, bytes(32), signing_timestamp(WALL))
    good = UdpPeer(255, KEY, signing_timestamp(WALL))
    try:
        addr = ("127.0.0.1", srv.local_port)
        plain.sock.sendto(plain.heartbeat(), addr)
        wrong.sock.sendto(wrong.heartbeat(), addr)
        for _ in range(3):
            good.sock.sendto(good.heartbeat(), addr)
        time.sleep(0.05)                                   # all five in the server's receive queue
        got = []
        for _ in range(10):
            got += srv.poll()
        c = srv.counters
        assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3 and all(m._signed for m in got)
        assert c.rx_bad_signature == 2 and c.rx_msgs == 3 and c.rx_flood_dropped == 0
        assert c.rx_truncated_polls >= 4                   # the limit still ends each poll after one datagram
    finally:
        for link in (srv, plain, wrong, good):
            link.close()


# ------------------------------------------------------------------------------------- 7. TCP takeover
def _connected_client(port):
    c = socket.create_connection(("127.0.0.1", port))
    c.settimeout(2.0)
    return c


def _closed_by_server(c) -> bool:
    try:
        return c.recv(1) == b""
    except socket.timeout:
        return False
    except OSError:
        return True


def test_second_local_tcp_client_cannot_take_the_px4_port():
    """A second client while PX4 is connected is closed and counted (main: it replaced the flying autopilot).
    After the first one goes away, the next one is served."""
    srv = MavLink("tcpin:127.0.0.1:0")
    a = _connected_client(srv.local_port)
    try:
        for _ in range(5):
            srv.wait_readable(0.01)
            srv.poll()
        gen = srv.generation
        b = _connected_client(srv.local_port)
        for _ in range(10):
            srv.wait_readable(0.01)
            srv.poll()
        assert _closed_by_server(b)
        assert srv.generation == gen and srv.counters.refused_peers == 1
        assert srv.heartbeat(6, 8) and a.recv(100)                  # the first client is still served
        a.close()
        time.sleep(0.05)
        c = _connected_client(srv.local_port)
        for _ in range(10):
            srv.wait_readable(0.01)
            srv.poll()
        assert srv.generation == gen + 1 and srv.heartbeat(6, 8) and c.recv(100)
        c.close()
        b.close()
    finally:
        srv.close()


def test_px4_takeover_lets_the_same_host_restart():
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--px4-takeover", "--gcs", "none")
    link = s.extra["px4"].link
    a = _connected_client(link.local_port)
    try:
        for _ in range(5):
            link.wait_readable(0.01)
            link.poll()
        gen = link.generation
        b = _connected_client(link.local_port)
        for _ in range(10):
            link.wait_readable(0.01)
            link.poll()
        assert link.generation == gen + 1 and link.counters.refused_peers == 0
        assert _closed_by_server(a)
        assert link.heartbeat(6, 8) and b.recv(100)
        b.close()
    finally:
        a.close()
        s.close()


def _classify_py(buf: bytes):
    """The frame-start classification in plain Python (the link's before it was compiled): the reference."""
    n = len(buf)
    pos, codes, bad, bad_codes = [], [], [], []
    maxlen = codec._MAXLEN
    for m in re.finditer(rb"[\xfd\xfe]", buf):
        s = m.start()
        if buf[s] == 0xFD:
            if n - s < 10:
                code = codec.C_SHORT
            elif buf[s + 2] & 0xFE:
                code = codec.C_INCOMPAT
            elif buf[s + 1] == 0:
                code = codec.C_LENGTH
            else:
                mid = buf[s + 7] | (buf[s + 8] << 8) | (buf[s + 9] << 16)
                ml = int(maxlen[mid]) if mid < 65536 else 0
                code = codec.C_UNKNOWN if ml == 0 else (codec.C_OK if 1 <= buf[s + 1] <= ml else codec.C_LENGTH)
        elif n - s < 6:
            code = codec.C_SHORT
        else:
            ml = int(maxlen[buf[s + 5]])
            code = codec.C_UNKNOWN if ml == 0 else (codec.C_OK if 1 <= buf[s + 1] <= ml else codec.C_LENGTH)
        if code <= codec.C_SHORT:
            pos.append(s)
            codes.append(code)
        else:
            bad.append(s)
            bad_codes.append(code)
    return pos, codes, (bad, bad_codes)




def _counts_py(rejects, spans, keep):
    k = [0] * 5
    for p, code in zip(*rejects):
        i = bisect.bisect_right(spans, (p, 1 << 62)) - 1
        if p < keep and not (i >= 0 and p < spans[i][1]):
            k[code] += 1
    return k


def test_classify_python_and_compiled_agree():
    """The compiled frame-start classification gives the Python reference's starts, codes and reject counts,
    on random bytes, runs, valid frames and their mixtures, with and without taken spans."""
    from autopilot_bridge.codec import classify_starts
    rng = np.random.default_rng(11)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), mav.hil_actuator_controls_encode(
        1, [0.5] * 16, 128, 1).pack(mav), b"\xfe\x09\x00\x01\x01\x00" + bytes(11)]
    for trial in range(300):
        parts = []
        for _ in range(int(rng.integers(1, 12))):
            r = rng.random()
            parts.append(frames[int(rng.integers(3))] if r < 0.4 else
                         rng.bytes(int(rng.integers(0, 60))) if r < 0.7 else
                         bytes(rng.choice([0xFD, 0xFE, 0x00, 0x01, 0x09], int(rng.integers(1, 30)))))
        buf = b"".join(parts)
        if len(buf) < 10:
            continue
        a, b = _classify_py(buf), classify_starts(buf)
        assert (a[0], a[1]) == (b[0], b[1]), trial
        for m in (0, 1, 2, 4):
            spans = [(p, p + 10) for p, c in zip(a[0], a[1]) if c == 0][:m]
            keep = len(buf) - int(rng.integers(0, 5))
            assert _counts_py(a[2], spans, keep) == b[2].counts(spans, keep), trial
    for n in range(40):       # a run of 0xFD: every start before the last 9 bytes rejected (incompat flags)
        pos, codes, rej = classify_starts(b"\xfd" * n)
        assert rej.counts([], n) == [0, 0, 0, 0, max(0, n - 9)] and pos == list(range(max(0, n - 9), n))
