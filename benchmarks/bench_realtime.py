"""Real-time pacing: step-period jitter of the SITL loop against the monotonic clock.

Runs the `serve` composition (no autopilot, GCS telemetry to a local UDP port nobody reads) paced in real
time at 250 Hz for --duration seconds (default 60) and prints the step-period error |period - 4 ms| p50 / p99 /
max, the wake-up lateness p50 / p99, overruns, and the drift of the wall clock against sim time at the end.
Target: p99 < 1 ms.

    .venv/bin/python benchmarks/bench_realtime.py [--duration 60] [--spin-us 300]
"""
from __future__ import annotations

import argparse
import os
import sys


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from heli_sitl.loop import MonotonicClock  # noqa: E402
from sitl_helpers import build  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of real time to measure")
    ap.add_argument("--spin-us", type=float, default=300.0, help="busy-wait before each deadline, us")
    ap.add_argument("--sensor-hz", type=float, default=250.0)
    ap.add_argument("--fifo", action="store_true",
                    help="run under SCHED_FIFO priority 10 (needs root/CAP_SYS_NICE), as `chrt -f 10` would")
    a = ap.parse_args(argv)
    if a.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except (PermissionError, AttributeError, OSError) as exc:
            print(f"  (SCHED_FIFO refused: {exc}; measuring with the default scheduler)")
    clock = MonotonicClock(spin_s=a.spin_us * 1e-6)
    s = build("--gcs", "udpout:127.0.0.1:9", "--pacing", "realtime", "--sensor-hz", str(a.sensor_hz),
              clock=clock)
    s.loop.run(0.2)                                   # warm-up: compiled code, caches
    s.loop.stats.clear_pacing()
    s.loop._anchor = None
    k0 = s.loop.k
    s.loop.run(a.duration)
    end = clock.now()
    w_anchor, k_anchor = s.loop._anchor            # the schedule: frame k due at w_anchor + (k - k_anchor) T
    drift_s = end - (w_anchor + (s.loop.k - k_anchor) * s.loop.frame_us * 1e-6)
    s.close()
    st = s.loop.stats
    j = st.jitter()
    late = st.lateness
    sim = (s.loop.k - k0) * s.loop.frame_us * 1e-6
    print(f"real-time pacing {a.sensor_hz:.0f} Hz for {a.duration:.0f} s ({j['n']} periods, spin {a.spin_us:.0f} us): "
          f"period error p50 {j['p50_s'] * 1e6:.1f} us, p99 {j['p99_s'] * 1e6:.1f} us, max {j['max_s'] * 1e6:.0f} us")
    print(f"  wake-up lateness p50 {late.percentile(50) * 1e6:.1f} us, p99 {late.percentile(99) * 1e6:.1f} us;"
          f" overruns {st.overruns}; wall clock behind the schedule after {sim:.1f} s: {drift_s * 1e6:+.1f} us")
    sched = "SCHED_FIFO 10" if a.fifo and os.sched_getscheduler(0) == os.SCHED_FIFO else "default scheduler"
    print(f"  {sched}; load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
