"""Lockstep speed: steps/s of the SITL loop with the PX4 test autopilot over TCP, and the cost of a frame beside
the cost of its physics (target: a 4 ms frame's sensors, encoding and I/O within 3x its physics).

The sim (`serve` composition, PX4 bridge, lockstep, as fast as the autopilot answers, run by SitlLoop.run as
`heli-sitl serve` runs it: the compiled frame loop of autopilot_bridge.px4_frames where it applies) runs in
this process; the measurement reads the loop only at its checkpoints and its command log, so it does not force
frames into Python;
tests/px4_test_autopilot.py flies takeoff / hover / landing in a separate process, as PX4 would. Prints the
median over repeats of lockstep steps/s and the real-time factor at 250 Hz (target >= 20x), and the same with
the autopilot in a thread of this process (one core, GIL shared) for comparison.

Frame cost (process mode): the sim process's CPU time (user + system: physics, sensors, encoding, the socket
calls, Python) per lockstep frame, beside the physics of the same frames: after the run, in the same process, the
``substeps`` RK4 steps (integrate.rk4_hold, what Simulator.step runs) of every measured frame again, from the
state at the first measured frame with each frame's command, in one compiled loop timed with perf_counter
(median of 5; it must end in the run's state bit for bit, which it prints). Target: frame <= 3x physics.
Beside it: the share of frames the compiled loop ran, and the syscall floor: the sim's side of one frame's
system calls (send the frame's bytes, recv the answer's, one poll) on a bare loopback TCP connection with no
other work, in compiled code; the frame cost is printed with and without it. And the lockstep floor: the same
round trip as the sim must make it, waiting in poll for a peer (compiled, in a thread of its own) that answers at
once, the sim thread's CPU counted (the wait and the wake-up included; the bare floor never blocks).

    .venv/bin/python benchmarks/bench_lockstep.py [--repeats 3] [--hover-s 10] [--flybar rotating] [--cpu 1]
        [--python-frames] [--no-thread]

``--python-frames`` also runs every frame in Python (SitlLoop.compiled_frames False), interleaved with the
compiled runs, so the checked path's cost is measured in the same minutes.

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

from autopilot_bridge.px4_frames import _now, _poll, _recv, _send  # noqa: E402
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


def one_run(hover_s: float, flybar: str, in_thread: bool, compiled: bool = True):
    """-> dict: lockstep steps/s by wall clock, steps, sim CPU us/step, autopilot CPU us/step (process mode),
    physics us/step, whether the replayed physics ends in the run's state bit for bit, and the compiled frame
    loop's share (frames, us per frame inside its recv and send calls).

    The sim is serve's composition (sitl_helpers.build = serve.build) run by SitlLoop.run as `heli-sitl serve`
    runs it: the measurement reads the loop at its checkpoints (SitlLoop.on_checkpoint, where serve's status
    line and event log sit) and its command log, so nothing here needs every frame in Python."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--flybar", flybar)
    s.loop.compiled_frames = compiled
    port = s.extra["px4"].link.local_port
    px4 = s.extra["px4"]
    sim = s.sim
    marks = {}
    cmds: list = []
    s.loop.command_log = cmds
    kern = getattr(px4, "frame_kernel", None)

    def checkpoint(f):
        if f.k % 64 == 0 and not alive():
            s.loop.stop()
        if f.t_s > 600:
            s.loop.stop()
        if not px4.holds_clock():
            return
        if "t0" not in marks:
            marks["t0"], marks["k0"], marks["c0"] = time.perf_counter(), f.k, time.process_time()
            marks["start"] = (sim._x.copy(), sim._aux.copy(), sim, len(cmds))
            marks["kf0"], marks["ks0"] = (kern.frames, kern.syscall_ns) if kern is not None else (0, 0)
            return
        # CPU time is a system call: read it at the checkpoints (once a sim second with the compiled frames)
        marks["t1"], marks["k1"], marks["c1"] = time.perf_counter(), f.k, time.process_time()
        marks["x1"], marks["n1"] = sim._x.copy(), len(cmds)
        marks["kf1"], marks["ks1"] = (kern.frames, kern.syscall_ns) if kern is not None else (0, 0)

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
    s.loop.on_checkpoint = checkpoint
    if not hasattr(s.loop, "on_checkpoint"):      # the tree before the compiled frame loop: every frame
        s.loop.on_frame = checkpoint
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        s.loop.run()
    finally:
        s.close()
        if not in_thread:
            proc.wait(30)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    n = marks["k1"] - marks["k0"]
    cpu_sim = (marks["c1"] - marks["c0"]) / n * 1e6
    cpu_ap = ((ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)) / max(s.loop.stats.frames, 1) * 1e6
    x0, aux0, _, n0 = marks["start"]
    phys_s, x_end = physics_of((x0, aux0, sim), cmds[n0:marks["n1"]], s.loop)
    kf = marks["kf1"] - marks["kf0"]
    return dict(rate=n / (marks["t1"] - marks["t0"]), n=n, cpu=cpu_sim, ap=cpu_ap, phys=phys_s * 1e6,
                same=bool(np.array_equal(x_end, marks["x1"])), compiled_share=kf / n,
                sys_us=(marks["ks1"] - marks["ks0"]) / kf * 1e-3 if kf else float("nan"),
                tx_b=px4.link.counters.tx_bytes / max(px4.counters.sensors_sent, 1),      # bytes a frame
                rx_b=px4.link.counters.rx_bytes / max(px4.counters.actuator_msgs, 1))


@njit(cache=True, nogil=True)
def _recv_at_least(fd, buf, n, flags):
    """recv on fd into buf until n bytes have come; False on the end of the connection or an error."""
    got = 0
    while got < n:
        k = _recv(fd, buf.ctypes.data, buf.size, flags)
        if k <= 0:
            return False
        got += k
    return True


@njit(cache=True, nogil=True)
def _bare_round_trips(a, b, n, tx, rx, ntx, nrx, ts):
    """n frames' worth of the sim's system calls on a loopback TCP pair (a: the sim's end, b: the peer's),
    nothing else: send ntx bytes on a, the peer reads them and sends nrx bytes back, poll(a, 0), recv on a.
    -> (ns in a's send + recv, ns in a's poll), the peer's calls not counted."""
    pfd = np.zeros(2, np.int32)
    pfd[0] = a
    sr = 0
    pl = 0
    for _ in range(n):
        t0 = _now(ts)
        _send(a, tx.ctypes.data, ntx, 0x4000)
        t1 = _now(ts)
        if not _recv_at_least(b, rx, ntx, 0):
            return -1, -1
        _send(b, tx.ctypes.data, nrx, 0x4000)
        t2 = _now(ts)
        pfd[1] = 1
        _poll(pfd.ctypes.data, 1, 0)
        t3 = _now(ts)
        if not _recv_at_least(a, rx, nrx, 0x40):
            return -1, -1
        t4 = _now(ts)
        sr += int(((t1 - t0) + (t4 - t3)) * 1e9)
        pl += int((t3 - t2) * 1e9)
    return sr, pl


def _tcp_pair():
    """(listener, a, b): a loopback TCP connection a <-> b, Nagle off on both ends (as the PX4 link)."""
    import socket
    ls = socket.socket()
    ls.bind(("127.0.0.1", 0))
    ls.listen(1)
    a = socket.create_connection(ls.getsockname())
    b, _ = ls.accept()
    for sk in (a, b):
        sk.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return ls, a, b


def bare_syscalls_us(ntx: int, nrx: int, n: int = 20000) -> tuple[float, float]:
    """(us per frame in the sim's send + recv, in its poll) on a bare loopback TCP connection (median of 5)."""
    ls, a, b = _tcp_pair()
    tx, rx, ts = np.zeros(4096, np.uint8), np.zeros(65536, np.uint8), np.zeros(2, np.int64)
    try:
        _bare_round_trips(a.fileno(), b.fileno(), 200, tx, rx, ntx, nrx, ts)
        res = [_bare_round_trips(a.fileno(), b.fileno(), n, tx, rx, ntx, nrx, ts) for _ in range(5)]
    finally:
        for sk in (a, b, ls):
            sk.close()
    return statistics.median(r[0] for r in res) / n * 1e-3, statistics.median(r[1] for r in res) / n * 1e-3


@njit(cache=True, nogil=True)
def _echo(b, n, buf, ntx, nrx):
    """The peer of _blocking_round_trips: n times, read ntx bytes on b and answer nrx."""
    for _ in range(n):
        if not _recv_at_least(b, buf, ntx, 0):
            return -1
        _send(b, buf.ctypes.data, nrx, 0x4000)
    return 0


@njit(cache=True, nogil=True)
def _blocking_round_trips(a, n, tx, rx, ntx, nrx):
    """n lockstep round trips as the sim makes them, with no other work: send ntx bytes on a, wait in poll for
    the peer's answer (the peer runs in another thread), recv its nrx bytes."""
    pfd = np.zeros(2, np.int32)
    pfd[0] = a
    for _ in range(n):
        _send(a, tx.ctypes.data, ntx, 0x4000)
        got = 0
        while got < nrx:
            pfd[1] = 1
            _poll(pfd.ctypes.data, 1, 1000)
            k = _recv(a, rx.ctypes.data, rx.size, 0x40)
            if k == 0:
                return -1
            if k > 0:
                got += k
    return 0


def blocking_round_trip_us(ntx: int, nrx: int, n: int = 20000) -> float:
    """CPU of the sim's thread per lockstep round trip on a bare loopback TCP connection whose peer (compiled, in
    a thread of its own) answers at once: the wait in poll and the wake-up included, which bare_syscalls_us never
    pays (its peer runs in line, so nothing ever blocks). Median of 5."""
    ls, a, b = _tcp_pair()
    tx, rx, buf = np.zeros(4096, np.uint8), np.zeros(65536, np.uint8), np.zeros(65536, np.uint8)
    warm, reps = 200, 5
    peer = threading.Thread(target=_echo, args=(b.fileno(), warm + reps * n, buf, ntx, nrx), daemon=True)
    res = []
    try:
        peer.start()
        _blocking_round_trips(a.fileno(), warm, tx, rx, ntx, nrx)
        for _ in range(reps):
            c0 = time.thread_time_ns()
            _blocking_round_trips(a.fileno(), n, tx, rx, ntx, nrx)
            res.append((time.thread_time_ns() - c0) / n * 1e-3)
        peer.join(30)
    finally:
        for sk in (a, b, ls):
            sk.close()
    return statistics.median(res)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--hover-s", type=float, default=10.0)
    ap.add_argument("--flybar", default="rotating", choices=("rotating", "averaged", "none"))
    ap.add_argument("--fifo", action="store_true",
                    help="sim and autopilot under SCHED_FIFO 10 (root): measures the code, not the other load")
    ap.add_argument("--cpu", type=int, default=None,
                    help="pin the sim and the autopilot to this one CPU (sched_setaffinity, inherited)")
    ap.add_argument("--python-frames", action="store_true",
                    help="also run every frame in Python (SitlLoop.compiled_frames False), interleaved with the "
                         "compiled runs: the checked path's cost in the same minutes")
    ap.add_argument("--no-thread", action="store_true", help="skip the autopilot-in-a-thread runs")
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
    loads = [os.getloadavg()[0]]
    modes = [("compiled frames", True)] + ([("every frame in Python", False)] if a.python_frames else [])
    runs: dict = {}
    for label, in_thread in (("autopilot in another process", False), ("autopilot in a thread (same process)", True)):
        if in_thread and a.no_thread:
            continue
        for _ in range(a.repeats):
            for mode, compiled in modes:          # interleaved: the same minutes for both
                runs.setdefault((label, mode), []).append(one_run(a.hover_s, a.flybar, in_thread, compiled))
                loads.append(os.getloadavg()[0])
        for mode, compiled in modes:
            rs = runs[(label, mode)]
            med = statistics.median(r["rate"] for r in rs)
            print(f"lockstep, {label}, {mode}, flybar={a.flybar}: median {med:,.0f} steps/s over {a.repeats} runs of "
                  f"{rs[-1]['n']} steps = {med / 250:.1f}x real time at 250 Hz (min {min(r['rate'] for r in rs):,.0f}, "
                  f"max {max(r['rate'] for r in rs):,.0f})")
            cpu = statistics.median(r["cpu"] for r in rs)
            if in_thread:
                print(f"  CPU per step, sim + autopilot (one process): {cpu:.0f} us")
                continue
            phys = statistics.median(r["phys"] for r in rs)
            print(f"  CPU per step: sim {cpu:.0f} us, autopilot {statistics.median(r['ap'] for r in rs):.0f} us")
            ratio = statistics.median(r["cpu"] / r["phys"] for r in rs)
            print(f"  frame cost: {cpu:.1f} us CPU per {1000 / 250:.0f} ms frame beside {phys:.1f} us of physics "
                  f"({s_sub} RK4 steps) = {ratio:.2f}x physics (median of {a.repeats}; target <= 3x; per run "
                  + ", ".join(f"{r['cpu']:.1f}/{r['phys']:.1f}" for r in rs) + ")")
            print(f"  physics replayed from the run's state with its commands ends in the run's state bit for bit: "
                  f"{all(r['same'] for r in rs)}")
            if compiled:
                sysc = statistics.median(r["sys_us"] for r in rs)
                share = statistics.median(r["compiled_share"] for r in rs)
                tx_b, rx_b = rs[-1]["tx_b"], rs[-1]["rx_b"]
                bare, bare_poll = bare_syscalls_us(int(round(tx_b)), int(round(rx_b)))
                print(f"  {share * 100:.0f} % of the frames in the compiled frame loop; wall time inside its recv + "
                      f"send calls {sysc:.1f} us a frame (on one CPU this includes the autopilot it wakes)")
                print(f"  bare loopback TCP, the sim's side of one frame ({int(round(tx_b))} B sent, "
                      f"{int(round(rx_b))} B received, no other work): send + recv {bare:.1f} us, poll "
                      f"{bare_poll:.1f} us = {(bare + bare_poll) / phys:.2f}x physics")
                floor = bare + bare_poll
                print(f"  syscall floor (bare send + recv + poll) {floor:.1f} us = {floor / phys:.2f}x physics; frame "
                      f"cost without it: {cpu - floor:.1f} us = {(cpu - floor) / phys:.2f}x physics")
                rt = blocking_round_trip_us(int(round(tx_b)), int(round(rx_b)))
                print(f"  lockstep floor (send, wait in poll for a compiled peer that answers at once, recv; the sim "
                      f"thread's CPU, nothing else): {rt:.1f} us = {rt / phys:.2f}x physics; frame cost without it: "
                      f"{cpu - rt:.1f} us = {(cpu - rt) / phys:.2f}x physics")
    sched = "SCHED_FIFO 10" if a.fifo and os.sched_getscheduler(0) == os.SCHED_FIFO else "default scheduler"
    aff = sorted(os.sched_getaffinity(0))
    sched += f", CPUs {aff}" if len(aff) < (os.cpu_count() or 1) else ", any CPU"
    print(f"  {sched}; load average (1 min) while measuring: median {statistics.median(loads):.1f} "
          f"({min(loads):.1f}-{max(loads):.1f}) on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
