"""Fly the model with withheld effects switched on and write flight-log v1 files (the benchmark's data).

The built-in pilot (heli_sitl.pilot.Pilot) flies every log through heli_sitl.runner.fly. Stands (section 4
rigs): it holds level (roll, pitch) or the trim heading (yaw), or follows a height schedule near the ground
(heave, 0.05-1.2 m: a rig has no ground), plus random steps (PRBS-like, 0.3-1.2 s holds) on the
rotational commands (the collective on the heave stand). Free flight: it flies random waypoints between 0.4 m
and 2.5 m above the ground with stick noise on. It sees the measured state (latency, bias and noise included),
as a real one would. A 3 s warm-up (not logged) lets the effects' own states settle.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from heli_sitl.effects import Chain
from heli_sitl.testing.generator.effects import make_effect
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.runner import Diverged, fly, zoh_due
from heli_sitl.stands import STANDS
from heli_sitl.state import DELTA_COLS, OUTPUT_TO_STATE, S

# measured channels per rig: the stand's free states (heli_sitl.stands), all twelve in free flight
STAND_MEAS = {**{name: st.free_states for name, st in STANDS.items()}, "free": tuple(OUTPUT_TO_STATE.values())}
NOISE = {"x": 0.01, "y": 0.01, "z": 0.01, "vx": 0.02, "vy": 0.02, "vz": 0.02, "phi": 0.005, "theta": 0.005,
         "psi": 0.005, "p": 0.01, "q": 0.01, "r": 0.01}
COLUMN = {state: col for col, state in OUTPUT_TO_STATE.items()}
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
        inputs = {n: self.delta[:, i] for i, n in enumerate(DELTA_COLS)}
        outputs = {COLUMN[k]: v for k, v in self.meas.items()}
        return inputs, outputs

    def write(self, path):
        from heli_sitl.logs.flightlog import write_flight_log
        inputs, outputs = self.columns()
        meta = {"stand": self.stand, "generator": "heli_sitl.testing.generator", "effects": list(self.effects),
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


class _Flyer:
    """The benchmark's vehicle side and pilot as heli_sitl.runner sources, one frame per RK4 step: every step
    the sensed state (latency, bias) advances and the command effects act; every ``n_sub`` steps (a log row)
    the pilot, seeing the measured state (sensed + noise), answers and the row is logged."""

    def __init__(self, effs, pilot, prbs, stand, rng, n_sub, dt_row, noise_scale, y0, sensed):
        self.effs, self.pilot, self.prbs, self.stand, self.rng = effs, pilot, prbs, stand, rng
        self.n_sub, self.dt_row, self.noise_scale = n_sub, dt_row, noise_scale
        self.sensed, self.y0 = sensed, y0
        self.t_row, self.t_wp, self.d = 0.0, 0.0, None
        self.t_log, self.d_log, self.m_log = [], [], []
        self.chans = [S[c] for c in STAND_MEAS[stand]]

    def _targets(self, t):
        rng, pilot = self.rng, self.pilot
        if t < self.t_wp:
            return
        if self.stand == "free":
            pilot.set_target(pos_ned=(rng.uniform(-3, 3), rng.uniform(-3, 3), -rng.uniform(0.4, 2.5)),
                             psi=rng.uniform(-0.6, 0.6))
            self.t_wp = t + rng.uniform(3.0, 6.0)
        elif self.stand == "heave":
            pilot.set_target(alt_m=rng.uniform(0.05, 1.2))
            self.t_wp = t + rng.uniform(2.0, 4.0)
        else:
            self.t_wp = math.inf       # the rotational stands hold level and the heading of the trim

    def command(self, k, t_s, x):
        xm = self.sensed.push(x)
        if k % self.n_sub == 0:
            t = (k // self.n_sub) * self.dt_row
            self.t_row = t
            meas = xm.copy()
            for c in STAND_MEAS["free"]:
                meas[S[c]] += self.noise_scale * NOISE[c] * self.rng.standard_normal()
            self._targets(t)
            self.d = self.pilot.command(t, meas) + self.prbs(t)
            if zoh_due(WARMUP_S, t, self.dt_row):
                self.t_log.append(t - WARMUP_S)
                self.d_log.append(self.d.copy())
                self.m_log.append(meas[self.chans])
        de = self.d
        for e in self.effs:
            de = e.command(de)
        return de

    def __call__(self, k, step0, m, x, last):
        """The effects' external force, moment and wind for this step (a runner.Disturbance)."""
        y = self.y0 if last is None else last.out
        force, moment, wind = np.zeros(3), np.zeros(3), None
        for e in self.effs:
            fo, mo = e.external(x, y)
            if fo is not None:
                force += fo
            if mo is not None:
                moment += mo
        for e in self.effs:
            w = e.wind(self.t_row)
            if w is not None:
                wind = w
        return force, moment, wind


def generate(effects=(), stand: str = "free", seed: int = 0, duration_s: float = 60.0, rate_hz: float = 50.0,
             noise_scale: float = 1.0, params=None, flybar: str = "averaged") -> GeneratedLog:
    """Fly one log. effects: labels of heli_sitl.testing.generator.effects (none, one or two)."""
    from heli_sitl.model import derivative
    from heli_sitl.pilot import Pilot, design_gains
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
    topt = opt
    if stand == "free":          # the truth's own hover (on a rig the pilot finds it in the warm-up: no ground)
        for e in effs:
            topt = e.trim_options(topt)
    trim = hover_trim(p_true, topt, z=z0)
    x = trim.state.copy()
    sim.reset(x)
    _, y = derivative(p_true, opt, x, trim.delta)
    for e in effs:
        e.reset(p_true, h, trim.delta.copy(), y)
    sensed = Chain([f for e in effs for f in e.sensors(h)])     # latency, bias: on the state, every step
    # the built-in pilot knows the nominal airframe; in free flight it has stick noise, on a stand the random
    # steps below are the excitation and there is no ground (it never lands); on the heave rig it holds height
    # as tightly as a stand operator (wn 2.5 rad/s), with the authority a withheld effect can call for (the
    # inflow lag takes most of the thrust away: it needs 4x the trim collective, 24 m/s^2 of command)
    heave = {"alt_wn": 2.5, "max_climb_m_s": 3.0, "max_descent_m_s": 3.0, "max_accel_m_s2": 40.0,
             "alt_i_max": 10.0} if stand == "heave" else {}
    pilot = Pilot(p_nom, opt, gains=design_gains(p_nom, topt, trim=trim, **heave),
                  stick_noise=0.05 if stand == "free" else 0.0, rng=np.random.default_rng(seed + 1000), trim=trim,
                  ground=stand == "free")
    if stand == "free":
        pilot.set_target(pos_ned=(0.0, 0.0, z0), psi=0.0)
    elif stand in ("roll", "pitch"):
        pilot.set_target(attitude=(0.0, 0.0))
    prbs = _Prbs(rng, {"roll": [0, 1.0e-3, 0.6e-3, 0.02], "pitch": [0, 0.6e-3, 1.0e-3, 0.02],
                       "yaw": [0, 0.5e-3, 0.5e-3, 0.04], "heave": [0.012, 0, 0, 0],
                       "free": [0.004, 2e-4, 2e-4, 0.005]}[stand])
    n_rows = int(round((duration_s + WARMUP_S) / dt_row))
    flyer = _Flyer(effs, pilot, prbs, stand, rng, n_sub, dt_row, noise_scale, y, sensed)
    try:
        fly(sim, flyer, n_rows * n_sub, 1, disturbance=flyer)
    except Diverged as exc:
        raise RuntimeError(f"generator: the simulation diverged at t = {(exc.step + 1) * h:.2f} s ({effects}, "
                           f"{stand})") from None
    m = np.array(flyer.m_log)
    truth = {e.label: e.describe() for e in effs}
    return GeneratedLog(t_s=np.array(flyer.t_log), delta=np.array(flyer.d_log),
                        meas={c: m[:, i] for i, c in enumerate(STAND_MEAS[stand])},
                        stand=stand, effects=[e.label for e in effs], truth=truth)


def default_stand(label: str, seed: int) -> str:
    """The rig a stand log of this effect uses (the one where it shows), varied with the seed."""
    from heli_sitl.testing.generator.effects import EFFECT_CLASSES
    stands = [s for s in EFFECT_CLASSES[label].stands if s != "free"] if label != "none" else ["roll", "pitch",
                                                                                              "yaw", "heave"]
    if not stands:
        return "free"
    return stands[seed % len(stands)]
