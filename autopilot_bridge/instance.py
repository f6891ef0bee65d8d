"""`serve --instance N`: many SITL instances side by side on one machine, numbered the way PX4's multi-vehicle
SITL numbers them (docs/scale.md).

Instance N moves every port it listens on or sends to by the offsets PX4 and ArduPilot use for their N-th
instance: the PX4 HIL port 4560 + N, the ArduPilot JSON port 9002 + 10 N (ArduPilot's ``-I N``), the ground
station 14550 + N; and its MAVLink system id is N + 1 (PX4's MAV_SYS_ID of instance N). An address or system
id given explicitly on the command line is used as given.
"""
from __future__ import annotations

import argparse
import re

MAX_INSTANCE = 254                  # system id N + 1 <= 255


def _defaults() -> dict:
    from autopilot_bridge.serve import add_arguments
    p = argparse.ArgumentParser(add_help=False)
    add_arguments(p)
    return {k: p.get_default(k) for k in ("px4", "gcs", "gcs_sysid", "ardupilot_port")}


def _shift_port(uri: str, by: int) -> str:
    m = re.fullmatch(r"(.*:)(\d+)", uri)
    return f"{m.group(1)}{int(m.group(2)) + by}" if m else uri


def apply_instance(args) -> None:
    """Rewrite the default ports and system id of parsed serve arguments for args.instance (0: unchanged)."""
    n = int(getattr(args, "instance", 0) or 0)
    if not 0 <= n <= MAX_INSTANCE:
        from autopilot_bridge.serve import ServeError
        raise ServeError(f"--instance {n}: must be 0 .. {MAX_INSTANCE} (system id N + 1 <= 255)")
    if n == 0:
        return
    d = _defaults()
    if args.px4 == d["px4"]:
        args.px4 = _shift_port(args.px4, n)
    if args.gcs == d["gcs"]:
        args.gcs = _shift_port(args.gcs, n)
    if args.ardupilot_port == d["ardupilot_port"]:
        args.ardupilot_port = d["ardupilot_port"] + 10 * n
    if args.gcs_sysid == d["gcs_sysid"]:
        args.gcs_sysid = n + 1
