"""Fuzz benchmark of the MAVLink ports: what hostile input costs and whether the loop keeps up.

    PYTHONPATH=. nice -n 10 python benchmarks/bench_fuzz.py [--flood-s 30] [--mb 2] [--answers 300]

1. CPU per MB parsed, per port (PX4 HIL = TCP stream reads of 64 kB, GCS = UDP datagrams), per pattern: random
   bytes, runs of 0xFD, runs of 0xFE, oversized datagrams (65,507 bytes, random and 0xFE), a flood of valid
   HEARTBEATs from other system ids, frames split at random points. The link's own parser, CPU time (best
   of 3). Target: no pattern above 3x random. Valid frames are decoded (~10 us a frame): their line is a
   reference, not a resync figure; with accepted system ids, frames of others are refused before decoding.
2. Real-time lag after a flood: `serve --gcs udpin --pacing realtime` with a ground station that spoke first,
   then ``--flood-s`` seconds of all the patterns at once from another process (from the ground station's own
   address, and from a stranger). Prints how far the loop ended behind its real-time schedule (target
   < 0.1 s) and the ground station's ATTITUDE rate during the flood (20/s expected).
3. Lockstep answers kept: a PX4-like client answers ``--answers`` HIL_SENSOR, a third of the answers split
   in two writes 0-200 ms apart, garbage runs (random, 0xFD, 0xFE) between answers. Prints answers sent and
   taken (target: all).
4. The ArduPilot JSON port (UDP: binary servo packets in, JSON out). a) CPU of the bridge's poll per MB, per
   datagram size (40 B = a servo packet, 1 kB, 65,507 B) and pattern (random, 0xFD run, 0xFE run, valid servo
   packets), with no owner yet (every datagram parsed; valid packets are mapped through the swashplate, ~25 us,
   a reference) and from a stranger while the owner flies (refused before parsing). Target: no pattern above
   3x random of its size. b) `serve --autopilot ardupilot` in lockstep at 1000 Hz with a real-time ArduPilot
   stand-in (SIM_JSON's blocking request, 100 ms timeout, resend after 1 s, SIM_Aircraft's sleep debt), 5 quiet
   seconds, then ``--flood-s`` of every pattern and valid servo packets from 4 other local sockets. Prints how
   much the flood put the pair behind real time, beside a control run in which the same flood goes to a socket
   nobody reads (the load on the machine alone; target for the difference: < 0.1 s), and the answers kept to the
   real peer (target: every packet answered, no resend).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from pymavlink.dialects.v20 import common as mavlink2

from autopilot_bridge.link import MavLink  # noqa: E402

DGRAM = 65507


def heartbeats(n: int, rng) -> bytes:
    out = []
    for i in range(n):
        mav = mavlink2.MAVLink(None, srcSystem=int(rng.integers(1, 250)), srcComponent=1)
        mav.seq = i % 256
        out.append(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
    return b"".join(out)


def patterns(mb: float, rng) -> dict[str, bytes]:
    n = int(mb * 1_000_000)
    hb = heartbeats(2000, rng)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    answers = b"".join(mav.hil_actuator_controls_encode(i, [0.1] * 16, 128, 1).pack(mav) for i in range(500))
    return {"random": rng.bytes(n), "0xFD run": b"\xfd" * n, "0xFE run": b"\xfe" * n,
            "valid HEARTBEATs, other sysids": (hb * (n // len(hb) + 1))[:n],
            "valid answers (reference)": (answers * (n // len(answers) + 1))[:n]}


def parse_cpu_s(data: bytes, chunks: list[int], stream: bool, reps: int = 3, **kw) -> float:
    best = float("inf")
    for _ in range(reps):
        link = MavLink("tcpin:127.0.0.1:0" if stream else "udpin:127.0.0.1:0", **kw)
        link._msg_budget = 1 << 62          # the parser's whole cost here (no per-poll frame budget)
        try:
            parts, i = [], 0
            for size in chunks:
                parts.append(data[i:i + size])
                i += size
                if i >= len(data):
                    break
            t0 = time.process_time()
            out: list = []
            for p in parts:
                link._parse(p, out, not stream)
            best = min(best, time.process_time() - t0)
        finally:
            link.close()
    return best


def cpu_table(mb: float, rng) -> None:
    pats = patterns(mb, rng)
    print(f"1. CPU per MB parsed ({mb:g} MB a pattern, best of 3; target: no pattern above 3x random)")
    for port, stream in (("PX4 TCP", True), ("GCS UDP", False)):
        n = len(pats["random"])
        sizes = {"reads of 64 kB" if stream else "datagrams of 1 kB": [65536 if stream else 1000] * (n // 1000 + 1),
                 "oversized datagrams 65,507 B" if not stream else "reads split at random points":
                 [DGRAM] * (n // DGRAM + 1) if not stream else rng.integers(1, 600, n).tolist()}
        for how, chunks in sizes.items():
            base = None
            for name, data in pats.items():
                t = parse_cpu_s(data, chunks, stream) / (len(data) / 1e6)
                if name == "random":
                    base = t
                print(f"   {port:8s} {how:30s} {name:32s} {t * 1e3:8.2f} ms/MB  {t / base:5.2f}x random")
            data = pats["valid HEARTBEATs, other sysids"]
            t = parse_cpu_s(data, chunks, stream, peer_sysids=(255,)) / (len(data) / 1e6)
            print(f"   {port:8s} {how:30s} {'  the same, --gcs-peer-sysid 255':32s} {t * 1e3:8.2f} ms/MB  "
                  f"{t / base:5.2f}x random (refused before decode)")


# ------------------------------------------------------------------------------------------ 2. flood lag
def flooder(port: int, seconds: float, own_addr: tuple | None, seed: int) -> None:
    rng = np.random.default_rng(seed)
    own = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    own.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if own_addr is not None:
        try:
            own.bind(own_addr)            # the ground station's own address: cannot be refused as a stranger
        except OSError:
            own.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dgrams = [rng.bytes(DGRAM), b"\xfd" * DGRAM, b"\xfe" * DGRAM, heartbeats(300, rng), rng.bytes(1000),
              b"\xfe" * 1000]
    t_end = time.monotonic() + seconds
    i = 0
    while time.monotonic() < t_end:
        d = dgrams[i % len(dgrams)]
        for s in (own, stranger):
            try:
                s.sendto(d, ("127.0.0.1", port))
            except OSError:
                pass
        i += 1
        if i % 16 == 0:
            time.sleep(0.0002)


def flood_lag(seconds: float) -> None:
    from sitl_helpers import build
    s = build("--gcs", "udpin:127.0.0.1:0", "--pacing", "realtime", "--sensor-profile", "ideal")
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    port = s.links[0].local_port
    gcs.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), ("127.0.0.1", port))
    s.loop.run(0.5)
    drained = []

    def drain():
        while True:
            try:
                data, _ = gcs.recvfrom(65536)
            except BlockingIOError:
                return
            drained.append(data)
    drain()
    drained.clear()
    own = gcs.getsockname()
    p = mp.get_context("spawn").Process(target=flooder, args=(port, seconds, None, 5))
    p.start()
    lag0 = s.loop.realtime_lag_s()
    t0 = time.monotonic()
    k0 = s.loop.k
    next_drain = next_hb = t0
    while p.is_alive() or time.monotonic() - t0 < seconds:
        s.loop.run(max_frames=25)
        if time.monotonic() > next_drain:
            drain()
            next_drain += 0.1
        if time.monotonic() > next_hb:            # the ground station's 1 Hz HEARTBEAT (it stays the peer)
            gcs.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), ("127.0.0.1", port))
            next_hb += 1.0
        if time.monotonic() - t0 > seconds + 30:
            break
    wall = time.monotonic() - t0
    p.join(10)
    s.loop.run(0.5)
    drain()
    sim = (s.loop.k - k0) * s.loop.frame_us * 1e-6
    att = 0
    m2 = mavlink2.MAVLink(None)
    m2.robust_parsing = True
    for d in drained:
        att += sum(1 for m in (m2.parse_buffer(d) or []) if m.get_type() == "ATTITUDE")
    lc = s.links[0].counters
    s.close()
    gcs.close()
    print(f"2. real-time flood of {seconds:.0f} s into the GCS udpin port (from strangers; {lc.rx_bytes / 1e6:.0f} MB "
          f"received, {lc.rx_foreign} stranger datagrams, {lc.rx_flood_dropped} dropped unread)")
    print(f"   loop behind its real-time schedule after the flood: {s.loop.realtime_lag_s() - lag0:.4f} s "
          f"(target < 0.1 s); overruns {s.loop.stats.overruns}; sim {sim:.2f} s in {wall:.2f} s wall")
    print(f"   ground station ATTITUDE: {att / (sim + 0.5):.1f}/s (20/s expected), peer kept: {lc.connects == 1}")
    del own


def flood_lag_own_address(seconds: float) -> None:
    """As flood_lag, but the flood comes from the peer's own address (it cannot be refused as a stranger)."""
    from sitl_helpers import build
    s = build("--gcs", "udpin:127.0.0.1:0", "--pacing", "realtime", "--sensor-profile", "ideal")
    port = s.links[0].local_port
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    peer.bind(("127.0.0.1", 0))
    own = peer.getsockname()
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    peer.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), ("127.0.0.1", port))
    s.loop.run(0.5)
    peer.close()                     # the flooder binds the same address
    p = mp.get_context("spawn").Process(target=flooder, args=(port, seconds, own, 6))
    p.start()
    lag0 = s.loop.realtime_lag_s()
    t0 = time.monotonic()
    while p.is_alive() and time.monotonic() - t0 < seconds + 30:
        s.loop.run(max_frames=25)
    p.join(10)
    lc = s.links[0].counters
    s.close()
    print(f"   the same flood from the peer's own address: behind {s.loop.realtime_lag_s() - lag0:.4f} s, "
          f"overruns {s.loop.stats.overruns}, {lc.rx_flood_dropped} datagrams dropped unread, "
          f"{lc.rx_truncated_polls} polls at the budget")


# ---------------------------------------------------------------------------------------- 3. lockstep
def lockstep_kept(n_answers: int) -> None:
    import threading

    from sitl_helpers import build
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--sensor-profile", "ideal")
    px4 = s.extra["px4"]
    rng = np.random.default_rng(9)
    junk = [rng.bytes(500), b"\xfd" * 300, b"\xfe" * 300, b"\xfd\x10\x00"]
    sent = [0]
    gaps = []

    def client():
        c = socket.create_connection(("127.0.0.1", px4.link.local_port))
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c.settimeout(10)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        mav.robust_parsing = True
        try:
            while sent[0] < n_answers:
                data = c.recv(65536)
                if not data:
                    return
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() != "HIL_SENSOR" or sent[0] >= n_answers:
                        continue
                    buf = mav.hil_actuator_controls_encode(m.time_usec, [0.0] * 16, 0, 1).pack(mav)
                    mav.seq = (mav.seq + 1) % 256
                    c.sendall(junk[sent[0] % len(junk)])
                    if sent[0] % 3 == 1:
                        cut = int(rng.integers(1, len(buf)))
                        gap = float(rng.uniform(0.0, 0.2))
                        gaps.append(gap)
                        c.sendall(buf[:cut])
                        time.sleep(gap)
                        c.sendall(buf[cut:])
                    else:
                        c.sendall(buf)
                    sent[0] += 1
        finally:
            c.close()
    th = threading.Thread(target=client, daemon=True)
    th.start()
    dog = threading.Timer(n_answers * 0.2 + 60, s.loop.stop)
    dog.start()
    t0 = time.monotonic()
    s.loop.run(until=lambda f: px4.counters.actuator_msgs >= n_answers)
    wall = time.monotonic() - t0
    dog.cancel()
    th.join(5)
    lc = px4.link.counters
    s.close()
    print(f"3. lockstep through junk and split answers: {px4.counters.actuator_msgs} of {sent[0]} answers taken "
          f"(target: all) in {wall:.1f} s; {len(gaps)} split answers, gaps up to {max(gaps) * 1e3:.0f} ms; "
          f"rejects counted {lc.rx_rejects} (garbage runs {lc.rx_garbage}, false starts {lc.rx_stale_partial})")



# ------------------------------------------------------------------------------ 4. the ArduPilot JSON port
def servo_packets(n: int, rng, count0: int = 0) -> list[bytes]:
    """Valid ArduPilot servo packets (magic, 16 channels) with random pulses in 1000..2000 us."""
    from autopilot_bridge.ardupilot_json import MAGIC_16, PKT_16
    pwm = rng.integers(1000, 2001, (n, 16))
    return [PKT_16.pack(MAGIC_16, 1000, (count0 + i) & 0xFFFFFFFF, *pwm[i].tolist()) for i in range(n)]


def ardupilot_patterns(rng) -> list[tuple[str, str, list[bytes]]]:
    """(datagram size, pattern, datagrams of about 1 MB in all); the first pattern of each size is random bytes."""
    from autopilot_bridge.ardupilot_json import PKT_16

    def rep(d: bytes) -> list[bytes]:
        return [d] * (1_000_000 // len(d) + 1)
    n16 = 1_000_000 // PKT_16.size + 1
    return [("40 B", "random", [rng.bytes(PKT_16.size) for _ in range(n16)]),
            ("40 B", "0xFD run", rep(b"\xfd" * PKT_16.size)),
            ("40 B", "0xFE run", rep(b"\xfe" * PKT_16.size)),
            ("40 B", "valid servo packets (reference)", servo_packets(n16, rng)),
            ("1 kB", "random", [rng.bytes(1000) for _ in range(1000)]),
            ("1 kB", "0xFD run", rep(b"\xfd" * 1000)),
            ("1 kB", "0xFE run", rep(b"\xfe" * 1000)),
            ("65,507 B", "random", [rng.bytes(DGRAM) for _ in range(16)]),
            ("65,507 B", "0xFD run", rep(b"\xfd" * DGRAM)),
            ("65,507 B", "0xFE run", rep(b"\xfe" * DGRAM))]


def ap_poll_cpu_s(datagrams: list[bytes], owner: bool, batch: int = 256) -> float:
    """CPU time of ArduPilotJsonBridge.poll() reading ``datagrams`` sent from one local socket on 127.0.0.1.
    ``owner``: another socket owns the port and is in lockstep (the datagrams come from a stranger)."""
    from autopilot_bridge.ardupilot_json import ArduPilotJsonBridge
    from autopilot_bridge.serve import ardupilot_swash
    from sitl_helpers import serve_args
    br = ArduPilotJsonBridge(ardupilot_swash(serve_args("--autopilot", "ardupilot")), port=0,
                             stranger_period_s=0.0)   # every poll reads: the cost of a datagram, not its share
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    own = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = ("127.0.0.1", br.local_port)
    try:
        br.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        if owner:
            own.sendto(servo_packets(1, np.random.default_rng(0))[0], dest)
            time.sleep(0.01)
            br.poll(0.0)
            assert br.holds_clock(), "the owner's packet did not take the port"
        cpu = 0.0
        for i in range(0, len(datagrams), batch):
            part = datagrams[i:i + batch]
            for d in part:
                tx.sendto(d, dest)
            t0 = time.process_time()
            while True:
                before = br.counters.rx_bytes + br.counters.rx_truncated_polls
                br.poll(0.0)
                if br.counters.rx_bytes + br.counters.rx_truncated_polls == before:
                    break
            cpu += time.process_time() - t0
            br._pending = False
        return cpu
    finally:
        br.close()
        tx.close()
        own.close()


def ardupilot_cpu_table(rng) -> None:
    pats = ardupilot_patterns(rng)
    print("4. ArduPilot JSON port (UDP datagrams to the bridge on 127.0.0.1): CPU of its poll() per MB sent, best "
          "of 3 (target: no pattern above 3x random of the same datagram size)")
    for owner in (False, True):
        who = "stranger, owner in lockstep" if owner else "no owner yet (all parsed)"
        base = {}
        for size, name, dgrams in pats:
            mb = sum(len(d) for d in dgrams) / 1e6
            t = min(ap_poll_cpu_s(dgrams, owner) for _ in range(3)) / mb
            base.setdefault(size, t)
            print(f"   {who:28s} {size:>9s} {name:32s} {t * 1e3:9.2f} ms/MB {t / base[size]:5.2f}x random "
                  f"({t * len(dgrams[0]):5.2f} us a datagram)")



def ardupilot_peer(port: int, warm_s: float, flood_s: float, started, result, tail_s: float = 2.0) -> None:
    """A real-time ArduPilot as SIM_JSON.cpp behaves at --speedup 1: one servo packet, block for the reply
    (100 ms receive timeout; after 1 s without one, the same packet again), frame_count + 1 per reply, and its
    clock paced to the reply timestamps (SIM_Aircraft's sleep debt: it catches up at most 0.2 s, the rest of
    a lag is lost). Measures how far sim time fell behind wall time (``lag``): after ``warm_s`` quiet seconds,
    when the flood (``flood_s``, started by the caller at the first mark) has ended, and ``tail_s`` later."""
    from autopilot_bridge.ardupilot_json import MAGIC_16, PKT_16
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    pwm = [1500] * 4 + [1000] * 12
    count = sent = replies = resends = 0
    lost = 0.0                     # wall time the schedule gave up (SIM_Aircraft's debt beyond 0.2 s)
    worst_wait = 0.0
    t0 = ts0 = None
    lag_warm = lag_flood = None
    replies_flood = resends_flood = 0
    dest = ("127.0.0.1", port)
    end = None
    while True:
        pkt = PKT_16.pack(MAGIC_16, 1000, count, *pwm)
        s.sendto(pkt, dest)
        sent += 1
        w0 = time.monotonic()
        waited = 0.0
        while True:
            try:
                data = s.recv(4096)
                break
            except socket.timeout:
                waited += 0.1
                if waited > 1.0:
                    waited = 0.0
                    resends += 1
                    s.sendto(pkt, dest)
        now = time.monotonic()
        worst_wait = max(worst_wait, now - w0) if t0 is not None else 0.0
        replies += 1
        count += 1
        i = data.index(b'"timestamp":') + 12
        ts = float(data[i:data.index(b",", i)])
        if t0 is None:
            t0, ts0 = now, ts
            end = t0 + warm_s + flood_s + tail_s
        behind = (now - t0 - lost) - (ts - ts0)
        if behind > 0.2:
            lost += behind - 0.2
        elif behind < -2e-4:
            time.sleep(-behind)
        if lag_warm is None and now - t0 >= warm_s:
            lag_warm = lost + max(behind, 0.0)
            replies_flood, resends_flood = replies, resends
            started.set()
        if lag_flood is None and now - t0 >= warm_s + flood_s:
            lag_flood = lost + max(behind, 0.0)
            replies_flood, resends_flood = replies - replies_flood, resends - resends_flood
        if now >= end:
            result.put({"lag_warm": lag_warm, "lag_flood": lag_flood, "lag_end": lost + max(behind, 0.0),
                        "sent": count, "replies": replies, "resends": resends, "worst_wait_s": worst_wait,
                        "replies_flood": replies_flood, "resends_flood": resends_flood,
                        "sim_s": ts - ts0, "wall_s": now - t0})
            s.close()
            return


def ardupilot_flooder(port: int | None, seconds: float, seed: int, go=None, n_strangers: int = 4) -> None:
    """Every hostile pattern at once from ``n_strangers`` other local sockets: random, 0xFD and 0xFE runs of
    servo-packet size, 1 kB and 65,507 B, and valid servo packets with random pulses and rising frame counts.
    ``port`` None: the same flood into a socket of its own that nobody reads (the control: the same load on the
    machine, nothing for the port). ``go``: an Event to wait for (the process is started beforehand, so the
    flood begins within milliseconds of the signal, not after a process start)."""
    rng = np.random.default_rng(seed)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n_strangers)]
    sink = None
    if port is None:
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]
    valid = servo_packets(4096, rng)
    junk = [rng.bytes(40), b"\xfd" * 40, b"\xfe" * 40, rng.bytes(1000), b"\xfd" * 1000, b"\xfe" * 1000,
            rng.bytes(DGRAM), b"\xfd" * DGRAM, b"\xfe" * DGRAM]
    dest = ("127.0.0.1", port)
    if go is not None:
        go.wait()
    t_end = time.monotonic() + seconds
    i = 0
    while time.monotonic() < t_end:
        d = valid[i % len(valid)] if i % 2 else junk[(i // 2) % len(junk)]
        try:
            socks[i % n_strangers].sendto(d, dest)
        except OSError:
            pass
        i += 1
        if i % 16 == 0:
            time.sleep(0.0002)
    for s in socks + ([sink] if sink is not None else []):
        s.close()


def ardupilot_flood_lag(seconds: float, warm_s: float = 5.0, control: bool = False) -> dict | None:
    """`serve --autopilot ardupilot` (lockstep, 1000 Hz) with a real-time ArduPilot-like peer; after
    ``warm_s`` s, ``seconds`` s of every pattern from other local sockets (``control``: into a socket nobody
    reads instead, the same load on the machine). Returns the peer's figures."""
    from sitl_helpers import build
    s = build("--autopilot", "ardupilot", "--ardupilot-port", "0", "--gcs", "none", "--sensor-profile", "ideal")
    br = s.extra["ardupilot"]
    ctx = mp.get_context("spawn")
    started, result = ctx.Event(), ctx.Queue()
    peer = ctx.Process(target=ardupilot_peer, args=(br.local_port, warm_s, seconds, started, result))
    go = ctx.Event()
    flood = ctx.Process(target=ardupilot_flooder, args=(None if control else br.local_port, seconds, 11, go))
    flood.start()                 # started now, waiting for go: the flood starts when the peer's quiet part ends
    peer.start()
    t0 = time.monotonic()
    res = None
    marks = {}                    # phase -> (wall, this process's CPU): the sim's share of the CPU per phase
    try:
        while res is None and time.monotonic() - t0 < warm_s + seconds + 60:
            s.loop.run(max_frames=50)
            if "quiet" not in marks and br.counters.tx_replies:
                marks["quiet"] = (time.monotonic(), time.process_time())
            if not go.is_set() and started.is_set():
                marks["flood"] = (time.monotonic(), time.process_time())
                go.set()
            if go.is_set() and "after" not in marks and not flood.is_alive():
                marks["after"] = (time.monotonic(), time.process_time())
            try:
                res = result.get_nowait()
            except Exception:  # noqa: BLE001 - queue.Empty
                pass
    finally:
        go.set()                  # a stalled run still lets the flooder end
        peer.join(5)
        flood.join(seconds + 10)
        c = br.counters
        s.close()
    if res is None:
        print("4b. ArduPilot flood: the peer did not finish (the lockstep stalled)")
        return None
    added = res["lag_flood"] - res["lag_warm"]
    cpu = ""
    if len(marks) == 3:
        (wq, cq), (wf, cf), (wa, ca) = marks["quiet"], marks["flood"], marks["after"]
        cpu = (f"the sim process's CPU {(cf - cq) / (wf - wq) * 100:.0f} % of the wall time before, "
               f"{(ca - cf) / (wa - wf) * 100:.0f} % during")
    if control:
        print(f"   control, the same flood into a socket nobody reads (the machine's load alone): the flood time "
              f"added {added:.4f} s behind real time; {cpu}; {res['resends']} resends; longest wait for a reply "
              f"{res['worst_wait_s'] * 1e3:.1f} ms")
        return res
    print(f"4b. ArduPilot JSON flood of {seconds:.0f} s from other local sockets (lockstep, 1000 Hz, a real-time "
          f"peer): {c.rx_bytes / 1e6:.0f} MB read, {c.rx_refused_peer} refused datagrams, {c.peer_changes} "
          f"owner changes, {c.rx_truncated_polls} polls at the budget, {c.rx_refused_dropped} dropped by the "
          f"kernel; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"   behind real time: {res['lag_warm']:.4f} s after {warm_s:.0f} quiet s, {res['lag_flood']:.4f} s "
          f"when the flood ended: the flood added {added:.4f} s; sim {res['sim_s']:.2f} s in {res['wall_s']:.2f} s "
          f"wall; longest wait for a reply {res['worst_wait_s'] * 1e3:.1f} ms; {cpu} (strangers get at most "
          f"max_poll_s every stranger_period_s: {br.max_poll_s / br.stranger_period_s * 100:.1f} % of the time)")
    print(f"   answers kept to the real peer: {res['replies']} replies to {res['sent']} servo packets "
          f"({res['replies_flood']} during the flood), {res['resends']} resends after a lost reply "
          f"({res['resends_flood']} during the flood; target: all answered, 0 resends)")
    return res


def ardupilot_flood(seconds: float) -> None:
    res = ardupilot_flood_lag(seconds)
    ctl = ardupilot_flood_lag(seconds, control=True)
    if res is not None and ctl is not None:
        port = (res["lag_flood"] - res["lag_warm"]) - (ctl["lag_flood"] - ctl["lag_warm"])
        print(f"   the port's share of the lag: {port:.4f} s (flood into the port minus the control; target < 0.1 s)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=2.0, help="MB a pattern for the CPU table")
    ap.add_argument("--flood-s", type=float, default=30.0)
    ap.add_argument("--answers", type=int, default=300)
    ap.add_argument("--skip", default="", help="comma list of parts to skip: cpu,flood,lockstep,ap-cpu,ap-flood")
    a = ap.parse_args(argv)
    skip = set(a.skip.split(","))
    rng = np.random.default_rng(2024)
    print(f"bench_fuzz: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if "cpu" not in skip:
        cpu_table(a.mb, rng)
    if "flood" not in skip:
        flood_lag(a.flood_s)
        flood_lag_own_address(a.flood_s)
    if "lockstep" not in skip:
        lockstep_kept(a.answers)
    if "ap-cpu" not in skip:
        ardupilot_cpu_table(rng)
    if "ap-flood" not in skip:
        ardupilot_flood(a.flood_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
