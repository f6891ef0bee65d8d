"""The withheld effects of the benchmark generator, written apart from the candidate library and, where physics
allows, in other functional forms (so that a diagnosis cannot succeed by matching the same code):

| label               | generator form                                            | candidate form (candidates.py)     |
|---------------------|-----------------------------------------------------------|------------------------------------|
| servo_delay         | second-order Pade approximant of exp(-s tau), per step     | fractional-sample shift            |
| servo_bandwidth     | 2-pole Butterworth servo with a slew-rate limit            | first / second-order linear lag     |
| linkage_compliance  | blade pitch relieved in proportion to thrust (load)        | eq. 19 gain and stiffness          |
| ground_effect       | exponential curve 1 + a exp(-k h/R) as an external force   | Cheeseman-Bennett factor           |
| rotor_droop         | own rotor-speed state, droop with thrust, T and M ~ Omega^2 | model governor (droop with K_m d_o)|
| inflow_dynamics     | v_i state (not lambda), hover momentum theory, external force | model dynamic uniform inflow    |
| cross_coupling      | cyclic rotated before the model (phase error)              | model swash_phase / I_xz           |
| fuselage_drag       | extra quadratic drag force from the body airspeed          | model Cd*A values                  |
| sensor_latency      | measurements interpolated tau back in the state (per step) | fractional shift of predictions     |
| input_offset        | constant added to the applied command                     | constant offsets                   |
| sensor_bias         | constant added to logged angles and rates                  | constant biases                    |
| wind                | steady wind plus first-order gusts                         | steady wind                        |
| param_off           | inertia / flybar values changed in the flown model         | scale factors                      |

Every effect draws its magnitude from the seeded numpy Generator given to `make_effect`.
"""
from __future__ import annotations

import math

import numpy as np

from heli_sitl.effects import Chain, LinearFilter, Offset as OffsetEffect, RateLimit
from heli_sitl.effects.arrays import servo_second_order
from heli_sitl.effects.sources import state_bias, state_latency
from heli_sitl.params import to_vector
from heli_sitl.state import O, S
from heli_sitl.submodels import thrust_slopes


class TruthEffect:
    label = "none"
    stands = ("roll", "pitch", "yaw", "heave", "free")

    def trim_options(self, opt):
        """The model options whose hover trim is this truth's own (free flight starts from it)."""
        return opt

    def __init__(self, rng):
        self.rng = rng

    def param_changes(self, p) -> dict:
        return {}

    def reset(self, p, h, delta0, y0):
        self.p, self.h = p, h
        self._servo = self.servo(h)
        if self._servo is not None:
            self._servo.reset(delta0)         # at rest at the first command

    def servo(self, h):
        """A streaming effect (heli_sitl.effects) between the command and the model, one push per RK4 step."""
        return None

    def command(self, d):
        """Commanded delta (4,) -> the delta the model sees, one RK4 step."""
        return d if self._servo is None else self._servo.push(d)

    def external(self, x, y):
        """Extra body force and moment (3,), (3,) from the state and the previous step's outputs."""
        return None, None

    def wind(self, t):
        return None

    def sensors(self, h) -> list:
        """Streaming effects (heli_sitl.effects) on the state a sensor reports, pushed once per RK4 step of h."""
        return []

    def describe(self) -> dict:
        return {}


def _pade2(tau: float) -> tuple[list, list]:
    """Second-order Pade approximant of exp(-s tau): (num, den)."""
    return [tau * tau / 12.0, -tau / 2.0, 1.0], [tau * tau / 12.0, tau / 2.0, 1.0]


class PadeDelay(TruthEffect):
    label = "servo_delay"
    stands = ("roll", "pitch", "yaw", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.tau = float(rng.uniform(0.04, 0.08))

    def servo(self, h):
        return LinearFilter(*_pade2(self.tau), h)

    def describe(self):
        return {"delay_s": self.tau, "form": "pade2"}


class SlewServo(TruthEffect):
    label = "servo_bandwidth"
    stands = ("roll", "pitch", "yaw", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.wc = float(rng.uniform(12.0, 22.0))     # rad/s
        self.slew = np.array([0.5, 0.03, 0.03, 0.8])  # per second: rad, m, m, rad

    def servo(self, h):
        return Chain([servo_second_order(self.wc, 1.0 / math.sqrt(2.0), h), RateLimit(self.slew, h)])

    def describe(self):
        return {"cutoff_rad_s": self.wc, "form": "butterworth2+slew"}


class LoadCompliance(TruthEffect):
    label = "linkage_compliance"
    stands = ("heave", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.relief = float(rng.uniform(0.15, 0.25))   # fraction of hover pitch relieved at hover thrust

    def reset(self, p, h, delta0, y0):
        super().reset(p, h, delta0, y0)
        t_hover = p.m_kg * p.g_m_s2
        self.k = self.relief * max(delta0[0], 0.01) / t_hover     # rad per N
        self.thrust = t_hover

    def command(self, d):
        d = np.array(d, dtype=float)
        d[0] -= self.k * self.thrust
        return d

    def external(self, x, y):
        self.thrust = float(y[O["thrust"]])
        return None, None

    def describe(self):
        return {"relief_at_hover": self.relief, "form": "thrust-proportional pitch relief"}


class ExpGroundEffect(TruthEffect):
    label = "ground_effect"
    stands = ("heave", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.a = float(rng.uniform(0.35, 0.55))
        self.kk = 1.6

    def external(self, x, y):
        p = self.p
        hub_h = max(-(x[S["z"]] - p.h_r_m * math.cos(x[S["phi"]]) * math.cos(x[S["theta"]])), 0.0)
        f = self.a * math.exp(-self.kk * hub_h / p.r_m)
        return np.array([0.0, 0.0, -f * float(y[O["thrust"]])]), None

    def describe(self):
        return {"a": self.a, "k": self.kk, "form": "1 + a exp(-k h/R)"}


class ThrustDroop(TruthEffect):
    label = "rotor_droop"
    stands = ("heave", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.d_hover = float(rng.uniform(0.06, 0.10))    # speed loss at hover thrust, fraction
        self.tau = float(rng.uniform(0.4, 1.0))

    def reset(self, p, h, delta0, y0):
        super().reset(p, h, delta0, y0)
        self.t_hover = p.m_kg * p.g_m_s2
        self.ratio = 1.0 - self.d_hover

    def external(self, x, y):
        t = max(float(y[O["thrust"]]), 0.0)
        target = 1.0 - self.d_hover * (t / self.t_hover) ** 1.5
        self.ratio += (target - self.ratio) * self.h / self.tau
        k = self.ratio ** 2 - 1.0
        force = np.array([0.0, -k * float(y[O["tail_thrust"]]), -k * float(y[O["thrust"]])])
        moment = np.array([k * float(y[O["m_phi"]]), k * float(y[O["m_theta"]]),
                           k * float(y[O["tail_thrust"]]) * self.p.l_t_m])
        return force, moment

    def describe(self):
        return {"droop_at_hover": self.d_hover, "tau_s": self.tau, "form": "Omega ~ thrust^1.5, T, M ~ Omega^2"}


class InducedVelocityLag(TruthEffect):
    label = "inflow_dynamics"
    stands = ("heave", "free")

    def trim_options(self, opt):
        # momentum inflow takes most of the lambda = 0 thrust away (4x the collective to hover): a free flight
        # started at the lambda = 0 trim fell to the ground in the warm-up and never left it (the pilot does not
        # integrate near the ground): every 0.3 deg log of this class sat on its skids, CG 0.18-0.26 m up
        return opt.replace(inflow="uniform")

    def __init__(self, rng):
        super().__init__(rng)
        self.tau = float(rng.uniform(0.05, 0.2))

    def reset(self, p, h, delta0, y0):
        super().reset(p, h, delta0, y0)
        self.area = math.pi * p.r_m ** 2
        self.c = thrust_slopes(to_vector(p))[1] / (p.omega_rad_s * p.r_m)   # N of thrust lost per m/s of v_i
        self.vi = None

    def external(self, x, y):
        t0 = max(float(y[O["thrust"]]), 0.0)     # the model's thrust with lambda = 0
        vi = self.vi if self.vi is not None else 0.0
        # quasi-static: T = T0 - c v, v = sqrt(T / (2 rho A)) (hover momentum theory): fixed point
        v = 3.0
        for _ in range(30):
            t = max(t0 - self.c * v, 0.0)
            v = 0.5 * v + 0.5 * math.sqrt(t / (2.0 * self.p.rho_kg_m3 * self.area))
        if self.vi is None:
            vi = v
        vi += (v - vi) * self.h / self.tau
        self.vi = vi
        return np.array([0.0, 0.0, self.c * vi]), None

    def describe(self):
        return {"tau_s": self.tau, "form": "lagged induced velocity, hover momentum theory"}


class CyclicRotation(TruthEffect):
    label = "cross_coupling"
    stands = ("roll", "pitch", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.angle = math.radians(float(rng.uniform(10.0, 20.0)) * (1 if rng.uniform() < 0.5 else -1))

    def command(self, d):
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.array([d[0], c * d[1] - s * d[2], s * d[1] + c * d[2], d[3]])

    def describe(self):
        return {"phase_deg": math.degrees(self.angle), "form": "cyclic rotated"}


class ExtraDrag(TruthEffect):
    label = "fuselage_drag"
    stands = ("free",)

    def __init__(self, rng):
        super().__init__(rng)
        self.cda = np.array([rng.uniform(0.12, 0.2), rng.uniform(0.2, 0.3), rng.uniform(0.2, 0.3)])

    def external(self, x, y):
        from heli_sitl.frames import dcm_from_euler
        r = dcm_from_euler(x[S["phi"]], x[S["theta"]], x[S["psi"]])
        vb = r.T @ x[3:6]
        return -0.5 * self.p.rho_kg_m3 * self.cda * np.abs(vb) * vb, None

    def describe(self):
        return {"extra_cd_a_m2": self.cda.tolist(), "form": "quadratic per body axis"}


class Latency(TruthEffect):
    label = "sensor_latency"
    stands = ("roll", "pitch", "yaw", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.latency_s = float(rng.uniform(0.04, 0.08))

    def sensors(self, h):
        return [state_latency(self.latency_s, h)]

    def describe(self):
        return {"latency_s": self.latency_s}


class Offset(TruthEffect):
    label = "input_offset"
    stands = ("roll", "pitch", "yaw", "free")

    def __init__(self, rng):
        super().__init__(rng)
        sgn = lambda: 1.0 if rng.uniform() < 0.5 else -1.0     # noqa: E731
        self.off = np.array([0.0, sgn() * rng.uniform(3e-4, 6e-4), sgn() * rng.uniform(3e-4, 6e-4),
                             sgn() * rng.uniform(0.01, 0.02)])

    def servo(self, h):
        return OffsetEffect(self.off)

    def describe(self):
        return {"offset": self.off.tolist()}


class Bias(TruthEffect):
    label = "sensor_bias"
    stands = ("roll", "pitch", "yaw", "free")

    def __init__(self, rng):
        super().__init__(rng)
        sgn = lambda: 1.0 if rng.uniform() < 0.5 else -1.0     # noqa: E731
        self.bias = {"phi": sgn() * math.radians(rng.uniform(2.0, 4.0)),
                     "theta": sgn() * math.radians(rng.uniform(2.0, 4.0)),
                     "psi": 0.0,
                     "p": sgn() * rng.uniform(0.02, 0.04), "q": sgn() * rng.uniform(0.02, 0.04),
                     "r": sgn() * rng.uniform(0.02, 0.04)}

    def sensors(self, h):
        return [state_bias(self.bias)]

    def describe(self):
        return {"bias": self.bias}


class Gusty(TruthEffect):
    label = "wind"
    stands = ("free",)

    def __init__(self, rng):
        super().__init__(rng)
        speed, head = rng.uniform(3.0, 6.0), rng.uniform(0, 2 * math.pi)
        self.mean = np.array([speed * math.cos(head), speed * math.sin(head), 0.0])
        self.g = np.zeros(3)

    def wind(self, t):
        a = math.exp(-self.h / 2.0)
        self.g = a * self.g + math.sqrt(1 - a * a) * 0.2 * self.rng.standard_normal(3) * np.array([1, 1, 0.3])
        return self.mean + self.g

    def describe(self):
        return {"mean_wind_ned": self.mean.tolist(), "gust_std": 0.2}


class ParamOff(TruthEffect):
    label = "param_off"
    stands = ("roll", "pitch", "yaw", "free")

    def __init__(self, rng):
        super().__init__(rng)
        self.f = float(rng.uniform(1.3, 1.5)) if rng.uniform() < 0.5 else float(rng.uniform(0.6, 0.75))

    def param_changes(self, p):
        return {"i_xx_kg_m2": p.i_xx_kg_m2 * self.f, "i_yy_kg_m2": p.i_yy_kg_m2 * self.f,
                "i_zz_kg_m2": p.i_zz_kg_m2 * self.f}

    def describe(self):
        return {"inertia_factor": self.f}


EFFECT_CLASSES = {c.label: c for c in (PadeDelay, SlewServo, LoadCompliance, ExpGroundEffect, ThrustDroop,
                                       InducedVelocityLag, CyclicRotation, ExtraDrag, Latency, Offset, Bias, Gusty,
                                       ParamOff)}


def make_effect(label: str, rng) -> TruthEffect:
    try:
        return EFFECT_CLASSES[label](rng)
    except KeyError:
        raise ValueError(f"unknown generator effect {label!r} (known: {', '.join(EFFECT_CLASSES)})") from None
