"""Lockstep speed: steps/s of the SITL loop with the PX4 test autopilot over TCP, and the cost of a frame beside
the cost of its physics (target: a 4 ms frame's sensors, encoding and I/O within 3x its physics).

The sim (`serve` composition, PX4 bridge, lockstep, as fast as the autopilot answers, run by SitlLoop.run as
`heli-sitl serve` runs it: the compiled frame loop of autopilot_bridge.px4_frames where it applies) runs in
this process; the measurement reads the loop only at its checkpoints and its command log, so it does not force
frames into Python;
tests/px4_test_autopilot.py flies takeoff / hover / landing in a separate process, as PX4 would. Prints the
median over repeats of lockstep steps/s and the real-time factor at 250 Hz (target >= 20x), and the same with
the autopilot in a thread of this process (one core, GIL shared) for comparison.

Frame cost: the sim process's CPU time (user + system: physics, sensors, encoding, the socket calls, Python) per
lockstep frame, beside the physics of the same frames: after the run, in the same process, the ``substeps`` RK4
steps (integrate.rk4_hold, what Simulator.step runs) of every measured frame again, from the state at the first
measured frame with each frame's command, in one compiled loop timed by the thread's CPU time (median of 5; it
must end in the run's state bit for bit, which it prints). Target: frame <= 3x physics. Printed for two peers, each in a
process of its own (on the sim's CPU with ``--cpu``):

- the test autopilot (tests/px4_test_autopilot.py, Python): about 100 us of interpreter a frame between two sim
  frames, which leaves the CPU's caches and branch predictors to the sim cold, so the sim's own code runs
  slower (the sim's CPU per frame, not the autopilot's);
- a compiled peer (``_replay_peer``, numba, a few KiB of code and data) that answers as the test autopilot does
  (its boot reads, one answer per read for the newest sensor) with the test autopilot's own answers, recorded in
  the warm-up run and looked up by time_usec: the same flight, the sim's own cost.

Per peer: the frame's ratio to the physics, and the ratio of the rest (sensors, encoding, the I/O, Python);
the share of frames the compiled loop ran, its system calls a frame, and any garbage collection in the measured
window (the collector is frozen before each run, so the objects of earlier runs are not scanned again). Beside
them: the syscall floor (the sim's side of one frame's system calls, send and recv, on a bare loopback TCP
connection with no other work, in compiled code; its peer runs in line, so it never blocks) and the lockstep
floor (the round trip as the sim makes it: send, then a blocking recv until a compiled peer in a thread of its
own has answered; the sim thread's CPU, the wait's context switches and wake-up included).

    .venv/bin/python benchmarks/bench_lockstep.py [--repeats 3] [--hover-s 10] [--flybar rotating] [--cpu 1]
        [--python-frames] [--no-thread]

``--python-frames`` also runs every frame in Python (SitlLoop.compiled_frames False), interleaved with the
compiled runs, so the checked path's cost is measured in the same minutes.

``--cpu N`` runs the sim and the autopilot (either peer) on one CPU (affinity, inherited by the autopilot process). Lockstep
alternates the two, so they never need two cores; on an idle machine the scheduler otherwise wakes each on the
other (idle) core and every step pays two cross-CPU wake-ups (measured: about 2x slower). On a busy machine the
scheduler tends to keep them together by itself.
"""
from __future__ import annotations

import argparse
import gc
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

from autopilot_bridge import px4_kernels as K  # noqa: E402
from autopilot_bridge.px4_frames import _now, _recv, _send  # noqa: E402
from heli_sitl.integrate import rk4_hold  # noqa: E402
from heli_sitl.jit import njit  # noqa: E402
from heli_sitl.loop import CommandLog  # noqa: E402
from heli_sitl.state import N_OUT  # noqa: E402
from px4_test_autopilot import LOCKSTEP_FLAG, Plan, Px4TestAutopilot, mavlink2  # noqa: E402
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


def physics_of(start, cmds: np.ndarray, loop) -> tuple[float, np.ndarray]:
    """(seconds per frame, end state) of the frames' physics replayed from the snapshot start (median of 5);
    cmds: the frames' rows (delta[4], throttle) (CommandLog.array)."""
    x0, aux0, sim = start
    deltas = np.ascontiguousarray(cmds[:, :4])
    thr = np.ascontiguousarray(cmds[:, 4])
    times = []
    for _ in range(5):
        x, aux = x0.copy(), aux0.copy()
        t0 = time.thread_time()     # CPU time, as the frame's: another process's slice on the CPU is not in it
        _replay_physics(x, deltas, thr, sim._pv, sim._opt, aux, sim.dt, loop.substeps, sim._d1.size)
        times.append(time.thread_time() - t0)
    return statistics.median(times) / len(cmds), x


SEN_ID = int(mavlink2.MAVLINK_MSG_ID_HIL_SENSOR)
MSG_NOSIGNAL = 0x4000


@njit(cache=True, nogil=True)
def _replay_peer(fd, buf, tx, times, ctrls, modes, frame_us, boot, sysid, compid, flags, out):
    """The compiled peer: reads the sim's frames on fd (a blocking TCP socket) and answers as the test autopilot
    does: nothing for the first ``boot`` HIL_SENSOR, then one HIL_ACTUATOR_CONTROLS per read that brought
    HIL_SENSOR, for the newest (time_usec = its, flags), with the controls and mode recorded for that time
    (times[r] = times[0] + r frame_us). Hangs up past the recording. out = (sensors read, answers sent)."""
    have = 0
    seq = 0
    n = times.shape[0]
    while True:
        k = _recv(fd, buf[have:].ctypes.data, buf.size - have, 0)
        if k <= 0:
            return 0
        have += k
        i = 0
        newest = -1
        while have - i >= 12:
            if buf[i] != 253:
                return -1                       # the sim sends MAVLink 2 only
            mlen = buf[i + 1]
            flen = mlen + 12 + (13 if buf[i + 2] & 1 else 0)
            if i + flen > have:
                break
            if buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16) == SEN_ID:
                out[0] += 1
                if out[0] > boot:
                    t = 0
                    for b in range(min(8, mlen)):
                        t |= int(buf[i + 10 + b]) << (8 * b)
                    newest = t
            i += flen
        for j in range(have - i):
            buf[j] = buf[i + j]
        have -= i
        if newest >= 0:
            r = max((newest - times[0]) // frame_us, 0)
            if r >= n:
                return 1
            K._put_int(tx, 10, newest, 8)
            K._put_int(tx, 18, flags, 8)
            c = ctrls[r].view(np.uint8)
            for b in range(64):
                tx[26 + b] = c[b]
            tx[90] = modes[r]
            end = K._finish(tx, 0, K.ACT_SIZE, seq, sysid, compid, K.ACT_ID, K.ACT_EXTRA)
            seq = (seq + 1) % 256
            if _send(fd, tx.ctypes.data, end, MSG_NOSIGNAL) != end:
                return -1
            out[1] += 1



def record_answers(ap: Px4TestAutopilot) -> list:
    """Keep every answer ap sends: (time_usec, controls, mode)."""
    rec: list = []
    send = ap._send_actuators

    def recording(time_usec, controls, mode):
        rec.append((int(time_usec), list(controls), int(mode)))
        send(time_usec, controls, mode)
    ap._send_actuators = recording
    return rec


def save_answers(rec: list, path: str) -> None:
    """The recorded answers as the compiled peer reads them: one row per frame from the first answered sensor to
    the last (a frame without an answer of its own: the answer before it)."""
    times = np.array([r[0] for r in rec], np.int64)
    frame_us = int(np.median(np.diff(times)))
    grid = np.arange(times[0], times[-1] + 1, frame_us)
    idx = np.searchsorted(times, grid, side="right") - 1
    np.savez(path, times=grid, ctrls=np.array([r[1] for r in rec], np.float32)[idx],
             modes=np.array([r[2] for r in rec], np.uint8)[idx], frame_us=frame_us)


def replay_peer_main(port: int, path: str) -> int:
    """The compiled peer's process: connect as the test autopilot does (HEARTBEAT, SET_MESSAGE_INTERVAL), then
    answer in _replay_peer until the recording ends or the sim hangs up."""
    d = np.load(path)
    ap = Px4TestAutopilot(port)
    ap.connect(timeout_s=30.0)
    ap.sock.settimeout(None)
    out = np.zeros(2, np.int64)
    rc = _replay_peer(ap.sock.fileno(), np.zeros(65536, np.uint8), np.zeros(K.ACT_SIZE + 12, np.uint8), d["times"],
                      d["ctrls"], d["modes"], int(d["frame_us"]), ap.boot_reads, ap.mav.srcSystem,
                      ap.mav.srcComponent, LOCKSTEP_FLAG, out)
    ap.close()
    return 0 if rc >= 0 else 1


def _compile_replay_peer() -> None:
    """Compile (or load) _replay_peer here, so its process does not compile while the sim waits."""
    import socket
    a, b = socket.socketpair()
    b.close()
    _replay_peer(a.fileno(), np.zeros(64, np.uint8), np.zeros(K.ACT_SIZE + 12, np.uint8), np.zeros(1, np.int64),
                 np.zeros((1, 16), np.float32), np.zeros(1, np.uint8), 4000, 0, 1, 1, 1, np.zeros(2, np.int64))
    a.close()


def one_run(hover_s: float, flybar: str, peer: str, compiled: bool = True, replay: str | None = None,
            record: list | None = None):
    """-> dict: lockstep steps/s by wall clock, steps, sim CPU us/step, the peer's CPU us/step (process peers),
    physics us/step, whether the replayed physics ends in the run's state bit for bit, the compiled frame loop's
    share and its system calls a frame, the garbage collections in the measured window.

    peer: "process" (the test autopilot in a process of its own), "compiled" (_replay_peer in a process of its
    own, answering from the file replay), "thread" (the test autopilot in a thread of this process; record: a
    list that gets its answers). The sim is serve's composition (sitl_helpers.build = serve.build) run by
    SitlLoop.run as `heli-sitl serve` runs it: the measurement reads the loop at its checkpoints
    (SitlLoop.on_checkpoint, where serve's status line and event log sit) and its command log, so nothing here
    needs every frame in Python."""
    s = build("--autopilot", "px4", "--px4", "tcpin:127.0.0.1:0", "--gcs", "none", "--flybar", flybar)
    s.loop.compiled_frames = compiled
    port = s.extra["px4"].link.local_port
    px4 = s.extra["px4"]
    sim = s.sim
    marks = {}
    cmds = CommandLog()          # the compiled loop hands a call's commands over as one array
    s.loop.command_log = cmds
    kern = getattr(px4, "frame_kernel", None)
    gcs = [0, 0, 0]

    def on_gc(phase, info):
        if phase == "stop" and "t0" in marks and "done" not in marks:
            gcs[info["generation"]] += 1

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
            marks["kf0"], marks["ks0"] = (kern.frames, kern.syscalls) if kern is not None else (0, 0)
            return
        # CPU time is a system call: read it at the checkpoints (after each call of the compiled frames)
        marks["t1"], marks["k1"], marks["c1"] = time.perf_counter(), f.k, time.process_time()
        marks["x1"], marks["n1"] = sim._x.copy(), len(cmds)
        marks["kf1"], marks["ks1"] = (kern.frames, kern.syscalls) if kern is not None else (0, 0)

    if peer == "thread":
        ap = Px4TestAutopilot(port, plan=Plan(hover_s=hover_s))
        if record is not None:
            rec = record_answers(ap)
        ap.connect()
        th = threading.Thread(target=lambda: ap.run(timeout_s=600), daemon=True)
        th.start()
        alive = th.is_alive
    else:
        me = os.path.abspath(__file__)
        cmd = ([sys.executable, me, "--replay-peer", str(port), replay] if peer == "compiled" else
               [sys.executable, os.path.join(ROOT, "tests", "px4_test_autopilot.py"), "--port", str(port),
                "--hover-s", str(hover_s)])
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        alive = lambda: proc.poll() is None  # noqa: E731
    s.loop.on_checkpoint = checkpoint
    if not hasattr(s.loop, "on_checkpoint"):      # the tree before the compiled frame loop: every frame
        s.loop.on_frame = checkpoint
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    gc.collect()
    gc.freeze()                 # the objects of the set-up and of earlier runs: not scanned again in the run
    gc.callbacks.append(on_gc)
    try:
        s.loop.run()
    finally:
        marks["done"] = True
        gc.callbacks.remove(on_gc)
        gc.unfreeze()
        s.close()
        if peer != "thread":
            proc.wait(30)
    if peer == "thread" and record is not None:
        record[:] = rec
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    n = marks["k1"] - marks["k0"]
    cpu_sim = (marks["c1"] - marks["c0"]) / n * 1e6
    cpu_ap = ((ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)) / max(s.loop.stats.frames, 1) * 1e6
    x0, aux0, _, n0 = marks["start"]
    phys_s, x_end = physics_of((x0, aux0, sim), cmds.array(n0, marks["n1"]), s.loop)
    kf = marks["kf1"] - marks["kf0"]
    return dict(rate=n / (marks["t1"] - marks["t0"]), n=n, cpu=cpu_sim, ap=cpu_ap, phys=phys_s * 1e6,
                same=bool(np.array_equal(x_end, marks["x1"])), compiled_share=kf / n,
                syscalls=(marks["ks1"] - marks["ks0"]) / kf if kf else float("nan"), gc=gcs,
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
    nothing else: send ntx bytes on a, the peer reads them and sends nrx bytes back, recv on a (the answer is
    there: nothing blocks). -> ns in a's send + recv, the peer's calls not counted."""
    sr = 0
    for _ in range(n):
        t0 = _now(ts)
        _send(a, tx.ctypes.data, ntx, MSG_NOSIGNAL)
        t1 = _now(ts)
        if not _recv_at_least(b, rx, ntx, 0):
            return -1
        _send(b, tx.ctypes.data, nrx, MSG_NOSIGNAL)
        t2 = _now(ts)
        if not _recv_at_least(a, rx, nrx, 0):
            return -1
        t3 = _now(ts)
        sr += int(((t1 - t0) + (t3 - t2)) * 1e9)
    return sr


def _tcp_pair():
    """(listener, a, b): a loopback TCP connection a <-> b (blocking), Nagle off on both ends (as the PX4 link)."""
    import socket
    ls = socket.socket()
    ls.bind(("127.0.0.1", 0))
    ls.listen(1)
    a = socket.create_connection(ls.getsockname())
    b, _ = ls.accept()
    for sk in (a, b):
        sk.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sk.settimeout(None)
    return ls, a, b


def bare_syscalls_us(ntx: int, nrx: int, n: int = 20000) -> float:
    """us per frame in the sim's send + recv on a bare loopback TCP connection (median of 5)."""
    ls, a, b = _tcp_pair()
    tx, rx, ts = np.zeros(4096, np.uint8), np.zeros(65536, np.uint8), np.zeros(2, np.int64)
    try:
        _bare_round_trips(a.fileno(), b.fileno(), 200, tx, rx, ntx, nrx, ts)
        res = [_bare_round_trips(a.fileno(), b.fileno(), n, tx, rx, ntx, nrx, ts) for _ in range(5)]
    finally:
        for sk in (a, b, ls):
            sk.close()
    return statistics.median(res) / n * 1e-3


@njit(cache=True, nogil=True)
def _echo(b, n, buf, ntx, nrx):
    """The peer of _blocking_round_trips: n times, read ntx bytes on b and answer nrx."""
    for _ in range(n):
        if not _recv_at_least(b, buf, ntx, 0):
            return -1
        _send(b, buf.ctypes.data, nrx, MSG_NOSIGNAL)
    return 0


@njit(cache=True, nogil=True)
def _blocking_round_trips(a, n, tx, rx, ntx, nrx):
    """n lockstep round trips as the sim makes them (px4_frames.run_frames), with no other work: send ntx bytes
    on a, then a blocking recv until the peer's nrx bytes are in (the peer runs in another thread)."""
    for _ in range(n):
        _send(a, tx.ctypes.data, ntx, MSG_NOSIGNAL)
        if not _recv_at_least(a, rx, nrx, 0):
            return -1
    return 0


def blocking_round_trip_us(ntx: int, nrx: int, n: int = 20000) -> float:
    """CPU of the sim's thread per lockstep round trip on a bare loopback TCP connection whose peer (compiled, in
    a thread of its own) answers at once: the wait's context switches and the wake-up included, which
    bare_syscalls_us never pays (its peer runs in line, so nothing ever blocks). Median of 5."""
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


PEERS = (("process", "test autopilot (Python) in another process"),
         ("compiled", "compiled peer (the test autopilot's answers) in another process"))


def _med(rs, key):
    return statistics.median(r[key] for r in rs)


def report(label: str, mode: str, rs: list, a, s_sub: int) -> None:
    """The figures of one peer's runs."""
    med = _med(rs, "rate")
    print(f"lockstep, {label}, {mode}, flybar={a.flybar}: median {med:,.0f} steps/s over {len(rs)} runs of "
          f"{rs[-1]['n']} steps = {med / 250:.1f}x real time at 250 Hz (min {min(r['rate'] for r in rs):,.0f}, "
          f"max {max(r['rate'] for r in rs):,.0f})")
    cpu = _med(rs, "cpu")
    if label.endswith("(same process)"):
        print(f"  CPU per step, sim + autopilot (one process): {cpu:.0f} us")
        return
    phys = _med(rs, "phys")
    print(f"  CPU per step: sim {cpu:.1f} us, peer {_med(rs, 'ap'):.0f} us (its whole process, start-up included)")
    ratio = statistics.median(r["cpu"] / r["phys"] for r in rs)
    rest = statistics.median((r["cpu"] - r["phys"]) / r["phys"] for r in rs)
    print(f"  frame cost: {cpu:.1f} us CPU per {1000 / 250:.0f} ms frame beside {phys:.1f} us of physics "
          f"({s_sub} RK4 steps) = {ratio:.2f}x physics; the rest of the frame (sensors, encoding, I/O, Python) "
          f"{cpu - phys:.1f} us = {rest:.2f}x physics (medians of {len(rs)}; target: frame <= 3x; per run "
          + ", ".join(f"{r['cpu']:.1f}/{r['phys']:.1f}" for r in rs) + ")")
    print(f"  physics replayed from the run's state with its commands ends in the run's state bit for bit: "
          f"{all(r['same'] for r in rs)}")
    if rs[-1]["compiled_share"] > 0:
        gcs = [sum(r["gc"]) for r in rs]
        print(f"  {_med(rs, 'compiled_share') * 100:.0f} % of the frames in the compiled frame loop, "
              f"{_med(rs, 'syscalls'):.2f} system calls a frame; garbage collections in the measured window: "
              f"{', '.join(str(g) for g in gcs)} (generation 2: {sum(r['gc'][2] for r in rs)})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--hover-s", type=float, default=10.0)
    ap.add_argument("--flybar", default="rotating", choices=("rotating", "averaged", "none"))
    ap.add_argument("--fifo", action="store_true",
                    help="sim and autopilot under SCHED_FIFO 10 (root): measures the code, not the other load")
    ap.add_argument("--cpu", type=int, default=None,
                    help="pin the sim and the peer to this one CPU (sched_setaffinity, inherited)")
    ap.add_argument("--python-frames", action="store_true",
                    help="also run every frame in Python (SitlLoop.compiled_frames False), interleaved with the "
                         "compiled runs: the checked path's cost in the same minutes")
    ap.add_argument("--no-thread", action="store_true", help="skip the autopilot-in-a-thread runs")
    ap.add_argument("--replay-peer", nargs=2, metavar=("PORT", "FILE"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.replay_peer:
        return replay_peer_main(int(a.replay_peer[0]), a.replay_peer[1])
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})
    if a.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))   # inherited by the peer process
        except (PermissionError, AttributeError, OSError) as exc:
            print(f"  (SCHED_FIFO refused: {exc})")
    import tempfile
    _compile_replay_peer()
    rec: list = []
    one_run(a.hover_s, a.flybar, "thread", record=rec)    # warm-up (compiled code, imports); the answers to replay
    tmp = tempfile.TemporaryDirectory()
    replay = os.path.join(tmp.name, "answers.npz")
    save_answers(rec, replay)
    probe = build("--autopilot", "none", "--gcs", "none", "--flybar", a.flybar)
    s_sub = probe.loop.substeps
    probe.close()
    loads = [os.getloadavg()[0]]
    modes = [("compiled frames", True)] + ([("every frame in Python", False)] if a.python_frames else [])
    runs: dict = {}
    for _ in range(a.repeats):
        for peer, label in PEERS:                 # interleaved: the same minutes for both peers (and modes)
            for mode, compiled in modes:
                runs.setdefault((label, mode), []).append(one_run(a.hover_s, a.flybar, peer, compiled, replay))
                loads.append(os.getloadavg()[0])
    for peer, label in PEERS:
        for mode, _ in modes:
            report(label, mode, runs[(label, mode)], a, s_sub)
    rs = runs[(PEERS[1][1], "compiled frames")]
    phys = _med(rs, "phys")
    tx_b, rx_b = int(round(rs[-1]["tx_b"])), int(round(rs[-1]["rx_b"]))
    bare = bare_syscalls_us(tx_b, rx_b)
    rt = blocking_round_trip_us(tx_b, rx_b)
    cpu_c = _med(rs, "cpu")
    print(f"  bare loopback TCP, the sim's side of one frame ({tx_b} B sent, {rx_b} B received, no other work, "
          f"nothing blocks): send + recv {bare:.1f} us = {bare / phys:.2f}x the compiled peer's runs' physics")
    print(f"  lockstep floor (send, blocking recv until a compiled peer in a thread answers; the sim thread's CPU, "
          f"nothing else): {rt:.1f} us = {rt / phys:.2f}x physics; the frame against the compiled peer beyond it: "
          f"{cpu_c - rt:.1f} us = {(cpu_c - rt) / phys:.2f}x physics (the physics {phys:.1f} us among it)")
    if not a.no_thread:
        label = "autopilot in a thread (same process)"
        rs_t = [one_run(a.hover_s, a.flybar, "thread") for _ in range(a.repeats)]
        loads.append(os.getloadavg()[0])
        report(label, "compiled frames", rs_t, a, s_sub)
    tmp.cleanup()
    sched = "SCHED_FIFO 10" if a.fifo and os.sched_getscheduler(0) == os.SCHED_FIFO else "default scheduler"
    aff = sorted(os.sched_getaffinity(0))
    sched += f", CPUs {aff}" if len(aff) < (os.cpu_count() or 1) else ", any CPU"
    print(f"  {sched}; load average (1 min) while measuring: median {statistics.median(loads):.1f} "
          f"({min(loads):.1f}-{max(loads):.1f}) on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
