"""Identification report: Markdown with PNG plots (matplotlib, Agg backend) and a JSON of the identified values.

Plots: per axis the time response (measured, and both models simulated from the input: Fig. 12), the
frequency response and coherence from the data with both fitted models' Bode overlaid, and the coupled
check (Fig. 13).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .frequency import estimate_frf

UNITS = {"roll": ("deg", 180 / math.pi), "pitch": ("deg", 180 / math.pi), "yaw": ("deg", 180 / math.pi),
         "heave": ("m", 1.0)}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def to_jsonable(x):
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (complex, np.complexfloating)):
        return [float(x.real), float(x.imag)]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _fmt(v, digits=4):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, (int, float, np.floating)):
        return f"{float(v):.{digits}g}"
    return str(v)


class Report:
    """Collects sections; `save()` writes report.md, identified.json and the PNGs into the directory."""

    def __init__(self, directory, title: str = "heli_sitl identification report (Kim & Tilbury 2004, section 4)"):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.md = [f"# {title}", ""]
        self.data: dict = {}

    # -----------------------------------------------------------------------------------------------------
    def add_text(self, text: str):
        self.md += [text, ""]

    def add_axis(self, axis: str, results: dict, t_s: np.ndarray, truth: dict | None = None,
                 fs_hz: float = 50.0, tag: str = ""):
        """One session's identification with both structures."""
        unit, k = UNITS[axis]
        name = f"{axis}{tag}"
        self.md += [f"## {axis} stand{(' (' + tag.strip('_') + ')') if tag else ''}", ""]
        keys = sorted({kk for r in results.values() for kk, vv in r.physical.items() if isinstance(vv, (int, float))})
        hdr = "| value | " + " | ".join(results) + (" | sim truth |" if truth else " |")
        self.md += [hdr, "|" + "---|" * (len(results) + 1 + (1 if truth else 0))]
        for kk in keys:
            row = [_fmt(r.physical.get(kk)) for r in results.values()]
            tv = [_fmt(truth.get(kk))] if truth else []
            self.md.append(f"| {kk} | " + " | ".join(row + tv) + " |")
        self.md.append("| rms, x0 from 50 points (Table I) | " + " | ".join(f"{r.rms * k:.3g} {unit}" for r in results.values())
                       + (" | |" if truth else " |"))
        self.md.append("| rms, x0 over all points | " + " | ".join(f"{r.rms_all * k:.3g} {unit}" for r in results.values())
                       + (" | |" if truth else " |"))
        self.md.append("")
        for st, r in results.items():
            self.md.append(f"- **{st}**: prefilter {r.prefilter}; continuous model `{r.continuous}`"
                           + (f"; simplified `{r.simplified}`" if st == "paper" else ""))
            if r.discrete is not None and st == "paper":
                self.md.append(f"  - H(z) = `{r.discrete}`")
            for n in r.notes:
                self.md.append(f"  - {n}")
        self.md.append("")
        self._plot_time(name, axis, results, t_s)
        self._plot_bode(name, axis, results, fs_hz)
        self.md += [f"![{axis} time response]({name}_time.png)", "", f"![{axis} frequency response]({name}_bode.png)", ""]
        self.data.setdefault("sessions", {})[name] = {st: r.summary() for st, r in results.items()}

    def _plot_time(self, name, axis, results, t_s):
        plt = _plt()
        unit, k = UNITS[axis]
        first = next(iter(results.values()))
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        a1.plot(t_s, first.y_meas * k, color="0.6", lw=0.8, label="measured (trim removed)")
        for st, r in results.items():
            a1.plot(t_s, r.y_sim * k, lw=1.1, label=f"{st} model (rms {r.rms * k:.2g} {unit})")
        a1.set_ylabel(f"{axis} [{unit}]")
        a1.legend(fontsize=8, loc="upper right")
        a1.set_title(f"{axis}: measured vs simulated from the input (initial state from the first 50 points)")
        a2.plot(t_s, first.u, lw=0.8)
        a2.set_ylabel("input (trim removed)")
        a2.set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(self.dir / f"{name}_time.png", dpi=90)
        plt.close(fig)

    def _plot_bode(self, name, axis, results, fs_hz):
        plt = _plt()
        first = next(iter(results.values()))
        try:
            frf = estimate_frf(first.u, first.y_meas, fs_hz, segment_s=min(10.0, first.u.size / fs_hz / 2))
        except ValueError:
            return
        w = 2 * np.pi * frf.f_hz
        fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
        good = frf.coherence >= 0.6
        for m, c, lab in ((good, "0.2", "data (H1), coherence >= 0.6"), (~good, "0.8", "data, coherence < 0.6")):
            a1.semilogx(frf.f_hz[m], frf.mag_db[m], ".", color=c, label=lab)
            a2.semilogx(frf.f_hz[m], np.degrees(np.angle(frf.h[m])), ".", color=c)
        for st, r in results.items():
            h = r.continuous.freqresp(w) if st != "paper" else r.discrete.freqresp(w)
            a1.semilogx(frf.f_hz, 20 * np.log10(np.abs(h)), label=f"{st} model")
            a2.semilogx(frf.f_hz, np.degrees(np.angle(h)))
        a3.semilogx(frf.f_hz, frf.coherence, color="k")
        a1.set_ylabel("|H| [dB]")
        a1.legend(fontsize=8)
        a1.set_title(f"{axis}: frequency response from the data, with the fitted models")
        a2.set_ylabel("phase [deg]")
        a3.set_ylabel("coherence")
        a3.set_ylim(0, 1.05)
        a3.set_xlabel("f [Hz]")
        fig.tight_layout()
        fig.savefig(self.dir / f"{name}_bode.png", dpi=90)
        plt.close(fig)

    # -----------------------------------------------------------------------------------------------------
    def add_summary(self, title: str, summary: dict, note: str = ""):
        """A recovery / Table II summary from study.summarise."""
        self.md += [f"## {title}", ""]
        if note:
            self.md += [note, ""]
        self.md += ["| axis / structure | value | mean | std | sim truth | mean error | worst error | n |",
                    "|---|---|---|---|---|---|---|---|"]
        for key, e in summary.items():
            for k, v in e.items():
                if not isinstance(v, dict) or not math.isfinite(v["mean"]):
                    continue
                t = v["truth"]
                rel = t not in (0, 0.0) and t == t
                me = f"{100 * v['mean_rel_err']:+.1f}%" if rel else _fmt(v["mean"] - t, 3)
                we = f"{100 * v['max_rel_err']:.1f}%" if rel else _fmt(v["max_abs_err"], 3)
                self.md.append(f"| {key} | {k} | {_fmt(v['mean'])} | {_fmt(v['std'], 3)} | {_fmt(t)} | {me} | {we} | {e['n']} |")
        self.md.append("")
        self.md += ["| axis / structure | mean rms (x0 from 50 points) | mean rms (x0 over all points) |", "|---|---|---|"]
        for key, e in summary.items():
            unit, k = UNITS[key.split("/")[0]]
            self.md.append(f"| {key} | {e['rms_mean'] * k:.3g} {unit} | {e['rms_all_mean'] * k:.3g} {unit} |")
        self.md.append("")
        self.data.setdefault("summaries", {})[title] = summary

    def add_bias(self, axis: str, dec: dict):
        self.md += [f"## Bias of the paper's structure, {axis} (one session)", "",
                    "| variant | gain K | pole a | I from K | I from a | I (paper: mean) |", "|---|---|---|---|---|---|"]
        t = dec["truth"]
        self.md.append(f"| sim truth (eq. 32) | {_fmt(t['gain'])} | {_fmt(t['pole_per_s'])} | {_fmt(t['inertia'])} "
                       f"| {_fmt(t['inertia'])} | {_fmt(t['inertia'])} |")
        for k in ("paper", "arx_matched", "arx_matched_true", "oe2_true"):
            v = dec[k]
            self.md.append(f"| {k} | {_fmt(v['gain'])} | {_fmt(v['pole_per_s'])} | {_fmt(v['inertia_from_gain'])} | "
                           f"{_fmt(v['inertia_from_pole'])} | {_fmt(v['inertia_mean'])} |")
        v = dec["flybar"]
        self.md.append(f"| flybar (3rd order, output error) | {_fmt(v['gain'])} | - | {_fmt(v['inertia_from_gain'])} | "
                       f"{_fmt(v['inertia_from_a0'])} (from a0) | - |")
        self.md += ["", "paper: the printed procedure (output-only prefilter, ARX, noisy output); arx_matched: ARX with the "
                    "same filter on input and output; arx_matched_true: the same on the noise-free output; oe2_true: "
                    "output error with eq. 32's structure on the noise-free output (the structure's own bias). "
                    "See docs/sysid.md.", ""]
        self.data.setdefault("bias", {})[axis] = dec

    def add_loop_study(self, ls: dict):
        """study.loop_study: inertia error (mean +- std) for open loop, pilot loop and autopilot loop."""
        self.md += ["## Closed-loop contribution to the bias (inertia error, mean +- std over seeds)", "",
                    "| axis | loop | paper structure | flybar-aware |", "|---|---|---|---|"]
        for ax, d in ls.items():
            for loop, v in d.items():
                self.md.append(f"| {ax} | {loop} | {100 * v['paper'][0]:+.1f}% +- {100 * v['paper'][1]:.1f}% | "
                               f"{100 * v['flybar'][0]:+.1f}% +- {100 * v['flybar'][1]:.1f}% |")
        self.md.append("")
        self.data["loop_study"] = ls

    def add_coupled(self, rms_out: dict, sessions, sims: dict):
        plt = _plt()
        self.md += ["## Coupled check (Fig. 13): single-axis models predict a roll+pitch session", "",
                    "| axis | structure | rms, x0 from 50 points | rms, x0 and input offset over all points |",
                    "|---|---|---|---|"]
        for axis, d in rms_out.items():
            for st, v in d.items():
                self.md.append(f"| {axis} | {st} | {math.degrees(v['rms']):.3g} deg | {math.degrees(v['rms_all']):.3g} deg |")
        fig, axs = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        for a, sess in zip(axs, sessions):
            yh = sess.y_meas - sess.y_meas.mean()
            a.plot(sess.t_s, np.degrees(yh), color="0.6", lw=0.8, label="measured")
            for st, y in sims[sess.axis].items():
                a.plot(sess.t_s, np.degrees(y), lw=1.0, label=f"{st} single-axis model")
            a.set_ylabel(f"{sess.axis} [deg]")
            a.legend(fontsize=8, loc="upper right")
        axs[-1].set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(self.dir / "coupled.png", dpi=90)
        plt.close(fig)
        self.md += ["", "![coupled](coupled.png)", ""]
        self.data["coupled"] = rms_out

    def save(self) -> Path:
        (self.dir / "identified.json").write_text(json.dumps(to_jsonable(self.data), indent=1))
        path = self.dir / "report.md"
        path.write_text("\n".join(self.md) + "\n")
        return path
