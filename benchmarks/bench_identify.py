"""Benchmark and study figures for heli_sitl.sysid (docs/sysid.md).

    .venv/bin/python benchmarks/bench_identify.py            # timing + 10-seed study + Table II + coupled
    .venv/bin/python benchmarks/bench_identify.py --quick    # timing only

Timing: identifying one 40 s, 50 Hz session (both structures; and each alone), median of repeats, against
the 1 s target. Study: 10 seeds x 40 s per axis, mean / std / worst error against the sim's values.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from heli_sitl.params import load_params
from heli_sitl.testing.experiments import stand_session
from heli_sitl.sysid.pipeline import identify, identify_flybar, identify_paper
from heli_sitl.testing.study import bias_decomposition, coupled_check, loop_study, recovery, summarise, table2


def _median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def timing(p, repeats=7):
    print("## identification time, one 40 s session (2000 samples), median of", repeats)
    print("| axis | both structures [s] | paper [s] | flybar [s] | target [s] | ratio to target |")
    print("|---|---|---|---|---|---|")
    for axis in ("roll", "pitch", "yaw", "heave"):
        s = stand_session(p, axis, 40.0, np.random.default_rng(0))
        identify(axis, s.u, s.y_meas, p)        # warm-up (imports, caches)
        tb = _median_time(lambda: identify(axis, s.u, s.y_meas, p), repeats)
        tp = _median_time(lambda: identify_paper(axis, s.u, s.y_meas, p), repeats)
        tf = _median_time(lambda: identify_flybar(axis, s.u, s.y_meas, p), repeats)
        print(f"| {axis} | {tb:.3f} | {tp:.4f} | {tf:.3f} | 1.0 | {tb / 1.0:.3f} |")
    s = stand_session(p, "roll", 40.0, np.random.default_rng(0))
    ts = _median_time(lambda: stand_session(p, "roll", 40.0, np.random.default_rng(0)), 3)
    print(f"\nflying one 40 s roll stand session in the sim (pilot in the loop, averaged flybar, dt 4 ms): {ts:.3f} s")


def _table(summ):
    print("| axis/structure | value | mean | std | truth | mean err | worst err |")
    print("|---|---|---|---|---|---|---|")
    for key, e in summ.items():
        for k, v in e.items():
            if not isinstance(v, dict) or not np.isfinite(v["mean"]):
                continue
            t = v["truth"]
            if t:
                print(f"| {key} | {k} | {v['mean']:.4g} | {v['std']:.3g} | {t:.4g} | {100 * v['mean_rel_err']:+.1f}% | "
                      f"{100 * v['max_rel_err']:.1f}% |")
            else:
                print(f"| {key} | {k} | {v['mean']:.4g} | {v['std']:.3g} | 0 | {v['mean']:+.3g} | {v['max_abs_err']:.3g} |")
    print("\n| axis/structure | rms, x0 from 50 points | rms, x0 over all points |")
    print("|---|---|---|")
    for key, e in summ.items():
        k = 1.0 if key.startswith("heave") else 180 / np.pi
        u = "m" if key.startswith("heave") else "deg"
        print(f"| {key} | {e['rms_mean'] * k:.3g} {u} | {e['rms_all_mean'] * k:.3g} {u} |")


def study(p):
    t0 = time.perf_counter()
    rows, first = recovery(p, ("roll", "pitch", "yaw", "heave"), range(10))
    print(f"\n## recovery, 10 seeds x 40 s per axis ({time.perf_counter() - t0:.1f} s)")
    _table(summarise(rows))
    for axis in ("roll", "pitch"):
        d = bias_decomposition(p, axis, seed=0)
        print(f"\n## bias decomposition, {axis}, seed 0 (truth: gain {d['truth']['gain']:.4g}, pole "
              f"{d['truth']['pole_per_s']:.4g}, I {d['truth']['inertia']:.4g})")
        print("| variant | gain | pole | I from gain | I from pole | I mean |")
        print("|---|---|---|---|---|---|")
        for k in ("paper", "arx_matched", "arx_matched_true", "oe2_true"):
            v = d[k]
            print(f"| {k} | {v['gain']:.4g} | {v['pole_per_s']:.4g} | {v['inertia_from_gain']:.4g} | "
                  f"{v['inertia_from_pole']:.4g} | {v['inertia_mean']:.4g} |")
        v = d["flybar"]
        print(f"| flybar | {v['gain']:.4g} | - | {v['inertia_from_gain']:.4g} | {v['inertia_from_a0']:.4g} (a0) | - |")
    t0 = time.perf_counter()
    ls = loop_study(p)
    print(f"\n## closed-loop contribution: inertia error, mean +- std over 5 seeds ({time.perf_counter() - t0:.1f} s)")
    print("| axis | loop | paper structure | flybar-aware |")
    print("|---|---|---|---|")
    for ax, d in ls.items():
        for loop, v in d.items():
            print(f"| {ax} | {loop} | {100 * v['paper'][0]:+.1f}% +- {100 * v['paper'][1]:.1f}% | "
                  f"{100 * v['flybar'][0]:+.1f}% +- {100 * v['flybar'][1]:.1f}% |")
    models = {a: first[a][1] for a in ("roll", "pitch")}
    rms, _, _ = coupled_check(p, models, seed=0)
    print("\n## coupled check (Fig. 13), seed 0, 40 s")
    print("| axis | structure | rms, x0 from 50 points | rms, x0 and input offset over all points |")
    print("|---|---|---|---|")
    for ax, d in rms.items():
        for st, v in d.items():
            print(f"| {ax} | {st} | {np.degrees(v['rms']):.3g} deg | {np.degrees(v['rms_all']):.3g} deg |")
    t0 = time.perf_counter()
    t2 = []
    for axis in ("roll", "pitch", "yaw", "heave"):
        t2 += table2(p, axis, seed=100)
    print(f"\n## Table II: one 10-minute session per axis split into ten 60 s sections ({time.perf_counter() - t0:.1f} s)")
    _table(summarise(t2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="timing only")
    args = ap.parse_args(argv)
    p = load_params()
    timing(p)
    if not args.quick:
        study(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
