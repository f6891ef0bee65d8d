"""Fuzz benchmark of the MAVLink ports (issue 11): what hostile input costs and whether the loop keeps up.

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=2.0, help="MB a pattern for the CPU table")
    ap.add_argument("--flood-s", type=float, default=30.0)
    ap.add_argument("--answers", type=int, default=300)
    ap.add_argument("--skip", default="", help="comma list of parts to skip: cpu,flood,lockstep")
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
