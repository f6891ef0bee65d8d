"""`heli-sitl sweep MISSION`: fly a mission over parameter samples (the paper's Table II uncertainty and/or
--vary ranges), evaluate every check per sample, write samples.parquet / samples.csv / summary.csv and plots,
print the pass rate and quantiles of each check (docs/scale.md). Exit 2 on input it cannot use."""
from __future__ import annotations

import sys
import time
from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("mission", help="missions/*.toml scenario (open loop: batched; with a pilot: per sample)")
    parser.add_argument("--uncertainty", nargs="+", metavar=("table2", "normal|uniform"),
                        help="sample every parameter of the airframe's [uncertainty] table (Table II standard "
                             "deviations about the mission's values), normal (truncated at 4 sigma, default) or "
                             "uniform with the same sigma")
    parser.add_argument("--vary", action="append", default=[], metavar="NAME=LO:HI",
                        help="a parameter drawn uniformly from [LO, HI] (repeatable; replaces its Table II axis)")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--lhs", action="store_true", help="Latin hypercube instead of independent random draws")
    g.add_argument("--grid", action="store_true",
                   help="a full grid over the --vary ranges (floor(N^(1/d)) points each); other axes random")
    parser.add_argument("--samples", type=int, default=100, help="number of samples N (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the design (default 0)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default sweep_<mission name>)")
    parser.add_argument("--scheduler", default="local", metavar="local|inprocess|tcp://HOST:8786",
                        help="local: a Dask LocalCluster on every core (default); inprocess: no Dask, this "
                             "process on every core (numba threads); an address: a running Dask scheduler")
    parser.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    parser.add_argument("--chunk", type=int, help="samples per task (default: about 4 tasks per worker, at most 64)")
    parser.add_argument("--dashboard", metavar="HOST:PORT",
                        help="serve the LocalCluster's Dask dashboard there (default: off)")
    parser.add_argument("--no-plots", action="store_true", help="skip histograms.png and worst.png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def main(args) -> int:
    from heli_sitl.missions import MissionError, load_mission
    from heli_sitl.sweep import Plan, SweepError, draw_samples, format_summary, make_axes
    unc, dist = None, "normal"
    if args.uncertainty:
        if len(args.uncertainty) > 2:
            return _fail(f"--uncertainty {' '.join(args.uncertainty)}: expected 'table2' and optionally "
                         "normal or uniform")
        unc = args.uncertainty[0]
        dist = args.uncertainty[1] if len(args.uncertainty) == 2 else "normal"
    if args.samples < 1:
        return _fail(f"--samples {args.samples}: need at least one sample")
    for name, v in (("--workers", args.workers), ("--chunk", args.chunk)):
        if v is not None and v < 1:
            return _fail(f"{name} {v}: must be >= 1")
    sched = args.scheduler
    if sched not in ("local", "inprocess") and "://" not in sched:
        return _fail(f"--scheduler {sched!r}: local, inprocess or an address such as tcp://HOST:8786")
    try:
        m = load_mission(args.mission)
        plan0 = Plan.build(m, ())
        params = next(iter(plan0.variants.values()))[1]
        axes = make_axes(params, unc, dist, args.vary)
        method = "lhs" if args.lhs else "grid" if args.grid else "random"
        samples = draw_samples(axes, args.samples, method, args.seed)
    except (MissionError, SweepError) as exc:
        return _fail(str(exc))
    plan = Plan(m, tuple(a.name for a in axes), plan0.variants)
    out = Path(args.out or f"sweep_{Path(args.mission).stem}")
    n = len(samples)
    import os
    n_workers = args.workers or os.cpu_count() or 1
    chunk = args.chunk or max(1, min(64, -(-n // (4 * n_workers))))
    mb = plan.bytes_per_sample() / 1e6
    print(f"{m.name}: {n} samples ({method}, seed {args.seed}) over {', '.join(plan.names)}; "
          f"{len(plan.variants)} variant(s), {'per sample (pilot)' if plan.closed_loop else 'batched'}; "
          f"chunks of {chunk} ({mb:.1f} MB per sample in flight)")
    from tqdm import tqdm
    bar = tqdm(total=n, unit="sample", disable=True if args.no_progress else None, file=sys.stderr)
    t0 = time.perf_counter()
    try:
        if sched == "inprocess":
            from heli_sitl.sweep import run_in_process
            res = run_in_process(plan, samples, chunk, None, method, args.seed, lambda r: bar.update(len(r.errors)))
        else:
            from heli_sitl.sweep_dask import open_client, run_on_dask
            try:
                client, cluster = open_client(None if sched == "local" else sched, args.workers, args.dashboard)
            except (OSError, TimeoutError) as exc:
                return _fail(f"--scheduler {sched}: cannot connect ({exc})")
            try:
                res = run_on_dask(client, plan, samples, chunk, method, args.seed,
                                  lambda r: bar.update(len(r.errors)))
            except Exception as exc:     # noqa: BLE001 - a chunk that failed on every retry (KilledWorker, ...)
                print(f"error: sweep failed on the cluster: {type(exc).__name__}: {exc}", file=sys.stderr)
                return 1
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    finally:
        bar.close()
    t_fly = time.perf_counter() - t0
    from heli_sitl.sweep import plot, write_table
    files = write_table(res, out)
    if not args.no_plots:
        files.update(plot(res, out))
    print(format_summary(res))
    n_err = sum(1 for e in res.errors if e)
    if n_err:
        first = next(e for e in res.errors if e)
        print(f"{n_err} sample(s) could not be flown (first: {first})")
    print(f"worst sample: {res.worst()}; flown in {t_fly:.1f} s ({1e3 * t_fly / n:.1f} ms per sample)")
    for k, v in files.items():
        print(f"  wrote {v}")
    return 0
