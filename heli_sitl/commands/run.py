"""`heli-sitl run MISSION`: run a mission file (missions/*.toml) or fly a QGroundControl .plan with the built-in
pilot, print PASS or FAIL per check, exit 1 on any FAIL (2 when the file cannot be used)."""
from __future__ import annotations

import sys
import time

from heli_sitl.model import CHOICES, SimOptions


def add_arguments(parser) -> None:
    parser.add_argument("mission", help="missions/*.toml scenario or a QGroundControl .plan (missions/NAME "
                        "finds a shipped one)")
    parser.add_argument("--rrd", metavar="OUT.rrd", help="write a Rerun recording of the run")
    parser.add_argument("--csv", metavar="OUT.csv", help="write the run as a flight log v1 (command rate)")
    parser.add_argument("--variant", help="which variant --rrd/--csv record (default: the first)")
    parser.add_argument("--flybar", default=SimOptions.flybar, choices=CHOICES["flybar"],
                        help=f"flybar model for a .plan (default {SimOptions.flybar}; a .toml names its own)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


class ProgressBar:
    """A text progress bar on stderr; on a non-terminal, a line every 25 %."""

    def __init__(self, stream=None, width: int = 30, clock=time.monotonic):
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_q = -1
        self._clock = clock
        self._t0 = clock()
        self._shown = False

    def __call__(self, done: float, total: float) -> None:
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        if self.tty:
            n = int(frac * self.width)
            self.stream.write(f"\r[{'#' * n}{'.' * (self.width - n)}] {100 * frac:5.1f}%  {done:7.2f}/{total:.2f} s "
                              f"sim  {self._clock() - self._t0:5.1f} s wall")
            self._shown = True
        else:
            q = int(frac * 4)
            if q != self._last_q:
                self._last_q = q
                self.stream.write(f"progress {100 * frac:3.0f}% ({done:.2f}/{total:.2f} s sim)\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()


def main(args) -> int:
    from heli_sitl.missions import (MissionError, load_mission, plan_mission, run_mission, run_plan,
                                    variant_names, write_run_csv)
    from heli_sitl.resources import find
    path = find(args.mission)      # missions/NAME.toml: a shipped mission unless the working directory has one
    try:
        is_plan = path.suffix.lower() == ".plan"
        m = plan_mission(path, args.flybar) if is_plan else load_mission(path)
        names = variant_names(m)
        if args.variant is not None and args.variant not in names:
            print(f"error: {path}: no variant {args.variant!r} (variants: {', '.join(names)})", file=sys.stderr)
            return 2
        long_run = m.duration_s * len(names) > 5.0
        bar = ProgressBar() if long_run and not args.no_progress else None
        t0 = time.monotonic()
        try:
            res = run_plan(path, args.flybar, bar) if is_plan else run_mission(m, bar)
        finally:
            if bar is not None:
                bar.close()
        wall = time.monotonic() - t0
    except MissionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{res.mission.name}  ({path}, {res.mission.duration_s:g} s sim x {len(res.runs)} run(s), "
          f"{wall:.2f} s wall)")
    for c in res.checks:
        print(f"  {'PASS' if c.passed else 'FAIL'}  {c.name}: {c.text}")
    n_fail = sum(not c.passed for c in res.checks)
    vname = args.variant or next(iter(res.runs))
    run = res.runs[vname]
    if args.rrd:
        from heli_sitl.recording import Recorder
        with Recorder(args.rrd, params=run.params) as rec:
            rec.log_block(run.t, run.x, run.y, run.delta)
        print(f"  wrote {args.rrd} (variant {vname})")
    if args.csv:
        write_run_csv(args.csv, res.mission, run)
        print(f"  wrote {args.csv} (variant {vname})")
    print(f"{'PASS' if n_fail == 0 else 'FAIL'}: {len(res.checks) - n_fail} of {len(res.checks)} checks passed")
    return 0 if n_fail == 0 else 1
