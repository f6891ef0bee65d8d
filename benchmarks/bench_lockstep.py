"""Lockstep speed: steps/s of the SITL loop with the PX4 test autopilot over TCP (issue 3 benchmark), and the
cost of a frame beside the cost of its physics (issue 10).

The sim (`serve` composition, PX4 bridge, lockstep, as fast as the autopilot answers) runs in this process;
tests/px4_test_autopilot.py flies takeoff / hover / landing in a separate process, as PX4 would. Prints the
median over repeats of lockstep steps/s and the real-time factor at 250 Hz (target >= 20x), and the same with
the autopilot in a thread of this process (one core, GIL shared) for comparison.

Frame cost (process mode): the sim process's CPU time (user + system: sensors, encoding, the socket calls,
Python) per lockstep frame, beside the physics of the same frames: the time inside ``Simulator.step`` (the
``substeps`` RK4 steps of the frame, timed with perf_counter in the same run). Target: frame <= 3x physics.

    .venv/bin/python benchmarks/bench_lockstep.py [--repeats 3] [--hover-s 10] [--flybar rotating] [--cpu 1]

``--cpu N`` runs the sim and the autopilot on one CPU (affinity, inherited by the autopilot process). Lockstep
alternates the two, so they never need two cores; on an idle machine the scheduler otherwise wakes each on the
other (idle) core and every step pays two cross-CPU wake-ups (measured: about 2x slower). On a busy machine the
scheduler tends to keep them together by itself.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

from px4_test_autopilot import Plan, Px4TestAutopilot  # noqa: E402
from sitl_helpers import build  # noqa: E402


def one_run(hover_s: float, flybar: str, in_thread: bool) -> tuple[float, int, float, float, float]:
    """-> (lockstep steps/s by wall clock, steps, sim CPU us/step, autopilot CPU us/step (process mode),
    physics us/step)."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--flybar", flybar)
    port = s.extra["px4"].link.local_port
    px4 = s.extra["px4"]
    marks = {}
    phys = [0.0, 0]                  # seconds inside Simulator.step during the measured frames, frames
    step, clock = s.sim.step, time.perf_counter

    def timed_step(*a, **k):
        t0 = clock()
        r = step(*a, **k)
        if "t0" in marks:
            phys[0] += clock() - t0
            phys[1] += 1
        return r

    s.sim.step = timed_step

    def on_frame(f):
        if px4.holds_clock():
            if "t0" not in marks:
                marks["t0"], marks["k0"], marks["c0"] = time.perf_counter(), f.k, time.process_time()
                phys[0], phys[1] = 0.0, 0
            marks["t1"], marks["k1"], marks["c1"] = time.perf_counter(), f.k, time.process_time()
            marks["p1"], marks["n1"] = phys[0], phys[1]

    s.loop.on_frame = on_frame
    if in_thread:
        ap = Px4TestAutopilot(port, plan=Plan(hover_s=hover_s))
        ap.connect()
        th = threading.Thread(target=lambda: ap.run(timeout_s=600), daemon=True)
        th.start()
        alive = th.is_alive
    else:
        proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "tests", "px4_test_autopilot.py"),
                                 "--port", str(port), "--hover-s", str(hover_s)], stdout=subprocess.DEVNULL)
        alive = lambda: proc.poll() is None  # noqa: E731
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        s.loop.run(until=lambda f: not alive() or f.t_s > 600)
    finally:
        s.close()
        if not in_thread:
            proc.wait(30)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    n = marks["k1"] - marks["k0"]
    cpu_sim = (marks["c1"] - marks["c0"]) / n * 1e6
    cpu_ap = ((ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)) / max(s.loop.stats.frames, 1) * 1e6
    physics = marks["p1"] / max(marks["n1"], 1) * 1e6
    return n / (marks["t1"] - marks["t0"]), n, cpu_sim, cpu_ap, physics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--hover-s", type=float, default=10.0)
    ap.add_argument("--flybar", default="rotating", choices=("rotating", "averaged", "none"))
    ap.add_argument("--fifo", action="store_true",
                    help="sim and autopilot under SCHED_FIFO 10 (root): measures the code, not the other load")
    ap.add_argument("--cpu", type=int, default=None,
                    help="pin the sim and the autopilot to this one CPU (sched_setaffinity, inherited)")
    a = ap.parse_args(argv)
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})
    if a.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))   # inherited by the autopilot process
        except (PermissionError, AttributeError, OSError) as exc:
            print(f"  (SCHED_FIFO refused: {exc})")
    one_run(1.0, a.flybar, True)    # warm-up (compiled code, imports)
    probe = build("--autopilot", "none", "--gcs", "none", "--flybar", a.flybar)
    s_sub = probe.loop.substeps
    probe.close()
    for label, in_thread in (("autopilot in another process", False), ("autopilot in a thread (same process)", True)):
        rates, cpus, aps, physs, n = [], [], [], [], 0
        for _ in range(a.repeats):
            r, n, c, apc, ph = one_run(a.hover_s, a.flybar, in_thread)
            rates.append(r)
            cpus.append(c)
            aps.append(apc)
            physs.append(ph)
        med = statistics.median(rates)
        print(f"lockstep, {label}, flybar={a.flybar}: median {med:,.0f} steps/s over {a.repeats} runs of "
              f"{n} steps = {med / 250:.1f}x real time at 250 Hz (min {min(rates):,.0f}, max {max(rates):,.0f})")
        if in_thread:
            print(f"  CPU per step, sim + autopilot (one process): {statistics.median(cpus):.0f} us")
        else:
            c, apc = statistics.median(cpus), statistics.median(aps)
            print(f"  CPU per step: sim {c:.0f} us, autopilot {apc:.0f} us")
            ratios = [ci / pi for ci, pi in zip(cpus, physs)]
            print(f"  frame cost: {c:.1f} us CPU per {1000 / 250:.0f} ms frame beside {statistics.median(physs):.1f} us "
                  f"of physics ({s_sub} RK4 steps) = {statistics.median(ratios):.2f}x physics (median of "
                  f"{a.repeats}; target <= 3x)")
    sched = "SCHED_FIFO 10" if a.fifo and os.sched_getscheduler(0) == os.SCHED_FIFO else "default scheduler"
    aff = sorted(os.sched_getaffinity(0))
    sched += f", CPUs {aff}" if len(aff) < (os.cpu_count() or 1) else ", any CPU"
    print(f"  {sched}; load average while measuring: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
