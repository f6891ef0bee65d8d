"""The check language: a check reads a signal of a variant's run over a window (closed at both ends: the
window rule of heli_sitl.runner.in_window), applies an op and compares (approx + tol, above, below). The ops:
heli_sitl.missions.schema.CHECK_OPS (package docstring)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from heli_sitl.missions.schema import Mission
from heli_sitl.missions.signals import signal
from heli_sitl.runner import in_window


@dataclass
class CheckResult:
    name: str
    passed: bool
    value: float
    text: str


@dataclass
class MissionResult:
    """A mission's runs (variant -> heli_sitl.missions.flight.Run) and its checks."""
    mission: Mission
    runs: dict
    checks: list[CheckResult] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)



def _eval_check(m: Mission, i: int, c: dict, runs: dict) -> CheckResult:
    key = f"checks[{i}]"
    name = str(c.get("name", f"{c['op']} {c['signal']}"))

    def get(sig_key: str):
        spec = c[sig_key]
        if ":" in spec:
            vname, sname = spec.split(":", 1)
        else:
            if len(runs) != 1:
                raise m.err(f"{key}.{sig_key}", f"name a variant ('{next(iter(runs))}:{spec}'): the mission has "
                                                f"variants {', '.join(runs)}")
            vname, sname = next(iter(runs)), spec
        if vname not in runs:
            raise m.err(f"{key}.{sig_key}", f"unknown variant {vname!r} (variants: {', '.join(runs)})")
        try:
            return runs[vname], signal(runs[vname], sname)
        except KeyError:
            raise m.err(f"{key}.{sig_key}", f"unknown signal {sname!r}") from None

    run, s = get("signal")
    t = run.t
    win = c.get("window", [0.0, t[-1]])
    if not (isinstance(win, list) and len(win) == 2):
        raise m.err(f"{key}.window", f"must be [t0, t1], got {win!r}")
    w = in_window(t, float(win[0]), float(win[1]))
    if not np.any(w):
        raise m.err(f"{key}.window", f"{win} holds no sample of the {t[-1]:.3g} s run")
    op = c["op"]
    if op == "at" and "when" in c:
        # the value at the first sample in the window where another signal crosses a level
        _, ws = get("when")
        if "when_below" in c:
            hit = w & (ws < float(c["when_below"]))
        elif "when_above" in c:
            hit = w & (ws > float(c["when_above"]))
        else:
            raise m.err(f"{key}.when", "needs when_below or when_above")
        if not np.any(hit):
            return CheckResult(name, False, math.nan, f"at({c['signal']}) when {c['when']} crosses: never happened")
        v = float(s[np.nonzero(hit)[0][0]])
    elif op == "at":
        if "t_s" not in c:
            raise m.err(f"{key}.t_s", "op 'at' needs t_s (or when + when_below/when_above)")
        v = float(np.interp(float(c["t_s"]), t, s))
    elif op == "final":
        v = float(s[-1])
    elif op == "max":
        v = float(np.max(s[w]))
    elif op == "min":
        v = float(np.min(s[w]))
    elif op == "max_abs":
        v = float(np.max(np.abs(s[w])))
    elif op == "mean":
        v = float(np.mean(s[w]))
    elif op == "rms":
        v = float(np.sqrt(np.mean(s[w] ** 2)))
    elif op == "std":
        v = float(np.std(s[w]))
    elif op == "time_of_max_abs":
        v = float(t[w][np.argmax(np.abs(s[w]))])
    elif op == "settle_time":
        if "band" not in c:
            raise m.err(f"{key}.band", "op 'settle_time' needs band (and target, default the final value)")
        target = float(c.get("target", s[-1]))
        out = w & (np.abs(s - target) > float(c["band"]))
        v = float(t[np.nonzero(out)[0][-1]] - float(win[0])) if np.any(out) else 0.0
    else:  # ratios
        if "reference" not in c:
            raise m.err(f"{key}.reference", f"op '{op}' needs reference (a signal)")
        rrun, r = get("reference")
        wr = in_window(rrun.t, float(win[0]), float(win[1]))
        num, den = (np.max(np.abs(s[w])), np.max(np.abs(r[wr]))) if op == "ratio_max_abs" else (s[-1], r[-1])
        v = float(num / den) if den != 0 else math.inf
    ok = True
    parts = []
    if "approx" in c:
        a, tol = float(c["approx"]), float(c["tol"])
        ok &= abs(v - a) <= tol
        parts.append(f"{a:g} +- {tol:g}")
    if "above" in c:
        ok &= v > float(c["above"])
        parts.append(f"> {float(c['above']):g}")
    if "below" in c:
        ok &= v < float(c["below"])
        parts.append(f"< {float(c['below']):g}")
    return CheckResult(name, bool(ok), v, f"{op}({c['signal']}) = {v:.6g}, expected {' and '.join(parts)}")


def evaluate_checks(m: Mission, runs: dict) -> list[CheckResult]:
    return [_eval_check(m, i, c, runs) for i, c in enumerate(m.data.get("checks", []))]


