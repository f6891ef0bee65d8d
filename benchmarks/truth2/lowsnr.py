"""The low signal-to-noise reading of bench_gap.py (docs/gap.md, "The low-SNR reading").

A diagnosis that names nothing ("no effect") states the smallest delay, lag, inertia change, dead zone and wind the
log could have shown (`Diagnosis.detectable`). Such an answer on a log whose true effect is smaller than that is
fair, not a miss; bench_gap prints this reading apart from the raw figures, never instead of them. A log is
credited only when

* the answer is "no effect" (not "unexplained", never a wrong name),
* the benchmark knows the true effect's size in a form the diagnosis states a detectable size for, and
* every such stated size is larger than the true one.

Forms (both truth sources):

| truth effect | size compared | stated size |
|---|---|---|
| servo delay, sensor latency | the delay, s | `servo_delay_s` (the same system in (command, measurement) data) |
| truth2 cyclic lag (first order, cyclic servos only) | tau, s | `servo_lag_s` (all four servos: a larger effect, so its detectable tau is smaller: conservative) |
| inertia scaled by s (one axis in truth2, all three in heli_sitl's generator) | max(s, 1/s) - 1 | the axis' `inertia_change[_xx|_yy|_zz]` (the smaller of up and down) |
| dead zone | half-width, m or rad | `deadband_cyclic_m` (roll, pitch stands), `deadband_tail_rad` (yaw stand) |

No credit for the others: a second-order or slew-limited servo, wind with gusts and the rest have no stated size
of the same form that is sure to be a lower bound (a resonant servo or the gusts can be seen at a smaller size
than the stated linear lag or steady wind).
"""
from __future__ import annotations

import math


def true_sizes(source: str, label: str, truth: dict, stand: str) -> dict:
    """{detectable key: true size} for one single-effect log; {} where no stated size has the truth's form."""
    t = truth.get(label, {})
    if source == "truth2":
        if label == "servo_delay":
            return {"servo_delay_s": 1e-3 * t["delay_ms"]}
        if label == "sensor_latency":
            return {"servo_delay_s": 1e-3 * t["latency_ms"]}
        if label == "cyclic_lag":
            return {"servo_lag_s": 1e-3 * t["tau_ms"]}
        if label == "inertia":
            s = float(t["scale"])
            key = "inertia_change" if stand != "free" else "inertia_change_" + t["which"][1:]
            return {key: max(s, 1.0 / s) - 1.0}
        if label == "deadband":
            if stand == "yaw":
                return {"deadband_tail_rad": float(t["tail_rad"])}
            if stand in ("roll", "pitch"):
                return {"deadband_cyclic_m": float(t["cyclic_m"])}
        return {}
    if label == "servo_delay":
        return {"servo_delay_s": float(t["delay_s"])}
    if label == "sensor_latency":
        return {"servo_delay_s": float(t["latency_s"])}
    if label == "param_off":
        f = float(t["inertia_factor"])
        return {"inertia_change": max(f, 1.0 / f) - 1.0}
    return {}


def credited(r: dict) -> bool:
    """Is this bench_gap result a fair "no effect" (see the module docstring)?"""
    if len(r.get("labels", ())) != 1 or r.get("verdict") != "no effect":
        return False
    sizes = true_sizes(r["source"], r["labels"][0], r.get("truth", {}), r["stand"])
    det = r.get("detectable", {})
    return bool(sizes) and all(k in det and math.isfinite(v) and float(det[k]) > v for k, v in sizes.items())
