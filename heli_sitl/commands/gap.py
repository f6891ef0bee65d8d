"""`heli-sitl gap LOG.csv [--params P] [--report DIR]`: diagnose the sim-to-real gap of a flight log v1.

Prints where the residual lies, which effect the diagnosis names (or "no effect" / "unexplained"), the fitted
parameters with 95 % intervals and the held-out shrink; --report writes Markdown/HTML, SVG plots, diagnosis.json and
a .rrd. Exit status: 0 done, 2 bad input (the message names the file and what is wrong).
"""
from __future__ import annotations

import sys
import time

from heli_sitl.model import CHOICES


def add_arguments(parser) -> None:
    parser.add_argument("log", help="flight log v1 CSV (sidecar <log>.json gives stand and params)")
    parser.add_argument("--params", help="params TOML (default: the sidecar's, else params/ikarus_eco.toml)")
    parser.add_argument("--report", metavar="DIR", help="write the report (md, html, svg, json, rrd) here")
    from heli_sitl.safeio import positive_seconds
    parser.add_argument("--segment", type=positive_seconds, metavar="S", help="segment length s (default: chosen)")
    parser.add_argument("--stand", choices=CHOICES["stand"],
                        help="override the sidecar's stand")


def main(args) -> int:
    from heli_sitl.gap.data import GapData, GapInputError
    from heli_sitl.gap.diagnose import Diagnoser
    from heli_sitl.gap.kinds import Verdict
    from heli_sitl.logs.flightlog import FlightLogError, load_log_params, read_flight_log
    from heli_sitl.params import ParamsError

    t0 = time.perf_counter()
    try:
        log = read_flight_log(args.log)
        if args.stand:
            log.meta["stand"] = args.stand
        params, note = load_log_params(log, args.params)
        if note:
            print(f"note: {note}", file=sys.stderr)
        data = GapData.from_log(log)
    except (FlightLogError, GapInputError, ParamsError) as exc:
        print(f"heli-sitl gap: {exc}", file=sys.stderr)
        return 2
    try:
        diag = Diagnoser(data, params, seg_len_s=args.segment)
    except GapInputError as exc:       # e.g. a log on the ground throughout (nothing left to score)
        print(f"heli-sitl gap: {exc}", file=sys.stderr)
        return 2
    dg = diag.run()
    from heli_sitl.gap.residuals import analyse
    where = analyse(diag.engine)
    print(f"log {args.log}: stand {data.stand}, {len(data.t_s)} rows, {data.duration_s:.1f} s, "
          f"channels {', '.join(data.channels)}")
    print(f"multiple shooting: {dg.seg_len_s:.1f} s segments ({dg.n_train} fit, {dg.n_test} held out)")
    from heli_sitl.gap.report import init_window_dict, init_window_line
    print("initial states: " + init_window_line(init_window_dict(diag.engine)).replace("**", ""))
    worst = sorted(where.rms_weighted.items(), key=lambda kv: -kv[1])[:3]
    print("where: largest residual/noise " + ", ".join(f"{c} {v:.1f}" for c, v in worst))
    if where.xcorr:
        x = where.xcorr[0]
        print(f"       residual of {x['channel']} vs {x['input']}: peak {x['peak']:.2f} at lag {x['peak_lag_s']:.3f} s")
    if dg.verdict == Verdict.EFFECT:
        print("which: " + dg.answer)
        for a, b, why in dg.ambiguous:
            print(f"       ambiguous: {a} and {b} ({why})")
        for f in dg.accepted:
            ps = ", ".join(f"{n} = {v:.4g} +- {c:.2g} {u}" for n, (v, c, u) in f.params_dict().items())
            print(f"       {f.candidate}: {ps} (held-out reduction {100 * f.gain:.1f}%)")
    else:
        print(f"which: {dg.answer}")
    print(f"how far: held-out rms shrink {dg.shrink_pct:.1f}% (gap above noise: {dg.gap_shrink_pct:.1f}%)")
    for note in dg.notes:
        print(f"       {note}")
    if args.report:
        t_rep = time.perf_counter()
        from heli_sitl.gap.report import write_report
        write_report(diag, dg, where, args.report, source=str(args.log))
        print(f"report: {args.report}/report.md, report.html, diagnosis.json, gap.rrd "
              f"({time.perf_counter() - t_rep:.2f} s)")
    print(f"time {time.perf_counter() - t0:.1f} s")
    return 0
