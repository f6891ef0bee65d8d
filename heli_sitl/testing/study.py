"""Studies on simulated stand data (section 4): recovery across seeds, the paper structure's bias decomposed,
Table II (ten sections of a 10-minute session), and Fig. 13's coupled check.

All randomness from numpy Generators seeded by the integers passed in.
"""
from __future__ import annotations

import numpy as np

from heli_sitl.params import HeliParams
from heli_sitl.sysid.arx import arx_fit, remove_trim
from heli_sitl.sysid.convert import TF, d2c
from heli_sitl.sysid.physical import cyclic_axis, inertia_from_paper_tf
from heli_sitl.sysid.pipeline import identify, identify_flybar, identify_paper, oe_fit, predict, truth
from heli_sitl.sysid.prefilter import PAPER_PREFILTERS
from heli_sitl.sysid.simplify import simplify_paper
from heli_sitl.testing.experiments import StandSession, coupled_session, stand_session

# the values compared with the truth, per axis
KEYS = {
    "roll": ("i_xx_kg_m2", "pole_per_s", "pole_abs"),
    "pitch": ("i_yy_kg_m2", "pole_per_s", "pole_abs"),
    "yaw": ("i_zz_kg_m2", "k_g_n_m_s_per_rad", "pole_per_s", "k_m_n_m_per_deg"),
    "heave": ("k1_per_s", "k2_per_s2", "k3_per_s2", "k5_per_s", "k6_per_s2"),
}


def _row(axis, structure, seed, res, p):
    tr = truth(p, axis)
    ph = dict(res.physical)
    if axis == "heave" and "k3_per_s2" not in ph and "k3k4_per_s4" in ph:
        ph["k3_per_s2"] = ph["k3k4_per_s4"] / ph["k6_per_s2"] if ph.get("k6_per_s2") else float("nan")
    vals = {k: float(ph.get(k, np.nan)) for k in KEYS[axis]}
    return {"axis": axis, "structure": structure, "seed": seed, "values": vals,
            "truth": {k: tr.get(k, float("nan")) for k in KEYS[axis]}, "rms": res.rms, "rms_all": res.rms_all}


def recovery(p: HeliParams, axes, seeds, duration_s: float = 40.0, options=None, keep_sessions: bool = False):
    """Fly and identify one session per (axis, seed). Returns (rows, {axis: (session, results) of the first seed})."""
    rows, first = [], {}
    for axis in axes:
        for seed in seeds:
            s = stand_session(p, axis, duration_s, np.random.default_rng(seed), options=options)
            res = identify(axis, s.u, s.y_meas, p, delta_o_rad=float(np.mean(s.delta[:, 0])))
            for name, r in res.items():
                rows.append(_row(axis, name, seed, r, p))
            if axis not in first or keep_sessions:
                first.setdefault(axis, (s, res))
    return rows, first


def summarise(rows):
    """Mean, std and the worst relative error per (axis, structure, key)."""
    out = {}
    for r in rows:
        d = out.setdefault((r["axis"], r["structure"]), {"n": 0, "vals": {}, "truth": r["truth"], "rms": [], "rms_all": []})
        d["n"] += 1
        d["rms"].append(r["rms"])
        d["rms_all"].append(r["rms_all"])
        for k, v in r["values"].items():
            d["vals"].setdefault(k, []).append(v)
    summ = {}
    for (axis, st), d in out.items():
        e = {"n": d["n"], "rms_mean": float(np.mean(d["rms"])), "rms_all_mean": float(np.mean(d["rms_all"]))}
        for k, v in d["vals"].items():
            v = np.asarray(v)
            t = d["truth"][k]
            e[k] = {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if v.size > 1 else 0.0, "truth": t,
                    "mean_rel_err": float(np.mean(v) / t - 1) if t else float("nan"),
                    "max_rel_err": float(np.max(np.abs(v / t - 1))) if t else float("nan"),
                    "max_abs_err": float(np.max(np.abs(v - t)))}
        summ[f"{axis}/{st}"] = e
    return summ


def bias_decomposition(p: HeliParams, axis: str, seed: int = 0, duration_s: float = 40.0):
    """Roll or pitch: the paper structure's bias split into its causes, on one session.

    Variants (I from eq. 32's gain and pole, the pole a of K/(s(s+a))):
      paper            the paper's procedure (output-only prefilter, ARX, noisy output)
      arx_matched      ARX with the same filter on input and output, noisy output
      arx_matched_true the same on the noise-free output (no measurement noise in the regressors)
      oe2_true         output error with eq. 32's second-order structure on the noise-free output:
                       what remains is the structure's own bias (a 2nd-order fit to the 3rd-order system)
      flybar           the flybar-aware structure by output error on the noisy output
    """
    s = stand_session(p, axis, duration_s, np.random.default_rng(seed))
    ax = cyclic_axis(p, axis)
    fs = 50.0
    out = {"truth": {"inertia": ax.inertia, "pole_per_s": ax.damping / ax.inertia, "gain": ax.m_delta / ax.inertia}}

    def from_tf(h: TF):
        gain, pole = h.num[-1], h.den[1]
        est = inertia_from_paper_tf(ax, gain, pole)
        return {"gain": float(gain), "pole_per_s": float(pole), "inertia_from_gain": est["from_gain"],
                "inertia_from_pole": est["from_pole"], "inertia_mean": est["mean"]}

    r = identify_paper(axis, s.u, s.y_meas, p)
    out["paper"] = from_tf(r.simplified)
    pf = PAPER_PREFILTERS[axis].matched()
    for name, y in (("arx_matched", s.y_meas), ("arx_matched_true", s.y_true)):
        uh, _ = remove_trim(s.u)
        yh, _ = remove_trim(y)
        uf, yf = pf.apply(uh, yh, fs)
        fit = arx_fit(uf, yf, 2, 3, 0, 1 / fs)
        simp, _ = simplify_paper(d2c(fit.tf), axis)
        out[name] = from_tf(simp)
    uh, _ = remove_trim(s.u)
    yh, _ = remove_trim(s.y_true)
    uf, yf = pf.apply(uh, yh, fs)
    nom = ax.tf_paper()
    th, _ = oe_fit(lambda t: TF([t[0]], [1.0, t[1], 0.0]), np.array([nom.num[-1], nom.den[1]]),
                    np.array([True, True]), uf, yf, pf.input.apply(np.ones_like(uh), fs), 1 / fs)
    out["oe2_true"] = from_tf(TF([th[0]], [1.0, th[1], 0.0]))
    f = identify_flybar(axis, s.u, s.y_meas, p)
    out["flybar"] = {"gain": f.physical["gain"], "inertia_from_gain": f.physical[_ikey(axis)],
                     "inertia_from_a0": f.physical[f"{_ikey(axis)}_from_a0"]}
    return out


LOOPS = {"open loop": dict(feedback=False), "closed on the truth (pilot)": dict(),
         "closed on the measurement (autopilot)": dict(sees_measured=True)}


def loop_study(p: HeliParams, axes=("roll", "pitch", "yaw"), seeds=range(5), duration_s: float = 40.0):
    """The closed-loop contribution to the bias: the same pilot excitation flown open loop, closed on the
    true attitude (a human watching the helicopter) and closed on the Polhemus output (an autopilot).
    Returns {axis: {loop: {structure: (mean relative error, std relative)}}} of the inertia."""
    import dataclasses
    from heli_sitl.testing.experiments import STYLES
    key = {"roll": "i_xx_kg_m2", "pitch": "i_yy_kg_m2", "yaw": "i_zz_kg_m2"}
    out = {}
    for axis in axes:
        t = truth(p, axis)[key[axis]]
        out[axis] = {}
        for name, kw in LOOPS.items():
            style = dataclasses.replace(STYLES[axis], **kw)
            vals = {"paper": [], "flybar": []}
            for seed in seeds:
                s = stand_session(p, axis, duration_s, np.random.default_rng(seed), style=style)
                for st, r in identify(axis, s.u, s.y_meas, p).items():
                    vals[st].append(r.physical[key[axis]] / t - 1.0)
            out[axis][name] = {st: (float(np.mean(v)), float(np.std(v, ddof=1))) for st, v in vals.items()}
    return out


def _ikey(axis):
    return "i_xx_kg_m2" if axis == "roll" else "i_yy_kg_m2"


def table2(p: HeliParams, axis: str, seed: int = 0, total_s: float = 600.0, n_sections: int = 10, options=None):
    """Section 4.4: one session of total_s seconds split into n_sections; identify each. Returns rows."""
    s = stand_session(p, axis, total_s, np.random.default_rng(seed), options=options)
    n = s.t_s.size // n_sections
    rows = []
    for i in range(n_sections):
        sl = slice(i * n, (i + 1) * n)
        res = identify(axis, s.u[sl], s.y_meas[sl], p, delta_o_rad=float(np.mean(s.delta[sl, 0])))
        for name, r in res.items():
            rows.append(_row(axis, name, i, r, p))
    return rows


def coupled_check(p: HeliParams, models: dict, seed: int = 0, duration_s: float = 40.0):
    """Fig. 13: single-axis models predict a session where roll and pitch are both commanded.
    models: {'roll': {'paper': AxisResult, 'flybar': AxisResult}, 'pitch': {...}}.
    Returns ({axis: {structure: rms}}, (roll session, pitch session), {axis: {structure: y_sim}})."""
    roll, pitch = coupled_session(p, duration_s, np.random.default_rng(seed))
    rms_out, sims = {}, {}
    for axis, sess in (("roll", roll), ("pitch", pitch)):
        rms_out[axis], sims[axis] = {}, {}
        for name, res in models[axis].items():
            y_sim, e = predict(res, sess.u, sess.y_meas, mode="paper")
            y_all, e_all = predict(res, sess.u, sess.y_meas, mode="all")
            rms_out[axis][name] = {"rms": e, "rms_all": e_all}
            sims[axis][name] = y_all
    return rms_out, (roll, pitch), sims


__all__ = ["recovery", "summarise", "bias_decomposition", "table2", "coupled_check", "loop_study", "KEYS",
           "StandSession"]
