"""The gap report: Markdown and HTML with SVG plots (heli_sitl.gap.svgplot), a JSON summary, and a .rrd holding the
measured, nominal and corrected trajectories (heli_sitl.recording.Recorder).

Files written into the report folder: report.md, report.html, diagnosis.json, gap.rrd, and SVGs:
overlay.svg (measured / nominal / corrected), residuals.svg, spectra.svg, regimes.svg, freq_response.svg,
xcorr.svg.

The replay's set-up is reported with the answer: the initial-state fit window the engine took for this log, the
long window's extra bias it measured against the floor (Engine.window_choice, docs/gap.md section 1), and the
segment-length ladder at the window taken (diagnosis.json "init_window" and "segment_choice").
"""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from heli_sitl.gap.candidates import build_case
from heli_sitl.gap.data import STATE_TO_OUTPUT, nanmean
from heli_sitl.gap.diagnose import Diagnosis
from heli_sitl.gap.engine import BIAS_SHARE, INIT_WINDOWS_S
from heli_sitl.gap.kinds import Verdict
from heli_sitl.gap.residuals import WhereAnalysis
from heli_sitl.gap.svgplot import Figure


def _fmt(v, d=4):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{d}g}"


def init_window_dict(engine) -> dict:
    """The initial-state fit window the engine took and what its choice measured (Engine.window_choice; the
    numbers are null where no choice was made, e.g. a window set by hand). Noise-variance units throughout."""
    wc = engine.window_choice
    w = tuple(float(x) for x in engine.init_window)
    long_w = tuple(float(x) for x in INIT_WINDOWS_S[0])
    out = {"window_s": [-w[0], w[1]], "taken": "long" if w == long_w else "short" if w == INIT_WINDOWS_S[1] else
           "other", "floor_taken_ms": float(engine.noise_ms), "chosen_at_segment_s": None,
           "extra_bias_long_ms": None, "floor_long_ms": None, "limit_ms": None, "pred_diff_ms": None,
           "noise_part_ms": None, "short_would_lose_segments": None}
    if wc:
        limit = BIAS_SHARE * wc["floor_long"]
        out.update(chosen_at_segment_s=float(wc["seg_len_s"]), extra_bias_long_ms=float(wc["extra_bias_long"]),
                   floor_long_ms=float(wc["floor_long"]), limit_ms=float(limit),
                   pred_diff_ms=float(wc["pred_diff_ms"]), noise_part_ms=float(wc["noise_part"]),
                   # the bias asked for the short window but the long one was kept: the short one lost segments
                   short_would_lose_segments=bool(wc["extra_bias_long"] > limit and out["taken"] == "long"))
    return out


def init_window_line(iw: dict) -> str:
    """One line for report.md/html: the window taken and why."""
    a, b = iw["window_s"]
    head = f"Initial-state fit window **[{a:+.3g}, {b:+.3g}] s** ({iw['taken']})"
    if iw["extra_bias_long_ms"] is None:
        return head + f", not chosen by its bias here; floor {iw['floor_taken_ms']:.2f} noise variances."
    why = ("above" if iw["extra_bias_long_ms"] > iw["limit_ms"] else "within")
    tail = "; the short window would lose segments, so the long one is kept" if iw["short_would_lose_segments"] \
        else ""
    return (head + f": the long window's extra bias {iw['extra_bias_long_ms']:.2f} noise variances, measured at "
            f"{iw['chosen_at_segment_s']:.1f} s segments, is {why} its limit {iw['limit_ms']:.2f} ({BIAS_SHARE:g} "
            f"of the floor {iw['floor_long_ms']:.2f}){tail}; floor at the window taken "
            f"{iw['floor_taken_ms']:.2f}.")


def summary_dict(dg: Diagnosis, where: WhereAnalysis | None = None, source: str = "", engine=None) -> dict:
    """The JSON summary; with the engine, also the initial-state window taken ("init_window")."""
    out = {
        "log": source, "verdict": str(dg.verdict), "named": dg.named, "groups": dg.groups,
        "ambiguous": [{"a": a, "b": b, "why": w} for a, b, w in dg.ambiguous],
        "segment_length_s": dg.seg_len_s, "segment_choice": [[float(a), float(b)] for a, b in dg.seg_table],
        "n_train_segments": dg.n_train, "n_test_segments": dg.n_test,
        "heldout_rms_before": dg.rms_before, "heldout_rms_after": dg.rms_after,
        "shrink_pct": dg.shrink_pct, "gap_shrink_pct": dg.gap_shrink_pct,
        "heldout_ms_nominal": dg.test_cost_nominal / max(dg.n_test_obs, 1),
        "heldout_ms_final": dg.test_cost_final / max(dg.n_test_obs, 1), "noise_only_ms": dg.noise_ms,
        "effects": [{"candidate": f.candidate, "effect": f.effect, "heldout_reduction": f.gain, "score": f.score,
                     "params": {n: {"value": v, "ci95": c, "unit": u} for n, (v, c, u) in f.params_dict().items()}}
                    for f in dg.accepted],
        "ranking_round1": [{"candidate": f.candidate, "effect": f.effect, "heldout_reduction": f.gain,
                            "score": f.score, "n_params": f.n_params, "stage": "screened" if f.screened else "refit"}
                           for f in (dg.rounds[0] if dg.rounds else [])],
        "timings_s": dg.timings,
        "ground_contact_segments_t0_s": list(dg.contact_t0_s), "ground_contact_rows_left_out": dg.contact_rows,
    }
    if engine is not None:
        out["init_window"] = init_window_dict(engine)
    if where is not None:
        out["where"] = {"rms": where.rms, "rms_over_noise": where.rms_weighted, "band_power": where.band_power,
                        "bands_hz": [list(b) for b in where.bands_hz],
                        "xcorr_top": [{k: v for k, v in x.items() if k not in ("lags_s", "values")}
                                      for x in where.xcorr[:8]],
                        "regimes": {k: {"edges": v["edges"].tolist(), "rms_over_noise": v["rms_weighted"].tolist(),
                                        "count": v["count"].tolist()} for k, v in where.regimes.items()},
                        "notes": where.notes}
    return json.loads(json.dumps(out, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else float(o)))


MAX_CHANNELS = 4    # channels drawn in the overlay and residual figures (largest nominal residual first; all are
                    # in the tables, the JSON and the .rrd)
MAX_FR = 2          # frequency-response pairs drawn


def _plots(diag, dg: Diagnosis, where: WhereAnalysis, out: Path) -> list:
    """The report's figures as SVG (heli_sitl.gap.svgplot: text, no plotting library; series decimated to the
    pixel count keeping each pixel column's extremes)."""
    eng = diag.engine
    seg = np.arange(len(eng.starts))
    rows, r_nom, p_nom = eng.residual_rows(build_case([], eng.ctx), seg)
    _, r_cor, p_cor = eng.residual_rows(build_case(dg.parts, eng.ctx), seg)
    t = eng.data.t_s[rows]
    chans = eng.channels
    imgs = []
    w_rms = np.sqrt(nanmean((r_nom / eng.sigma) ** 2, axis=0)) if len(rows) else np.zeros(len(chans))
    show = sorted(np.argsort(-np.nan_to_num(w_rms))[:MAX_CHANNELS].tolist())
    n = len(show)
    ncol = 2 if n > 1 else 1
    nrow = int(np.ceil(n / ncol))
    xlim = (float(eng.data.t_s[0]), float(eng.data.t_s[-1]))
    # segments drawn as one line each: NaN between them breaks the line
    brk = np.nonzero(np.diff(rows) != 1)[0] + 1
    t_b = np.insert(t.astype(float), brk, np.nan)
    # overlay
    fig = Figure(nrow, ncol, title=f"measured vs replay, {dg.seg_len_s:.1f} s segments")
    for a_, j in enumerate(show):
        ax = fig[a_ // ncol, a_ % ncol]
        ax.xlim, ax.ylabel = xlim, STATE_TO_OUTPUT.get(chans[j], chans[j])
        first = a_ == 0
        ax.dots(eng.data.t_s, eng.meas[:, j], "grey", label="measured" if first else None)
        ax.line(t_b, np.insert(p_nom[:, j].astype(float), brk, np.nan), "red", 0.8, "nominal" if first else None)
        ax.line(t_b, np.insert(p_cor[:, j].astype(float), brk, np.nan), "green", 0.8,
                "corrected" if first else None)
        if a_ // ncol == nrow - 1:
            ax.xlabel = "t s"
    fig.save(out / "overlay.svg")
    imgs.append(("overlay.svg", "Measured (dots), nominal (red) and corrected (green) multiple-shooting replay"))
    # residuals
    fig = Figure(nrow, ncol, panel_h=135.0)
    for a_, j in enumerate(show):
        ax = fig[a_ // ncol, a_ % ncol]
        ax.xlim, ax.ylabel = xlim, f"res {chans[j]}"
        ax.dots(t, r_nom[:, j], "red", 1.4)
        ax.dots(t, r_cor[:, j], "green", 1.4)
        ax.hline(0.0)
        if a_ // ncol == nrow - 1:
            ax.xlabel = "t s"
    fig.save(out / "residuals.svg")
    imgs.append(("residuals.svg", "Residual measured - simulated: nominal (red), corrected (green)"))
    # spectra
    if where.spectrum:
        fig = Figure(1, 1, panel_w=620.0, panel_h=260.0)
        ax = fig[0, 0]
        ax.ylog, ax.xlabel, ax.ylabel = True, "Hz", "residual PSD / sigma^2 (1/Hz)"
        for j, (c, (f, psd)) in enumerate(where.spectrum.items()):
            ax.line(f[1:], psd[1:] / eng.sigma[chans.index(c)] ** 2 + 1e-30, j, 0.9, c)
        for lo, _ in where.bands_hz[1:]:
            ax.vline(lo)
        fig.save(out / "spectra.svg")
        imgs.append(("spectra.svg", "Residual spectra (nominal), normalised by each channel's noise variance"))
    # regimes: one axes, a group of quartile bars per regime variable
    if where.regimes:
        fig = Figure(1, 1, panel_w=680.0, panel_h=180.0)
        ax = fig[0, 0]
        ax.ylabel = "rms residual / sigma"
        labels = []
        for a, (name, reg) in enumerate(where.regimes.items()):
            v = np.asarray(reg["rms_weighted"], dtype=float)
            ax.bars(a * (len(v) + 1) + np.arange(len(v)), v, a)
            labels.append((a * (len(v) + 1) + (len(v) - 1) / 2, name))
        ax.set_xticks([x for x, _ in labels], [nm for _, nm in labels])
        fig.save(out / "regimes.svg")
        imgs.append(("regimes.svg", "Residual by flight regime (quartile bins, low to high, per variable)"))
    # frequency responses
    if where.freq_response:
        frs = where.freq_response[:MAX_FR]
        fig = Figure(3, len(frs), panel_w=330.0, panel_h=120.0)
        for a, fr in enumerate(frs):
            f = fr["f_hz"]
            m = (f > 0) & (f < 10)
            g, ph, co = fig[0, a], fig[1, a], fig[2, a]
            g.xlog = g.ylog = ph.xlog = co.xlog = True
            g.title = f"{fr['input']} -> {fr['output']}"
            g.line(f[m], fr["gain_meas"][m], "black", 1.0, "measured" if a == 0 else None)
            g.line(f[m], fr["gain_sim"][m], "red", 1.0, "nominal" if a == 0 else None)
            ph.line(f[m], fr["phase_meas_deg"][m], "black")
            ph.line(f[m], fr["phase_sim_deg"][m], "red")
            co.line(f[m], fr["coherence"][m], "blue")
            co.ylim, co.xlabel = (0.0, 1.05), "Hz"
            if a == 0:
                g.ylabel, ph.ylabel, co.ylabel = "gain", "phase deg", "coherence"
        fig.save(out / "freq_response.svg")
        imgs.append(("freq_response.svg", "Frequency response, measured vs nominal replay, with coherence"))
    if where.xcorr:
        fig = Figure(1, 1, panel_w=620.0, panel_h=220.0)
        ax = fig[0, 0]
        ax.xlabel = "lag s (positive: residual after the input change)"
        for k, x in enumerate(where.xcorr[:5]):
            ax.line(x["lags_s"], x["values"], k, 1.0, f"{x['input']} x res {x['channel']}")
        ax.vline(0.0, "black")
        fig.save(out / "xcorr.svg")
        imgs.append(("xcorr.svg", "Cross-correlation of residual changes with input changes (top five pairs)"))
    return imgs, (rows, p_nom, p_cor)


def _rrd(diag, dg, preds, path: Path) -> str | None:
    try:
        from heli_sitl.recording import Recorder
    except ImportError:
        return "heli_sitl.recording is missing: no .rrd written"
    from heli_sitl.state import N_OUT, N_STATE, S
    eng = diag.engine
    rows, p_nom, p_cor = preds
    n = len(eng.data.t_s)
    x = np.zeros((n, N_STATE))
    x[:, S["omega_rotor"]] = eng.params.omega_rad_s
    x[:, S["z"]] = -1.0
    for j, c in enumerate(eng.channels):
        v = eng.meas[:, j].copy()
        ok = np.isfinite(v)
        x[:, S[c]] = np.interp(np.arange(n), np.nonzero(ok)[0], v[ok]) if ok.any() else 0.0
    extra = {}
    for j, c in enumerate(eng.channels):
        for name, src in (("nominal", p_nom), ("corrected", p_cor)):
            col = np.full(n, np.nan)
            col[rows] = src[:, j]
            extra[f"gap_{name}/{c}"] = col
        extra[f"gap_measured/{c}"] = eng.meas[:, j]
    with Recorder(path, app_id="heli_sitl_gap", recording_id="gap", params=eng.params) as rec:
        rec.log_block(eng.data.t_s, x, np.zeros((n, N_OUT)), eng.data.delta, extra=extra)
    return None


def _md_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def write_report(diag, dg: Diagnosis, where: WhereAnalysis, folder, source: str = "") -> dict:
    """Write the report folder; returns the summary dict (also in diagnosis.json)."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    imgs, preds = _plots(diag, dg, where, out)
    rrd_note = _rrd(diag, dg, preds, out / "gap.rrd")
    summ = summary_dict(dg, where, source, diag.engine)
    summ["rrd"] = None if rrd_note else "gap.rrd"
    (out / "diagnosis.json").write_text(json.dumps(summ, indent=2) + "\n")
    blocks = []
    H = lambda lvl, t: blocks.append(("h", lvl, t))          # noqa: E731
    P = lambda t: blocks.append(("p", t))                      # noqa: E731
    T = lambda h, r: blocks.append(("table", h, r))            # noqa: E731
    H(1, f"Sim-to-real gap: {source or 'log'}")
    eng = diag.engine
    P(f"Stand: **{eng.data.stand}**; {len(eng.data.t_s)} rows over {eng.data.duration_s:.1f} s; channels "
      f"{', '.join(eng.channels)}. Replay: averaged flybar, RK4 step {eng.h * 1000:.0f} ms, "
      f"multiple shooting in **{dg.seg_len_s:.1f} s** segments ({dg.n_train} used for fitting, {dg.n_test} held out).")
    P(init_window_line(summ["init_window"]))
    if dg.contact_line:
        P(dg.contact_line.capitalize() + ".")
    if dg.seg_table:
        T(["segment length s", "worst prediction change / sigma", "taken"],
          [[f"{L:.3g}", f"{r:.2f}", "yes" if abs(L - dg.seg_len_s) < 1e-9 else ""] for L, r in dg.seg_table])
    H(2, "Which effect")
    if dg.verdict == Verdict.EFFECT:
        P("Named: **" + "**, then **".join(" / ".join(g) for g in dg.groups) + "**.")
    elif dg.verdict == Verdict.NO_EFFECT:
        P("**No effect**: the nominal model explains the log to within the sensor noise "
          f"(held-out mean square {summ['heldout_ms_nominal']:.2f} noise variances, noise-only expectation "
          f"{dg.noise_ms:.2f}).")
    else:
        P("**Unexplained**: the nominal residual is above the noise "
          f"({summ['heldout_ms_nominal']:.2f} vs {dg.noise_ms:.2f} noise variances) but no candidate pays.")
    for a, b, why in dg.ambiguous:
        P(f"Ambiguous: **{a}** and **{b}** ({why}).")
    if dg.accepted:
        T(["step", "candidate", "effect", "held-out reduction", "parameter", "value", "95% CI +-", "unit"],
          [[i + 1, f.candidate, f.effect, f"{100 * f.gain:.1f}%", n, _fmt(v), _fmt(c, 2), u]
           for i, f in enumerate(dg.accepted) for n, (v, c, u) in f.params_dict().items()])
    H(2, "How far")
    P(f"Held-out rms shrink **{dg.shrink_pct:.1f}%** (weighted, all channels); the gap above the noise floor "
      f"shrinks **{dg.gap_shrink_pct:.1f}%**.")
    T(["channel", "noise sigma", "held-out rms before", "after", "shrink"],
      [[c, _fmt(dg.noise[c], 3), _fmt(dg.rms_before[c]), _fmt(dg.rms_after[c]),
        f"{100 * (1 - dg.rms_after[c] / dg.rms_before[c]):.1f}%" if dg.rms_before[c] > 0 else "-"]
       for c in eng.channels])
    if dg.rounds:
        H(3, "Candidate ranking (first round)")
        P("Refitted on the full training budget and scored on all held-out segments, or (screened) scored in "
          "the screening stage only (12 s training, 30 s held out).")
        T(["candidate", "effect", "params", "held-out reduction", "score", "stage"],
          [[f.candidate, f.effect, f.n_params, f"{100 * f.gain:.1f}%", f"{f.score:.3f}",
            "screened" if f.screened else "refit"] for f in dg.rounds[0]])
    H(2, "Where")
    T(["channel", "rms", "rms / sigma"] + [f"{lo:g}-{hi:g} Hz" for lo, hi in where.bands_hz],
      [[c, _fmt(where.rms[c]), f"{where.rms_weighted[c]:.2f}"]
       + [f"{100 * b:.0f}%" for b in where.band_power.get(c, [np.nan] * len(where.bands_hz))] for c in eng.channels])
    for name, reg in where.regimes.items():
        e = reg["edges"]
        T([name, "rms / sigma", "rows"],
          [[f"{e[i]:.3g}..{e[i + 1]:.3g}", f"{reg['rms_weighted'][i]:.2f}", int(reg["count"][i])]
           for i in range(len(e) - 1)])
    if where.xcorr:
        P("Cross-correlation of residual changes with input changes (positive lag: the residual follows the "
          "input; its lag estimates a delay):")
        T(["input", "channel", "peak lag s", "peak"],
          [[x["input"], x["channel"], f"{x['peak_lag_s']:.3f}", f"{x['peak']:.2f}"] for x in where.xcorr[:8]])
    for note in where.notes:
        P(note)
    if rrd_note:
        P(rrd_note)
    else:
        P("Trajectories: `gap.rrd` (entities gap_measured/*, gap_nominal/*, gap_corrected/*).")
    for f, cap in imgs:
        blocks.append(("img", f, cap))
    md, ht = [], ["<html><head><meta charset='utf-8'><title>gap report</title></head><body>"]
    for b in blocks:
        if b[0] == "h":
            md.append("#" * b[1] + " " + b[2] + "\n")
            ht.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
        elif b[0] == "p":
            md.append(b[1] + "\n")
            t = html.escape(b[1])
            while "**" in t:
                t = t.replace("**", "<b>", 1).replace("**", "</b>", 1)
            ht.append(f"<p>{t}</p>")
        elif b[0] == "table":
            md.append(_md_table(b[1], b[2]) + "\n")
            ht.append("<table border='1' cellspacing='0' cellpadding='3'><tr>"
                      + "".join(f"<th>{html.escape(str(h))}</th>" for h in b[1]) + "</tr>"
                      + "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                                for r in b[2]) + "</table>")
        else:
            md.append(f"![{b[2]}]({b[1]})\n")
            ht.append(f"<figure><img src='{b[1]}'><figcaption>{html.escape(b[2])}</figcaption></figure>")
    ht.append("</body></html>")
    (out / "report.md").write_text("\n".join(md))
    (out / "report.html").write_text("\n".join(ht))
    return summ
