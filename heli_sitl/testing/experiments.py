"""Simulated stand sessions of Kim & Tilbury (2004), section 4: a human pilot flies the helicopter on a
one-degree-of-freedom stand (roll, pitch, yaw, heave) around trim, inputs and Polhemus outputs at 50 Hz.

The stand pilot (`StandPilot`) is what a person on the transmitter does: a stabilising closed loop on what
they see (the true attitude or height, delayed by a reaction time), plus random doublets and short sweeps on
the stick, plus stick jitter; all randomness from the numpy Generator passed in. Gains come from the
nominal model of eq. 32 (the pilot knows the helicopter roughly, not the simulator's truth).

Measurement: the Polhemus sensor (section 4): 2 deg rms on phi, theta, psi and 0.5 in rms on x, y, z, white:
heli_sitl.sensors.SensorSuite("polhemus", rng).polhemus(t, x) at 50 Hz, with a Generator drawn from the one
passed in (so the pilot's and the sensor's random streams are independent but both seeded).

Timing (flight log v1): row k's outputs are measured at t_k; its inputs hold from t_k to t_k+1.

`coupled_session` is Fig. 13's experiment: roll and pitch both free and both commanded. There is no 2-DOF rig in
heli_sitl.stands, so it runs the free model on a virtual gimbal: an external force cancels the net force at the
CG (one RK4 step late, plus a stiff PD on position) and an external yaw moment holds the heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from heli_sitl.model import SimOptions
from heli_sitl.params import HeliParams
from heli_sitl.runner import Diverged, fly
from heli_sitl.sensors import SensorSuite
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import DELTA_COLS, S
from heli_sitl.sysid.axes import AXES
from heli_sitl.sysid.physical import cyclic_axis, heave_k3, yaw_tf

FS_HZ = 50.0
POLHEMUS_ANGLE_RMS_RAD = math.radians(2.0)
POLHEMUS_POS_RMS_M = 0.5 * 0.0254

@dataclass(frozen=True)
class PilotStyle:
    """How the human flies; defaults are a calm but busy pilot."""
    bandwidth_rad_s: float = 2.5      # closed-loop natural frequency the pilot aims for
    zeta: float = 0.8
    delay_s: float = 0.12             # reaction time
    ref_amp: float = 0.25             # reference steps, in units of the axis (rad, or m for heave), uniform +-
    ref_hold_s: tuple = (1.5, 4.0)
    doublet_rate_hz: float = 0.5      # mean doublets per second
    doublet_amp: float = 1.5          # relative to the axis' stick scale
    doublet_len_s: tuple = (0.08, 0.4)
    sweep_rate_hz: float = 0.05       # mean sweeps per second
    sweep_s: float = 3.0
    jitter: float = 0.05              # stick jitter std, relative to the stick scale
    feedback: bool = True             # False: open loop (excitation only, no stabilisation)
    sees_measured: bool = False       # True: the loop closes on the Polhemus output (an autopilot), not the truth


# stick throws about trim (params/rc/mode2.toml: +-8 mm cyclic, tail -5..15 deg, collective -2..10 deg)
THROW = {"roll": 0.008, "pitch": 0.008, "yaw": math.radians(10.0), "heave": math.radians(6.0)}

# per-axis pilot styles: reference amplitude in the axis' unit (rad; m for heave)
STYLES = {
    "roll": PilotStyle(ref_amp=0.3, doublet_amp=3.0),
    "pitch": PilotStyle(ref_amp=0.3, doublet_amp=3.0),
    "yaw": PilotStyle(ref_amp=0.8, doublet_amp=3.0, doublet_rate_hz=1.0, bandwidth_rad_s=4.0),
    "heave": PilotStyle(ref_amp=0.3, bandwidth_rad_s=2.0),
}


def _plant(p: HeliParams, axis: str):
    """Nominal K/(s(s+a)) per axis (eq. 32, section 4.2, 4.3) and the stick scale (one 'unit' of input)."""
    if axis in ("roll", "pitch"):
        ax = cyclic_axis(p, axis)
        return ax.m_delta / ax.inertia, ax.damping / ax.inertia
    if axis == "yaw":
        tf = yaw_tf(p)
        return tf.num[-1], tf.den[1]
    # heave: height up per delta_o; quasi double integrator (K3, static collective gain K4/K6)
    return heave_k3(p) * p.k4_per_s2 / p.k6_per_s2, 0.0


class StandPilot:
    """Closed-loop pilot for one axis, called once per 50 Hz sample."""

    def __init__(self, p: HeliParams, axis: str, rng: np.random.Generator, style: PilotStyle = PilotStyle(),
                 trim_input: float = 0.0):
        k, a = _plant(p, axis)
        wn, z = style.bandwidth_rad_s, style.zeta
        self.kp = wn * wn / k
        self.kd = max(0.0, (2 * z * wn - a) / k)
        self.axis, self.rng, self.style, self.trim = axis, rng, style, trim_input
        # stick scale: the input that gives a 0.2 rad (or 0.2 m) change in 1 s against the loop
        self.scale = 0.35 * wn * wn / k
        self.delay = max(0, int(round(style.delay_s * FS_HZ)))
        self.hist: list[tuple[float, float]] = []
        self.ref = 0.0
        self.ref_left = 0
        self.exc: list[float] = []
        self.y0: float | None = None

    def _new_excitation(self):
        st, r = self.style, self.rng
        n = int(r.integers(int(0.2 * FS_HZ), int(1.0 * FS_HZ)))
        u = np.zeros(n)
        if r.random() < st.sweep_rate_hz / max(st.doublet_rate_hz + st.sweep_rate_hz, 1e-9):
            m = int(st.sweep_s * FS_HZ)
            tt = np.arange(m) / FS_HZ
            f0, f1 = 0.3, 4.0
            phase = 2 * np.pi * (f0 * tt + (f1 - f0) * tt * tt / (2 * st.sweep_s))
            u = np.concatenate([u, 0.6 * st.doublet_amp * self.scale * np.sin(phase)])
        else:
            m = max(1, int(r.uniform(*st.doublet_len_s) * FS_HZ))
            amp = st.doublet_amp * self.scale * r.uniform(0.5, 1.5) * r.choice([-1.0, 1.0])
            u = np.concatenate([u, np.full(m, amp), np.full(m, -amp)])
        self.exc = list(u)

    def __call__(self, y_true: float, ydot_true: float) -> float:
        """Stick command for this sample from the true output and its rate (seen after the reaction time)."""
        st, r = self.style, self.rng
        if self.y0 is None:
            self.y0 = y_true       # references are about where the session starts
        self.hist.append((y_true - self.y0, ydot_true))
        y, yd = self.hist[max(0, len(self.hist) - 1 - self.delay)]
        if self.ref_left <= 0:
            self.ref = r.uniform(-st.ref_amp, st.ref_amp)
            self.ref_left = int(r.uniform(*st.ref_hold_s) * FS_HZ)
        self.ref_left -= 1
        if not self.exc:
            self._new_excitation()
        exc = self.exc.pop(0)
        fb = self.kp * (self.ref - y) - self.kd * yd if st.feedback else 0.0
        u = fb + exc + st.jitter * self.scale * r.standard_normal()
        lim = THROW[self.axis]
        return self.trim + min(max(u, -lim), lim)


@dataclass
class StandSession:
    """One session: 50 Hz rows; delta (N, 4) in force from t_k; measured and true output of the axis."""
    axis: str
    t_s: np.ndarray
    delta: np.ndarray
    y_meas: np.ndarray
    y_true: np.ndarray
    params: HeliParams
    options: SimOptions
    seed: int | None = None
    extra: dict = field(default_factory=dict)

    @property
    def u(self) -> np.ndarray:
        return self.delta[:, AXES[self.axis][1]]

    def to_flight_log(self, path) -> None:
        """Write it as a flight-log v1 CSV (with the sidecar naming the stand)."""
        from heli_sitl.logs.flightlog import write_flight_log
        inputs = {c: self.delta[:, i] for i, c in enumerate(DELTA_COLS)}
        outputs = {k: v for k, v in self.extra.items() if k.endswith("_rad") or k.endswith("_m")}
        outputs[AXES[self.axis][4]] = -self.y_meas if self.axis == "heave" else self.y_meas
        write_flight_log(path, self.t_s, inputs, outputs,
                         meta={"stand": self.options.stand, "params": self.params.source})


def _signed_output(axis: str, x: np.ndarray) -> tuple[float, float]:
    """(value, rate) the pilot and the identification use: height up for heave."""
    f = AXES[axis][2]
    if axis == "heave":
        return -x[S["z"]], -x[S["vz"]]
    rate = {"phi": "p", "theta": "q", "psi": "r"}[f]
    return x[S[f]], x[S[rate]]


def stand_session(p: HeliParams, axis: str, duration_s: float, rng: np.random.Generator,
                  options: SimOptions | None = None, style: PilotStyle | None = None,
                  trim_error: float = 0.05) -> StandSession:
    """Fly one stand session. options default: SimOptions(flybar='averaged', stand=axis, dt=0.004).
    trim_error: the pilot's trim on the excited channel is off by this fraction of the stick scale (random sign)."""
    if axis not in AXES:
        raise ValueError(f"axis must be one of {sorted(AXES)}, got {axis!r}")
    opts = options or SimOptions(flybar="averaged", stand=AXES[axis][0], dt=0.004)
    if opts.stand != AXES[axis][0]:
        raise ValueError(f"options.stand = {opts.stand!r} does not match axis {axis!r}")
    steps = int(round(1.0 / (FS_HZ * opts.step_s)))
    if abs(steps * opts.step_s * FS_HZ - 1.0) > 1e-9:
        raise ValueError(f"sim step {opts.step_s} s does not divide the 50 Hz sample period")
    trim = hover_trim(p, opts)
    sim = Simulator(p, opts)
    sim.reset(trim.state)
    iu = AXES[axis][1]
    pilot = StandPilot(p, axis, rng, style or STYLES[axis])
    pilot.trim = trim.delta[iu] + trim_error * pilot.scale * rng.choice([-1.0, 1.0])
    n = int(round(duration_s * FS_HZ))
    src = _StandSource(axis, trim.delta, iu, pilot, _polhemus(rng), n)
    try:
        delta = fly(sim, src, n, steps).delta
    except Diverged as exc:
        raise RuntimeError(f"{axis} stand session diverged at t = {exc.k / FS_HZ:.2f} s") from None
    y_true, pose, col = src.y_true, src.pose, src.col
    y_meas = -pose[:, 2] if axis == "heave" else pose[:, col].copy()
    extra = {c: pose[:, i] for i, c in enumerate(("x_m", "y_m", "z_m", "phi_rad", "theta_rad", "psi_rad"))}
    return StandSession(axis, np.arange(n) / FS_HZ, delta, y_meas, y_true, p, opts, extra=extra)


class _StandSource:
    """The person at the transmitter as a command source: sees the Polhemus pose (or the true attitude) at each
    50 Hz frame and moves the stick of the stand's channel; the other channels stay at trim."""

    def __init__(self, axis: str, trim_delta: np.ndarray, iu: int, pilot: "StandPilot", sensor: SensorSuite,
                 n: int):
        self.axis, self.trim_delta, self.iu, self.pilot, self.sensor = axis, trim_delta, iu, pilot, sensor
        self.y_true = np.empty(n)
        self.pose = np.empty((n, 6))
        self.col = {"roll": 3, "pitch": 4, "yaw": 5, "heave": 2}[axis]
        self.sign = -1.0 if axis == "heave" else 1.0

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        y, yd = _signed_output(self.axis, x)
        self.y_true[k] = y
        pos, eul = self.sensor.polhemus(k / FS_HZ, x)
        self.pose[k, :3], self.pose[k, 3:] = pos, eul
        if self.pilot.style.sees_measured:     # measured value, rate by backward difference of the measurements
            y = self.sign * self.pose[k, self.col]
            yd = (y - self.sign * self.pose[k - 1, self.col]) * FS_HZ if k else 0.0
        delta = self.trim_delta.copy()
        delta[self.iu] = self.pilot(y, yd)
        return delta


class _Gimbal:
    """Fig. 13's pilots as a command source and the virtual gimbal as a runner.Disturbance, one frame per RK4
    step: the two stand pilots move the cyclic every 50 Hz row; after every step the gimbal's force cancels
    the net force at the CG (one step late) with a stiff PD on position, and its yaw moment holds the heading."""

    def __init__(self, p, trim_delta, pr, pp, sensor, x0, n, steps):
        self.p, self.pr, self.pp, self.sensor, self.x0, self.steps = p, pr, pp, sensor, x0, steps
        self.delta = np.tile(trim_delta, (n, 1))
        self.phi, self.theta, self.meas = np.empty(n), np.empty(n), np.empty((n, 2))
        self.f_ext, self.m_ext = np.zeros(3), np.zeros(3)

    def command(self, k, t_s, x):
        j = k // self.steps
        if k % self.steps == 0:
            self.phi[j], self.theta[j] = x[S["phi"]], x[S["theta"]]
            self.meas[j] = self.sensor.polhemus(j / FS_HZ, x)[1][:2]
            self.delta[j, 1] = self.pr(x[S["phi"]], x[S["p"]])
            self.delta[j, 2] = self.pp(x[S["theta"]], x[S["q"]])
        return self.delta[j]

    def __call__(self, k, step0, m, x, out):
        if out is not None:
            from heli_sitl.frames import dcm_from_euler
            x0, f_ext, m_ext = self.x0, self.f_ext, self.m_ext
            r_ib = dcm_from_euler(x[S["phi"]], x[S["theta"]], x[S["psi"]])
            f_free = out.force_b - f_ext                       # aerodynamics + gravity, body frame
            hold_ned = -200.0 * (x[[S["x"], S["y"], S["z"]]] - x0[[S["x"], S["y"], S["z"]]]) \
                - 40.0 * x[[S["vx"], S["vy"], S["vz"]]]
            self.f_ext = -f_free + r_ib.T @ (self.p.m_kg * hold_ned)
            self.m_ext = np.array([0.0, 0.0, -(out.moments_b[2] - m_ext[2])
                                   - 5.0 * (x[S["psi"]] - x0[S["psi"]]) - 1.0 * x[S["r"]]])
        return self.f_ext, self.m_ext, None


def _polhemus(rng: np.random.Generator) -> SensorSuite:
    """The Polhemus tracker of section 4 (sensors.py), 50 Hz, no latency, its own seeded stream."""
    return SensorSuite("polhemus", rng=np.random.default_rng(int(rng.integers(2 ** 63))), polhemus_rate_hz=FS_HZ)


def coupled_session(p: HeliParams, duration_s: float, rng: np.random.Generator,
                    options: SimOptions | None = None, style: PilotStyle | None = None):
    """Fig. 13: roll and pitch both free and commanded on a virtual gimbal (see the module docstring).
    Returns (roll StandSession, pitch StandSession) sharing t_s and delta."""
    opts = options or SimOptions(flybar="averaged", stand="free", ground=False, dt=0.004)
    trim = hover_trim(p, opts.replace(stand="roll"))
    sim = Simulator(p, opts)
    x0 = trim.state.copy()
    sim.reset(x0)
    steps = int(round(1.0 / (FS_HZ * opts.step_s)))
    pr = StandPilot(p, "roll", rng, style or STYLES["roll"])
    pp = StandPilot(p, "pitch", rng, style or STYLES["pitch"])
    pr.trim, pp.trim = trim.delta[1], trim.delta[2]
    n = int(round(duration_s * FS_HZ))
    gimbal = _Gimbal(p, trim.delta, pr, pp, _polhemus(rng), x0, n, steps)
    try:
        fly(sim, gimbal, n * steps, 1, disturbance=gimbal)
    except Diverged as exc:
        raise RuntimeError(f"coupled session diverged at t = {exc.step // steps / FS_HZ:.2f} s") from None
    delta, phi, theta, meas = gimbal.delta, gimbal.phi, gimbal.theta, gimbal.meas
    t = np.arange(n) / FS_HZ
    roll = StandSession("roll", t, delta, meas[:, 0].copy(), phi, p, opts)
    pitch = StandSession("pitch", t, delta, meas[:, 1].copy(), theta, p, opts)
    return roll, pitch
