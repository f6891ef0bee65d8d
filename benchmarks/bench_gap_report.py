"""What the gap report costs beside the diagnosis: `heli-sitl gap LOG --report DIR` as a user runs it.

Makes a few logs (benchmark truth sources, the first report half's seeds: an effect-free stand log of each
source, logs with an effect, free flight), then runs the real command in a fresh process per run, `--repeats`
times per log, interleaved over the logs. Per run: the process's wall time, the command's own time ("time X s":
read, diagnosis, where-analysis, report) and the report's time ("report: ... (X s)"; SVG plots, Markdown, HTML,
JSON, .rrd).
Prints per log the medians and the report's share of the run (target < 20 %), then the median share over all
runs, with the load average before and after (this is a shared machine).

    nice -n 10 python benchmarks/bench_gap_report.py [--repeats 3] [--logs A.csv,B.csv] [--out DIR]
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# (source, effects, stand, seed, duration): the first report half's seeds (1000-1004), kept so that the figures
# compare across sessions (a timing, not a diagnosis result: which half they come from does not matter here)
LOGS = (("truth2", (), "roll", 1000, 40.0), ("truth2", ("servo_delay",), "pitch", 1001, 40.0),
        ("truth2", ("servo_delay",), "free", 1002, 60.0), ("heli", (), "yaw", 1003, 40.0),
        ("heli", ("wind",), "free", 1004, 60.0))


def make_logs(folder: Path) -> list[Path]:
    out = []
    for source, effects, stand, seed, dur in LOGS:
        path = folder / f"{source}_{'+'.join(effects) or 'none'}_{stand}_{seed}.csv"
        if source == "truth2":
            from benchmarks.truth2 import generate as generate2
            g = generate2(list(effects), stand=stand, seed=seed, duration_s=dur, noise="low")
        else:
            from heli_sitl.testing.generator import generate
            g = generate(list(effects), stand=stand, seed=seed, duration_s=dur)
        out.append(g.write(path))
    return out


def run_once(log: Path, report_dir: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "heli_sitl.cli", "gap", str(log), "--report", str(report_dir)],
                       capture_output=True, text=True, env=env, cwd=str(ROOT))
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"bench_gap_report: {log.name}: exit {p.returncode}: {p.stderr.strip()[-400:]}")
    rep = re.search(r"^report: .*\(([\d.]+) s\)$", p.stdout, re.M)
    cmd = re.search(r"^time ([\d.]+) s$", p.stdout, re.M)
    if not rep or not cmd:
        raise SystemExit(f"bench_gap_report: {log.name}: no timing lines in the output:\n{p.stdout[-400:]}")
    return {"wall": wall, "command": float(cmd.group(1)), "report": float(rep.group(1))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--logs", help="comma-separated flight-log CSVs instead of the generated ones")
    ap.add_argument("--out", help="folder for logs and reports (default: a temporary folder)")
    args = ap.parse_args(argv)
    folder = Path(args.out or tempfile.mkdtemp(prefix="bench_gap_report_"))
    folder.mkdir(parents=True, exist_ok=True)
    logs = [Path(p) for p in args.logs.split(",")] if args.logs else make_logs(folder)
    load0 = os.getloadavg()
    runs: dict = {lg: [] for lg in logs}
    for k in range(args.repeats):
        for lg in logs:                      # interleaved: a change of load hits every log alike
            runs[lg].append(run_once(lg, folder / f"report_{lg.stem}"))
    load1 = os.getloadavg()
    print(f"gap report cost: {len(logs)} logs x {args.repeats} runs, fresh process each "
          f"(load average {load0[0]:.1f} before, {load1[0]:.1f} after)")
    print(f"{'log':42s} {'process s':>9s} {'command s':>9s} {'diagnosis s':>11s} {'report s':>8s} "
          f"{'report/command':>14s} {'report/process':>14s}")
    shares_cmd, shares_wall = [], []
    for lg, rs in runs.items():
        w = np.median([r["wall"] for r in rs])
        c = np.median([r["command"] for r in rs])
        rep = np.median([r["report"] for r in rs])
        sc = [r["report"] / r["command"] for r in rs]
        sw = [r["report"] / r["wall"] for r in rs]
        shares_cmd += sc
        shares_wall += sw
        print(f"{lg.name[:42]:42s} {w:9.2f} {c:9.2f} {c - rep:11.2f} {rep:8.2f} {100 * np.median(sc):13.1f}% "
              f"{100 * np.median(sw):13.1f}%")
    print(f"report share, median over {len(shares_cmd)} runs: {100 * np.median(shares_cmd):.1f}% of the command "
          f"(max {100 * max(shares_cmd):.1f}%), {100 * np.median(shares_wall):.1f}% of the process "
          f"(target < 20%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
