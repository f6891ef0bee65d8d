"""Fly the model with withheld effects switched on and write flight-log v1 files (the benchmark's data).

Stands (section 4 rigs): a PD "operator" on the free axis plus random steps (PRBS-like, 0.3-1.2 s holds) on
all three rotational commands (the collective for the heave stand, with a height schedule near the ground).
Free flight: the built-in pilot (heli_sitl.pilot.Pilot, stick noise on) flies random waypoints between 0.4 m and
2.5 m above the ground. The loop sees the measured state (latency, bias and noise included), as a real one would.
A 3 s warm-up (not logged) lets the effects' own states settle.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heli_sitl.effects import Chain
from heli_sitl.gap.generator.effects import make_effect
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.state import S

STAND_MEAS = {"roll": ("phi", "p"), "pitch": ("theta", "q"), "yaw": ("psi", "r"), "heave": ("z", "vz"),
              "free": ("x", "y", "z", "phi", "theta", "psi", "p", "q", "r", "vx", "vy", "vz")}
NOISE = {"x": 0.01, "y": 0.01, "z": 0.01, "vx": 0.02, "vy": 0.02, "vz": 0.02, "phi": 0.005, "theta": 0.005,
         "psi": 0.005, "p": 0.01, "q": 0.01, "r": 0.01}
COLUMN = {"x": "x_m", "y": "y_m", "z": "z_m", "phi": "phi_rad", "theta": "theta_rad", "psi": "psi_rad",
          "p": "p_rad_s", "q": "q_rad_s", "r": "r_rad_s", "vx": "vx_m_s", "vy": "vy_m_s", "vz": "vz_m_s"}
WARMUP_S = 3.0


@dataclass
class GeneratedLog:
    t_s: np.ndarray
    delta: np.ndarray          # (N, 4) commanded (what the log records)
    meas: dict                 # field -> (N,)
    stand: str
    effects: list              # labels
    truth: dict = field(default_factory=dict)

    def columns(self):
        inputs = {n: self.delta[:, i] for i, n in enumerate(("delta_o_rad", "delta_phi_m", "delta_theta_m",
                                                              "delta_psi_rad"))}
        outputs = {COLUMN[k]: v for k, v in self.meas.items()}
        return inputs, outputs

    def write(self, path):
        from heli_sitl.logs.flightlog import write_flight_log
        inputs, outputs = self.columns()
        meta = {"stand": self.stand, "generator": "heli_sitl.gap.generator", "effects": list(self.effects),
                "truth": self.truth}
        return write_flight_log(path, self.t_s, inputs, outputs, meta)


class _Prbs:
    def __init__(self, rng, amp, lo=0.3, hi=1.2):
        self.rng, self.amp, self.lo, self.hi = rng, np.asarray(amp, dtype=float), lo, hi
        self.t_next = 0.0
        self.v = np.zeros_like(self.amp)

    def __call__(self, t):
        if t >= self.t_next:
            self.v = self.amp * self.rng.choice([-1.0, 1.0], size=self.amp.shape) * self.rng.uniform(0.5, 1.0,
                                                                                                     self.amp.shape)
            self.t_next = t + self.rng.uniform(self.lo, self.hi)
        return self.v


def generate(effects=(), stand: str = "free", seed: int = 0, duration_s: float = 60.0, rate_hz: float = 50.0,
             noise_scale: float = 1.0, params=None, flybar: str = "averaged") -> GeneratedLog:
    """Fly one log. effects: labels of heli_sitl.gap.generator.effects (none, one or two)."""
    from heli_sitl.pilot import Pilot, design_gains, thrust_slope
    from heli_sitl.sim import Simulator, hover_trim

    rng = np.random.default_rng(seed)
    p_nom = params or load_params()
    effs = [make_effect(lbl, rng) for lbl in effects]
    for e in effs:
        if stand not in e.stands:
            raise ValueError(f"effect {e.label!r} cannot be seen on the {stand} stand (stands: {e.stands})")
    changes = {}
    for e in effs:
        changes.update(e.param_changes(p_nom))
    p_true = p_nom.replace(**changes) if changes else p_nom
    opt = SimOptions(flybar=flybar, stand=stand)
    sim = Simulator(p_true, opt)
    h = sim.dt
    n_sub = max(1, int(round(1.0 / (rate_hz * h))))
    dt_row = n_sub * h
    z0 = -1.5 if stand == "free" else -0.6
    trim = hover_trim(p_true, opt, z=z0)
    x = trim.state.copy()
    sim.reset(x)
    from heli_sitl.model import derivative
    _, y = derivative(p_true, opt, x, trim.delta)
    for e in effs:
        e.reset(p_true, h, trim.delta.copy(), y)
    sensed = Chain([f for e in effs for f in e.sensors(h)])     # latency, bias: on the state, every step
    xm = sensed.push(x)
    gains = design_gains(p_nom, opt)
    pilot = None
    if stand == "free":
        pilot = Pilot(p_nom, opt, stick_noise=0.05, rng=np.random.default_rng(seed + 1000), trim=trim)
        pilot.set_target(pos_ned=(0.0, 0.0, z0), psi=0.0)
    prbs = _Prbs(rng, {"roll": [0, 1.0e-3, 0.6e-3, 0.02], "pitch": [0, 0.6e-3, 1.0e-3, 0.02],
                       "yaw": [0, 0.5e-3, 0.5e-3, 0.04], "heave": [0.012, 0, 0, 0],
                       "free": [0.004, 2e-4, 2e-4, 0.005]}[stand])
    slope = thrust_slope(p_nom)
    n_rows = int(round((duration_s + WARMUP_S) / dt_row))
    t_log, d_log, m_log = [], [], []
    i_heave = 0.0
    z_ref, t_wp = z0, 0.0
    chans = STAND_MEAS[stand]
    for k in range(n_rows):
        t = k * dt_row
        # measurement at t: the sensed state (latency, bias) of the last step, and noise
        meas_full = xm.copy()
        for c in STAND_MEAS["free"]:
            meas_full[S[c]] += noise_scale * NOISE[c] * rng.standard_normal()
        # the loop: pilot or stand operator
        if stand == "free":
            if t >= t_wp:
                pilot.set_target(pos_ned=(rng.uniform(-3, 3), rng.uniform(-3, 3), -rng.uniform(0.4, 2.5)),
                                 psi=rng.uniform(-0.6, 0.6))
                t_wp = t + rng.uniform(3.0, 6.0)
            d = pilot.command(t, meas_full) + prbs(t)
        else:
            d = trim.delta.copy()
            xs = meas_full
            if stand == "roll":
                d[1] += -gains.roll_kp * xs[S["phi"]] - gains.roll_kd * xs[S["p"]]
            elif stand == "pitch":
                d[2] += -gains.pitch_kp * xs[S["theta"]] - gains.pitch_kd * xs[S["q"]]
            elif stand == "yaw":
                d[3] += -gains.yaw_kp * xs[S["psi"]] - gains.yaw_kd * xs[S["r"]]
            else:
                if t >= t_wp:
                    z_ref = -rng.uniform(0.05, 1.2)
                    t_wp = t + rng.uniform(2.0, 4.0)
                wn, zeta = 2.5, 0.9
                ez = xs[S["z"]] - z_ref
                i_heave += ez * dt_row
                d[0] += p_nom.m_kg / slope * (wn * wn * ez + 2 * zeta * wn * xs[S["vz"]] + 0.8 * i_heave)
            d = d + prbs(t)
        if t >= WARMUP_S - 1e-9:
            t_log.append(t - WARMUP_S)
            d_log.append(d.copy())
            m_log.append([meas_full[S[c]] for c in chans])
        # the vehicle: n_sub RK4 steps with the effects
        for _ in range(n_sub):
            de = d
            for e in effs:
                de = e.command(de)
            force = np.zeros(3)
            moment = np.zeros(3)
            for e in effs:
                fo, mo = e.external(x, y)
                if fo is not None:
                    force += fo
                if mo is not None:
                    moment += mo
            wind = None
            for e in effs:
                w = e.wind(t)
                if w is not None:
                    wind = w
            out = sim.step(de, 1, force_b=force, moment_b=moment, wind_ned=wind)
            x, y = out.state, out.out
            if not np.all(np.isfinite(x)):
                raise RuntimeError(f"generator: the simulation diverged at t = {out.t:.2f} s ({effects}, {stand})")
            xm = sensed.push(x)
    m = np.array(m_log)
    truth = {e.label: e.describe() for e in effs}
    return GeneratedLog(t_s=np.array(t_log), delta=np.array(d_log), meas={c: m[:, i] for i, c in enumerate(chans)},
                        stand=stand, effects=[e.label for e in effs], truth=truth)


def default_stand(label: str, seed: int) -> str:
    """The rig a stand log of this effect uses (the one where it shows), varied with the seed."""
    from heli_sitl.gap.generator.effects import EFFECT_CLASSES
    stands = [s for s in EFFECT_CLASSES[label].stands if s != "free"] if label != "none" else ["roll", "pitch",
                                                                                              "yaw", "heave"]
    if not stands:
        return "free"
    return stands[seed % len(stands)]
