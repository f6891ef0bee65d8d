"""A mission run as a flight log v1 (heli_sitl.logs.flightlog) at the command rate."""
from __future__ import annotations

from pathlib import Path

from heli_sitl.missions.flight import Run
from heli_sitl.missions.schema import Mission
from heli_sitl.state import O, S


def write_run_csv(path, m: Mission, run: Run) -> Path:
    """The run as a flight log v1 at the command rate (inputs are held over each command period, so the file
    replays exactly when the mission has no disturbance); sidecar holds the stand, params and mission."""
    from heli_sitl.logs.flightlog import DELTA_COLS, OUTPUT_COLS, OUTPUT_TO_STATE, write_flight_log
    dt = run.t[1] - run.t[0]
    every = max(1, int(round(1.0 / (m.command_rate_hz * dt))))
    sl = slice(0, len(run.t), every)
    inputs = {c: run.delta[sl, i] for i, c in enumerate(DELTA_COLS)}
    outputs = {c: run.x[sl, S[OUTPUT_TO_STATE[c]]] for c in OUTPUT_COLS}
    extra = {n: run.y[sl, O[n]] for n in ("beta_max", "xi_max", "fb_a_used", "fb_c_used", "thrust", "theta_o_used")}
    src = getattr(run.params, "source", None)
    meta = {"stand": run.options.stand, "mission": str(m.path), "variant": run.variant,
            "flybar": run.options.flybar, "disturbed": bool(m.data.get("disturbances"))}
    if src and not str(src).startswith("<"):
        meta["params"] = str(src)
    return write_flight_log(path, run.t[sl], inputs, outputs, meta=meta, extra=extra)
