"""Replay, log parsing, pilot and mission-runner speed. Prints medians of 5 runs and real-time factors.

    .venv/bin/python benchmarks/bench_replay.py
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from heli_sitl.logs.tlog import TlogWriter, mavlink2, read_tlog
from heli_sitl.missions import run_mission
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.pilot import Pilot
from heli_sitl.rc import load_rc_map
from heli_sitl.replay import load_schedule, replay
from heli_sitl.sim import hover_trim

REPO = Path(__file__).resolve().parent.parent


def median_time(fn, n=5):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    p = load_params()
    rc_map = load_rc_map()
    tmp = Path(tempfile.mkdtemp())
    # a 60 s RC log at 50 Hz (3000 RC_CHANNELS records) plus 3000 heartbeats
    avg = SimOptions(flybar="averaged")
    trim = hover_trim(p, avg)
    base = np.round(rc_map.delta_to_pwm(trim.delta)).astype(int)
    rng = np.random.default_rng(0)
    mav = mavlink2.MAVLink(None)
    path = tmp / "rc.tlog"
    with TlogWriter(path) as w:
        for k in range(3000):
            ch = base.copy()
            ch[:4] += rng.integers(-5, 6, 4)
            w.write(mavlink2.MAVLink_rc_channels_message(k * 20, 8, *[int(c) for c in ch[:8]], *([65535] * 10),
                                                         255).pack(mav), 20_000 * k)
            w.write(mavlink2.MAVLink_heartbeat_message(4, 12, 0, 0, 0, 3).pack(mav), 20_000 * k + 7)
    t_parse = median_time(lambda: read_tlog(path))
    print(f"tlog parse: 6000 records in {t_parse * 1e3:.1f} ms median ({6000 / t_parse / 1e3:.0f} k records/s)")
    t_sched = median_time(lambda: load_schedule(path))
    print(f"tlog -> schedule (parse + RC map, 3000 frames): {t_sched * 1e3:.1f} ms median")
    sched = load_schedule(path)
    for fb in ("averaged", "rotating"):
        opt = SimOptions(flybar=fb)
        x0 = hover_trim(p, opt).state
        replay(sched, p, opt, x0=x0)          # compile / warm
        t_rep = median_time(lambda: replay(sched, p, opt, x0=x0))
        steps = int(60.0 / opt.step_s)
        print(f"replay 60 s ({fb}, {steps} steps, as fast as possible): {t_rep * 1e3:.1f} ms median, "
              f"{60.0 / t_rep:.0f}x real time, {t_rep / steps * 1e6:.2f} us/step")
    pilot = Pilot(p, avg, trim=trim)
    pilot.set_target(pos_ned=(0, 0, -2), psi=0.0)
    xs = np.tile(trim.state, (2000, 1))

    def fly():
        pilot.reset()
        pilot.set_target(pos_ned=(0, 0, -2), psi=0.0)
        for k in range(2000):
            pilot.command(k * 0.004, xs[k])
    t_pilot = median_time(fly)
    print(f"pilot.command: {t_pilot / 2000 * 1e6:.1f} us per call (median of 5 x 2000)")
    for name in ("takeoff_hover_land", "stand_roll", "fig14_angle_reversal"):
        f = REPO / "missions" / f"{name}.toml"
        run_mission(f)
        t_m = median_time(lambda: run_mission(f), n=3)
        print(f"mission {name}: {t_m:.2f} s wall median of 3")


if __name__ == "__main__":
    main()
