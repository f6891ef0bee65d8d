"""QGroundControl .plan files as missions: the plan's items as the built-in pilot's waypoints."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from heli_sitl.basics import is_finite_number
from heli_sitl.missions.checks import CheckResult, MissionResult
from heli_sitl.missions.flight import run_mission
from heli_sitl.missions.schema import Mission, MissionError
from heli_sitl.state import S


def load_plan(path) -> dict:
    """Read a QGroundControl .plan (JSON, fileType "Plan"); errors name the file and the item."""
    import json
    path = Path(path)
    from heli_sitl.safeio import read_text
    try:
        data = json.loads(read_text(path, "plan", MissionError))
    except json.JSONDecodeError as exc:
        raise MissionError(f"{path}:{exc.lineno}: invalid JSON: {exc.msg}") from None
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise MissionError(f"{path}: not a QGroundControl plan (fileType must be 'Plan')")
    mission = data.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionError(f"{path}: key 'mission.items' missing")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3 and all(is_finite_number(v) for v in home)):
        raise MissionError(f"{path}: key 'mission.plannedHomePosition' must be [lat, lon, alt] (finite numbers), "
                           f"got {home!r}")
    for i, it in enumerate(mission["items"]):
        prm = it.get("params") if isinstance(it, dict) else None
        if not (isinstance(prm, list) and len(prm) == 7):
            raise MissionError(f"{path}: key 'mission.items[{i}].params' must hold 7 values, got {prm!r}")
        for j, v in enumerate(prm):
            if v is not None and not is_finite_number(v):     # QGC writes null for an unused (NaN) parameter
                raise MissionError(f"{path}: key 'mission.items[{i}].params[{j}]' must be a finite number or null, "
                                   f"got {v!r}")
        if it.get("command") in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF) and prm[6] is None:
            raise MissionError(f"{path}: key 'mission.items[{i}].params[6]' (altitude) is null")
        if it.get("command") == MAV_CMD_NAV_WAYPOINT and (prm[4] is None or prm[5] is None):
            raise MissionError(f"{path}: key 'mission.items[{i}].params[4:6]' (latitude, longitude) is null")
    return data


# MAV_CMD ids used in plans
MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF = 16, 21, 22


def plan_waypoints(path, home=None) -> list[dict]:
    """The plan's flight path as built-in-pilot waypoints (NED about ``home``, default the plan's planned home):
    takeoff -> (0, 0, -alt) above home, waypoints, land -> on the ground (alt 0) below the last point."""
    from heli_sitl.frames import geodetic_to_ned
    data = load_plan(path)
    mission = data["mission"]
    lat0, lon0, alt0 = home if home is not None else mission["plannedHomePosition"]
    wps = []
    last = np.zeros(3)
    for i, it in enumerate(mission["items"]):
        if it.get("type") != "SimpleItem":
            raise MissionError(f"{path}: mission.items[{i}]: only SimpleItem is supported, got {it.get('type')!r}")
        cmd = it.get("command")
        prm = it.get("params")
        frame = it.get("frame")
        if not (isinstance(prm, list) and len(prm) == 7):
            raise MissionError(f"{path}: mission.items[{i}].params must hold 7 values")
        if frame not in (3, 6):    # MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)
            raise MissionError(f"{path}: mission.items[{i}].frame {frame!r}: only relative altitude (3) is supported")
        lat, lon, alt = prm[4], prm[5], prm[6]
        if cmd == MAV_CMD_NAV_TAKEOFF:
            last = np.array([last[0], last[1], -float(alt)])
        elif cmd == MAV_CMD_NAV_WAYPOINT:
            n, e, _ = geodetic_to_ned(float(lat), float(lon), float(alt0), float(lat0), float(lon0), float(alt0))
            last = np.array([n, e, -float(alt)])
        elif cmd == MAV_CMD_NAV_LAND:
            if lat not in (None, 0) and lon not in (None, 0):
                n, e, _ = geodetic_to_ned(float(lat), float(lon), float(alt0), float(lat0), float(lon0), float(alt0))
                wps.append({"pos_ned": (float(n), float(e), last[2]), "hold_s": 0.5})
                last = np.array([n, e, 0.0])
            else:
                last = np.array([last[0], last[1], 0.0])
        else:
            raise MissionError(f"{path}: mission.items[{i}].command {cmd}: supported are 16 (waypoint), 21 (land), "
                               "22 (takeoff)")
        hold = float(prm[0]) if cmd == MAV_CMD_NAV_WAYPOINT and prm[0] else 0.0
        wps.append({"pos_ned": tuple(float(v) for v in last), "hold_s": hold})
    if not wps:
        raise MissionError(f"{path}: the plan has no mission items")
    return wps


def plan_mission(path, flybar: str = "averaged", home=None) -> Mission:
    """A QGroundControl .plan as a mission: from the ground, the built-in pilot flies the plan's waypoints; the
    duration is estimated from the path (0.8 m/s horizontally, 0.3 m/s vertically, holds, 10 s margin)."""
    path = Path(path)
    wps = plan_waypoints(path, home)
    pts = np.array([[0.0, 0.0, 0.0]] + [w["pos_ned"] for w in wps])
    horiz = float(np.sum(np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))))
    vert = float(np.sum(np.abs(np.diff(pts[:, 2]))))
    dur = horiz / 0.8 + vert / 0.3 + sum(w["hold_s"] for w in wps) + 10.0
    data = {"mission": {"name": f"QGC plan {path.name}", "duration_s": round(dur, 1), "command_rate_hz": 50.0},
            "options": {"flybar": flybar}, "initial": {"from": "ground"},
            "pilot": {"waypoints": [{"pos_ned": list(w["pos_ned"]), "hold_s": w["hold_s"]} for w in wps]},
            "checks": [{"name": "back on the ground", "signal": "vz", "op": "max_abs", "window": [dur - 1.0, dur],
                        "below": 0.02}]}
    from heli_sitl.safeio import read_text
    return Mission(path, read_text(path, "plan", MissionError), data, data["mission"]["name"], dur, 0, 50.0)


def run_plan(path, flybar: str = "averaged", progress: Callable | None = None) -> MissionResult:
    """Fly a .plan with the built-in pilot; checks: every waypoint reached, the end on the ground at rest."""
    m = plan_mission(path, flybar)
    res = run_mission(m, progress)
    run = res.runs["main"]
    wps = m.data["pilot"]["waypoints"]
    done = bool(run.pilot is not None and run.pilot.done)
    res.checks.insert(0, CheckResult("every waypoint reached", done, float(run.pilot.waypoint_index + 1),
                                     f"reached {run.pilot.waypoint_index + (1 if done else 0)} of {len(wps)} "
                                     "waypoints"))
    last = np.array(wps[-1]["pos_ned"][:2])
    err = float(np.hypot(*(run.x[-1, [S["x"], S["y"]]] - last)))
    res.checks.append(CheckResult("lands on the plan's landing point", err < 0.3, err,
                                  f"horizontal error {err:.3g} m, expected < 0.3"))
    return res


