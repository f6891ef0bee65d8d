"""`heli-sitl identify`: system identification from stand data (Kim & Tilbury 2004, section 4).

    heli-sitl identify LOG.csv [--axis roll|pitch|yaw|heave] [--report DIR] [--params-out P.toml]
    heli-sitl identify --simulate roll,pitch,yaw,heave [--seeds N] [--duration S] [--full] [--report DIR]

A flight-log v1 file needs the delta_* input columns and the axis' output column (phi_rad, theta_rad, psi_rad
or z_m); the axis comes from the sidecar's "stand" or --axis. --simulate flies the simulator's own stands
with a pilot and Polhemus noise (heli_sitl.testing.experiments) and compares with the values the sim used.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from heli_sitl.stands import STANDS

STRUCT_CHOICES = ("flybar", "paper")
PARAM_KEYS = {"roll": ("i_xx_kg_m2",), "pitch": ("i_yy_kg_m2",),
              "yaw": ("i_zz_kg_m2", "k_g_n_m_s_per_rad", "k_m_n_m_per_deg"),
              "heave": ("k1_per_s", "k2_per_s2")}


def add_arguments(parser):
    from ..safeio import positive_seconds
    parser.add_argument("log", nargs="?", help="flight-log v1 CSV of a stand session")
    parser.add_argument("--simulate", metavar="AXES", help="comma list of stands to fly in the sim: roll,pitch,yaw,heave")
    parser.add_argument("--axis", choices=tuple(STANDS), help="stand of LOG (default: its sidecar)")
    parser.add_argument("--params", help="params TOML (nominal model: alpha, P1..P3, M_delta_psi; default ikarus_eco)")
    parser.add_argument("--seeds", type=int, default=1, help="simulated sessions per axis (seeds 0..N-1)")
    parser.add_argument("--duration", type=positive_seconds, default=40.0, help="simulated session length, s (paper: ~40)")
    parser.add_argument("--full", action="store_true",
                        help="also the bias decomposition, the loop study, the coupled check (Fig. 13) and "
                             "Table II (10 x 60 s)")
    parser.add_argument("--structure", choices=STRUCT_CHOICES, default="flybar",
                        help="which structure's values --params-out writes")
    parser.add_argument("--report", metavar="DIR", help="write report.md, identified.json and PNG plots here")
    parser.add_argument("--params-out", metavar="P.toml", help="write a params file with the identified values")


def _error(msg: str) -> int:
    print(f"heli-sitl identify: error: {msg}", file=sys.stderr)
    return 2


def _load_log(path, axis_arg, params_arg):
    from ..logs.flightlog import load_log_params, read_flight_log
    from ..sysid.arx import SysidDataError
    from ..sysid.axes import AXES
    log = read_flight_log(path)
    params, note = load_log_params(log, params_arg)
    if note:
        print(f"note: {note}", file=sys.stderr)
    axis = axis_arg or log.meta.get("stand")
    if axis not in AXES:
        raise SysidDataError(f"{path}: which stand? the sidecar says stand={log.meta.get('stand')!r}; pass --axis")
    _, iu, _, in_col, out_col = AXES[axis]
    if in_col not in log.inputs:
        raise SysidDataError(f"{path}: missing input column '{in_col}' needed for the {axis} stand "
                             "(RC-only logs: convert the rc*_us channels to delta first)")
    if out_col not in log.outputs:
        raise SysidDataError(f"{path}: missing output column '{out_col}' needed for the {axis} stand "
                             f"(has: {', '.join(log.outputs) or 'none'})")
    t = log.t_s
    if t.size < 3:
        raise SysidDataError(f"{path}: too little data ({t.size} rows)")
    dt = np.diff(t)
    ts = float(np.median(dt))
    if np.max(np.abs(dt - ts)) > 0.01 * ts:
        raise SysidDataError(f"{path}: t_s is not uniformly sampled (steps {dt.min():.4g}..{dt.max():.4g} s); "
                             "identification needs a fixed rate")
    u = log.inputs[in_col]
    y = log.outputs[out_col]
    bad = np.nonzero(~np.isfinite(y))[0]
    if bad.size:
        k = int(bad[0])
        raise SysidDataError(f"{path}:{log.line_of(k)}: column '{out_col}': empty (or NaN) value at t_s = "
                             f"{t[k]:.6g}; identification needs every sample of the {axis} stand's output "
                             f"({bad.size} row(s) missing)")
    if axis == "heave":
        y = -y          # height up
    d_o = log.inputs.get("delta_o_rad")
    d_o = float(np.mean(d_o)) if d_o is not None and axis == "yaw" else None
    return axis, u, y, 1.0 / ts, d_o, params


def main(args) -> int:
    from ..logs.flightlog import FlightLogError
    from ..params import ParamsError, load_params
    from ..sysid.arx import SysidDataError
    from ..sysid.pipeline import identify, truth
    from ..sysid.report import Report, to_jsonable

    if bool(args.log) == bool(args.simulate):
        return _error("give either LOG.csv or --simulate AXES")
    try:
        if args.log:
            axis, u, y, fs, d_o, p = _load_log(args.log, args.axis, args.params)
        else:
            p = load_params(args.params)
    except (SysidDataError, FlightLogError, ParamsError) as exc:
        return _error(str(exc))
    rep = None
    identified: dict[str, dict] = {}     # axis -> structure -> list of physical dicts
    out_json: dict = {}
    try:
        if args.log:
            res = identify(axis, u, y, p, fs_hz=fs, delta_o_rad=d_o)
            rep = Report(args.report) if args.report else None     # the folder only once there is a result
            for st, r in res.items():
                identified.setdefault(axis, {}).setdefault(st, []).append(r.physical)
            out_json[axis] = {st: r.summary() for st, r in res.items()}
            if rep:
                rep.add_text(f"Log: `{args.log}`, {axis} stand, {u.size} samples at {fs:g} Hz; nominal params "
                             f"`{p.source}`.")
                rep.add_axis(axis, res, np.arange(u.size) / fs)
        else:
            axes = [a.strip() for a in args.simulate.split(",") if a.strip()]
            bad = [a for a in axes if a not in PARAM_KEYS]
            if bad or not axes:
                return _error(f"--simulate: unknown axis {bad or axes!r}; choose from roll,pitch,yaw,heave")
            if args.seeds < 1:
                return _error("--seeds must be >= 1")
            from ..testing.study import bias_decomposition, coupled_check, loop_study, recovery, summarise, table2
            rows, first = recovery(p, axes, range(args.seeds), args.duration)
            rep = Report(args.report) if args.report else None
            for r in rows:
                identified.setdefault(r["axis"], {}).setdefault(r["structure"], []).append(r["values"])
            summ = summarise(rows)
            out_json["recovery"] = summ
            if rep:
                rep.add_text(f"Simulated stand sessions: SimOptions(flybar='averaged', dt=0.004), {args.duration:g} s "
                             f"each, seeds 0..{args.seeds - 1}, pilot in the loop, Polhemus noise (2 deg, 0.5 in rms). "
                             f"Nominal params `{p.source}`.")
                for axis, (sess, res) in first.items():
                    rep.add_axis(axis, res, sess.t_s, truth(p, axis))
                rep.add_summary(f"Recovery across {args.seeds} seed(s)", summ)
            if args.full:
                for axis in [a for a in ("roll", "pitch") if a in axes]:
                    dec = bias_decomposition(p, axis, 0, args.duration)
                    out_json.setdefault("bias", {})[axis] = dec
                    if rep:
                        rep.add_bias(axis, dec)
                if "roll" in axes and "pitch" in axes:
                    models = {a: first[a][1] for a in ("roll", "pitch")}
                    rms_out, sessions, sims = coupled_check(p, models, 0, args.duration)
                    out_json["coupled"] = rms_out
                    if rep:
                        rep.add_coupled(rms_out, sessions, sims)
                loop_axes = tuple(a for a in axes if a != "heave")
                if loop_axes:
                    ls = loop_study(p, loop_axes, seeds=range(3), duration_s=args.duration)
                    out_json["loop_study"] = ls
                    if rep:
                        rep.add_loop_study(ls)
                t2 = []
                for axis in axes:
                    t2 += table2(p, axis, seed=100)
                s2 = summarise(t2)
                out_json["table2"] = s2
                if rep:
                    rep.add_summary("Table II: ten 60 s sections of one 10-minute session per axis", s2)
    except (SysidDataError, FlightLogError, ValueError) as exc:
        return _error(str(exc))

    # the values written out: mean over sessions of the chosen structure
    values, unc = {}, {}
    for axis, by_st in identified.items():
        lst = by_st.get(args.structure, [])
        for k in PARAM_KEYS[axis]:
            v = np.array([d[k] for d in lst if k in d], float)
            if v.size:
                values[k] = float(np.mean(v))
                if v.size > 1:
                    unc[k] = float(np.std(v, ddof=1))
    notes = []
    for k in ("k1_per_s", "k2_per_s2"):
        if k in values and values[k] < 0:
            notes.append(f"{k} identified as {values[k]:.4g} < 0; written as 0")
            values[k] = 0.0
    out_json["identified"] = values
    out_json["uncertainty"] = unc
    for k, v in values.items():
        print(f"{k} = {v:.6g}" + (f"  (std {unc[k]:.3g})" if k in unc else ""))
    for n in notes:
        print(f"note: {n}")
    if args.params_out:
        try:
            q = p.replace(**values)
        except ParamsError as exc:
            return _error(f"cannot write identified values: {exc}")
        u_all = dict(p.uncertainty)
        u_all.update(unc)
        from pathlib import Path
        Path(args.params_out).write_text(q.to_toml(uncertainty=u_all, name=f"identified from {args.log or 'simulation'}"))
        print(f"wrote {args.params_out}")
    if rep:
        rep.data["identified"] = values
        rep.data["uncertainty"] = unc
        rep.data["cli"] = to_jsonable(out_json)
        path = rep.save()
        print(f"wrote {path}")
    else:
        print(json.dumps(to_jsonable({"identified": values, "uncertainty": unc})))
    return 0
