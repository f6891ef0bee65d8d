"""Withheld-effect benchmark of the gap diagnosis (issue 6, point 6; docs/gap.md).

Flies the model with none, one or two withheld effects (heli_sitl.gap.generator: forms written apart from the
candidate library) on stands and in free flight under the built-in pilot, with sensor noise, writes flight-log v1
files, diagnoses each with the effects withheld, and prints:
  the confusion matrix (true effect x first named effect), top-1 accuracy over single-effect logs, the rate at
  which both effects of two-effect logs are named, the median held-out shrink where an effect is present
  (raw rms and gap-above-noise), the false-claim rate on effect-free logs, the mean number of effects named,
  and the time to diagnose a 10-minute 50 Hz log.
A name counts as right when the true effect is in the first named group and, if that group holds more than one
effect, the ambiguity is flagged (it always is: groups are built from flagged ties).

    .venv/bin/python benchmarks/bench_gap.py [--seeds 5] [--jobs 2] [--scheduler tcp://HOST:8786] [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

PAIRS = ((("servo_bandwidth", "wind"), "free"), (("sensor_bias", "fuselage_drag"), "free"),
         (("ground_effect", "servo_delay"), "free"), (("cross_coupling", "param_off"), "roll"))


def one(job):
    from heli_sitl.gap.data import GapData
    from heli_sitl.gap.diagnose import diagnose
    from heli_sitl.gap.generator import generate
    from heli_sitl.logs.flightlog import read_flight_log
    from heli_sitl.params import load_params
    effects, stand, seed, dur, folder = job
    g = generate(list(effects), stand=stand, seed=seed, duration_s=dur)
    name = f"{'+'.join(effects) or 'none'}_{stand}_{seed}.csv"
    path = g.write(Path(folder) / name)
    log = read_flight_log(path)               # the diagnosis sees only the file
    data = GapData.from_log(log)
    t0 = time.perf_counter()
    dg = diagnose(data, load_params())
    dt = time.perf_counter() - t0
    return {"effects": list(effects), "stand": stand, "seed": seed, "verdict": dg.verdict, "named": dg.named,
            "groups": dg.groups, "ambiguous": [[a, b] for a, b, _ in dg.ambiguous], "shrink": dg.shrink_pct,
            "gap_shrink": dg.gap_shrink_pct, "seg": dg.seg_len_s, "time_s": dt,
            "fits": [(f.candidate, f.theta.tolist()) for f in dg.accepted]}


def correct_top(r) -> bool:
    if not r["effects"]:
        return r["verdict"] in ("no effect", "unexplained")
    if not r["groups"]:
        return False
    return r["effects"][0] in r["groups"][0] if len(r["effects"]) == 1 else False


def correct_structural(r) -> bool:
    """The narrowest reading of issue 6, point 7: the first name is the truth, or the first group is exactly a
    structural pair the data cannot separate (servo delay / sensor latency, offset / bias, compliance / a
    parameter re-fit) and holds the truth."""
    from heli_sitl.gap.candidates import STRUCTURAL_PAIRS
    if len(r["effects"]) != 1 or not r["groups"]:
        return False
    g = r["groups"][0]
    return g[0] == r["effects"][0] or (r["effects"][0] in g and set(g) in STRUCTURAL_PAIRS)


def both_named(r) -> bool:
    return all(e in r["named"] for e in r["effects"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2, help="LocalCluster worker processes")
    ap.add_argument("--scheduler", help="a running Dask scheduler (tcp://HOST:8786) instead of a LocalCluster")
    ap.add_argument("--quick", action="store_true", help="one seed, short logs, no 10-minute timing")
    ap.add_argument("--out", help="folder for the logs and results.json (default: a temporary folder)")
    ap.add_argument("--only", help="comma-separated effect labels")
    args = ap.parse_args(argv)
    from heli_sitl.gap.generator import EFFECT_CLASSES
    seeds = range(1 if args.quick else args.seeds)
    d_stand, d_free = (30.0, 40.0) if args.quick else (40.0, 60.0)
    folder = Path(args.out or tempfile.mkdtemp(prefix="bench_gap_"))
    folder.mkdir(parents=True, exist_ok=True)
    labels = list(EFFECT_CLASSES) if not args.only else args.only.split(",")
    jobs = []
    for s in seeds:
        for lbl in labels:
            cls = EFFECT_CLASSES[lbl]
            stands = [st for st in cls.stands if st != "free"]
            if stands:
                jobs.append(((lbl,), stands[s % len(stands)], 100 + s, d_stand, str(folder)))
            jobs.append(((lbl,), "free", 200 + s, d_free, str(folder)))
        if not args.only:
            jobs.append(((), ("roll", "pitch", "yaw", "heave")[s % 4], 300 + s, d_stand, str(folder)))
            jobs.append(((), "free", 400 + s, d_free, str(folder)))
            for pair, st in PAIRS:
                jobs.append((pair, st, 500 + s, d_free if st == "free" else d_stand, str(folder)))
    t0 = time.perf_counter()
    from heli_sitl.sweep_dask import map_in_order     # one Dask task per log (docs/scale.md)
    results = map_in_order(one, jobs, scheduler=args.scheduler, n_workers=args.jobs)
    wall = time.perf_counter() - t0
    single = [r for r in results if len(r["effects"]) == 1]
    none = [r for r in results if not r["effects"]]
    pairs = [r for r in results if len(r["effects"]) == 2]
    # confusion matrix: true x first named group's first effect
    names = labels + ["none/unexplained"]
    conf = {t: {} for t in labels}
    for r in single:
        top = r["groups"][0][0] if r["groups"] else "none/unexplained"
        conf[r["effects"][0]][top] = conf[r["effects"][0]].get(top, 0) + 1
    print(f"{len(results)} logs in {wall:.0f} s ({args.jobs} workers)\n")
    print("confusion (rows: true effect; columns: first named; '*' marks a flagged ambiguous group)")
    col = sorted({c for row in conf.values() for c in row}, key=lambda c: names.index(c) if c in names else 99)
    print(f"{'':20s}" + "".join(f"{c[:9]:>10s}" for c in col))
    for t in labels:
        print(f"{t:20s}" + "".join(f"{conf[t].get(c, 0):>10d}" for c in col))
    print("\nper true effect: top-1 right / logs (stand, free)")
    for t in labels:
        rs = [r for r in single if r["effects"][0] == t]
        st = [r for r in rs if r["stand"] != "free"]
        fr = [r for r in rs if r["stand"] == "free"]
        amb = sum(1 for r in rs if correct_top(r) and len(r["groups"][0]) > 1)
        print(f"  {t:20s} stand {sum(map(correct_top, st))}/{len(st)}  free {sum(map(correct_top, fr))}/{len(fr)}"
              f"  (of the right ones, {amb} as a flagged ambiguous group)")
    top1 = np.mean([correct_top(r) for r in single]) if single else float("nan")
    shr = [r["shrink"] for r in single + pairs]
    gshr = [r["gap_shrink"] for r in single + pairs]
    false_claim = np.mean([not correct_top(r) for r in none]) if none else float("nan")
    strict = np.mean([bool(r["groups"]) and r["groups"][0][0] == r["effects"][0] for r in single]) if single \
        else float("nan")
    alone = np.mean([bool(r["groups"]) and r["groups"][0] == [r["effects"][0]] for r in single]) if single \
        else float("nan")
    struct = np.mean([correct_structural(r) for r in single]) if single else float("nan")
    print(f"\ntop-1 accuracy (single effect, {len(single)} logs): {100 * top1:.1f}% (true effect in the first named "
          f"group, ambiguity flagged); first name = truth, or a structural pair holding it: {100 * struct:.1f}%; "
          f"first name = truth: {100 * strict:.1f}%; named alone: {100 * alone:.1f}%")
    if pairs:
        print(f"two-effect logs: both named in {sum(map(both_named, pairs))}/{len(pairs)}")
    print(f"median held-out rms shrink where an effect is present: {np.median(shr):.1f}% "
          f"(gap above the noise floor: {np.median(gshr):.1f}%)")
    if none:
        print(f"effect-free logs: 'no effect' or 'unexplained' on {100 * (1 - false_claim):.1f}% "
              f"({len(none)} logs; false-claim rate {100 * false_claim:.1f}%)")
    print(f"mean effects named per effect log: {np.mean([len(r['named']) for r in single + pairs]):.2f}")
    print(f"median diagnosis time per log: {np.median([r['time_s'] for r in results]):.1f} s")
    (folder / "results.json").write_text(json.dumps(results, indent=1))
    if not args.quick:
        from heli_sitl.gap.data import GapData
        from heli_sitl.gap.diagnose import diagnose
        from heli_sitl.gap.generator import generate
        from heli_sitl.params import load_params
        g = generate(["wind"], stand="free", seed=7, duration_s=600.0)
        data = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free")
        t0 = time.perf_counter()
        dg = diagnose(data, load_params())
        print(f"10-minute 50 Hz free-flight log ({len(g.t_s)} rows): diagnosed in {time.perf_counter() - t0:.1f} s "
              f"-> {dg.named} (shrink {dg.shrink_pct:.1f}%)")
    print(f"results: {folder / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
