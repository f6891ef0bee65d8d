"""Lockstep speed: steps/s of the SITL loop with the PX4 test autopilot over TCP (issue 3 benchmark), and the
cost of a frame beside the cost of its physics (issue 10).

The sim (`serve` composition, PX4 bridge, lockstep, as fast as the autopilot answers) runs in this process;
tests/px4_test_autopilot.py flies takeoff / hover / landing in a separate process, as PX4 would. Prints the
median over repeats of lockstep steps/s and the real-time factor at 250 Hz (target >= 20x), and the same with
the autopilot in a thread of this process (one core, GIL shared) for comparison.

Frame cost (process mode): the sim process's CPU time (user + system: physics, sensors, encoding, the socket
calls, Python) per lockstep frame, beside the physics of the same frames: after the run, in the same process, the
``substeps`` RK4 steps (integrate.rk4_hold, what Simulator.step runs) of every measured frame again, from the
state at the first measured frame with each frame's command, in one compiled loop timed with perf_counter
(median of 5; it must end in the run's state bit for bit, which it prints). Target: frame <= 3x physics.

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

import numpy as np  # noqa: E402

from heli_sitl.integrate import rk4_hold  # noqa: E402
from heli_sitl.jit import njit  # noqa: E402
from heli_sitl.state import N_OUT  # noqa: E402
from px4_test_autopilot import Plan, Px4TestAutopilot  # noqa: E402
from sitl_helpers import build  # noqa: E402


@njit(cache=True)
def _replay_physics(x, deltas, throttles, pv, opt, aux, dt, n, nd):
    """The physics of the measured frames again: per frame, n RK4 steps of integrate.rk4_hold with the frame's
    command held (what Simulator.step runs), nothing else."""
    u = np.zeros(5)
    d = np.zeros(nd)
    w = np.zeros(3)
    y = np.empty(N_OUT)
    ok = True
    for k in range(throttles.shape[0]):
        for i in range(4):
            u[i] = deltas[k, i]
        u[4] = throttles[k]
        ok &= rk4_hold(x, u, d, w, pv, opt, aux, dt, n, y)
    return ok


def physics_of(start, cmds, loop) -> tuple[float, np.ndarray]:
    """(seconds per frame, end state) of the frames' physics replayed from the snapshot start (median of 5)."""
    x0, aux0, sim = start
    deltas = np.array([c[0] for c in cmds], dtype=float)
    thr = np.array([c[1] for c in cmds], dtype=float)
    times = []
    for _ in range(5):
        x, aux = x0.copy(), aux0.copy()
        t0 = time.perf_counter()
        _replay_physics(x, deltas, thr, sim._pv, sim._opt, aux, sim.dt, loop.substeps, sim._d1.size)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / len(cmds), x


def one_run(hover_s: float, flybar: str, in_thread: bool):
    """-> (lockstep steps/s by wall clock, steps, sim CPU us/step, autopilot CPU us/step (process mode),
    physics us/step, the replayed physics ends in the run's state bit for bit)."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--flybar", flybar)
    port = s.extra["px4"].link.local_port
    px4 = s.extra["px4"]
    sim = s.sim
    marks = {}
    cmds: list = []

    def on_frame(f):
        if px4.holds_clock():
            if "t0" not in marks:
                marks["t0"], marks["k0"], marks["c0"] = time.perf_counter(), f.k, time.process_time()
                marks["start"] = (sim._x.copy(), sim._aux.copy(), sim)
                return
            cmds.append((f.command.delta, f.command.throttle))
            if f.k % 256 == 0:      # CPU time is a system call: read it now and then, not every frame
                marks["t1"], marks["k1"], marks["c1"] = time.perf_counter(), f.k, time.process_time()
                marks["x1"], marks["n1"] = sim._x.copy(), len(cmds)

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
        s.loop.run(until=lambda f: (f.k % 64 == 0 and not alive()) or f.t_s > 600)
    finally:
        s.close()
        if not in_thread:
            proc.wait(30)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    n = marks["k1"] - marks["k0"]
    cpu_sim = (marks["c1"] - marks["c0"]) / n * 1e6
    cpu_ap = ((ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)) / max(s.loop.stats.frames, 1) * 1e6
    phys_s, x_end = physics_of(marks["start"], cmds[:marks["n1"]], s.loop)
    same = bool(np.array_equal(x_end, marks["x1"]))
    return n / (marks["t1"] - marks["t0"]), n, cpu_sim, cpu_ap, phys_s * 1e6, same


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
        rates, cpus, aps, physs, n, same = [], [], [], [], 0, []
        for _ in range(a.repeats):
            r, n, c, apc, ph, eq = one_run(a.hover_s, a.flybar, in_thread)
            rates.append(r)
            cpus.append(c)
            aps.append(apc)
            physs.append(ph)
            same.append(eq)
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
            print(f"  physics replayed from the run's state with its commands ends in the run's state bit for bit: "
                  f"{all(same)}")
    sched = "SCHED_FIFO 10" if a.fifo and os.sched_getscheduler(0) == os.SCHED_FIFO else "default scheduler"
    aff = sorted(os.sched_getaffinity(0))
    sched += f", CPUs {aff}" if len(aff) < (os.cpu_count() or 1) else ", any CPU"
    print(f"  {sched}; load average while measuring: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
