"""heli_sitl: a MAVLink SITL simulator of a flybar RC helicopter (Kim & Tilbury 2004).

The command line: one module per command (pyulog style), listed in COMMANDS.

This is the composition root: it may name autopilot_bridge (for `serve`), the simulator library never does.
Each command module provides ``add_arguments(parser)`` and ``main(args) -> int``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "fig14": ("heli_sitl.commands.fig14", "simulate the paper's Fig. 14 manoeuvre (and Fig. 15's linear model)"),
    "serve": ("autopilot_bridge.serve", "run the SITL loop for PX4, ArduPilot or a ground station"),
    "run": ("heli_sitl.commands.run", "run a mission file (missions/*.toml) and check it"),
    "replay": ("heli_sitl.commands.replay", "replay an RC log (CSV, .tlog, .bin, .ulg) through the model"),
    "view": ("heli_sitl.commands.view", "open a .rrd recording in the Rerun viewer, or render it to a PNG"),
    "identify": ("heli_sitl.commands.identify", "identify model parameters from stand data (section 4)"),
    "gap": ("heli_sitl.commands.gap", "diagnose the sim-to-real gap of a flight log"),
    "sweep": ("heli_sitl.commands.sweep", "fly a mission over parameter samples (Table II uncertainty, ranges)"),
}


def build_parser(available_only: bool = True) -> argparse.ArgumentParser:
    from heli_sitl.verbosity import add_verbosity
    parser = argparse.ArgumentParser(prog="heli-sitl", description=__doc__.splitlines()[0])
    add_verbosity(parser, dest_prefix="top_")     # heli-sitl -v COMMAND ...: the heli_sitl loggers' level
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if available_only and exc.name and module.startswith(exc.name):
                continue  # command not installed in this build
            raise
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    from heli_sitl.verbosity import log_level, setup_logging
    setup_logging(log_level(args.top_verbose, args.top_quiet), prog=f"heli-sitl {args.command}")
    try:
        return int(args._module.main(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
