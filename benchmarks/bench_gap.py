"""Withheld-effect benchmark of the gap diagnosis (docs/gap.md, "The withheld-effect benchmark").

Flies the model with none, one or two withheld effects (heli_sitl.testing.generator: forms written apart from the
candidate library) on stands and in free flight under the built-in pilot, with sensor noise, writes flight-log v1
files, diagnoses each with the effects withheld, and prints:
  the confusion matrix (true effect x first named effect), top-1 accuracy over single-effect logs, the rate at
  which both effects of two-effect logs are named, the median held-out shrink where an effect is present
  (raw rms and gap-above-noise), the false-claim rate on effect-free logs, the mean number of effects named,
  and the time to diagnose a 10-minute 50 Hz log.
A name counts as right when the true effect is in the first named group and, if that group holds more than one
effect, the ambiguity is flagged (it always is: groups are built from flagged ties).

    .venv/bin/python benchmarks/bench_gap.py [--half tuning|report|report2|report3|report4|report5]
        [--source heli|truth2|both] [--noise low,high] [--seeds 5] [--jobs 2] [--scheduler tcp://HOST:8786]
        [--quick] [--out DIR] [--report-cost N] [--only EFFECTS] [--stand STANDS] [--seed K,...]

Subsets: --source, --noise, --only (effect labels; 'none'), --stand and --seed (seed numbers within the half)
filter the jobs, so one kind of log can be re-run alone (e.g. --source heli --noise high --stand free --seed 0).

Two truth sources: heli_sitl.testing.generator (heli_sitl's own model with withheld effects) and benchmarks.truth2
(the paper written apart, other model forms and effect forms). Seeds are split: the tuning half (seeds 0..) is the
only one thresholds may be tuned on; the fresh report half (seeds 5000.., --half report5) gives the quoted figures;
the earlier report halves (1000.., 2000.., 3000.., 4000..) have been looked at and are kept for their history
(docs/gap.md).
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

from heli_sitl.gap.kinds import Verdict  # noqa: E402

PAIRS = ((("servo_bandwidth", "wind"), "free"), (("sensor_bias", "fuselage_drag"), "free"),
         (("ground_effect", "servo_delay"), "free"), (("cross_coupling", "param_off"), "roll"))


NOISE_SCALE = {"low": 1.0, "high": 2.0 / 0.3}   # heli_sitl generator: 0.3 deg -> the paper's 2 deg
# disjoint seed ranges: tune on "tuning" only. "report" (1000..) was run twice and its misses are listed in
# docs/gap.md, so it is no longer unseen; nor are "report2" (2000..) and "report3" (3000..), reported once each;
# "report4" (4000..), reported once, neither; "report5" (5000..) is the fresh report half (docs/gap.md, "The split")
HALF_SEED = {"tuning": 0, "report": 1000, "report2": 2000, "report3": 3000, "report4": 4000, "report5": 5000}


def one(job):
    from heli_sitl.gap.data import GapData, GapInputError
    from heli_sitl.gap.diagnose import diagnose
    from heli_sitl.logs.flightlog import read_flight_log
    from heli_sitl.params import load_params
    source, effects, stand, seed, dur, noise, folder = job
    if source == "truth2":
        from benchmarks.truth2 import EFFECT_CLASS, generate as generate2
        g = generate2(list(effects), stand=stand, seed=seed, duration_s=dur, noise=noise)
        classes = [EFFECT_CLASS[e] for e in effects]
    else:
        from heli_sitl.testing.generator import generate
        g = generate(list(effects), stand=stand, seed=seed, duration_s=dur, noise_scale=NOISE_SCALE[noise])
        classes = list(effects)
    name = f"{source}_{'+'.join(effects) or 'none'}_{stand}_{noise}_{seed}.csv"
    path = g.write(Path(folder) / name)
    log = read_flight_log(path)               # the diagnosis sees only the file
    data = GapData.from_log(log)
    t0 = time.perf_counter()
    base = {"source": source, "labels": list(effects), "effects": classes, "stand": stand, "seed": seed,
            "noise": noise, "truth": json.loads(json.dumps(g.truth, default=float))}
    try:
        dg = diagnose(data, load_params())
    except GapInputError as exc:              # e.g. a log on its skids throughout: refused, counted as a miss
        return {**base, "verdict": "refused", "answer": f"refused: {exc}", "named": [], "groups": [],
                "ambiguous": [], "shrink": 0.0, "gap_shrink": 0.0, "remaining_gap": 100.0, "seg": None,
                "time_s": time.perf_counter() - t0, "fits": [], "named_at_bound": [], "detectable": {},
                "nominal_over_floor": float("nan"), "contact_segments": 0}
    dt = time.perf_counter() - t0
    return {**base, "verdict": str(Verdict(dg.verdict)), "answer": dg.answer, "named": dg.named,
            "groups": dg.groups, "ambiguous": [[a, b] for a, b, _ in dg.ambiguous], "shrink": dg.shrink_pct,
            "gap_shrink": dg.gap_shrink_pct, "remaining_gap": dg.remaining_gap_pct, "seg": dg.seg_len_s,
            "time_s": dt, "fits": [(f.candidate, f.theta.tolist()) for f in dg.accepted],
            "named_at_bound": [f.candidate for f in dg.accepted if f.at_bound], "detectable": dg.detectable,
            "nominal_over_floor": dg.test_cost_nominal / max(dg.noise_ms * dg.n_test_obs, 1e-12),
            "contact_segments": len(dg.contact_t0_s), "contact_rows": dg.contact_rows}


def log_name(r) -> str:
    return f"{r['source']}_{'+'.join(r['labels']) or 'none'}_{r['stand']}_{r['noise']}_{r['seed']}"


def run_pool(fn, jobs, workers: int, scheduler: str | None = None, keep: Path | None = None) -> list:
    """Run fn over jobs, results in job order: one Dask task per log (docs/scale.md). With `keep`, each result
    is also written to keep/<log>.json as it arrives, so a run cut off part-way leaves what finished
    (`--score DIR` scores such a folder)."""
    from heli_sitl.sweep_dask import map_in_order

    def save(res):
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            (keep / (log_name(res) + ".json")).write_text(json.dumps(res, default=float))
    return map_in_order(fn, jobs, scheduler=scheduler, n_workers=workers, progress=save)


def seed_major(jobs) -> list:
    """The jobs ordered by seed index within the half (stable otherwise): whole seeds of every source and
    noise level finish first, so a run cut off part-way still has whole seeds (the schedule hands each worker
    one task at a time, in submission order)."""
    return sorted(jobs, key=lambda j: j[3] % 100)


def heli_jobs(seeds, noises, d_stand, d_free, folder, only=None, pairs=True):
    from heli_sitl.testing.generator import EFFECT_CLASSES
    labels = [lb for lb in (only or EFFECT_CLASSES) if lb in EFFECT_CLASSES]   # --only may name the other source's
    want_none = not only or "none" in only
    jobs = []
    for noise in noises:
        for s in seeds:
            for lbl in labels:
                stands = [st for st in EFFECT_CLASSES[lbl].stands if st != "free"]
                if stands:
                    jobs.append(("heli", (lbl,), stands[s % len(stands)], 100 + s, d_stand, noise, folder))
                jobs.append(("heli", (lbl,), "free", 200 + s, d_free, noise, folder))
            if want_none:
                jobs.append(("heli", (), ("roll", "pitch", "yaw", "heave")[s % 4], 300 + s, d_stand, noise, folder))
                jobs.append(("heli", (), "free", 400 + s, d_free, noise, folder))
            if not only:
                if pairs:
                    for pair, st in PAIRS:
                        jobs.append(("heli", pair, st, 500 + s, d_free if st == "free" else d_stand, noise, folder))
    return jobs


def truth2_jobs(seeds, noises, d_stand, d_free, folder, only=None):
    from benchmarks.truth2 import EFFECT_CLASS, EFFECT_STANDS
    labels = [lb for lb in (only or EFFECT_CLASS) if lb in EFFECT_CLASS]
    want_none = not only or "none" in only
    jobs = []
    for noise in noises:
        for s in seeds:
            for lbl in labels:
                stands = [st for st in EFFECT_STANDS[lbl] if st != "free"]
                if stands:
                    jobs.append(("truth2", (lbl,), stands[s % len(stands)], 600 + s, d_stand, noise, folder))
                if "free" in EFFECT_STANDS[lbl]:
                    jobs.append(("truth2", (lbl,), "free", 700 + s, d_free, noise, folder))
            if want_none:
                jobs.append(("truth2", (), ("roll", "pitch", "yaw")[s % 3], 800 + s, d_stand, noise, folder))
                jobs.append(("truth2", (), "free", 900 + s, d_free, noise, folder))
    return jobs


def correct_top(r) -> bool:
    if not r["effects"]:
        return r["verdict"] in (Verdict.NO_EFFECT, Verdict.UNEXPLAINED)
    if not r["groups"]:
        return False
    return r["effects"][0] in r["groups"][0] if len(r["effects"]) == 1 else False


def correct_structural(r) -> bool:
    """The narrowest reading of the group rule: the first name is the truth, or the first group is exactly a
    structural pair the data cannot separate (servo delay / sensor latency, offset / bias, compliance / a
    parameter re-fit) and holds the truth."""
    from heli_sitl.gap.candidates import STRUCTURAL_PAIRS
    if len(r["effects"]) != 1 or not r["groups"]:
        return False
    g = r["groups"][0]
    return g[0] == r["effects"][0] or (r["effects"][0] in g and set(g) in STRUCTURAL_PAIRS)


def both_named(r) -> bool:
    return all(e in r["named"] for e in r["effects"])


def figures(rs) -> dict:
    """The acceptance readings of one set of results: group rule, strict, false claims, gap shrink, bounds."""
    single = [r for r in rs if len(r["effects"]) == 1]
    none = [r for r in rs if not r["effects"]]
    pairs = [r for r in rs if len(r["effects"]) == 2]
    eff = single + pairs
    f = {"logs": len(rs), "single": len(single), "free_of_effects": len(none)}
    f["group_rule"] = 100 * np.mean([correct_top(r) for r in single]) if single else float("nan")
    f["strict"] = (100 * np.mean([bool(r["groups"]) and r["groups"][0][0] == r["effects"][0] for r in single])
                   if single else float("nan"))
    # the same with servo delay and sensor latency read as one class: the diagnosis always names them together
    # and their order is a stated convention, not the data's (docs/gap.md, "Honest groups"); printed apart
    pair = {"servo_delay", "sensor_latency"}
    f["strict_pair"] = (100 * np.mean([bool(r["groups"]) and (r["groups"][0][0] == r["effects"][0] or (
        {r["groups"][0][0], r["effects"][0]} <= pair)) for r in single]) if single else float("nan"))
    f["false_claims"] = sum(1 for r in none if r["verdict"] == Verdict.EFFECT)
    f["gap_shrink_median"] = float(np.median([r["gap_shrink"] for r in eff])) if eff else float("nan")
    f["shrink_median"] = float(np.median([r["shrink"] for r in eff])) if eff else float("nan")
    f["named_at_bound"] = sum(len(r["named_at_bound"]) for r in rs)
    # the low-SNR reading, apart from the raw figures: a "no effect" whose stated detectable size is verified above
    # the true effect's counts as right (benchmarks/truth2/lowsnr.py; docs/gap.md)
    from benchmarks.truth2.lowsnr import credited
    f["credited"] = sum(1 for r in single if not correct_top(r) and credited(r))
    f["group_rule_credited"] = (100 * np.mean([correct_top(r) or credited(r) for r in single])
                                if single else float("nan"))
    f["strict_credited"] = (100 * np.mean([(bool(r["groups"]) and r["groups"][0][0] == r["effects"][0])
                                           or credited(r) for r in single]) if single else float("nan"))
    f["both_named"] = f"{sum(map(both_named, pairs))}/{len(pairs)}" if pairs else ""
    f["stand"] = (f"{sum(correct_top(r) for r in single if r['stand'] != 'free')}/"
                  f"{sum(1 for r in single if r['stand'] != 'free')}")
    f["free"] = f"{sum(correct_top(r) for r in single if r['stand'] == 'free')}/" \
                f"{sum(1 for r in single if r['stand'] == 'free')}"
    return f


def print_confusion(single, labels_of):
    labels = sorted({r["effects"][0] for r in single})
    conf = {t: {} for t in labels}
    for r in single:
        top = r["groups"][0][0] if r["groups"] else r["verdict"]
        conf[r["effects"][0]][top] = conf[r["effects"][0]].get(top, 0) + 1
    col = sorted({c for row in conf.values() for c in row})
    print(f"{'':20s}" + "".join(f"{c[:9]:>10s}" for c in col))
    for t in labels:
        print(f"{t:20s}" + "".join(f"{conf[t].get(c, 0):>10d}" for c in col))


def print_figures(results, noises) -> None:
    """The per source and noise level figures, the confusion matrix and the false claims of a set of results."""
    for src in ("heli", "truth2"):
        for noise in noises:
            rs = [r for r in results if r["source"] == src and r["noise"] == noise]
            if not rs:
                continue
            f = figures(rs)
            print(f"== source {src}, noise {noise}: {f['logs']} logs ==")
            print(f"  group rule (truth in the first named group): {f['group_rule']:.1f}% "
                  f"(stand {f['stand']}, free {f['free']})")
            print(f"  strict (first name = truth's class): {f['strict']:.1f}%")
            print(f"  strict, apart, servo delay and sensor latency read as one class (always named together, "
                  f"in a stated order): {f['strict_pair']:.1f}%")
            print(f"  low-SNR reading, apart (a 'no effect' credited when its stated detectable size is above the "
                  f"true effect's): group rule {f['group_rule_credited']:.1f}%, strict {f['strict_credited']:.1f}% "
                  f"({f['credited']} credited)")
            print(f"  false claims on effect-free logs: {f['false_claims']}/{f['free_of_effects']}")
            print(f"  median gap-above-noise shrink, effect present: {f['gap_shrink_median']:.1f}% "
                  f"(raw rms {f['shrink_median']:.1f}%)")
            print(f"  named effects with a parameter at a search bound: {f['named_at_bound']}")
            touched = [r for r in rs if r.get("contact_segments", 0)]
            if touched:
                print(f"  logs with segments cut at a ground contact: {len(touched)} "
                      f"({sum(r['contact_segments'] for r in touched)} segments, "
                      f"{sum(r.get('contact_rows', 0) for r in touched)} scored rows left out)")
            if f["both_named"]:
                print(f"  two-effect logs, both named: {f['both_named']}")
            single = [r for r in rs if len(r["effects"]) == 1]
            if single:
                print_confusion(single, None)
            for r in rs:
                if not r["effects"] and r["verdict"] == Verdict.EFFECT:
                    print(f"  FALSE CLAIM {r['stand']} seed {r['seed']}: {r['answer']}")
            print()
    allr = figures(results)
    print(f"all: group rule {allr['group_rule']:.1f}%, strict {allr['strict']:.1f}%, false claims "
          f"{allr['false_claims']}/{allr['free_of_effects']}, median gap shrink {allr['gap_shrink_median']:.1f}%")
    print(f"median diagnosis time per log: {np.median([r['time_s'] for r in results]):.1f} s")


SAME_KEYS = ("verdict", "answer", "named", "groups", "ambiguous", "fits", "named_at_bound", "gap_shrink", "shrink",
             "remaining_gap", "detectable", "seg", "nominal_over_floor")


def same_as(results, other: Path) -> int:
    """Compare each log's diagnosis with the one a run left in other/results (a change meant not to move any
    diagnosis: the same verdict, names, groups, ambiguity, fitted values, shrinks, detectable sizes). Prints
    every difference; returns how many logs differ."""
    n_diff, n_seen = 0, 0
    for r in results:
        f = other / "results" / (log_name(r) + ".json")
        if not f.exists():
            print(f"  same-as: {log_name(r)} not in {other}")
            continue
        o = json.loads(f.read_text())
        n_seen += 1
        a = json.loads(json.dumps({k: r[k] for k in SAME_KEYS}, default=float))
        diff = [k for k in SAME_KEYS if a[k] != o.get(k)]
        if diff:
            n_diff += 1
            print(f"  same-as: {log_name(r)} differs in {', '.join(diff)}")
    print(f"same-as {other}: {n_seen - n_diff}/{n_seen} logs give the same diagnosis")
    return n_diff


def score_folder(folder: Path) -> int:
    """Score the per-log results a run (perhaps cut off) left in folder/results: which seeds are whole per
    source and noise level, and the figures over the whole seeds only."""
    files = sorted((folder / "results").glob("*.json")) if (folder / "results").is_dir() else []
    if not files:
        print(f"bench_gap: no per-log results under {folder / 'results'}", file=sys.stderr)
        return 2
    results = [json.loads(f.read_text()) for f in files]

    def half_seed(r):      # generator seeds are 100 * kind + the seed within the half (1000 + ... in the report)
        return r["seed"] - r["seed"] % 1000 + r["seed"] % 100 if r["seed"] >= 1000 else r["seed"] % 100
    have: dict = {}
    for r in results:
        have.setdefault((r["source"], r["noise"], half_seed(r)), []).append(r)
    want = {key: len(heli_jobs([key[2]], [key[1]], 0, 0, "", pairs=False) if key[0] == "heli"
                     else truth2_jobs([key[2]], [key[1]], 0, 0, "")) for key in have}
    whole = {key for key, n in want.items() if len(have.get(key, [])) >= n}
    for key in sorted(have):
        print(f"  {key[0]} {key[1]} seed {key[2]}: {len(have[key])}/{want[key]} logs"
              f"{'' if key in whole else ' (partial: left out)'}")
    kept = [r for key in sorted(whole) for r in have[key]]
    noises = sorted({r["noise"] for r in kept}, key=lambda n: list(NOISE_SCALE).index(n))
    print(f"scored: {len(kept)} logs of whole seeds\n")
    print_figures(kept, noises)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2, help="LocalCluster worker processes")
    ap.add_argument("--scheduler", help="a running Dask scheduler (tcp://HOST:8786) instead of a LocalCluster")
    ap.add_argument("--half", choices=tuple(HALF_SEED), default="tuning",
                    help="seed half: tune on 'tuning' only; 'report5' (seeds 5000..) is for the figures quoted, "
                         "'report4' (4000..), 'report3' (3000..), 'report2' (2000..) and 'report' (1000..) earlier "
                         "report halves, seen (docs/gap.md)")
    ap.add_argument("--source", choices=("heli", "truth2", "both"), default="both")
    ap.add_argument("--noise", default="low,high", help="comma-separated: low (0.3 deg), high (2 deg)")
    ap.add_argument("--quick", action="store_true", help="short logs, no pairs, no 10-minute timing")
    ap.add_argument("--no-pairs", action="store_true")
    ap.add_argument("--out", help="folder for the logs and results.json (default: a temporary folder)")
    ap.add_argument("--only", help="comma-separated effect labels (of the chosen source); 'none': effect-free logs")
    ap.add_argument("--stand", help="comma-separated stands to keep (free, roll, pitch, yaw, heave): a subset")
    ap.add_argument("--seed", help="comma-separated seed numbers within the half (0 .. --seeds-1) to keep: a subset "
                                   "(e.g. --seed 1,3 runs the second and fourth seed of every job kind)")
    ap.add_argument("--report-cost", type=int, default=0, metavar="N",
                    help="also time the report (matplotlib) against the diagnosis on N logs")
    ap.add_argument("--score", metavar="DIR", help="only score the per-log results a run left in DIR/results "
                                                   "(whole seeds per source and noise level)")
    ap.add_argument("--same-as", metavar="DIR", help="after the run, compare every log's diagnosis with the one "
                                                    "a run left in DIR/results (exit 1 when any differs)")
    args = ap.parse_args(argv)
    if args.score:
        return score_folder(Path(args.score))
    noises = [n for n in args.noise.split(",") if n]
    for n in noises:
        if n not in NOISE_SCALE:
            print(f"bench_gap: unknown noise level {n!r} (low, high)", file=sys.stderr)
            return 2
    base = HALF_SEED[args.half]
    seeds = [base + s for s in range(args.seeds)]
    if args.seed:
        try:
            keep = sorted({int(v) for v in args.seed.split(",") if v.strip()})
        except ValueError:
            print(f"bench_gap: --seed takes comma-separated integers, got {args.seed!r}", file=sys.stderr)
            return 2
        seeds = [base + s for s in keep]
    stands = None
    if args.stand:
        stands = {v for v in args.stand.split(",") if v}
        bad = stands - {"free", "roll", "pitch", "yaw", "heave"}
        if bad:
            print(f"bench_gap: unknown stand(s) {', '.join(sorted(bad))} (free, roll, pitch, yaw, heave)",
                  file=sys.stderr)
            return 2
    d_stand, d_free = (30.0, 40.0) if args.quick else (40.0, 60.0)
    folder = Path(args.out or tempfile.mkdtemp(prefix="bench_gap_"))
    folder.mkdir(parents=True, exist_ok=True)
    only = args.only.split(",") if args.only else None
    if only:
        from benchmarks.truth2 import EFFECT_CLASS
        from heli_sitl.testing.generator import EFFECT_CLASSES
        bad = sorted(set(only) - set(EFFECT_CLASS) - set(EFFECT_CLASSES) - {"none"})
        if bad:
            print(f"bench_gap: unknown effect label(s) {', '.join(bad)} (see --only)", file=sys.stderr)
            return 2
    jobs = []
    if args.source in ("heli", "both"):
        jobs += heli_jobs(seeds, noises, d_stand, d_free, str(folder), only, pairs=not (args.quick or args.no_pairs))
    if args.source in ("truth2", "both"):
        jobs += truth2_jobs(seeds, noises, d_stand, d_free, str(folder), only)
    if stands is not None:
        jobs = [j for j in jobs if j[2] in stands]
    if not jobs:
        print("bench_gap: the subset holds no log", file=sys.stderr)
        return 2
    jobs = seed_major(jobs)
    t0 = time.perf_counter()
    results = run_pool(one, jobs, args.jobs, args.scheduler, keep=folder / "results")
    wall = time.perf_counter() - t0
    (folder / "results.json").write_text(json.dumps(results, indent=1, default=float))
    print(f"{args.half} half (seeds {seeds[0]}-{seeds[-1]}): {len(results)} logs in {wall:.0f} s "
          f"({args.jobs} workers)\n")
    print_figures(results, noises)
    if args.same_as and same_as(results, Path(args.same_as)):
        return 1
    if args.report_cost:
        report_cost(results[:args.report_cost], folder)
    subset = bool(args.stand or args.seed or args.only)
    if subset:
        print("10-minute log timing: skipped for a subset (--stand/--seed/--only)")
    if not args.quick and not subset and args.source in ("heli", "both"):
        from heli_sitl.gap.data import GapData
        from heli_sitl.gap.diagnose import diagnose
        from heli_sitl.testing.generator import generate
        from heli_sitl.params import load_params
        g = generate(["wind"], stand="free", seed=7, duration_s=600.0)
        data = GapData.from_arrays(g.t_s, g.delta, g.meas, stand="free")
        t0 = time.perf_counter()
        dg = diagnose(data, load_params())
        print(f"10-minute 50 Hz free-flight log ({len(g.t_s)} rows): diagnosed in {time.perf_counter() - t0:.1f} s "
              f"-> {dg.named} (shrink {dg.shrink_pct:.1f}%)")
    print(f"results: {folder / 'results.json'}")
    return 0


def report_cost(rs, folder: Path) -> None:
    """Time a whole `heli-sitl gap --report` run (diagnosis, where-analysis, report) per log; print the report's
    share (the target: under 20 % of the run)."""
    from heli_sitl.gap.data import GapData
    from heli_sitl.gap.diagnose import Diagnoser
    from heli_sitl.gap.report import write_report
    from heli_sitl.gap.residuals import analyse
    from heli_sitl.logs.flightlog import read_flight_log
    from heli_sitl.params import load_params
    shares = []
    for r in rs:
        name = f"{r['source']}_{'+'.join(r['labels']) or 'none'}_{r['stand']}_{r['noise']}_{r['seed']}.csv"
        t0 = time.perf_counter()
        d = Diagnoser(GapData.from_log(read_flight_log(folder / name)), load_params())
        dg = d.run()
        where = analyse(d.engine)
        t1 = time.perf_counter()
        write_report(d, dg, where, folder / ("report_" + name[:-4]), source=name)
        t2 = time.perf_counter()
        shares.append((t2 - t1) / (t2 - t0))
        print(f"  report cost {name}: diagnosis+analysis {t1 - t0:.1f} s, report {t2 - t1:.1f} s "
              f"({100 * shares[-1]:.0f}% of the run)")
    print(f"report share of the run: median {100 * np.median(shares):.0f}% over {len(shares)} logs (target < 20%)")


if __name__ == "__main__":
    sys.exit(main())
