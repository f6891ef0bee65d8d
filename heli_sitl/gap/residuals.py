"""Where the gap lies: the residual (measured - simulated) of the nominal multiple-shooting
replay broken down per output channel, per frequency band, per flight regime, and its cross-correlation with
each input.

All statistics are computed segment by segment (each segment is a contiguous piece of replay) and pooled.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from heli_sitl.gap.candidates import Case
from heli_sitl.gap.data import ANGLES, nanmean
from heli_sitl.gap.engine import Engine
from heli_sitl.state import COMMANDS

BANDS_HZ = ((0.0, 0.5), (0.5, 2.0), (2.0, 5.0), (5.0, np.inf))
INPUTS = COMMANDS
# the input -> output pairs whose frequency response is compared (when the output is measured)
FR_PAIRS = (("delta_phi", "p"), ("delta_theta", "q"), ("delta_psi", "r"), ("delta_o", "vz"),
            ("delta_phi", "phi"), ("delta_theta", "theta"), ("delta_psi", "psi"), ("delta_o", "z"))
MAX_LAG_S = 0.5


@dataclass
class WhereAnalysis:
    channels: tuple
    rms: dict                        # channel -> rms residual (SI)
    rms_weighted: dict               # channel -> rms / noise sigma
    band_power: dict                 # channel -> [fraction of residual power per band]
    bands_hz: tuple
    spectrum: dict                   # channel -> (f_hz, psd of residual)
    freq_response: list              # [{input, output, f_hz, gain_meas, gain_sim, phase_meas_deg, ..., coherence}]
    regimes: dict                    # regime -> {"edges": (nb+1,), "rms_weighted": (nb,), "count": (nb,)}
    xcorr: list                      # [{input, channel, peak_lag_s, peak, lags_s, values}]
    notes: list = field(default_factory=list)


def _segments(eng: Engine, rows: np.ndarray):
    """Split pooled rows back into their contiguous segments (index arrays into rows)."""
    cuts = np.nonzero(np.diff(rows) != 1)[0] + 1
    return np.split(np.arange(len(rows)), cuts)


def analyse(eng: Engine, case: Case | None = None) -> WhereAnalysis:
    case = case or Case()
    seg = np.arange(len(eng.starts))
    if eng.seg_ok.any():
        seg = seg[eng.seg_ok]   # the segments the diagnosis scores (no dropout at the start, no ground contact)
    rows, r, pred = eng.residual_rows(case, seg)
    chans = eng.channels
    fs = 1.0 / eng.data.dt_row_s
    rms = {c: float(np.sqrt(nanmean(r[:, j] ** 2))) for j, c in enumerate(chans)}
    rmsw = {c: rms[c] / eng.sigma[j] for j, c in enumerate(chans)}
    pieces = [p for p in _segments(eng, rows) if len(p) >= 16]
    notes = []
    # --- spectra of the residual ----------------------------------------------------------------------
    nper = int(min(256, min((len(p) for p in pieces), default=16)))
    spectrum, band_power = {}, {}
    for j, c in enumerate(chans):
        acc, n = None, 0
        for p in pieces:
            x = np.nan_to_num(r[p, j] - nanmean(r[p, j]))
            f, pxx = signal.welch(x, fs=fs, nperseg=min(nper, len(x)))
            if acc is None or len(pxx) != len(acc):
                if acc is None:
                    acc, fref = pxx * 0, f
                if len(pxx) != len(acc):
                    continue
            acc = acc + pxx
            n += 1
        if acc is None or n == 0:
            continue
        psd = acc / n
        spectrum[c] = (fref, psd)
        tot = float(np.sum(psd)) or 1.0
        band_power[c] = [float(np.sum(psd[(fref >= lo) & (fref < hi)]) / tot) for lo, hi in BANDS_HZ]
    # --- frequency responses: measured and simulated, with coherence ----------------------------------
    fr = []
    u_rows = eng.data.delta[rows]
    for inp, out in FR_PAIRS:
        if out not in chans:
            continue
        j = chans.index(out)
        i = INPUTS.index(inp)
        if np.std(u_rows[:, i]) < 1e-12:
            continue
        sxy_m = sxy_s = sxx = syy_m = 0.0
        n = 0
        for p in pieces:
            if len(p) < nper:
                continue
            mp = eng.meas[rows[p], j]
            if not np.isfinite(mp).any():          # a dropout over the whole piece: nothing to compare
                continue
            u = u_rows[p, i] - u_rows[p, i].mean()
            ym = np.nan_to_num(mp - nanmean(mp))
            ys = pred[p, j] - pred[p, j].mean()
            f, a = signal.csd(u, ym, fs=fs, nperseg=nper)
            _, b = signal.csd(u, ys, fs=fs, nperseg=nper)
            _, cxx = signal.welch(u, fs=fs, nperseg=nper)
            _, cyy = signal.welch(ym, fs=fs, nperseg=nper)
            sxy_m, sxy_s, sxx, syy_m = sxy_m + a, sxy_s + b, sxx + cxx, syy_m + cyy
            n += 1
        if n == 0:
            continue
        hm = sxy_m / np.maximum(sxx, 1e-300)
        hs = sxy_s / np.maximum(sxx, 1e-300)
        coh = np.abs(sxy_m) ** 2 / np.maximum(sxx * syy_m, 1e-300)
        fr.append({"input": inp, "output": out, "f_hz": f, "gain_meas": np.abs(hm), "gain_sim": np.abs(hs),
                   "phase_meas_deg": np.degrees(np.angle(hm)), "phase_sim_deg": np.degrees(np.angle(hs)),
                   "coherence": coh})
    # --- flight regimes ------------------------------------------------------------------------------
    x0_rows = {c: eng.meas[rows, j] for j, c in enumerate(chans)}
    regimes = {}
    wr = np.sqrt(nanmean((r / eng.sigma) ** 2, axis=1))
    cand = {}
    if "z" in x0_rows:
        cand["height_above_ground_m"] = -x0_rows["z"]
    cand["collective_rad"] = u_rows[:, 0]
    if "phi" in x0_rows or "theta" in x0_rows:
        cand["attitude_rad"] = np.sqrt(np.nan_to_num(x0_rows.get("phi", 0.0)) ** 2
                                       + np.nan_to_num(x0_rows.get("theta", 0.0)) ** 2)
    if any(c in x0_rows for c in ("p", "q", "r")):
        cand["rate_rad_s"] = np.sqrt(sum(np.nan_to_num(x0_rows[c]) ** 2 for c in ("p", "q", "r") if c in x0_rows))
    if all(c in x0_rows for c in ("vx", "vy")):
        cand["ground_speed_m_s"] = np.hypot(x0_rows["vx"], x0_rows["vy"])
    for name, v in cand.items():
        v = np.asarray(v, dtype=float) * np.ones(len(rows))
        ok = np.isfinite(v) & np.isfinite(wr)
        if ok.sum() < 20 or np.ptp(v[ok]) < 1e-12:
            continue
        edges = np.unique(np.quantile(v[ok], np.linspace(0, 1, 5)))
        if len(edges) < 2:
            continue
        k = np.clip(np.searchsorted(edges, v[ok], side="right") - 1, 0, len(edges) - 2)
        rm = np.array([np.sqrt(np.mean(wr[ok][k == b] ** 2)) if np.any(k == b) else np.nan
                       for b in range(len(edges) - 1)])
        cnt = np.array([int(np.sum(k == b)) for b in range(len(edges) - 1)])
        regimes[name] = {"edges": edges, "rms_weighted": rm, "count": cnt}
    # --- cross-correlation residual x input (peak lag: unmodelled dynamics, its lag ~ a delay) ---------
    xc = []
    max_lag = int(round(MAX_LAG_S * fs))
    lags = np.arange(-max_lag, max_lag + 1)
    for i, inp in enumerate(INPUTS):
        for j, c in enumerate(chans):
            num = np.zeros(len(lags))
            den_u = den_r = 0.0
            for p in pieces:
                if len(p) <= 2 * max_lag:
                    continue
                u = np.diff(u_rows[p, i])               # input changes: what excites unmodelled dynamics
                e = np.nan_to_num(np.diff(r[p, j]))
                if c in ANGLES:
                    e = np.nan_to_num(np.diff(r[p, j]))
                full = signal.correlate(e, u, mode="full")
                mid = len(u) - 1
                num += full[mid + lags]
                den_u += float(u @ u)
                den_r += float(e @ e)
            if den_u <= 0 or den_r <= 0:
                continue
            vals = num / np.sqrt(den_u * den_r)
            pos = lags > 0          # causal part: lag 0 holds closed-loop feedback of measurement noise
            k = int(np.argmax(np.abs(np.where(pos, vals, 0.0))))
            xc.append({"input": inp, "channel": c, "peak_lag_s": float(lags[k] / fs), "peak": float(vals[k]),
                       "lag0": float(vals[lags == 0][0]), "lags_s": lags / fs, "values": vals})
    xc.sort(key=lambda d: -abs(d["peak"]))
    if xc and xc[0]["peak_lag_s"] > 0 and abs(xc[0]["peak"]) > 0.2:
        notes.append(f"residual of {xc[0]['channel']} follows {xc[0]['input']} changes by {xc[0]['peak_lag_s']:.2f} s "
                     f"(normalised peak {xc[0]['peak']:.2f}): unmodelled dynamics or a delay")
    return WhereAnalysis(channels=chans, rms=rms, rms_weighted=rmsw, band_power=band_power, bands_hz=BANDS_HZ,
                         spectrum=spectrum, freq_response=fr, regimes=regimes, xcorr=xc, notes=notes)
