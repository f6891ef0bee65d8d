"""`heli-sitl replay LOG`: replay an RC or actuator log (flight-log CSV, .tlog, DataFlash .bin, PX4 .ulg) through
the model, as fast as possible or in real time; optionally write a .rrd and a flight-log CSV of the run."""
from __future__ import annotations

import math
import sys

from heli_sitl.model import CHOICES, SimOptions
from heli_sitl.swashplate import SWASH_KINDS


def add_arguments(parser) -> None:
    from heli_sitl.safeio import positive_seconds
    parser.add_argument("log", help="flight log (.csv), MAVLink .tlog, DataFlash .bin or PX4 .ulg")
    parser.add_argument("--source", default="auto", choices=("auto", "delta", "rc", "actuators"),
                        help="which inputs drive the model (auto: delta columns, else actuator outputs, else RC)")
    parser.add_argument("--rc-map", help="RC map TOML (default: the CSV sidecar's, else params/rc/mode2.toml)")
    parser.add_argument("--actuator-map", metavar="FILE",
                        help="PX4 mixer file for HIL_ACTUATOR_CONTROLS / actuator_outputs, in the format of "
                             "params/px4_heli.toml (default: that file)")
    parser.add_argument("--swash", default=SWASH_KINDS[0], choices=SWASH_KINDS,
                        help="ArduPilot swashplate type (H_SW_TYPE) for SERVO_OUTPUT_RAW / RCOU servo PWM")
    parser.add_argument("--servo-pwm", default="ardupilot", choices=("ardupilot", "px4"),
                        help="whose outputs SERVO_OUTPUT_RAW / RCOU are: ArduPilot servos (--swash) or PX4 PWM "
                             "outputs (--actuator-map)")
    parser.add_argument("--params", help="params TOML (default: the CSV sidecar's, else params/ikarus_eco.toml)")
    parser.add_argument("--flybar", default=SimOptions.flybar, choices=CHOICES["flybar"])
    parser.add_argument("--inflow", default=SimOptions.inflow, choices=CHOICES["inflow"])
    parser.add_argument("--rotor", default="auto", choices=("auto", *CHOICES["rotor"]),
                        help="rotor speed model; auto: governor for autopilot actuator logs (their throttle "
                             "drives the rotor, as in `serve`), constant otherwise")
    parser.add_argument("--stand", choices=CHOICES["stand"], help="default: the CSV sidecar's, else free")
    parser.add_argument("--initial", default="auto", choices=("auto", "trim", "ground", "log"),
                        help="initial state (auto: the log's first measured row if any, else hover trim)")
    parser.add_argument("--realtime", action="store_true", help="pace the replay in real time")
    parser.add_argument("--speed", type=float, default=1.0, help="real-time factor with --realtime")
    parser.add_argument("--duration", type=positive_seconds, help="replay only the first DURATION seconds")
    parser.add_argument("--rrd", metavar="OUT.rrd", help="write a Rerun recording")
    parser.add_argument("--csv", metavar="OUT.csv", help="write the simulated run as a flight log v1")
    parser.add_argument("--no-progress", action="store_true")


def main(args) -> int:
    from heli_sitl.commands.run import ProgressBar
    from heli_sitl.logs.flightlog import load_log_params
    from heli_sitl.params import ParamsError, load_params
    from heli_sitl.replay import ReplayError, initial_state, load_schedule, replay
    from heli_sitl.state import S
    try:
        sched = load_schedule(args.log, args.source, args.rc_map, args.actuator_map, args.swash, args.servo_pwm)
        meta = sched.log.meta if sched.log is not None else {}
        if sched.log is not None:
            params, note = load_log_params(sched.log, args.params)
            if note:
                print(f"note: {note}", file=sys.stderr)
        else:
            params = load_params(args.params)
        stand = args.stand or meta.get("stand", "free")
        # an autopilot's throttle output is a rotor-speed command: the governor model follows it
        rotor = args.rotor if args.rotor != "auto" else ("governor" if sched.kind.from_autopilot else "constant")
        options = SimOptions(flybar=args.flybar, inflow=args.inflow, stand=stand, rotor=rotor)
        x0 = initial_state(sched, params, options, args.initial)
        bar = None if args.no_progress or sched.duration_s < 5.0 else ProgressBar()
        try:
            res = replay(sched, params, options, x0, pacing="realtime" if args.realtime else "afap",
                         speed=args.speed, rrd=args.rrd, csv_out=args.csv, progress=bar, duration_s=args.duration)
        finally:
            if bar is not None:
                bar.close()
    except (ReplayError, ParamsError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    n = len(res.t) - 1
    print(f"replayed {args.log}: {len(sched.t_s)} input rows from {sched.source}, {sched.duration_s:.3f} s; "
          f"{n} steps of {options.step_s * 1000:g} ms ({options.flybar} flybar, stand {stand})")
    if sched.rejected:
        print(f"  {sched.rejected} record(s) rejected")
    for note in sched.notes[:10]:
        print(f"  note: {note}")
    x = res.x[-1]
    print("  end state: pos NED (%.3f, %.3f, %.3f) m, euler (%.2f, %.2f, %.2f) deg" % (
        x[S["x"]], x[S["y"]], x[S["z"]], *(math.degrees(x[S[k]]) for k in ("phi", "theta", "psi"))))
    if args.rrd:
        print(f"  wrote {args.rrd}")
    if args.csv:
        print(f"  wrote {args.csv}")
    return 0
