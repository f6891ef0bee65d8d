"""SITL loop: pacing against an injected clock, lockstep waiting, sensor/GPS/telemetry rates, bad config."""
from __future__ import annotations

import numpy as np
import pytest

from heli_sitl.loop import Command, LoopError, LoopRates, ManualClock, SitlLoop
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.sensors import SensorSuite
from heli_sitl.sim import Simulator

P = load_params()


def make(pacing="realtime", participants=(), rates=LoopRates(), clock=None, speed=None, flybar="averaged"):
    sim = Simulator(P, SimOptions(flybar=flybar, rotor="governor"))
    sensors = SensorSuite("ideal", rng=np.random.default_rng(0))   # no latency: its rates do not matter
    clock = clock or ManualClock(100.0)
    return SitlLoop(sim, sensors, participants, rates=rates, pacing=pacing, clock=clock, speed=speed), clock


class JitterClock(ManualClock):
    """Wakes up late by a seeded random 0..max_s after every sleep, like a loaded OS scheduler."""

    def __init__(self, rng, max_s):
        super().__init__(5.0)
        self.rng, self.max_s = rng, max_s

    def sleep_until(self, t):
        super().sleep_until(t)
        self.t += float(self.rng.uniform(0.0, self.max_s))


class Scripted:
    """A loop participant that answers each published frame after ``lag`` polls (a simulated autopilot).

    It drives the clock it shares with the loop: each poll while an answer is outstanding costs ``poll_s``."""

    name = "scripted"

    def __init__(self, clock, lag=3, poll_s=0.002):
        self.clock, self.lag, self.poll_s = clock, lag, poll_s
        self.sent = self.answered_n = 0
        self._countdown = 0
        self.polls_waiting = 0
        self.delta = np.array([0.02, 0.0, 0.0, 0.08])
        self.seen_t = []

    def poll(self, t_s):
        if self.answered_n < self.sent:
            self.polls_waiting += 1
            self._countdown -= 1
            if self._countdown <= 0:
                self.answered_n += 1

    def wait(self, timeout_s):
        self.clock.advance(self.poll_s)

    def holds_clock(self):
        return self.sent > 0

    def answered(self):
        return self.answered_n >= self.sent

    def command(self, t_s):
        return Command(self.delta, 0.0, "scripted", False) if self.sent else None

    def publish(self, frame):
        self.sent += 1
        self._countdown = self.lag
        self.seen_t.append(frame.time_usec)

    def status(self):
        return {"link": "x", "rx": self.answered_n, "tx": self.sent, "rejects": 0}


def test_realtime_is_drift_free_against_the_clock():
    loop, clock = make()
    t0 = clock.now()
    loop.run(4.0)
    assert loop.stats.frames == 1000 and loop.t_us == 4_000_000
    # the first frame anchors the schedule: 999 periods of 4 ms after it, exactly
    assert clock.now() - t0 == pytest.approx(999 * 0.004, abs=1e-9)
    j = loop.stats.jitter()
    assert j["n"] == 998 and j["p99_s"] < 1e-9


def test_realtime_late_wakeups_do_not_accumulate():
    """Absolute deadlines: each wake-up is late by up to 0.5 ms, yet after 2000 frames the wall clock is behind
    sim time by no more than one wake-up's lateness (a relative sleep would drift by ~0.5 s)."""
    clock = JitterClock(np.random.default_rng(7), 0.0005)
    loop, _ = make(clock=clock)
    t0 = clock.now()
    loop.run(8.0)
    wall = clock.now() - t0
    ideal = 1999 * 0.004
    assert 0.0 <= wall - ideal <= 0.0005 + 0.0005          # first-frame lateness + last
    j = loop.stats.jitter()
    late = loop.stats.lateness.summary()
    assert late["max_s"] <= 0.0005 and late["mean_s"] == pytest.approx(0.00025, rel=0.1)
    assert j["p99_s"] <= 0.0005 and j["p50_s"] > 0.0


def test_speed_factor_and_afap():
    loop, clock = make(speed=2.0)
    t0 = clock.now()
    loop.run(2.0)
    assert clock.now() - t0 == pytest.approx(499 * 0.002, abs=1e-9)
    loop, clock = make(pacing="afap")
    t0 = clock.now()
    loop.run(2.0)
    assert clock.now() == t0 and loop.stats.frames == 500


def test_overrun_reanchors_instead_of_bursting():
    class Stall(ManualClock):
        def __init__(self):
            super().__init__(0.0)
            self.n = 0

        def now(self):
            self.n += 1
            return self.t

    clock = Stall()
    loop, _ = make(clock=clock)
    loop.run(max_frames=10)
    clock.advance(1.0)               # the process was stopped for 1 s
    loop.run(max_frames=10)
    assert loop.stats.overruns == 1
    before = clock.t
    loop.run(max_frames=10)
    assert clock.t - before == pytest.approx(10 * 0.004, abs=1e-9)   # back on a 4 ms schedule, no burst


def test_gps_and_telemetry_rates():
    gps, tel = [], []
    loop, _ = make(pacing="afap", rates=LoopRates(sensor_hz=250, gps_hz=10, telemetry_hz=25))
    loop.on_frame = lambda f: (gps.append(f.time_usec) if f.gps is not None else None,
                               tel.append(f.time_usec) if f.telemetry else None)
    loop.run(2.0)
    assert len(gps) == 20 and set(np.diff(gps)) == {100_000}
    assert len(tel) == 50 and set(np.diff(tel)) == {40_000}


def test_lockstep_waits_for_every_answer_and_never_skips():
    clock = ManualClock(0.0)
    ap = Scripted(clock, lag=3, poll_s=0.002)
    loop, _ = make(pacing="lockstep", participants=[ap], clock=clock)
    loop.run(max_frames=10_000)
    st = loop.stats
    assert ap.sent == 10_000 and ap.answered_n == 9_999          # the last frame's answer is still due
    assert st.lockstep_frames == 9_999                          # all but the very first frame
    assert set(np.diff(ap.seen_t)) == {4000}                    # one frame per answer: no skips
    assert ap.polls_waiting == 3 * 9_999                         # it waited for each one
    # the frame's own poll is the first of the 3; the other 2 come after a wait of 2 ms each
    assert st.wait_s == pytest.approx(9_999 * 2 * 0.002, rel=1e-6)
    assert loop.last_command.source == "scripted"


def test_default_command_is_disarmed_and_rotor_stays_stopped():
    loop, _ = make(pacing="afap")
    loop.run(1.0)
    x = loop.sim.state
    assert loop.last_command.source == "default" and loop.last_command.throttle == 0.0
    assert x[19] == 0.0 or abs(x[19]) < 1e-12


@pytest.mark.parametrize("rates, msg", [
    (LoopRates(sensor_hz=300), "whole number"),          # 3.33 ms is not n x 4 ms
    (LoopRates(gps_hz=0), "gps_hz"),
    (LoopRates(telemetry_hz=500), "cannot exceed"),
    (LoopRates(sensor_hz=float("nan")), "sensor_hz"),
])
def test_bad_rates_are_clear_errors(rates, msg):
    with pytest.raises(LoopError, match=msg):
        make(rates=rates)


def test_bad_pacing_and_speed():
    with pytest.raises(LoopError, match="pacing 'fast'"):
        make(pacing="fast")
    with pytest.raises(LoopError, match="speed"):
        make(speed=-1.0)


class Fixed:
    """A participant that commands one delta (throttle 1, armed) from sim time t_from on, and none before."""

    name = "fixed"

    def __init__(self, delta, t_from=0.0):
        self.delta, self.t_from = np.array(delta, dtype=float), t_from

    def poll(self, t_s):
        pass

    def wait(self, timeout_s):
        pass

    def holds_clock(self):
        return False

    def answered(self):
        return True

    def command(self, t_s):
        return Command(self.delta, 1.0, self.name, True) if t_s >= self.t_from else None

    def publish(self, frame):
        pass

    def status(self):
        return {"link": "x", "rx": 0, "tx": 0, "rejects": 0}


def test_the_participants_are_a_command_source_runner_fly_flies():
    """SitlLoop's command choice (first participant with a command wins) is a runner.CommandSource: runner.fly
    with loop.commands gives every frame's delta the loop used and, the throttle being fly's 1.0 as the
    participants', the loop's end state bit for bit."""
    from heli_sitl import runner
    parts = [Fixed([0.03, 0.001, -0.001, 0.09], t_from=0.202), Fixed([0.02, 0.0, 0.0, 0.08])]
    loop, _ = make("afap", parts)
    log: list = []
    loop.command_log = log
    loop.run(max_frames=250)
    loop2, _ = make("afap", parts)
    flight = runner.fly(loop2.sim, loop2.commands, n_frames=250, steps_per_frame=loop2.substeps)
    assert np.array_equal(flight.delta, np.array([d for d, _ in log]))
    assert len({tuple(d) for d, _ in log}) == 2 and all(t == 1.0 for _, t in log)
    assert loop2.sim.state.tobytes() == loop.sim.state.tobytes()
    assert loop.commands.last is loop.last_command
