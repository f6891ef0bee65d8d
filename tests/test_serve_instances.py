"""`serve --instance N`: three SITL instances side by side, each flown by its own test
autopilot over its own ports; no frame crosses into another instance."""
from __future__ import annotations

import argparse
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot_bridge import serve  # noqa: E402
from autopilot_bridge.instance import apply_instance  # noqa: E402
from px4_test_autopilot import Plan, Px4TestAutopilot  # noqa: E402
from sitl_helpers import ClientThread  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def parsed(*argv):
    p = argparse.ArgumentParser()
    serve.add_arguments(p)
    a = p.parse_args(list(argv))
    apply_instance(a)
    return a


def test_instance_offsets_follow_px4_multi_vehicle_sitl():
    a = parsed("--instance", "3")
    assert (a.px4, a.ardupilot_port, a.gcs, a.gcs_sysid) == ("tcpin:127.0.0.1:4563", 9032, "udpout:127.0.0.1:14553", 4)
    a0 = parsed()
    assert (a0.px4, a0.ardupilot_port, a0.gcs, a0.gcs_sysid) == ("tcpin:127.0.0.1:4560", 9002, "udpout:127.0.0.1:14550", 1)
    # given explicitly: used as given
    b = parsed("--instance", "2", "--gcs", "udpout:127.0.0.1:15000", "--gcs-sysid", "9", "--ardupilot-port", "9100")
    assert (b.px4, b.gcs, b.gcs_sysid, b.ardupilot_port) == ("tcpin:127.0.0.1:4562", "udpout:127.0.0.1:15000", 9, 9100)
    with pytest.raises(serve.ServeError, match="--instance 255"):
        parsed("--instance", "255")


def _free_instances(k: int, start: int = 40) -> list[int]:
    """k consecutive instance numbers whose PX4 (TCP) and GCS (UDP) ports are free on 127.0.0.1."""
    for base in range(start, 250 - k):
        ok = True
        for n in range(base, base + k):
            for kind, port in ((socket.SOCK_STREAM, 4560 + n), (socket.SOCK_DGRAM, 14550 + n)):
                s = socket.socket(socket.AF_INET, kind)
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
                finally:
                    s.close()
        if ok:
            return list(range(base, base + k))
    pytest.skip("no free block of instance ports on 127.0.0.1")


@pytest.mark.network
@pytest.mark.slow
def test_three_instances_fly_side_by_side_without_crossing():
    insts = _free_instances(3)
    alts = {n: 1.0 + i for i, n in enumerate(insts)}           # each autopilot hovers at its own height
    gcs = {}
    for n in insts:                                            # the ground station of each instance
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)   # a loaded reader drops less
        s.bind(("127.0.0.1", 14550 + n))
        s.setblocking(False)
        gcs[n] = s
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = {n: subprocess.Popen([sys.executable, "-m", "heli_sitl.cli", "serve", "--autopilot", "px4",
                                  "--instance", str(n), "--status-hz", "0", "--duration", "120",
                                  "--sensor-profile", "ideal"], env=env, cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
             for n in insts}
    pilots = {n: Px4TestAutopilot(4560 + n, plan=Plan(hover_alt_m=alts[n], climb_s=4.0, hover_s=30.0),
                                  max_sensors=3500, system_id=n + 1) for n in insts}   # 14 s: hovering
    threads = {}
    try:
        for n, p in pilots.items():
            p.connect(timeout_s=60.0)
            threads[n] = ClientThread(lambda p=p: p.run(timeout_s=150.0))
            threads[n].start()
        seen = {n: {} for n in insts}                           # GCS port -> {sysid: frames}
        alt_gcs = {n: {} for n in insts}                        # GCS port -> {sim time ms: height}
        mavs = {n: mavlink2.MAVLink(None) for n in insts}
        for m in mavs.values():
            m.robust_parsing = True

        def read_gcs(timeout_s: float) -> None:
            """Every datagram queued at the ground stations (a loaded reader that took one a turn fell behind)."""
            ready, _, _ = select.select(list(gcs.values()), [], [], timeout_s)
            for n, s in gcs.items():
                for _ in range(100_000 if s in ready else 0):
                    try:
                        data = s.recv(65536)
                    except BlockingIOError:
                        break
                    for msg in mavs[n].parse_buffer(data) or []:
                        src = msg.get_srcSystem()
                        seen[n][src] = seen[n].get(src, 0) + 1
                        if msg.get_type() == "GLOBAL_POSITION_INT":
                            alt_gcs[n][msg.time_boot_ms] = msg.relative_alt / 1000.0
        while any(t.is_alive() for t in threads.values()):
            read_gcs(0.2)
        logs = {n: t.join_checked(timeout=5.0) for n, t in threads.items()}
        read_gcs(0.0)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        errs = {n: p.communicate(timeout=30)[1].decode() for n, p in procs.items()}
        for s in gcs.values():
            s.close()
    for n in insts:
        lg = logs[n]
        # the test autopilot boots like PX4: 45 sensors unanswered, then one answer per sensor (or batch): the
        # sensors the sim sent in real time before the first answer came are one batch (how many: how fast the
        # autopilot's thread booted), and once lockstep holds every answer is to exactly one sensor (the last
        # 3000 answers, 12 s of the 14 s flight)
        assert lg.sensors == 3500 and lg.answers + lg.unanswered == 3500 and lg.boot_unanswered == 45, errs[n]
        assert set(lg.per_answer[-3000:]) == {1}, (n, lg.answers, lg.per_answer[:10])
        assert lg.time_violations == 0 and lg.step_violations == 0
        # the autopilot's own state (HIL_STATE_QUATERNION) is at its own hover height
        assert abs(lg.samples[-1][1] - alts[n]) < 0.25, (n, lg.samples[-1])
        # its ground station hears only system id N + 1, and the height it hears is that autopilot's
        assert set(seen[n]) == {n + 1}, (n, seen[n])
        assert seen[n][n + 1] > 100
        # at the autopilot's last sample (the others may fly on: this instance's sim then runs without its
        # autopilot, holds its last command 1 s and cuts the motor, and its ground station hears it descend)
        # the last 2 s of the autopilot's hover as the ground station heard them (GLOBAL_POSITION_INT at 20 Hz):
        # a window, not the one nearest frame, since a ground station starved of CPU on a loaded machine loses
        # datagrams in the kernel (seen once: none heard for 0.86 s about the last sample, load 8)
        t_ms = round(lg.samples[-1][0] * 1000)
        heard = {t: a for t, a in alt_gcs[n].items() if t_ms - 2000 <= t <= t_ms}
        assert len(heard) >= 10, (n, t_ms, sorted(alt_gcs[n])[-20:])
        own_t = np.array([smp[0] for smp in lg.samples])
        own_alt = np.array([smp[1] for smp in lg.samples])
        for t, a in heard.items():      # the height this ground station heard is its autopilot's, at that time
            assert abs(a - np.interp(t / 1000.0, own_t, own_alt)) < 0.1, (n, t, a)
        assert f"gcs=udpout:127.0.0.1:{14550 + n}" in errs[n]
