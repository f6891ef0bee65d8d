"""The SITL loop: the one place where simulated time advances.

One *frame* is one sensor period (HIL_SENSOR, default 250 Hz = 4 ms). Each frame the loop

1. polls every participant (sockets are read there, non-blocking);
2. in lockstep, waits until every participant that holds the clock has answered the last frame
   (PX4's rule: one actuator message per sensor message; the sim never skips, it waits);
3. asks the participants, in order, for the command (the first that has one wins, else the default:
   disarmed, throttle 0, neutral delta: :class:`ParticipantCommands`, which is also a
   heli_sitl.runner.CommandSource) and steps the model ``substeps`` RK4 steps with it;
4. samples the sensors (IMU every frame, GPS at ``gps_hz``), and publishes the frame;
5. paces: real time (absolute deadlines t0 + k T, drift-free, measuring the step-period jitter), or as
   fast as possible.

Pacings: ``"realtime"`` (wall clock follows sim time x ``speed``), ``"lockstep"`` (wait for the answer;
paced by ``speed`` too when it is given, else as fast as the autopilot answers), ``"afap"`` (no waiting).
Before a lockstep participant has sent its first answer (and after it disconnects) the loop runs paced in
real time, sending sensors on its own, as PX4's simulators do.

No sockets here: participants (autopilot_bridge) own them. Wall time only through the injected ``clock``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from heli_sitl.basics import is_finite_number
from heli_sitl.integrate import rk4_hold
from heli_sitl.jit import njit
from heli_sitl.sensors import N_IMU_OUT, SensorSuite, _imu_kernel
from heli_sitl.sim import Simulator, StepOutput
from heli_sitl.state import N_OUT

PACINGS = ("realtime", "lockstep", "afap")


class LoopError(ValueError):
    """Bad loop configuration (names the offending value)."""


# --------------------------------------------------------------------------------------- clocks
class Clock(Protocol):
    def now(self) -> float: ...           # monotonic seconds
    def sleep_until(self, t: float) -> None: ...


class MonotonicClock:
    """The real monotonic clock. ``sleep_until`` sleeps coarse, then spins the last ``spin_s``
    (kernel sleeps overshoot by 50-100 us; the spin keeps p99 of the period error well under 1 ms)."""

    def __init__(self, spin_s: float = 0.0003):
        self.spin_s = float(spin_s)
        self._now = time.perf_counter

    def now(self) -> float:
        return self._now()

    def sleep_until(self, t: float) -> None:
        rem = t - self._now()
        if rem > self.spin_s:
            time.sleep(rem - self.spin_s)
        while self._now() < t:
            pass


class ManualClock:
    """A clock that only moves when slept on or advanced (tests: deterministic pacing)."""

    def __init__(self, t0: float = 0.0):
        self.t = float(t0)

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            self.t = t

    def advance(self, dt: float) -> None:
        self.t += dt


# ------------------------------------------------------------------------------------ data types
@dataclass(frozen=True)
class LoopRates:
    """Rates of the loop. ``sensor_hz`` is the frame rate (IMU / HIL_SENSOR / lockstep step).
    ``physics_dt_s`` None = the model's own dt; the frame period must be a whole number of them."""
    sensor_hz: float = 250.0
    gps_hz: float = 10.0
    telemetry_hz: float = 20.0
    physics_dt_s: float | None = None

    def check(self) -> None:
        for name in ("sensor_hz", "gps_hz", "telemetry_hz"):
            v = getattr(self, name)
            if not (is_finite_number(v) and v > 0):
                raise LoopError(f"LoopRates.{name} = {v!r}: must be a positive number (Hz)")
        if self.gps_hz > self.sensor_hz or self.telemetry_hz > self.sensor_hz:
            raise LoopError(f"LoopRates: gps_hz {self.gps_hz} and telemetry_hz {self.telemetry_hz} "
                            f"cannot exceed sensor_hz {self.sensor_hz}")


@dataclass
class Command:
    """What drives the model this frame. delta (4,): delta_o rad, delta_phi m, delta_theta m,
    delta_psi rad; throttle 0..1 (rotor governor target); source: who gave it."""
    delta: np.ndarray
    throttle: float
    source: str = "default"
    armed: bool = False


@dataclass
class Frame:
    """One published frame: sim time at the end of the step and everything measured there."""
    k: int
    t_s: float
    time_usec: int          # round(t_s * 1e6), strictly increasing
    state: np.ndarray
    step: Any               # the model's StepOutput (has .out)
    imu: Any                # sensors.ImuSample
    gps: Any | None         # sensors.GpsSample on GPS frames, else None
    telemetry: bool         # True on telemetry frames
    command: Command


class Participant(Protocol):
    """What the loop needs from a bridge. All methods must return promptly (non-blocking)."""
    name: str

    def poll(self, t_s: float) -> None: ...
    def command(self, t_s: float) -> Command | None: ...
    def publish(self, frame: Frame) -> None: ...
    def holds_clock(self) -> bool: ...     # lockstep active for this participant (answer expected)
    def answered(self) -> bool: ...        # the answer for the last published frame has arrived
    def wait(self, timeout_s: float) -> None: ...  # block until input may be there (select), <= timeout
    def status(self) -> dict: ...


class StreamingHistogram:
    """Percentiles of a stream of non-negative values (seconds) in constant memory: exact count, sum, min and
    max, and counts in log-spaced bins (``per_decade`` a decade from ``lo`` to ``hi``; exact zeros and values
    below ``lo`` in bin 0, above ``hi`` in the last). A percentile is the geometric middle of its bin, clamped
    to [min, max]: within half a bin (0.6 % at 200 a decade) of the exact order statistic. 2,400 bins for
    1 ns .. 1000 s, whether it has seen ten values or ten billion (a real-time run of days)."""

    __slots__ = ("lo", "per_decade", "nbins", "counts", "n", "total", "vmin", "vmax", "_log_lo")

    def __init__(self, lo: float = 1e-9, hi: float = 1e3, per_decade: int = 200):
        self.lo = float(lo)
        self.per_decade = int(per_decade)
        self.nbins = int(math.ceil(math.log10(hi / lo) * per_decade)) + 2
        self.counts = np.zeros(self.nbins, np.int64)
        self._log_lo = math.log10(self.lo)
        self.clear()

    def clear(self) -> None:
        self.counts[:] = 0
        self.n = 0
        self.total = 0.0
        self.vmin = math.inf
        self.vmax = -math.inf

    def add(self, v: float) -> None:
        if not v >= 0.0:          # negative or NaN: a clock error, counted as zero
            v = 0.0
        self.n += 1
        self.total += v
        if v < self.vmin:
            self.vmin = v
        if v > self.vmax:
            self.vmax = v
        if v < self.lo:
            i = 0
        else:
            i = min(self.nbins - 1, 1 + int((math.log10(v) - self._log_lo) * self.per_decade))
        self.counts[i] += 1

    def percentile(self, q: float) -> float:
        if self.n == 0:
            return float("nan")
        rank = max(1, int(math.ceil(q / 100.0 * self.n)))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        if i == 0:
            v = 0.0 if self.vmin < self.lo else self.lo
        else:
            v = 10 ** (self._log_lo + (i - 0.5) / self.per_decade)
        return float(min(max(v, self.vmin), self.vmax))

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else float("nan")

    def summary(self) -> dict[str, float]:
        """p50 / p99 / max / mean in seconds and the count n (nan without data)."""
        if self.n == 0:
            return {"p50_s": float("nan"), "p99_s": float("nan"), "max_s": float("nan"),
                    "mean_s": float("nan"), "n": 0}
        return {"p50_s": self.percentile(50), "p99_s": self.percentile(99), "max_s": float(self.vmax),
                "mean_s": self.mean, "n": int(self.n)}


class CommandLog:
    """A SitlLoop.command_log that keeps its frames' (delta, throttle) in arrays: the Python frame appends one
    (delta, throttle) pair, a compiled frame loop hands over a call's frames as one (n, 5) block (add_block), so
    a benchmark's log costs no Python objects a frame. ``len`` = frames; ``array(a, b)`` = frames a:b as rows
    (delta[4], throttle)."""

    def __init__(self):
        self._blocks: list[np.ndarray] = []
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, cmd) -> None:
        delta, throttle = cmd
        self._blocks.append(np.append(np.asarray(delta, dtype=float), float(throttle))[None, :])
        self._n += 1

    def add_block(self, rows: np.ndarray) -> None:
        self._blocks.append(np.array(rows, dtype=float).reshape(-1, 5))
        self._n += self._blocks[-1].shape[0]

    def array(self, a: int = 0, b: int | None = None) -> np.ndarray:
        if len(self._blocks) > 1:
            self._blocks = [np.concatenate(self._blocks)]
        return self._blocks[0][a:b] if self._blocks else np.zeros((0, 5))


@dataclass
class LoopStats:
    frames: int = 0
    sim_t_s: float = 0.0
    wall_s: float = 0.0
    lockstep_frames: int = 0
    wait_s: float = 0.0            # wall time spent waiting for lockstep answers
    max_wait_s: float = 0.0
    overruns: int = 0              # real-time frames more than ``max_lag_s`` late (deadline re-anchored)
    period_err: StreamingHistogram = field(default_factory=StreamingHistogram)  # |actual - nominal| period
    lateness: StreamingHistogram = field(default_factory=StreamingHistogram)    # wake time - deadline
    lost_s: float = 0.0            # wall time the real-time schedule lost to re-anchoring (overruns)

    @property
    def real_time_factor(self) -> float:
        return self.sim_t_s / self.wall_s if self.wall_s > 0 else float("nan")

    def jitter(self) -> dict[str, float]:
        """Step-period jitter of the real-time frames: p50 / p99 / max (and mean) of |period - nominal| in
        seconds, n periods (nan if none). Constant memory (:class:`StreamingHistogram`)."""
        return self.period_err.summary()

    def clear_pacing(self) -> None:
        """Forget the jitter and lateness figures (a benchmark's warm-up)."""
        self.period_err.clear()
        self.lateness.clear()


class ParticipantCommands:
    """The loop's participants as a :class:`heli_sitl.runner.CommandSource`: the first participant with a
    command for the frame wins, else the loop's default (disarmed, throttle 0, neutral). ``choose(t_s)`` gives the
    whole :class:`Command` (the loop's use); ``command(k, t_s, x)`` the delta of it, so ``runner.fly`` can fly
    the same participants (its throttle is ``fly``'s, not the participants'). ``last``: the last Command chosen."""

    def __init__(self, loop: "SitlLoop"):
        self.loop = loop
        self.last: Command | None = None

    def choose(self, t_s: float) -> Command:
        for p in self.loop.participants:
            c = p.command(t_s)
            if c is not None:
                self.last = c
                return c
        c = self.last = self.loop._default(t_s)
        return c

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.choose(t_s).delta, dtype=float)


def model_step_s(options) -> float:
    """The model's RK4 step: SimOptions.step_s (dt, or the flybar's default when dt is None)."""
    step = getattr(options, "step_s", None)
    if step is None:
        step = options.dt
    return float(step)


def default_command() -> Command:
    return Command(np.zeros(4), 0.0, "default", False)


@njit(cache=True)
def _step_sense(delta, throttle, x, u, d, w, pv, opt, aux, dt, n, y, noise, cfg, r) -> bool:
    """Simulator.step (n RK4 steps of integrate.rk4_hold, the inner step of every loop of the package, inputs
    held, no external force, moment or wind) then SensorSuite.imu's _imu_kernel on the new state: one compiled
    call per frame instead of two calls and their Python. False (nothing changed) on a non-finite input."""
    for i in range(4):
        u[i] = delta[i]
    u[4] = throttle
    d[:] = 0.0
    w[:] = 0.0
    if not rk4_hold(x, u, d, w, pv, opt, aux, dt, n, y):
        return False
    _imu_kernel(x, y, noise, cfg, r)
    return True


_WARM: list = []


def warm_up() -> None:
    """Compile (or load from the cache) the fused step kernel, once a process (the first SitlLoop does it, not
    its first frame)."""
    if _WARM:
        return
    from heli_sitl.compile_notice import compiling
    from heli_sitl.params import load_params
    with compiling("the loop's step"):
        sim = Simulator(load_params())
        sens = SensorSuite("ideal", rng=np.random.default_rng(0))
        _step_sense(np.zeros(4), 0.0, sim._x, sim._u1, sim._d1, sim._w1, sim._pv, sim._opt, sim._aux, sim.dt, 1,
                    np.empty(N_OUT), np.zeros(10), sens._imu_cfg, np.empty(N_IMU_OUT))
    _WARM.append(True)


def _fusable(sim, sensors) -> bool:
    """sim and sensors are the package's own Simulator and SensorSuite, neither method replaced on the
    instance (a test or benchmark that wraps them keeps its wrapper), and the IMU has no latency."""
    return (type(sim) is Simulator and type(sensors) is SensorSuite and "step" not in sim.__dict__
            and "imu" not in sensors.__dict__ and sensors.delay_samples["imu"] == 0)


# ------------------------------------------------------------------------------------- the loop
class SitlLoop:
    """Fixed-rate SITL loop. ``sim`` follows heli_sitl.sim.Simulator (``step(delta, n=, throttle=)``,
    ``.t``, ``.options.dt``); ``sensors`` follows heli_sitl.sensors.SensorSuite (``imu(t, x, y)``,
    ``gps(t, x)``); participants follow :class:`Participant`.

    ``speed``: wall seconds per sim second is 1/speed in real-time pacing (and in lockstep if given);
    ``max_lag_s``: in real time, a frame later than this re-anchors the schedule (counted as overrun)
    instead of bursting to catch up (the wall time lost is ``stats.lost_s``). Jitter and lateness statistics
    are streaming histograms (constant memory; ``keep_stats`` is accepted for compatibility and unused).
    ``on_frame(frame)`` (one callback, e.g. the status line) and ``frame_hooks`` (a list, e.g. the .rrd
    recorder of ``serve``) are called after every published frame.
    """

    def __init__(self, sim, sensors, participants: Sequence[Participant] = (), *,
                 rates: LoopRates = LoopRates(), pacing: str = "realtime", speed: float | None = None,
                 clock: Clock | None = None, default: Callable[[float], Command] | None = None,
                 max_lag_s: float = 0.25, wait_slice_s: float = 0.01, keep_stats: int = 1_000_000,
                 on_frame: Callable[[Frame], None] | None = None):
        if pacing not in PACINGS:
            raise LoopError(f"pacing {pacing!r}: expected one of {PACINGS}")
        rates.check()
        if _fusable(sim, sensors):
            warm_up()
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise LoopError(f"speed {speed!r}: must be a positive real-time factor")
        self.sim = sim
        self.sensors = sensors
        self.participants = list(participants)
        self.rates = rates
        self.pacing = pacing
        self.speed = speed if speed is not None else (1.0 if pacing == "realtime" else None)
        self.clock = clock or MonotonicClock()
        self._default = default or (lambda t: default_command())
        self.max_lag_s = float(max_lag_s)
        self.wait_slice_s = float(wait_slice_s)
        self.keep_stats = int(keep_stats)
        self.on_frame = on_frame
        self.on_wait: Callable[[], None] | None = None   # called every wait slice of a lockstep wait (status)
        self.frame_hooks: list[Callable[[Frame], None]] = []   # recorders: called after on_frame, every frame
        # the command in force -> what the model gets, once a frame (serve --effect: servo delay, lag, ...)
        self.command_effects: Callable[[Command], Command] | None = None
        # called after every frame on the checked path, and after each call of a participant's compiled frame
        # loop (below: at most its MAX_FRAMES frames, 4 s of sim time at 250 Hz; a wait slice ends a call too)
        # with the last frame. For callbacks that are rate-limited anyway (serve's status line and event log)
        # and for stopping a run (stop()).
        self.on_checkpoint: Callable[[Frame], None] | None = None
        # (delta, throttle) of every frame appended here when it is a list or a CommandLog (benchmarks, tests);
        # both paths
        self.command_log: list | CommandLog | None = None
        # a participant's compiled frame loop may run the steady lockstep frames (see run()); False: never
        self.compiled_frames = True

        # integer microsecond timeline: no float drift in schedules
        self.frame_us = round(1e6 / rates.sensor_hz)
        if abs(self.frame_us - 1e6 / rates.sensor_hz) > 1e-6:
            raise LoopError(f"sensor_hz {rates.sensor_hz}: the frame period must be a whole number of us")
        model_dt = model_step_s(sim.options)
        dt = rates.physics_dt_s if rates.physics_dt_s is not None else model_dt
        n = self.frame_us * 1e-6 / dt
        self.substeps = int(round(n))
        if self.substeps < 1 or abs(n - self.substeps) > 1e-6:
            raise LoopError(f"frame period {self.frame_us} us is not a whole number of physics steps "
                            f"(dt = {dt} s); choose sensor_hz so that 1/sensor_hz = n * dt")
        if rates.physics_dt_s is not None and abs(rates.physics_dt_s - model_dt) > 1e-12:
            raise LoopError(f"physics_dt_s {rates.physics_dt_s} differs from the model's dt "
                            f"{model_dt}: set SimOptions(dt=...) instead")
        self.gps_us = round(1e6 / rates.gps_hz)
        self.tel_us = round(1e6 / rates.telemetry_hz)
        self.t0_us = round(float(sim.t) * 1e6)
        self.k = 0
        self._next_gps_us = self.t0_us + self.gps_us   # on the grid t0 + k period (first after one period)
        self._next_tel_us = self.t0_us + self.tel_us
        self.stats = LoopStats()
        self._stop = False
        self._anchor: tuple[float, int] | None = None  # (wall time, frame index) of the real-time schedule
        self._last_wake: float | None = None
        self._last_late = 0.0
        self.last_command: Command = default_command()
        self.last_frame: Frame | None = None
        self.commands = ParticipantCommands(self)   # the participants as a runner.CommandSource

    # ---------------------------------------------------------------------------------- control
    def stop(self) -> None:
        self._stop = True

    @property
    def t_us(self) -> int:
        return self.t0_us + self.k * self.frame_us

    def _lockstep_active(self) -> bool:
        if self.pacing != "lockstep":
            return False
        for p in self.participants:
            if p.holds_clock():
                return True
        return False

    def _poll(self) -> None:
        t = self.t_us * 1e-6
        for p in self.participants:
            p.poll(t)

    def _wait_answers(self) -> bool:
        """Lockstep: wait (never skip) until every clock holder has answered. False if stopped."""
        w0 = None
        while not self._stop:
            pending = None
            for p in self.participants:
                if p.holds_clock() and not p.answered():
                    pending = p
                    break
            if pending is None:
                break
            if w0 is None:
                w0 = self.clock.now()
            pending.wait(self.wait_slice_s)
            self._poll()
            if self.on_wait is not None:
                self.on_wait()
        if w0 is not None:
            w = self.clock.now() - w0
            self.stats.wait_s += w
            self.stats.max_wait_s = max(self.stats.max_wait_s, w)
            self._anchor = None  # a wait breaks the real-time schedule; restart it after
        return not self._stop


    def _pace(self, lockstep: bool) -> None:
        speed = self.speed
        if lockstep and speed is None:
            self._anchor = None
            return
        if self.pacing == "afap":
            return
        if speed is None:  # lockstep configured, not active yet: real time until the autopilot answers
            speed = 1.0
        clock = self.clock
        if self._anchor is None:
            self._anchor = (clock.now(), self.k)
            self._last_wake = None
            return
        w0, k0 = self._anchor
        deadline = w0 + (self.k - k0) * self.frame_us * 1e-6 / speed
        now = clock.now()
        if now - deadline > self.max_lag_s:
            self.stats.overruns += 1
            self.stats.lost_s += now - deadline
            self._anchor = (now, self.k)
            self._last_wake = None
            return
        clock.sleep_until(deadline)
        wake = clock.now()
        st = self.stats
        st.lateness.add(wake - deadline)
        self._last_late = wake - deadline
        if self._last_wake is not None:
            st.period_err.add(abs((wake - self._last_wake) - self.frame_us * 1e-6 / speed))
        self._last_wake = wake

    def step_frame(self) -> Frame | None:
        """Advance one frame (poll, wait, step, sense, publish, pace). None if stopped while waiting."""
        self._poll()
        lockstep = self._lockstep_active()
        if lockstep:
            if not self._wait_answers():
                return None
            lockstep = self._lockstep_active()  # a disconnect during the wait ends lockstep
        t_cmd = self.t_us * 1e-6
        cmd = self.commands.choose(t_cmd)
        if self.command_effects is not None:
            cmd = self.command_effects(cmd)
        self.last_command = cmd
        self.k += 1
        t_us = self.t_us
        t_s = t_us * 1e-6
        if _fusable(self.sim, self.sensors):
            step, imu = self._step_sense(cmd)
        else:
            step = self.sim.step(np.asarray(cmd.delta, dtype=float), n=self.substeps, throttle=float(cmd.throttle))
            imu = self.sensors.imu(t_s, step.state, step.out)
        state = step.state
        gps = None
        if t_us >= self._next_gps_us:
            gps = self.sensors.gps(t_s, state)
            while self._next_gps_us <= t_us:
                self._next_gps_us += self.gps_us
        tel = False
        if t_us >= self._next_tel_us:
            tel = True
            while self._next_tel_us <= t_us:
                self._next_tel_us += self.tel_us
        frame = Frame(self.k, t_s, t_us, state, step, imu, gps, tel, cmd)
        self.last_frame = frame
        for p in self.participants:
            p.publish(frame)
        if self.on_frame is not None:
            self.on_frame(frame)
        for hook in self.frame_hooks:
            hook(frame)
        if self.command_log is not None:
            self.command_log.append((np.array(cmd.delta, dtype=float), float(cmd.throttle)))
        if self.on_checkpoint is not None:
            self.on_checkpoint(frame)
        st = self.stats
        st.frames += 1
        st.sim_t_s = t_s - self.t0_us * 1e-6
        if lockstep:
            st.lockstep_frames += 1
        self._pace(lockstep)
        return frame

    def _step_sense(self, cmd: Command):
        """self.sim.step then self.sensors.imu, fused into one compiled call (_step_sense): the same state,
        outputs, draws and sample."""
        sim, sens = self.sim, self.sensors
        delta = cmd.delta
        if not (type(delta) is np.ndarray and delta.dtype == np.float64):
            delta = np.asarray(delta, dtype=float)
        y = np.empty(N_OUT)
        r = np.empty(N_IMU_OUT)
        if not _step_sense(delta, float(cmd.throttle), sim._x, sim._u1, sim._d1, sim._w1, sim._pv, sim._opt,
                           sim._aux, sim.dt, self.substeps, y, sens.imu_noise(), sens._imu_cfg, r):
            raise ValueError("non-finite input to Simulator.step (delta, force, moment, wind or throttle)")
        sim._t += self.substeps * sim.dt
        return StepOutput(sim._t, sim._x.copy(), y), sens.imu_sample(r)

    def _frame_kernel(self, until):
        """The participant's compiled frame loop (``frame_kernel``: autopilot_bridge.px4_frames.FrameKernel) when
        the loop's side allows it: lockstep as fast as the autopilot answers, one participant, no per-frame
        Python (on_frame, frame_hooks, until, command_effects), the package's own Simulator and SensorSuite
        (fused step), the real monotonic clock (its waits are timed with the same clock). Else None."""
        if not (self.compiled_frames and self.pacing == "lockstep" and self.speed is None
                and len(self.participants) == 1 and until is None and self.on_frame is None
                and not self.frame_hooks and self.command_effects is None and type(self.clock) is MonotonicClock
                and _fusable(self.sim, self.sensors)):
            return None
        return getattr(self.participants[0], "frame_kernel", None)

    def _compiled_frames(self, kernel, end_k: int | None, left: int | None) -> int:
        """Run the frames up to the next one Python must run (the run's end; the participant's kernel stops
        before its own, e.g. the connection's first HEARTBEAT frame) in the participant's kernel; returns how many
        it ran (0: none)."""
        if self.on_frame is not None or self.frame_hooks or self.command_effects is not None:
            return 0                # a callback set during the run takes every frame back to Python
        if not kernel.ready(self):
            return 0
        m = 1 << 30
        if end_k is not None:
            m = min(m, end_k - self.k)
        if left is not None:
            m = min(m, left)
        m = kernel.frames_to_run(self, int(m))
        if m < 1:
            return 0
        return kernel.run(self, m)

    def run(self, duration_s: float | None = None, *, max_frames: int | None = None,
            until: Callable[[Frame], bool] | None = None) -> LoopStats:
        """Run until ``duration_s`` of sim time, ``max_frames`` frames, ``until(frame)`` is True, or stop().

        Steady lockstep frames run in the participant's compiled frame loop when it has one and nothing needs
        every frame in Python (see _frame_kernel): the same frames, bytes, states, draws and counters as
        step_frame gives (tests/test_px4_frames.py); every frame that does something else runs in step_frame."""
        self._stop = False
        end_k = None
        if duration_s is not None:
            end_k = self.k + int(round(duration_s * 1e6 / self.frame_us))
        n0 = self.k
        w0 = self.clock.now()
        wall0 = self.stats.wall_s
        kernel = self._frame_kernel(until)
        try:
            while not self._stop:
                if end_k is not None and self.k >= end_k:
                    break
                if max_frames is not None and self.k - n0 >= max_frames:
                    break
                if kernel is not None and self._lockstep_active():
                    if self._compiled_frames(kernel, end_k, None if max_frames is None
                                             else max_frames - (self.k - n0)):
                        if self.on_checkpoint is not None:
                            self.on_checkpoint(self.last_frame)
                        continue
                f = self.step_frame()
                if f is None:
                    break
                if until is not None and until(f):
                    break
        finally:
            self.stats.wall_s = wall0 + (self.clock.now() - w0)
        return self.stats

    def realtime_lag_s(self) -> float:
        """Wall time the run is behind its real-time schedule: what re-anchoring after overruns lost, plus how
        late the last frame woke. Stays near 0 in a run that keeps up, whatever the input."""
        return self.stats.lost_s + self._last_late

    def status(self) -> dict:
        st = self.stats
        return {"t_s": self.t_us * 1e-6, "frames": st.frames, "rtf": st.real_time_factor,
                "lockstep": self._lockstep_active(), "command": self.last_command.source,
                "participants": {p.name: p.status() for p in self.participants}}
