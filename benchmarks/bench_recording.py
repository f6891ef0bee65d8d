"""Cost of recording a run to .rrd, against the real-time step budget (target: <= 10% of a 4 ms step).

    .venv/bin/python benchmarks/bench_recording.py [--seconds 10] [--repeats 5]

Real-time mode: one Recorder.log per 4 ms frame (250 Hz), the wall clock advancing with sim time (injected,
so blocks go out every 0.25 s as they would live). Prints medians over the repeats of: microseconds per logged
step (amortised: buffering plus the block sends), the ratio to the 4 ms budget, the distribution of single
log() calls with the block's sends spread over frames (default) and sent at once, log_block per row (the
replay path), the model's own step for scale, and for comparison per-sample rr.log of the same channels.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.recording import SERIES, Recorder
from heli_sitl.sim import Simulator, hover_trim

STEP_S = 0.004  # HIL_SENSOR frame, 250 Hz


class SimClock:
    """Wall clock that follows the sim in real time (one frame per log call)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make_run(seconds: float):
    p = load_params()
    opt = SimOptions(flybar="averaged")
    trim = hover_trim(p, opt)
    sim = Simulator(p, opt)
    sim.reset(trim.state)
    n = int(round(seconds / STEP_S))
    tt = np.arange(n) * STEP_S
    delta = np.tile(trim.delta, (n, 1))
    delta[:, 1] += 0.001 * np.sin(2 * np.pi * tt)
    traj = sim.run(delta)
    # the model's own cost per 4 ms frame, for scale
    sim.reset(trim.state)
    t0 = time.perf_counter()
    for k in range(n):
        sim.step(delta[k])
    model_us = (time.perf_counter() - t0) / n * 1e6
    return p, traj.t[1:], traj.x[1:], traj.y[1:], delta, model_us


def bench_log(p, t, x, y, d, folder: Path, k: int, sends_per_log: int = 2):
    clock = SimClock()
    extra_names = ["rc/ch1_us", "rc/ch2_us", "rc/ch3_us", "rc/ch4_us", "link/rx_bad"]
    per_call = np.empty(t.size)
    t_start = time.perf_counter()
    rec = Recorder(folder / f"log{k}_{sends_per_log}.rrd", params=p, clock=clock, sends_per_log=sends_per_log)
    t_open = time.perf_counter() - t_start
    tick = time.perf_counter
    for i in range(t.size):
        clock.t = t[i]
        extra = {name: 1500.0 + j for j, name in enumerate(extra_names)}
        a = tick()
        rec.log(t[i], x[i], y[i], d[i], extra=extra)
        per_call[i] = tick() - a
    a = tick()
    rec.close()
    t_close = tick() - a
    blocks = rec.blocks_sent
    return per_call, blocks, t_open, t_close


def bench_block(p, t, x, y, d, folder: Path, k: int) -> float:
    a = time.perf_counter()
    with Recorder(folder / f"block{k}.rrd", params=p) as rec:
        rec.log_block(t, x, y, d)
    return (time.perf_counter() - a) / t.size * 1e6


def bench_rr_log(t, x, folder: Path, n: int) -> float:
    """Per-sample rr.log of the same scalar entities (the way not to do it), us per step."""
    st = rr.RecordingStream("bench", recording_id="rrlog")
    st.set_log_time_enabled(False)
    st.save(str(folder / "rrlog.rrd"))
    paths = list(SERIES)
    a = time.perf_counter()
    for i in range(n):
        st.set_time("sim_time", duration=t[i])
        for path in paths:
            st.log(path, rr.Scalars(x[i, :1]))
    st.flush()
    us = (time.perf_counter() - a) / n * 1e6
    st.disconnect()
    return us


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="sim seconds per repeat (default 10)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    p, t, x, y, d, model_us = make_run(args.seconds)
    per_step, p50, p99, worst, p99_0, worst_0, blk_row, opens, closes = ([] for _ in range(9))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for k in range(args.repeats):
            per_call, blocks, t_open, t_close = bench_log(p, t, x, y, d, folder, k)
            per_step.append(per_call.mean() * 1e6)
            p50.append(np.median(per_call) * 1e6)
            p99.append(np.percentile(per_call, 99) * 1e6)
            worst.append(per_call.max() * 1e3)
            at_once, _, _, _ = bench_log(p, t, x, y, d, folder, k, sends_per_log=0)
            p99_0.append(np.percentile(at_once, 99) * 1e6)
            worst_0.append(at_once.max() * 1e3)
            blk_row.append(bench_block(p, t, x, y, d, folder, k))
            opens.append(t_open * 1e3)
            closes.append(t_close * 1e3)
        rrlog = bench_rr_log(t, x, folder, min(t.size, 250))
        size_mb = (folder / "log0_2.rrd").stat().st_size / 1e6
    med = float(np.median(per_step))
    print(f"recording benchmark: {t.size} frames of {STEP_S * 1e3:.0f} ms ({args.seconds:g} s sim), "
          f"{len(SERIES)} series + 2 transforms + 5 extra channels, {args.repeats} repeats (medians)")
    print(f"  Recorder.log per step (amortised):  {med:8.1f} us   = {med / (STEP_S * 1e6) * 100:5.2f} % of the "
          f"4 ms budget (target <= 10 %)")
    print(f"  single log() call, sends spread 2 per call:  median {np.median(p50):.1f} us, "
          f"p99 {np.median(p99):.0f} us, max {np.median(worst):.2f} ms")
    print(f"  single log() call, block sent at once:       p99 {np.median(p99_0):.0f} us, "
          f"max {np.median(worst_0):.2f} ms")
    print(f"  log_block per row (replay path):    {np.median(blk_row):8.2f} us")
    print(f"  open / close of a recording:        {np.median(opens):8.1f} ms / {np.median(closes):.1f} ms")
    print(f"  model step (averaged flybar), scale:{model_us:8.2f} us   -> logging / model = {med / model_us:.1f}x")
    print(f"  per-sample rr.log, same series:     {rrlog:8.1f} us   -> buffered send_columns is "
          f"{rrlog / med:.1f}x cheaper")
    print(f"  file size: {size_mb:.2f} MB for {args.seconds:g} s ({size_mb / args.seconds * 60:.1f} MB per minute)")


if __name__ == "__main__":
    main()
