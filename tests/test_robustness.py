"""Robustness: 1 MB of random bytes and 10,000 malformed frames into each port (PX4 TCP, GCS UDP, ArduPilot
UDP) during a lockstep flight. The flight completes; the counters show the rejects."""
from __future__ import annotations

import dataclasses
import socket
import struct
import threading
import time

import numpy as np
import pytest

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot_bridge.ardupilot_json import ArduPilotJsonBridge  # noqa: E402
from autopilot_bridge.link import MavLink  # noqa: E402
from autopilot_bridge.swashplate import ArduPilotSwash  # noqa: E402
from heli_sitl.state import S  # noqa: E402
from px4_test_autopilot import Plan, Px4TestAutopilot  # noqa: E402
from sitl_helpers import ClientThread, build  # noqa: E402

pytestmark = pytest.mark.network

MB = 1_000_000
N_BAD = 10_000


def malformed_mavlink(rng: np.random.Generator, n: int, sysid: int = 255) -> list[bytes]:
    """n invalid MAVLink frames of six kinds: bad CRC, truncated, unknown id, length field too long,
    bad incompat flags, signed flag with a wrong signature. Built from real packed messages."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    protos = [mav.hil_actuator_controls_encode(1, [0.5] * 16, 128, 1).pack(mav),
              mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav),
              mav.rc_channels_override_encode(1, 1, *([1900] * 8)).pack(mav),
              mav.command_long_encode(1, 1, 511, 0, 115, 1000, 0, 0, 0, 0, 0).pack(mav)]
    out = []
    for i in range(n):
        b = bytearray(protos[int(rng.integers(len(protos)))])
        kind = i % 6
        if kind == 0:                                   # CRC
            b[-1] ^= 0xA5
        elif kind == 1:                                 # truncated
            b = b[:int(rng.integers(1, len(b) - 1))]
        elif kind == 2:                                 # unknown message id 0xABCDE
            b[7:10] = bytes((0xDE, 0xBC, 0x0A))
        elif kind == 3:                                 # length says more than is there
            b[1] = min(255, b[1] + int(rng.integers(1, 40)))
        elif kind == 4:                                 # incompat flags
            b[2] = 0x80
        else:                                           # claims a signature it does not have
            b[2] = 0x01
            b += rng.bytes(13)
        out.append(bytes(b))
    return out


def junk_stream(rng: np.random.Generator) -> list[bytes]:
    """1 MB random bytes in 1 kB chunks interleaved with 10,000 malformed frames (2 per chunk)."""
    rand = rng.bytes(MB)
    bad = malformed_mavlink(rng, N_BAD, sysid=1)
    chunks, j = [], 0
    for i in range(0, MB, 1000):
        chunks.append(rand[i:i + 1000])
        if j < N_BAD:
            chunks.append(b"".join(bad[j:j + 10]))
            j += 10
    return chunks


class Reader:
    """The bytes the floods sent to one socket, and how many its reader has taken (``read_bytes()``, the
    receiving side's own rx_bytes counter: every datagram it read, kept or rejected)."""

    def __init__(self, read_bytes):
        self.read_bytes = read_bytes
        self.sent = 0
        self.lock = threading.Lock()

    def add(self, n: int) -> None:
        with self.lock:
            self.sent += n

    def caught_up(self, stop: threading.Event, limit_s: float = 10.0) -> None:
        t_end = time.monotonic() + limit_s
        while self.read_bytes() < self.sent and not stop.is_set() and time.monotonic() < t_end:
            time.sleep(0.001)


def flood_udp(sock: socket.socket, addr, chunks: list[bytes], stop: threading.Event, reader: Reader,
              window: int = 20):
    """Send the chunks, ``window`` at a time, each window once the reader has taken what came before (at most
    10 s): spread over the flight at the pace the sim reads, so the counters see every datagram; unpaced, the
    kernel dropped most of them from the full buffer (7,127 of 11,000 at the ArduPilot port, fewer read the
    more loaded the machine: the reject counts below fell with the load)."""
    for i, c in enumerate(chunks):
        if stop.is_set():
            return
        if i % window == 0:
            reader.caught_up(stop)
        try:
            sock.sendto(c, addr)
            reader.add(len(c))
        except OSError:
            pass


@pytest.mark.slow
def test_garbage_into_every_port_during_a_lockstep_flight():
    rng = np.random.default_rng(2024)
    gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs_sock.bind(("127.0.0.1", 0))
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0",
              "--gcs", f"udpout:127.0.0.1:{gcs_sock.getsockname()[1]}")
    ap_bridge = ArduPilotJsonBridge(ArduPilotSwash("H3_120"), port=0)
    s.loop.participants.append(ap_bridge)            # a third port in the same loop
    stop = threading.Event()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        px4 = s.extra["px4"]
        px4_link, gcs_link = px4.link, s.extra["gcs"].link
        pilot = Px4TestAutopilot(px4_link.local_port, plan=Plan(hover_s=6.0), junk=junk_stream(rng),
                                 junk_per_answer=2)
        pilot.connect()
        th = ClientThread(lambda: pilot.run(timeout_s=240))
        th.start()
        s.loop.run(max_frames=3)                      # the GCS link learns nothing until the sim sends
        gcs_sock.settimeout(10.0)
        gcs_sock.recvfrom(65536)                      # the sim's telemetry source address
        sim_gcs_addr = ("127.0.0.1", gcs_link.local_port)
        # GCS port: from the GCS address itself (parsed) and from a stranger (refused)
        gcs_junk = [rng.bytes(1000) for _ in range(MB // 1000)] + malformed_mavlink(rng, N_BAD)
        gcs_reader = Reader(lambda: gcs_link.counters.rx_bytes)
        floods = [threading.Thread(target=flood_udp, args=(gcs_sock, sim_gcs_addr, gcs_junk, stop, gcs_reader),
                                   daemon=True),
                  threading.Thread(target=flood_udp, args=(stranger, sim_gcs_addr, gcs_junk[:200], stop, gcs_reader),
                                   daemon=True)]
        # ArduPilot port: random datagrams and malformed servo packets (bad magic, bad size)
        bad_servo = []
        for i in range(N_BAD):
            if i % 2:
                bad_servo.append(struct.pack("<HHI16H", 12345, 400, i, *([1500] * 16)))
            else:
                bad_servo.append(rng.bytes(int(rng.integers(1, 120))))
        ap_junk = [rng.bytes(1000) for _ in range(MB // 1000)] + bad_servo
        ap_reader = Reader(lambda: ap_bridge.counters.rx_bytes)
        floods.append(threading.Thread(target=flood_udp, args=(ap_sock, ("127.0.0.1", ap_bridge.local_port),
                                                              ap_junk, stop, ap_reader), daemon=True))
        for f in floods:
            f.start()
        s.loop.run(until=lambda f: not th.is_alive() or f.t_s > 60.0)
        lg = th.join_checked(20)
        stop.set()
        for f in floods:
            f.join(10)
        s.loop.run(max_frames=50)                     # read what is still queued
        z_end = s.sim.state[S["z"]]
    finally:
        stop.set()
        s.close()
        ap_bridge.close()
        for sock in (gcs_sock, stranger, ap_sock):
            sock.close()
    pc, gc, ac = px4_link.counters, gcs_link.counters, ap_bridge.counters
    print(f"\nPX4 link: {pc.as_dict()}\nGCS link: {gc.as_dict()}\nArduPilot: {ac.as_dict()}")
    # the flight completed: took off, hovered, landed, clock rule intact
    assert lg.landed_t_s is not None and max(a for _, a, *_ in lg.samples) > 1.9
    assert z_end > -0.3
    assert lg.time_violations == 0 and lg.step_violations == 0 and lg.answers + lg.unanswered == lg.sensors
    assert pilot.junk_sent >= MB
    # every answer got through the garbage (resync), and the rejects are counted
    assert px4.counters.actuator_msgs == lg.answers
    assert pc.rx_garbage > 1000 and pc.rx_bad_crc > 500 and pc.rx_unknown_id > 500 and pc.rx_rejects > 10_000
    assert gc.rx_rejects > 10_000 and gc.rx_foreign >= 1        # the stranger's datagrams are refused
    assert ac.rx_bad_magic > 1000 and ac.rx_bad_size > 1000 and ac.rx_packets == 0
    assert s.extra["gcs"].counters.rc_override_msgs == 0         # no malformed override got through


# ------------------------------------------------------------------------------------------- link safety
from autopilot_bridge.link import LinkError, load_signing_key, parse_uri  # noqa: E402


@pytest.mark.parametrize("uri, msg", [
    ("udp:127.0.0.1:1", "unknown scheme"), ("tcpin:127.0.0.1", "SCHEME:HOST:PORT"),
    ("udpout:127.0.0.1:x", "not an integer"), ("tcpin:127.0.0.1:70000", "out of range"),
    ("udpout:127.0.0.1:0", "port 0"), ("tcp::5760", "empty host"),
])
def test_bad_uris_are_named(uri, msg):
    with pytest.raises(LinkError, match=msg):
        parse_uri(uri)


def test_binding_beyond_loopback_requires_signing(tmp_path):
    with pytest.raises(LinkError, match="requires MAVLink 2 signing"):
        MavLink("udpin:0.0.0.0:0")
    with pytest.raises(LinkError, match="requires MAVLink 2 signing"):
        MavLink("tcpin:0.0.0.0:0")
    with pytest.raises(LinkError, match="allow_remote"):
        ArduPilotJsonBridge(ArduPilotSwash("H3_120"), host="0.0.0.0", port=0)
    key = tmp_path / "key"
    key.write_text("ab" * 32 + "\n")
    with MavLink("udpin:0.0.0.0:0", signing_key=load_signing_key(str(key))) as link:
        assert link.local_port > 0
    # serve refuses as well, naming the reason
    with pytest.raises(LinkError, match="0.0.0.0"):
        build("--gcs", "udpin:0.0.0.0:0")


def test_signing_key_files(tmp_path):
    hexkey = tmp_path / "hex"
    hexkey.write_text("00" * 31 + "ff")
    assert load_signing_key(str(hexkey)) == bytes(31) + b"\xff"
    phrase = tmp_path / "phrase"
    phrase.write_text("correct horse\n")
    import hashlib
    assert load_signing_key(str(phrase)) == hashlib.sha256(b"correct horse").digest()   # MAVProxy's rule
    with pytest.raises(LinkError, match="empty"):
        (tmp_path / "e").write_text("  \n")
        load_signing_key(str(tmp_path / "e"))
    with pytest.raises(LinkError, match="missing.key"):
        load_signing_key(str(tmp_path / "missing.key"))


def test_signed_link_accepts_signed_and_counts_unsigned_and_wrong_key():
    key = bytes(range(32))
    clock = [1.7e9]
    srv = MavLink("udpin:127.0.0.1:0", signing_key=key, wall_clock=lambda: clock[0])
    good = MavLink(f"udpout:127.0.0.1:{srv.local_port}", signing_key=key, system_id=255,
                   wall_clock=lambda: clock[0])
    plain = MavLink(f"udpout:127.0.0.1:{srv.local_port}", system_id=255)
    wrong = MavLink(f"udpout:127.0.0.1:{srv.local_port}", signing_key=bytes(32), system_id=255,
                    wall_clock=lambda: clock[0])
    try:
        for link in (plain, wrong, good, good):     # strangers first: once good is the peer they are not read
            link.heartbeat(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID)
            time.sleep(0.01)
        got = []
        t_end = time.monotonic() + 5.0           # a loaded machine: poll until both came or 5 s passed
        while len(got) < 2 and time.monotonic() < t_end:
            got += srv.poll()
            time.sleep(0.005)
        got += srv.poll()                        # and once more: nothing else may follow
        # the counters say where a missing frame went (a poll's time limit once dropped frames already read:
        # test_link_hardening's preempted-poll test)
        seen = {k: v for k, v in dataclasses.asdict(srv.counters).items() if v}
        assert [m.get_type() for m in got] == ["HEARTBEAT", "HEARTBEAT"], seen
        assert all(m._signed for m in got)
        assert srv.counters.rx_bad_signature == 2 and srv.counters.rx_msgs == 2
        assert srv.counters.rx_foreign == 2 and srv.counters.connects == 1   # no valid frame, no peer
        # and what the signed server sends is signed: the plain client drops nothing, sees the signature flag
        srv.heartbeat(mavlink2.MAV_TYPE_HELICOPTER, mavlink2.MAV_AUTOPILOT_GENERIC)
        back = []
        t_end = time.monotonic() + 5.0
        while not back and time.monotonic() < t_end:
            good.wait_readable(0.05)
            back += good.poll()
        assert [m.get_type() for m in back] == ["HEARTBEAT"] and back[0]._signed
    finally:
        for link in (srv, good, plain, wrong):
            link.close()
