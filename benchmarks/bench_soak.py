"""Soak benchmark (long runs): `heli-sitl serve` in real time for an hour; memory, drift and jitter.

    PYTHONPATH=. nice -n 10 python benchmarks/bench_soak.py [--minutes 60] [--sensor-hz 250]

Runs ``heli-sitl serve --autopilot none --gcs udpout:127.0.0.1:PORT --pacing realtime`` as a child process for
``--minutes``; this process is the ground station: it drains the telemetry and sends HEARTBEAT at 1 Hz and
RC_CHANNELS_OVERRIDE at 10 Hz (motor off). It samples the child's RSS every 5 s and prints

- RSS growth from the end of the warm-up (a tenth of the run, at least 30 s) to the end (target < 1 %), and the
  slope of a line through the samples after the warm-up in bytes per frame (the old per-frame lists: ~93);
- drift: how far the child's loop ended behind its real-time schedule (its own figure at exit: wall time lost
  to overruns + the last frame's lateness; target < 1 ms), and the same from this side: wall time between the
  first and last status lines minus the sim time between them (includes the pipe's delivery jitter);
- step-period jitter p50 / p99 / max (the child's exit line) and the telemetry rate received.
"""
from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from pymavlink.dialects.v20 import common as mavlink2

REPO = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--sensor-hz", type=float, default=250.0)
    ap.add_argument("--sample-s", type=float, default=5.0)
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="pass serve --rt-priority N (SCHED_FIFO; root or CAP_SYS_NICE): the scheduler's share")
    a = ap.parse_args(argv)
    duration = a.minutes * 60.0
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.05)
    port = gcs.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "heli_sitl.cli", "serve", "--autopilot", "none", "--gcs", f"udpout:127.0.0.1:{port}",
           "--pacing", "realtime", "--sensor-hz", str(a.sensor_hz), "--duration", str(duration), "--status-hz", "1"]
    if a.rt_priority > 0:
        cmd += ["--rt-priority", str(a.rt_priority)]
    child = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env, cwd=REPO)
    status: list[tuple[float, float]] = []       # (wall at arrival, sim time) of each status line
    tail: list[str] = []

    def read_stderr():
        buf = b""
        while True:
            ch = child.stderr.read1(4096)
            if not ch:
                break
            buf += ch
            while True:
                i = min((k for k in (buf.find(b"\r"), buf.find(b"\n")) if k >= 0), default=-1)
                if i < 0:
                    break
                line, buf = buf[:i].decode("utf-8", "replace"), buf[i + 1:]
                m = re.match(r"t\s+([0-9.]+) s", line)
                if m:
                    status.append((time.monotonic(), float(m.group(1))))
                elif line.strip():
                    tail.append(line)
        if buf:
            tail.append(buf.decode("utf-8", "replace"))
    rd = threading.Thread(target=read_stderr, daemon=True)
    rd.start()
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    proc = psutil.Process(child.pid)
    rss: list[tuple[float, int]] = []
    n_att = 0
    sim_addr = None
    t_hb = t_rc = t_rss = 0.0
    parse = mavlink2.MAVLink(None)
    parse.robust_parsing = True
    while child.poll() is None:
        try:
            data, sim_addr = gcs.recvfrom(65536)
            n_att += sum(1 for m in (parse.parse_buffer(data) or []) if m.get_type() == "ATTITUDE")
        except socket.timeout:
            pass
        now = time.monotonic()
        if sim_addr is not None and now >= t_hb:
            gcs.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), sim_addr)
            t_hb = now + 1.0
        if sim_addr is not None and now >= t_rc:
            gcs.sendto(mav.rc_channels_override_encode(1, 1, 1500, 1500, 1000, 1500, 65535, 65535, 65535,
                                                       65535).pack(mav), sim_addr)
            t_rc = now + 0.1
        if status and now >= t_rss:
            try:
                rss.append((status[-1][1], proc.memory_info().rss))
            except psutil.Error:
                pass
            t_rss = now + a.sample_s
    rd.join(10)
    gcs.close()
    prio = f", --rt-priority {a.rt_priority}" if a.rt_priority > 0 else ""
    print(f"bench_soak: {a.minutes:g} min of `serve --autopilot none --pacing realtime{prio}` at {a.sensor_hz:g} Hz "
          f"(exit {child.returncode}); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    exit_lines = [ln for ln in tail if "step period" in ln or "stopped at" in ln]
    for ln in exit_lines:
        print("   serve: " + ln.strip())
    if len(rss) >= 3:
        t = np.array([s for s, _ in rss])
        r = np.array([v for _, v in rss], dtype=float)
        warm = max(30.0, 0.1 * duration)
        after = t >= warm
        if after.sum() >= 2:
            r0, r1 = r[after][0], r[-1]
            slope = np.polyfit(t[after], r[after], 1)[0] / a.sensor_hz if after.sum() >= 3 else float("nan")
            print(f"   RSS {r0 / 2**20:.1f} MiB at t = {t[after][0]:.0f} s -> {r1 / 2**20:.1f} MiB at t = {t[-1]:.0f} s: "
                  f"growth {100 * (r1 - r0) / r0:+.3f} % (target < 1 %); slope {slope:+.2f} bytes/frame")
    m = [re.search(r"behind real time ([-0-9.]+) ms", ln) for ln in exit_lines]
    m = [x for x in m if x]
    if m:
        print(f"   drift (serve's figure): {float(m[0].group(1)):.3f} ms behind its real-time schedule (target < 1 ms)")
    if len(status) >= 30:
        off = np.array([w - s for w, s in status])       # wall at arrival - sim time of each status line
        early, late = np.median(off[5:15]), np.median(off[-10:])
        print(f"   drift seen from here: {(late - early) * 1e3:+.2f} ms between the median offsets of status lines "
              f"5-15 and the last 10 ({status[-1][1] - status[5][1]:.0f} s apart; includes the pipe's delivery "
              f"jitter)")
    if status:
        print(f"   telemetry: {n_att / max(status[-1][1], 1e-9):.1f} ATTITUDE/s received (20/s sent)")
    return 0 if child.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
