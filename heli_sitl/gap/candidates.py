"""The library of candidate unmodelled effects: each a parametric addition to the nominal model, with physical
parameters, bounds and starting values. A hypothesis ("the model plus these effects with these values") is a
`Case`; every candidate only writes its part of the Case, and heli_sitl.gap.engine turns a Case into compiled
simulations (heli_sitl.sim.simulate_batch) of the multiple-shooting segments.

Where the model already has the physics (I_xz, swashplate phase, fuselage drag, ground effect, dynamic inflow,
governor, eq. 19 compliance, wind) the candidate sets its parameter or option; the others (servo delay and
bandwidth, sensor latency, input offset, sensor bias) act on the command sequence or on the predicted
measurement (engine.py).

`effect` is the class a candidate names in the answer (the confusion matrix counts classes): the first- and
second-order servo are both "servo_bandwidth"; I_xz and swashplate phase error are both "cross_coupling".
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from heli_sitl.gap.data import ANGLES
from heli_sitl.gap.kinds import Lag1, Lag2, Slew1

EFFECTS = ("servo_delay", "servo_bandwidth", "linkage_compliance", "ground_effect", "rotor_droop",
           "inflow_dynamics", "cross_coupling", "fuselage_drag", "sensor_latency", "input_offset", "sensor_bias",
           "wind", "param_off", "command_deadband")
# command groups of the per-group servo candidates (delta_o, delta_phi, delta_theta, delta_psi)
GROUPS = {"collective": (True, False, False, False), "cyclic": (False, True, True, False),
          "tail": (False, False, False, True)}
# pairs the data may not tell apart: named together when both pay about equally
STRUCTURAL_PAIRS = ({"servo_delay", "sensor_latency"}, {"input_offset", "sensor_bias"},
                    # a static collective compliance and the thrust/lift-slope (or mass) scale are the same thing
                    # for the thrust: only the linkage dynamics tell them apart
                    {"linkage_compliance", "param_off"})
PARTNERS = {a: b for p in STRUCTURAL_PAIRS for a in p for b in p if a != b}


@dataclass
class Case:
    """One hypothesis, in the terms the engine simulates."""

    overrides: dict = field(default_factory=dict)      # HeliParams field -> value
    scales: dict = field(default_factory=dict)         # HeliParams field -> multiplier of the nominal value
    options: dict = field(default_factory=dict)        # SimOptions field -> value
    input_offset: np.ndarray = field(default_factory=lambda: np.zeros(4))   # added to delta (rad, m, m, rad)
    servo: list = field(default_factory=list)          # heli_sitl.gap.kinds servo forms: Lag1, Lag2, Slew1
    delay_s: float = 0.0                               # servo transport delay of all four commands
    delay_ch: np.ndarray = field(default_factory=lambda: np.zeros(4))  # extra delay per command, s
    deadband: tuple | None = None                      # (half-widths (4,), centres (4,)): servo dead zone
    latency_s: float = 0.0                             # sensor latency of all measured channels
    bias: dict = field(default_factory=dict)           # state field -> sensor bias (rad, rad/s)
    wind_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    throttle_scale: float = 1.0                        # governor set point x this (a droop about the trim load)


@dataclass(frozen=True)
class Param:
    name: str
    unit: str
    lo: float
    hi: float
    starts: tuple = ()          # starting values for the multi-start (first = default)
    natural: str = ""           # which bound is a physical limit ("lo", "hi", "both"): a fit there is the
    #                             effect's own edge (no delay, no relief), not a search bound it was stopped at
    null: float = float("nan")  # the value at which this parameter has no effect (a bias of 0, a scale of 1):
    #                             one the log cannot see is held there (`Pinned`); nan: never held

    def at_search_bound(self, v: float, frac: float = 0.01) -> bool:
        """Is v within frac of the range of a bound that only limits the search (a fit there is not a diagnosis)?"""
        tol = frac * (self.hi - self.lo)
        return ((v <= self.lo + tol and self.natural not in ("lo", "both"))
                or (v >= self.hi - tol and self.natural not in ("hi", "both")))


class Candidate:
    """A parametric effect. Subclasses define params and apply(case, theta, ctx)."""

    name = "?"
    effect = "?"
    description = ""
    params: tuple[Param, ...] = ()

    def relevant(self, ctx) -> bool:
        """Can this effect change what this log measured at all (stand, channels)?"""
        return True

    def apply(self, case: Case, theta: np.ndarray, ctx) -> None:
        raise NotImplementedError

    @property
    def n_params(self) -> int:
        return len(self.params)

    def starts(self) -> np.ndarray:
        """(S, k) starting points: the product of the per-parameter starts would explode; pair them up."""
        n = max(len(p.starts) for p in self.params) if self.params else 1
        rows = []
        for i in range(n):
            rows.append([p.starts[min(i, len(p.starts) - 1)] if p.starts else 0.5 * (p.lo + p.hi)
                         for p in self.params])
        return np.array(rows, dtype=float)

    @property
    def lo(self) -> np.ndarray:
        return np.array([p.lo for p in self.params])

    @property
    def hi(self) -> np.ndarray:
        return np.array([p.hi for p in self.params])


def _free(ctx) -> bool:
    return ctx.stand == "free"


class ServoDelay(Candidate):
    name, effect = "servo_delay", "servo_delay"
    description = "transport delay of all four servo commands (fractional-sample shift)"
    params = (Param("delay_s", "s", 0.0, 0.25, (0.02, 0.06, 0.1), "lo"),)

    def apply(self, case, theta, ctx):
        case.delay_s += float(theta[0])


class ServoLag1(Candidate):
    name, effect = "servo_lag1", "servo_bandwidth"
    description = "first-order servo: delta_act' = (delta - delta_act) / tau"
    params = (Param("tau_s", "s", 0.001, 0.4, (0.02, 0.06, 0.12), "lo"),)

    def apply(self, case, theta, ctx):
        case.servo.append(Lag1(float(theta[0])))


class ServoLag2(Candidate):
    name, effect = "servo_lag2", "servo_bandwidth"
    description = "second-order servo: wn^2 / (s^2 + 2 zeta wn s + wn^2)"
    params = (Param("wn_rad_s", "rad/s", 3.0, 300.0, (25.0, 60.0, 12.0), "hi"),
              Param("zeta", "-", 0.15, 2.5, (0.7, 0.7, 0.9)))

    def apply(self, case, theta, ctx):
        case.servo.append(Lag2(float(theta[0]), float(theta[1])))


class ServoSlew(Candidate):
    name, effect = "servo_slew", "servo_bandwidth"
    description = ("rate-limited first-order servo: the output follows (delta - delta_act) / tau but moves at most "
                   "at its slew rate (hobby servos: a few tenths of a second per 60 deg of arm)")
    params = (Param("tau_s", "s", 0.001, 0.4, (0.02, 0.05, 0.01), "lo"),
              Param("cyclic_rate_m_s", "m/s", 0.001, 1.0, (0.05, 0.1, 0.02), "hi"),
              Param("rate_rad_s", "rad/s", 0.02, 20.0, (1.0, 2.0, 0.5), "hi"))

    def apply(self, case, theta, ctx):
        case.servo.append(Slew1(float(theta[0]), float(theta[1]), float(theta[2])))


def _group_relevant(ctx, group: str) -> bool:
    """A per-group servo candidate is tried where that group is not the only one the log responds to (on the
    roll and pitch stands only the cyclic acts: the all-command candidate is the same hypothesis)."""
    if ctx.stand == "free":
        return True
    return ctx.stand == "yaw" and group in ("collective", "tail")


class GroupDelay(Candidate):
    effect = "servo_delay"

    def __init__(self, group):
        self.group, self.mask = group, np.array(GROUPS[group], dtype=float)
        self.name = f"servo_delay_{group}"
        self.description = f"transport delay of the {group} command(s) only"
        self.params = (Param("delay_s", "s", 0.0, 0.25, (0.02, 0.06, 0.1), "lo"),)

    def relevant(self, ctx):
        return _group_relevant(ctx, self.group)

    def apply(self, case, theta, ctx):
        case.delay_ch = case.delay_ch + float(theta[0]) * self.mask


class GroupLag1(Candidate):
    effect = "servo_bandwidth"

    def __init__(self, group):
        self.group = group
        self.name = f"servo_lag1_{group}"
        self.description = f"first-order servo on the {group} command(s) only"
        self.params = (Param("tau_s", "s", 0.001, 0.4, (0.02, 0.06, 0.12), "lo"),)

    def relevant(self, ctx):
        return _group_relevant(ctx, self.group)

    def apply(self, case, theta, ctx):
        case.servo.append(Lag1(float(theta[0]), mask=GROUPS[self.group]))


class GroupSlew(Candidate):
    effect = "servo_bandwidth"

    def __init__(self, group):
        self.group = group
        self.name = f"servo_slew_{group}"
        self.description = f"rate-limited first-order servo on the {group} command(s) only"
        self.params = (Param("tau_s", "s", 0.001, 0.4, (0.02, 0.05, 0.01), "lo"),
                       Param("rate", "m/s" if group == "cyclic" else "rad/s", 0.001 if group == "cyclic" else 0.02,
                             1.0 if group == "cyclic" else 20.0, (0.05, 0.1, 0.02) if group == "cyclic"
                             else (1.0, 2.0, 0.5), "hi"))

    def relevant(self, ctx):
        return _group_relevant(ctx, self.group)

    def apply(self, case, theta, ctx):
        r = float(theta[1])
        case.servo.append(Slew1(float(theta[0]), r, r, mask=GROUPS[self.group]))


class CommandDeadband(Candidate):
    name, effect = "command_deadband", "command_deadband"
    description = ("servo dead zone about the trim command (the log's median): the servo does not move for "
                   "command changes smaller than the half-width, cyclic and tail")
    params = (Param("cyclic_half_m", "m", 0.0, 1.0e-3, (1e-4, 3e-5, 3e-4), "lo"),
              Param("tail_half_rad", "rad", 0.0, 0.04, (0.005, 0.002, 0.01), "lo"))

    def relevant(self, ctx):
        return ctx.stand in ("free", "roll", "pitch", "yaw")

    def apply(self, case, theta, ctx):
        half = np.array([0.0, float(theta[0]), float(theta[0]), float(theta[1])])
        case.deadband = (half, np.asarray(ctx.u_median, dtype=float))


class LinkageCompliance(Candidate):
    name, effect = "linkage_compliance", "linkage_compliance"
    description = ("collective linkage compliance (eq. 19): static gain K4/K6, stiffness (K6 scaled by s^2, K5 "
                   "by s: same damping ratio) and pitch relief under the blade load (theta_o settles k_r T lower; "
                   "the rotor torque of eq. 23 follows the relieved blade pitch)")
    params = (Param("static_gain", "-", 0.4, 1.4, (1.0, 0.9, 1.0)),
              Param("stiffness_scale", "-", 0.1, 2.0, (1.0, 0.5, 0.3)),
              Param("relief_mrad_per_n", "mrad/N", 0.0, 4.0, (1.0, 0.3, 3.0), "lo"))

    # relief bound: 4 mrad/N gives up ~60 % of the hover blade pitch at hover thrust, beyond a flyable linkage
    # (and a stiffer loop than RK4 at 10 ms can carry with the stiffness scale at its top)

    # starts: the fit runs from the best of them, and the hover thrust sets a narrow valley in gain and relief
    # (10 % of relief off multiplies the heave rig's cost by 70-300), so with one start per stiffness the
    # relief nearest the valley chose the stiffness too: seed 100's heave log started at stiffness 0.5 and
    # stopped at 0.46 (held-out 4161), while from the nominal linkage it ends at 0.90 (held-out 1886, below the
    # re-fit's 2013). A ladder of reliefs at the nominal linkage (the model's own, the default hypothesis)
    # puts a start on the valley at the nominal stiffness; the two softer starts stay. One batched replay.
    RELIEF_LADDER = (0.1, 0.2, 0.3, 0.45, 0.7, 1.0, 1.5, 3.0)

    def starts(self) -> np.ndarray:
        return np.array([[1.0, 1.0, r] for r in self.RELIEF_LADDER] + [[0.9, 0.5, 0.3], [1.0, 0.3, 3.0]])

    def relevant(self, ctx):
        return ctx.stand in ("free", "heave")

    @staticmethod
    def torque_scale(g: float, k_r: float, ctx) -> float:
        """Blade pitch over collective command at the log's hover command d_h (its median): g - k_r m g / d_h.
        Eq. 23 takes the rotor torque (and the governor its load) from the collective command, which stands for
        the blade pitch (theta_o = delta_o at rest, K4/K6 = 1); with a compliant linkage the torque follows the
        blade pitch the linkage lets through. Exact at the hover command for the static gain and the relief, to
        first order in the thrust's departure from the weight for the relief elsewhere. 0 where the relief
        would leave no blade pitch at the hover command (no flyable linkage)."""
        d_h = max(float(ctx.u_median[0]), 0.01)
        return max(g - k_r * ctx.params.m_kg * ctx.params.g_m_s2 / d_h, 0.0)

    def apply(self, case, theta, ctx):
        g, s, k_r = float(theta[0]), float(theta[1]), 1e-3 * float(theta[2])
        k6 = ctx.params.k6_per_s2 * s * s
        case.overrides.update(k6_per_s2=k6, k4_per_s2=g * k6, k5_per_s=ctx.params.k5_per_s * s,
                              pitch_relief_rad_per_n=k_r)
        # without it a relief changed the thrust but left the yaw trim at the unrelieved torque: on a generator
        # log whose relief takes the commanded collective back (everything downstream sees it) the compliance at
        # the true relief left 9.8x the noise floor, mostly in psi and r (2.2x with the torque following)
        case.scales["k_m_n_m_per_deg"] = case.scales.get("k_m_n_m_per_deg", 1.0) * self.torque_scale(g, k_r, ctx)


class GroundEffect(Candidate):
    name, effect = "ground_effect", "ground_effect"
    description = "Cheeseman-Bennett ground effect on thrust, strength factor (1 = the textbook curve)"
    params = (Param("strength", "-", 0.0, 5.0, (1.0, 0.5, 2.0), "lo"),)

    def relevant(self, ctx):
        return ctx.stand in ("free", "heave") and "z" in ctx.channels_all

    def apply(self, case, theta, ctx):
        case.overrides["ground_effect"] = float(theta[0])


class RotorDroop(Candidate):
    name, effect = "rotor_droop", "rotor_droop"
    description = "rotor speed a state under a governor: spool time constant and droop per N m of load"
    params = (Param("tau_spool_s", "s", 0.02, 10.0, (1.0, 0.3, 3.0), "lo"),
              Param("droop_rad_s_per_n_m", "rad/s/(N m)", 0.0, 600.0, (20.0, 60.0, 5.0), "lo"))

    def relevant(self, ctx):
        return ctx.stand in ("free", "heave")

    def apply(self, case, theta, ctx):
        case.options["rotor"] = "governor"
        case.overrides.update(tau_spool_s=float(theta[0]), droop_rad_s_per_n_m=float(theta[1]))


class RotorDroopTrim(RotorDroop):
    """The governor's droop about the log's trim load instead of about no load. The model's rotor speed is the
    one its parameters were identified at (the paper: at hover), and a governor with droop is set up to hold its
    speed at the load it flies at; RotorDroop's set point droops from zero load, so fitting a droop there also
    lowers the hover rotor speed (a thrust and tail-authority change the log may not hold) and the fit trades the
    droop's dynamics against that static shift. Here the set point is raised by droop x the trim load (K_m times
    the log's median delta_o, eq. 23's motor torque), so Omega = Omega_nom at trim and droops (or rises) only with
    the load's change about it. Same class, same parameters and bounds."""
    name = "rotor_droop_trim"
    description = "governor droop about the log's trim load: spool time constant and droop per N m of load change"

    def apply(self, case, theta, ctx):
        super().apply(case, theta, ctx)
        load = max(ctx.params.k_m_n_m_per_rad * float(ctx.u_median[0]), 0.0)
        case.throttle_scale *= 1.0 + float(theta[1]) * load / ctx.params.omega_rad_s


class InflowDynamics(Candidate):
    name, effect = "inflow_dynamics", "inflow_dynamics"
    description = "uniform momentum inflow with a first-order lag tau (SimOptions inflow='dynamic')"
    params = (Param("tau_inflow_s", "s", 0.005, 2.0, (0.05, 0.2, 0.02), "lo"),)

    def relevant(self, ctx):
        return ctx.stand in ("free", "heave") and ctx.base_options.inflow != "dynamic"

    def apply(self, case, theta, ctx):
        case.options["inflow"] = "dynamic"
        case.overrides["tau_inflow_s"] = float(theta[0])


class ProductOfInertia(Candidate):
    name, effect = "cross_coupling_ixz", "cross_coupling"
    description = "product of inertia I_xz (pitch-roll-yaw inertial coupling)"
    params = (Param("i_xz_kg_m2", "kg m^2", -0.1, 0.1, (0.01, -0.01)),)

    def relevant(self, ctx):
        return ctx.stand == "free"

    def apply(self, case, theta, ctx):
        case.overrides["i_xz_kg_m2"] = float(theta[0])


class SwashPhase(Candidate):
    name, effect = "swash_phase", "cross_coupling"
    description = "swashplate phase error: the cyclic acts rotated by this angle (pitch-roll cross-coupling)"
    params = (Param("swash_phase_deg", "deg", -60.0, 60.0, (5.0, -5.0, 20.0)),)

    def relevant(self, ctx):
        return ctx.stand in ("free", "roll", "pitch")

    def apply(self, case, theta, ctx):
        case.overrides["swash_phase_deg"] = float(theta[0])


class FuselageDrag(Candidate):
    name, effect = "fuselage_drag", "fuselage_drag"
    description = "fuselage drag areas Cd*A along the body axes (replacing the nominal values)"
    params = (Param("cd_a_x_m2", "m^2", 0.0, 1.0, (0.05, 0.15), "lo"),
              Param("cd_a_y_m2", "m^2", 0.0, 1.0, (0.08, 0.2), "lo"),
              Param("cd_a_z_m2", "m^2", 0.0, 1.0, (0.1, 0.2), "lo"))

    def relevant(self, ctx):
        return _free(ctx)

    def apply(self, case, theta, ctx):
        case.overrides.update(cd_a_x_m2=float(theta[0]), cd_a_y_m2=float(theta[1]), cd_a_z_m2=float(theta[2]))


class SensorLatency(Candidate):
    name, effect = "sensor_latency", "sensor_latency"
    description = "latency of all measured channels (the log shows the state of tau seconds ago)"
    params = (Param("latency_s", "s", 0.0, 0.25, (0.02, 0.06, 0.1), "lo"),)

    def apply(self, case, theta, ctx):
        # replayed as the servo delay of the same tau: a log y(t) = x(t - tau) of x' = f(x, u(t)) is, for
        # z(t) = x(t - tau), z' = f(z, u(t - tau)) with y = z: the servo-delay system with the measured state as
        # its state, exactly, for any time-invariant model. Replayed apart (the state at t0 from the measurement
        # at t0 + tau, its prediction shifted), the two costs differed only by the set-up: the latency's rows had
        # tau less prediction horizon (an unstable hover grows initial-state noise with the horizon) and its own
        # initial-state fit, and that decided which was named first (docs/gap.md, "Honest groups")
        case.delay_s += float(theta[0])


class InputOffset(Candidate):
    name, effect = "input_offset", "input_offset"
    description = "constant offsets of the four commands (trim offset / servo centring)"
    params = (Param("d_delta_o_rad", "rad", -0.06, 0.06, (0.0,), null=0.0),
              Param("d_delta_phi_m", "m", -2.5e-3, 2.5e-3, (0.0,), null=0.0),
              Param("d_delta_theta_m", "m", -2.5e-3, 2.5e-3, (0.0,), null=0.0),
              Param("d_delta_psi_rad", "rad", -0.06, 0.06, (0.0,), null=0.0))

    def apply(self, case, theta, ctx):
        case.input_offset = case.input_offset + np.asarray(theta, dtype=float)


class SensorBias(Candidate):
    """Biases of the measured attitude and rate channels (built per log: one parameter per channel)."""

    name, effect = "sensor_bias", "sensor_bias"
    description = "constant biases of the measured attitude angles and body rates"

    def __init__(self, channels):
        self.channels = tuple(c for c in channels if c in ANGLES or c in ("p", "q", "r"))
        self.params = tuple(Param(f"bias_{c}", "rad" if c in ANGLES else "rad/s", -0.5, 0.5, (0.0,), null=0.0)
                            for c in self.channels)

    def relevant(self, ctx):
        return bool(self.channels)

    def apply(self, case, theta, ctx):
        for c, b in zip(self.channels, theta):
            case.bias[c] = case.bias.get(c, 0.0) + float(b)


class SteadyWind(Candidate):
    name, effect = "wind", "wind"
    description = "steady wind, NED components"
    params = (Param("wind_n_m_s", "m/s", -15.0, 15.0, (0.0, 3.0), null=0.0),
              Param("wind_e_m_s", "m/s", -15.0, 15.0, (0.0, 3.0), null=0.0),
              Param("wind_d_m_s", "m/s", -3.0, 3.0, (0.0, 0.0), null=0.0))

    def relevant(self, ctx):
        return _free(ctx)

    def apply(self, case, theta, ctx):
        case.wind_ned = case.wind_ned + np.asarray(theta, dtype=float)


class NominalRefit(Candidate):
    """The competitor "a nominal parameter is off": scale factors on the paper's main parameters."""

    name, effect = "nominal_refit", "param_off"
    description = "re-fit of nominal parameters (scale factors): inertias, flybar alpha2, rotor alpha3, yaw K_g, tail"
    FIELDS = {"roll": ("i_xx_kg_m2", "alpha2", "alpha3"), "pitch": ("i_yy_kg_m2", "alpha2", "alpha3"),
              "yaw": ("i_zz_kg_m2", "k_g_n_m_s_per_rad", "m_delta_psi_n_m_per_deg"),
              "heave": ("a_per_rad", "k_m_n_m_per_deg"),
              "free": ("i_xx_kg_m2", "i_yy_kg_m2", "i_zz_kg_m2", "alpha2", "alpha3", "m_delta_psi_n_m_per_deg")}

    def __init__(self, stand):
        self.fields = self.FIELDS[stand]
        self.params = tuple(Param(f"scale_{f}", "-", 0.25, 4.0, (1.0, 1.3, 0.8), null=1.0) for f in self.fields)

    def apply(self, case, theta, ctx):
        for f, s in zip(self.fields, theta):
            case.scales[f] = case.scales.get(f, 1.0) * float(s)


class InertiaScale(Candidate):
    """One inertia off (free flight): the scale of I_xx, I_yy or I_zz alone. The free-flight re-fit scales six
    parameters at once and pays the complexity penalty of six; a vehicle with one wrong inertia (a battery moved,
    a canopy added) is one parameter off, and like the per-group servo forms this hypothesis pays only by its
    held-out fit. On a stand the re-fit already holds the stand's one inertia."""

    effect = "param_off"

    def __init__(self, field_name):
        self.field = field_name
        axis = field_name.split("_")[1]
        self.name = f"inertia_{axis}"
        self.description = f"one inertia off: {field_name} scaled"
        self.params = (Param(f"scale_{field_name}", "-", 0.25, 4.0, (1.0, 1.4, 0.7), null=1.0),)

    def relevant(self, ctx):
        return _free(ctx)

    def apply(self, case, theta, ctx):
        case.scales[self.field] = case.scales.get(self.field, 1.0) * float(theta[0])


class Pinned(Candidate):
    """A candidate with the parameters this log cannot see held at their null value (a sensor bias of
    a channel whose prediction the bias leaves unchanged, such as the roll angle on the roll stand, has no
    gradient; a free parameter without one drifts to its search bound and withholds the whole candidate)."""

    def __init__(self, base: Candidate, keep):
        self.base = base
        self.keep = np.asarray(keep, dtype=bool)
        self.name, self.effect, self.description = base.name, base.effect, base.description
        self.params = tuple(p for p, k in zip(base.params, self.keep) if k)
        self.pinned = tuple(p.name for p, k in zip(base.params, self.keep) if not k)
        self._null = np.array([p.null for p in base.params], dtype=float)

    def relevant(self, ctx):
        return bool(self.keep.any()) and self.base.relevant(ctx)

    def apply(self, case, theta, ctx):
        full = self._null.copy()
        full[self.keep] = np.asarray(theta, dtype=float)
        self.base.apply(case, full, ctx)


def library(stand: str, channels) -> list[Candidate]:
    """All candidates for a log on this stand with these measured channels."""
    return [ServoDelay(), ServoLag1(), ServoLag2(), ServoSlew(), LinkageCompliance(), GroundEffect(), RotorDroop(),
            RotorDroopTrim(),
            InflowDynamics(), ProductOfInertia(), SwashPhase(), FuselageDrag(), SensorLatency(), InputOffset(),
            SensorBias(channels), SteadyWind(), NominalRefit(stand), CommandDeadband(),
            *[InertiaScale(f) for f in ("i_xx_kg_m2", "i_yy_kg_m2", "i_zz_kg_m2")],
            *[GroupDelay(g) for g in GROUPS], *[GroupLag1(g) for g in GROUPS], GroupSlew("cyclic")]


def build_case(parts, ctx) -> Case:
    """parts: [(candidate, theta), ...] -> Case."""
    case = Case()
    for cand, theta in parts:
        cand.apply(case, np.asarray(theta, dtype=float), ctx)
    return case
