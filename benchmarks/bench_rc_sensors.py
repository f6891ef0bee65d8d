"""Per-call cost of the RC map, the mixers' inverses and the simulated sensors.

The lockstep target (>= 20x real time at 250 Hz) leaves 200 us of host time per step for everything: physics,
sensors, MAVLink encode/decode and the mixer inverse. This prints the median cost per call (microseconds) of
each piece over several repeats, and what share of that 200 us budget one sensor frame (IMU every step, GPS
every 25th step at 10 Hz) plus one mixer inverse takes.

    .venv/bin/python benchmarks/bench_rc_sensors.py [--calls 20000] [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from autopilot_bridge.swashplate import ArduPilotSwash, load_px4_mixer  # noqa: E402
from heli_sitl.rc import RcInput, load_rc_map  # noqa: E402
from heli_sitl.sensors import SensorSuite  # noqa: E402
from heli_sitl.state import N_OUT, O, S, zero_state  # noqa: E402


def per_call_us(fn, calls: int, repeats: int) -> float:
    fn()  # warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)

    rc = load_rc_map()
    rc_in = RcInput(load_rc_map(), timeout_s=0.5, failsafe="hold")
    pwm = [1612.0, 1433.0, 1550.0, 1490.0] + [1500.0] * 12
    px4 = load_px4_mixer()
    controls = px4.mix(0.1, -0.05, 0.5, 0.5)
    swash = ArduPilotSwash("H3_120")
    servo_pwm = swash.delta_to_pwm([0.03, 0.001, -0.002, 0.08], 1.0)
    sensors = SensorSuite("jmavsim", rng=np.random.default_rng(0))
    x = zero_state(124.6)
    x[S["phi"]], x[S["theta"]], x[S["psi"]], x[S["z"]] = 0.05, -0.03, 1.0, -2.0
    y = np.zeros(N_OUT)
    y[O["sf_z"]] = -9.8
    t = [0.0]

    def rc_frame():
        t[0] += 0.004
        rc_in.update(pwm, t[0])
        rc_in.delta(t[0])

    rows = [
        ("RcMap.pwm_to_delta", per_call_us(lambda: rc.pwm_to_delta(pwm), a.calls, a.repeats)),
        ("RcMap.delta_to_pwm", per_call_us(lambda: rc.delta_to_pwm([0.03, 0.002, -0.001, 0.09]), a.calls,
                                           a.repeats)),
        ("RcInput.update + delta", per_call_us(rc_frame, a.calls, a.repeats)),
        ("Px4HeliMixer.actuators_to_delta", per_call_us(lambda: px4.actuators_to_delta(controls), a.calls,
                                                        a.repeats)),
        ("Px4HeliMixer.mix", per_call_us(lambda: px4.mix(0.1, -0.05, 0.5, 0.5), a.calls, a.repeats)),
        ("ArduPilotSwash.pwm_to_delta", per_call_us(lambda: swash.pwm_to_delta(servo_pwm), a.calls, a.repeats)),
        ("SensorSuite.imu", per_call_us(lambda: sensors.imu(0.0, x, y), a.calls, a.repeats)),
        ("SensorSuite.gps", per_call_us(lambda: sensors.gps(0.0, x), a.calls // 4, a.repeats)),
        ("SensorSuite.polhemus", per_call_us(lambda: sensors.polhemus(0.0, x), a.calls, a.repeats)),
    ]
    print(f"median per call over {a.repeats} repeats of {a.calls} calls (this machine, CPython)")
    for name, us in rows:
        print(f"  {name:34s} {us:8.2f} us")
    d = dict(rows)
    frame = d["SensorSuite.imu"] + d["SensorSuite.gps"] / 25.0 + d["Px4HeliMixer.actuators_to_delta"]
    print(f"  sensor frame + PX4 inverse per 250 Hz step: {frame:.1f} us = {frame / 200.0 * 100:.1f} % of the "
          f"200 us lockstep budget (20x real time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
