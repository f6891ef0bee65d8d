"""Fly the second truth model (model.py) with its own effects, pilot and excitation; write flight-log v1.

Effects (label -> the library class the diagnosis should name; magnitudes drawn from the seed):

| label          | this source's form                                                  | class             |
|----------------|---------------------------------------------------------------------|-------------------|
| servo_delay    | whole-millisecond ring-buffer delay of all four commands, 30-80 ms  | servo_delay       |
| servo_2nd      | second-order servo on all four commands, wn 22-35 rad/s, zeta 0.45-0.8 | servo_bandwidth |
| cyclic_lag     | first-order lag of the two cyclic servos only, 30-60 ms             | servo_bandwidth   |
| sensor_latency | every measurement taken from a 1 ms state history 30-80 ms back     | sensor_latency    |
| deadband       | servo dead zone about the trim command, cyclic and tail             | command_deadband  |
| inertia        | I_xx / I_yy / I_zz scaled by 0.6-0.8 or 1.3-1.6                      | param_off         |
| ground_effect  | thrust factor 1 + k 0.0382 (2R/h)^2 at the hub height h             | ground_effect     |
| wind           | steady 1.5-4 m/s plus Ornstein-Uhlenbeck gusts (0.3 m/s, 2 s)        | wind              |
| cg_offset      | rotor shaft off the CG by 1-2.5 cm (x) and 0.5-1.5 cm (y): a thrust-proportional trim moment | input_offset |
| rotor_droop    | rotor-speed state, Omega_set = Omega0 (1 - k ((T/T_hover)^2 - 1)), tau 0.3-1.5 s | rotor_droop |

A CG offset is a moment proportional to thrust; in the model's terms it is a cyclic offset (exact at constant
thrust), so the class expected is input_offset.

Pilots (not heli_sitl.pilot): on a stand a PD loop on the free axis; in free flight a cascade (position PD ->
tilt, attitude PD -> cyclic, height PID -> collective, heading PI -> tail) to random waypoints 0.7-2.5 m above the
ground (lower, overshoots touched the skids: a contact model is not what this source tests). Excitation: a multisine on every command (seven tones, 0.15-4 Hz, random phases) or, for some seeds, a
log chirp 0.2-5 Hz. The loop sees the measured (noisy, late) state. Noise: "low" 0.3 deg, 0.6 deg/s, 1 cm, 2 cm/s;
"high" (the paper's sensor: 2 deg, 0.5 in) 2 deg, 4 deg/s, 1.3 cm, 4 cm/s. 50 Hz rows, commands held per row.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import model as m

EFFECT_CLASS = {"servo_delay": "servo_delay", "servo_2nd": "servo_bandwidth", "cyclic_lag": "servo_bandwidth",
                "sensor_latency": "sensor_latency", "deadband": "command_deadband", "inertia": "param_off",
                "ground_effect": "ground_effect", "wind": "wind", "cg_offset": "input_offset",
                "rotor_droop": "rotor_droop"}
EFFECT_STANDS = {"servo_delay": ("roll", "pitch", "yaw", "free"), "servo_2nd": ("roll", "pitch", "yaw", "free"),
                 "cyclic_lag": ("roll", "pitch", "free"), "sensor_latency": ("roll", "pitch", "yaw", "free"),
                 "deadband": ("roll", "pitch", "yaw"), "inertia": ("roll", "pitch", "yaw", "free"),
                 "ground_effect": ("free",), "wind": ("free",), "cg_offset": ("free",), "rotor_droop": ("free",)}
NOISE = {"low": {"ang": 0.3 * m.DEG, "rate": 0.6 * m.DEG, "pos": 0.01, "vel": 0.02},
         "high": {"ang": 2.0 * m.DEG, "rate": 4.0 * m.DEG, "pos": 0.013, "vel": 0.04}}
CHANNELS = {"roll": ("phi", "p"), "pitch": ("theta", "q"), "yaw": ("psi", "r"),
            "free": ("x", "y", "z", "phi", "theta", "psi", "p", "q", "r", "vx", "vy", "vz")}
IDX = {"x": m.X, "y": m.Y, "z": m.Z, "vx": m.VX, "vy": m.VY, "vz": m.VZ, "phi": m.PHI, "theta": m.THETA,
       "psi": m.PSI, "p": m.P, "q": m.Q, "r": m.R}
KIND = {"x": "pos", "y": "pos", "z": "pos", "vx": "vel", "vy": "vel", "vz": "vel", "phi": "ang", "theta": "ang",
        "psi": "ang", "p": "rate", "q": "rate", "r": "rate"}
COLUMN = {"x": "x_m", "y": "y_m", "z": "z_m", "phi": "phi_rad", "theta": "theta_rad", "psi": "psi_rad",
          "p": "p_rad_s", "q": "q_rad_s", "r": "r_rad_s", "vx": "vx_m_s", "vy": "vy_m_s", "vz": "vz_m_s"}
H = 0.001          # integration step (rotating flybar)
RATE_HZ = 50.0
WARMUP_S = 4.0
RING = 256         # delay ring (steps): > the largest delay


@dataclass
class Truth2Log:
    t_s: np.ndarray
    delta: np.ndarray
    meas: dict
    stand: str
    effects: list
    noise: str
    truth: dict = field(default_factory=dict)

    def write(self, path):
        from heli_sitl.logs.flightlog import write_flight_log
        inputs = {n: self.delta[:, i] for i, n in enumerate(("delta_o_rad", "delta_phi_m", "delta_theta_m",
                                                              "delta_psi_rad"))}
        outputs = {COLUMN[k]: v for k, v in self.meas.items()}
        meta = {"stand": self.stand, "generator": "benchmarks.truth2", "effects": list(self.effects),
                "noise": self.noise, "truth": self.truth}
        return write_flight_log(path, self.t_s, inputs, outputs, meta)


def _draw(label, rng, stand):
    u = rng.uniform
    if label == "servo_delay":
        return {"delay_ms": int(round(u(30, 80)))}
    if label == "servo_2nd":
        return {"wn_rad_s": u(22, 35), "zeta": u(0.45, 0.8)}
    if label == "cyclic_lag":
        return {"tau_ms": u(30, 60)}
    if label == "sensor_latency":
        return {"latency_ms": int(round(u(30, 80)))}
    if label == "deadband":
        return {"cyclic_m": u(0.8e-4, 1.6e-4), "tail_rad": u(0.004, 0.008)}
    if label == "inertia":
        s = u(0.6, 0.8) if rng.random() < 0.5 else u(1.3, 1.6)
        which = {"roll": "ixx", "pitch": "iyy", "yaw": "izz"}.get(stand) or ("ixx", "iyy", "izz")[rng.integers(3)]
        return {"which": which, "scale": s}
    if label == "ground_effect":
        return {"k": u(0.7, 1.5)}
    if label == "wind":
        sp, d = u(1.5, 4.0), u(-math.pi, math.pi)
        return {"wind_n": sp * math.cos(d), "wind_e": sp * math.sin(d), "gust_m_s": 0.3, "gust_tau_s": 2.0}
    if label == "cg_offset":
        return {"lr_x_m": u(0.01, 0.025) * rng.choice([-1, 1]), "lr_y_m": u(0.005, 0.015) * rng.choice([-1, 1])}
    if label == "rotor_droop":
        return {"k": u(0.03, 0.08), "tau_s": u(0.3, 1.5)}
    raise ValueError(f"truth2: unknown effect {label!r} (one of {', '.join(EFFECT_CLASS)})")


class _Excite:
    """Multisine (seven tones 0.15-4 Hz, random phases, unit rms per channel) or a log chirp 0.2-5 Hz."""

    def __init__(self, rng, amp, dur):
        self.amp = np.asarray(amp, dtype=float)
        self.chirp = rng.random() < 0.3
        self.f = np.geomspace(0.15, 4.0, 7) * rng.uniform(0.9, 1.1, 7)
        self.ph = rng.uniform(0, 2 * np.pi, (4, 7))
        self.dur = dur
        self.off = rng.uniform(0, 2 * np.pi, 4)

    def __call__(self, t):
        if self.chirp:
            f0, f1 = 0.2, 5.0
            k = math.log(f1 / f0) / self.dur
            ph = 2 * np.pi * f0 * (math.exp(k * (t % self.dur)) - 1.0) / k
            return self.amp * np.sqrt(2.0) * np.sin(ph + self.off)
        return self.amp * np.sum(np.sin(2 * np.pi * self.f[None, :] * t + self.ph), axis=1) * np.sqrt(2.0 / 7.0)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def generate(effects=(), stand: str = "free", seed: int = 0, duration_s: float | None = None,
             noise: str = "low") -> Truth2Log:
    """Fly one log of the second truth source. effects: labels of EFFECT_CLASS (none or one or two)."""
    if stand not in CHANNELS:
        raise ValueError(f"truth2: stand {stand!r} not flown (roll, pitch, yaw, free)")
    if noise not in NOISE:
        raise ValueError(f"truth2: noise {noise!r} (low, high)")
    rng = np.random.default_rng([seed, 7022])
    duration_s = duration_s or (60.0 if stand == "free" else 40.0)
    eff = {}
    for lbl in effects:
        if lbl not in EFFECT_CLASS:
            raise ValueError(f"truth2: unknown effect {lbl!r} (one of {', '.join(EFFECT_CLASS)})")
        if stand not in EFFECT_STANDS[lbl]:
            raise ValueError(f"truth2: effect {lbl!r} is not flown on the {stand} stand")
        eff[lbl] = _draw(lbl, rng, stand)
    tab = m.read_table3()
    change = {}
    if "inertia" in eff:
        key = {"ixx": "i_xx_kg_m2", "iyy": "i_yy_kg_m2", "izz": "i_zz_kg_m2"}[eff["inertia"]["which"]]
        change[eff["inertia"]["which"]] = tab[key] * eff["inertia"]["scale"]
    if "ground_effect" in eff:
        change["ge"] = eff["ground_effect"]["k"]
    if "cg_offset" in eff:
        change.update(lr_x=eff["cg_offset"]["lr_x_m"], lr_y=eff["cg_offset"]["lr_y_m"])
    if "rotor_droop" in eff:
        change.update(droop_k=eff["rotor_droop"]["k"], droop_tau=eff["rotor_droop"]["tau_s"])
    pv = m.build_params(tab, **change)
    pv_nom = m.build_params(tab)
    st = m.STANDS[stand]
    z0 = -1.5 if stand == "free" else -0.6
    x, trim = m.hover_trim(pv, stand, z0)
    x_nom, trim_nom = m.hover_trim(pv_nom, stand, z0)     # what the pilot believes the trim is
    phi_trim = x_nom[m.PHI]
    servo = np.zeros((7, 4))
    servo[5] = trim
    if "deadband" in eff:
        servo[0] = [0.0, eff["deadband"]["cyclic_m"], eff["deadband"]["cyclic_m"], eff["deadband"]["tail_rad"]]
    if "servo_delay" in eff:
        servo[1] = eff["servo_delay"]["delay_ms"]
    if "cyclic_lag" in eff:
        servo[2, 1:3] = eff["cyclic_lag"]["tau_ms"] * 1e-3
    if "servo_2nd" in eff:
        servo[3] = eff["servo_2nd"]["wn_rad_s"]
        servo[4] = eff["servo_2nd"]["zeta"]
    sstate = np.zeros((3 + RING, 4))
    sstate[0] = trim
    sstate[1] = trim
    sstate[3:] = trim
    lat = eff.get("sensor_latency", {}).get("latency_ms", 0)
    n_sub = int(round(1.0 / (RATE_HZ * H)))
    n_rows = int(round((duration_s + WARMUP_S) * RATE_HZ))
    hist = np.zeros((n_sub, m.NX))
    hist_ring = np.tile(x, (RING, 1))
    ring_pos = 0
    sig = NOISE[noise]
    chans = CHANNELS[stand]
    # loop gains from this model's hover derivatives (pole placement on the reduced axes)
    om = pv_nom[m.OM0]
    p3 = pv_nom[m.P3C] * om * om
    k_cyc = p3 * pv_nom[m.A3L]                                      # N m per m of cyclic
    damp = p3 * pv_nom[m.A4L] / om + p3 * pv_nom[m.A3F] * 2.0 / (pv_nom[m.ALPHA2] * pv_nom[m.P1C] * om)
    wn_a = rng.uniform(4.0, 6.0)

    def pd(inertia):
        return inertia * wn_a ** 2 / k_cyc, max(0.0, 2 * 0.8 * wn_a * inertia - damp) / k_cyc

    kp_r, kd_r = pd(pv_nom[m.IXX])
    kp_p, kd_p = pd(pv_nom[m.IYY])
    mdp = tab["m_delta_psi_n_m_per_deg"] / m.DEG
    kp_y, ki_y = pv_nom[m.IZZ] * 16.0 / mdp, 0.5
    slope = pv_nom[m.KT] * om * om * pv_nom[m.B3] * pv_nom[m.K4] / pv_nom[m.K6]
    amp = {"roll": [0, 4e-4, 1.5e-4, 0.008], "pitch": [0, 1.5e-4, 4e-4, 0.008], "yaw": [0.0, 1e-4, 1e-4, 0.02],
           "free": [0.002, 1.2e-4, 1.2e-4, 0.006]}[stand]
    exc = _Excite(rng, amp, duration_s)
    wind = np.zeros(3)
    gust = np.zeros(3)
    if "wind" in eff:
        wind[:2] = eff["wind"]["wind_n"], eff["wind"]["wind_e"]
    target = np.array([0.0, 0.0, z0])
    psi_t, t_wp = 0.0, 0.0
    i_z = i_y = 0.0
    dt_row = n_sub * H
    t_log, d_log, m_log = [], [], []
    for k in range(n_rows):
        t = k * dt_row
        xm = hist_ring[(ring_pos - 1 - lat) % RING] if k > 0 else x
        meas = np.array([xm[IDX[c]] + sig[KIND[c]] * rng.standard_normal() for c in CHANNELS["free"]])
        ms = dict(zip(CHANNELS["free"], meas))
        d = trim_nom.copy()
        if stand == "roll":
            d[1] += -kp_r * ms["phi"] - kd_r * ms["p"]
        elif stand == "pitch":
            d[2] += -kp_p * ms["theta"] - kd_p * ms["q"]
        elif stand == "yaw":
            e = _wrap(psi_t - ms["psi"])
            i_y += e * dt_row
            d[3] += kp_y * e + ki_y * kp_y * i_y
            if t >= t_wp:
                psi_t, t_wp = rng.uniform(-0.15, 0.15), t + rng.uniform(3, 6)
        else:
            if t >= t_wp:
                target = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), -rng.uniform(0.7, 2.5)])
                psi_t, t_wp = rng.uniform(-0.3, 0.3), t + rng.uniform(3, 6)
            pos = np.array([ms["x"], ms["y"], ms["z"]])
            vel = np.array([ms["vx"], ms["vy"], ms["vz"]])
            a = np.clip(0.6 * (target - pos) - 1.3 * vel, -2.0, 2.0)
            c, s = math.cos(ms["psi"]), math.sin(ms["psi"])
            ab = np.array([c * a[0] + s * a[1], -s * a[0] + c * a[1]])
            th_des = -ab[0] / 9.8
            ph_des = ab[1] / 9.8 + phi_trim
            d[1] += kp_r * (ph_des - ms["phi"]) - kd_r * ms["p"]
            d[2] += kp_p * (th_des - ms["theta"]) - kd_p * ms["q"]
            ez = ms["z"] - target[2]
            i_z += ez * dt_row
            d[0] += pv_nom[m.M] / slope * (2.25 * ez + 2.7 * ms["vz"] + 0.6 * i_z)
            e = _wrap(psi_t - ms["psi"])
            i_y += e * dt_row
            d[3] += kp_y * e + ki_y * kp_y * i_y - 0.02 * ms["r"] + tab["k_m_n_m_per_deg"] / m.DEG / mdp * (d[0] - trim_nom[0])
        d = d + exc(t)
        if t >= WARMUP_S - 1e-9:
            t_log.append(t - WARMUP_S)
            d_log.append(d.copy())
            m_log.append([ms[c] for c in chans])
        if "wind" in eff:
            tau_g = eff["wind"]["gust_tau_s"]
            gust += (-gust / tau_g) * dt_row + eff["wind"]["gust_m_s"] * math.sqrt(2 * dt_row / tau_g) * \
                rng.standard_normal(3) * np.array([1.0, 1.0, 0.3])
        m.fly_row(x, d, pv, st, wind + gust, n_sub, H, servo, sstate, hist)
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"truth2: diverged at t = {t:.2f} s ({effects}, {stand}, seed {seed})")
        for i in range(n_sub):
            hist_ring[ring_pos] = hist[i]
            ring_pos = (ring_pos + 1) % RING
    mm = np.array(m_log)
    truth = {lbl: dict(v, effect_class=EFFECT_CLASS[lbl]) for lbl, v in eff.items()}
    return Truth2Log(t_s=np.array(t_log), delta=np.array(d_log), meas={c: mm[:, i] for i, c in enumerate(chans)},
                     stand=stand, effects=list(effects), noise=noise, truth=truth)
