"""heli_sitl.effects: the analytic responses of each effect at the sample times, the two faces (array function
and streaming wrapper of a CommandSource) equal bit for bit, and the text form's checks."""
from __future__ import annotations

import math

import numpy as np
import pytest

from heli_sitl.effects import (Delay, SensedState, ServoEffects, biased, delayed, lagged, latent, parse_effect,
                               rate_limited, servo2)
from heli_sitl.effects.arrays import servo_delay, servo_lag, servo_second_order
from heli_sitl.effects.sources import state_bias, state_latency
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.runner import fly
from heli_sitl.sim import Simulator, hover_trim
from heli_sitl.state import S

DT = 0.004
RNG = np.random.default_rng(7)
P = load_params()
OPT = SimOptions(flybar="averaged")
TRIM = hover_trim(P, OPT)


def _step(n, cols=(0, 1, 2, 3)):
    u = np.zeros((n, 4))
    u[:, list(cols)] = 1.0
    return u


def test_a_delay_of_k_steps_shifts_exactly_by_k():
    u = RNG.standard_normal((200, 4))
    for k in (0, 1, 7, 25):
        y = delayed(u, DT, k * DT)                     # k * 0.004 / 0.004 is not k in floating point
        assert np.array_equal(y[k:], u[:200 - k])
        assert np.array_equal(y[:k], np.repeat(u[:1], k, axis=0))   # at rest at the first command before
    y = delayed(u, DT, 5 * DT, groups=("cyclic",))
    assert np.array_equal(y[5:, 1:3], u[:195, 1:3])
    assert np.array_equal(y[:, [0, 3]], u[:, [0, 3]])    # collective and tail untouched


def test_a_fractional_latency_is_a_shift_by_that_time_on_a_ramp():
    t = np.arange(300) * DT
    meas = np.column_stack([2.0 * t, -0.5 * t])
    y = latent(meas, DT, 2.5 * DT)
    err = np.abs(y[3:] - np.column_stack([2.0 * (t[3:] - 2.5 * DT), -0.5 * (t[3:] - 2.5 * DT)])).max()
    print(f"fractional latency on a ramp: max error {err:.2e}")
    assert err < 1e-12


def test_first_order_lag_step_response_is_one_minus_exp_at_the_sample_times():
    """ZOH discretisation, output at each sample's start: y[n] = 1 - exp(-t_n / tau) exactly (up to rounding);
    the "mean" output is the analytic response averaged over each held sample."""
    tau, n = 0.04, 400                       # tau = 10 samples
    t = np.arange(n) * DT
    y = lagged(_step(n), DT, tau, rest=np.zeros(4))
    err = np.abs(y - (1.0 - np.exp(-t / tau))[:, None]).max()
    mean = 1.0 - tau / DT * np.exp(-t / tau) * (1.0 - math.exp(-DT / tau))
    ym = lagged(_step(n), DT, tau, output="mean", rest=np.zeros(4))
    err_m = np.abs(ym - mean[:, None]).max()
    print(f"lag1 tau = {tau} s: max error at the samples {err:.2e}, of the sample means {err_m:.2e}")
    assert err < 1e-12 and err_m < 1e-12
    assert y[0, 0] == 0.0 and abs(y[int(round(tau / DT)), 0] - (1 - math.exp(-1))) < 1e-12   # 63.2 % at t = tau


@pytest.mark.parametrize("zeta", [0.3, 1.0 / math.sqrt(2.0), 1.0])
def test_second_order_servo_step_response_against_the_analytic_one(zeta):
    wn, n = 20.0, 500
    t = np.arange(n) * DT
    if zeta < 1.0:
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        exact = 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta * zeta) * np.sin(wd * t))
    else:
        exact = 1.0 - (1.0 + wn * t) * np.exp(-wn * t)
    y = servo2(_step(n, cols=(3,)), DT, wn, zeta, groups=("tail",), rest=np.zeros(4))
    err = np.abs(y[:, 3] - exact).max()
    print(f"servo2 wn = {wn} zeta = {zeta:.3f}: max error {err:.2e}, overshoot {y[:, 3].max() - 1:.4f} "
          f"(analytic {exact.max() - 1:.4f})")
    assert err < 1e-10
    assert np.array_equal(y[:, :3], np.zeros((n, 3)))          # only the tail group moves


def test_rate_limit_ramps_at_the_rate():
    y = rate_limited(_step(20), DT, 25.0, rest=np.zeros(4))    # 0.1 per sample
    assert np.allclose(y[:10, 0], 0.1 * np.arange(1, 11), rtol=0, atol=1e-12)
    assert np.all(y[10:] == 1.0)


class Doublet:
    """delta_phi and delta_psi doublets about trim; records the raw commands and the states it saw."""

    def __init__(self):
        self.raw, self.seen = [], []

    def command(self, k, t_s, x):
        self.seen.append(x.copy())
        d = TRIM.delta.copy()
        s = 1.0 if (k // 8) % 2 == 0 else -1.0
        d[1] += s * 5e-4
        d[3] += s * 0.01
        self.raw.append(d.copy())
        return d


def test_streaming_servo_wrapper_equals_the_array_functions_bit_for_bit():
    frame = 5 * OPT.step_s
    effects = [servo_delay(3 * frame, frame, ("cyclic",)), servo_lag(0.03, frame, ("tail",)),
               servo_second_order(25.0, 0.6, frame)]
    inner = Doublet()
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    applied = fly(sim, ServoEffects(inner, effects), 60, 5).delta
    raw = np.array(inner.raw)
    expect = servo2(lagged(delayed(raw, frame, 3 * frame, ("cyclic",)), frame, 0.03, ("tail",)), frame, 25.0, 0.6)
    assert np.array_equal(applied, expect)
    assert not np.array_equal(applied, raw)


class Tap:
    """Records the true state at each frame start, then asks the wrapped source."""

    def __init__(self, source):
        self.source, self.truth = source, []

    def command(self, k, t_s, x):
        self.truth.append(x.copy())
        return self.source.command(k, t_s, x)


def test_streaming_sensor_wrapper_equals_the_array_functions_bit_for_bit():
    frame = 5 * OPT.step_s
    inner = Doublet()
    sim = Simulator(P, OPT)
    sim.reset(TRIM.state)
    tap = Tap(SensedState(inner, [state_latency(1.5 * frame, frame), state_bias({"phi": 0.02, "r": -0.01})]))
    fly(sim, tap, 40, 5)
    x = np.array(tap.truth)
    rb = [S[f] for f in ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")]
    expect = x.copy()
    expect[:, rb] = latent(x[:, rb], frame, 1.5 * frame)
    expect = biased(expect, {S["phi"]: 0.02, S["r"]: -0.01})
    seen = np.array(inner.seen)
    assert np.array_equal(seen, expect)
    assert np.array_equal(seen[:, S["omega_rotor"]], x[:, S["omega_rotor"]])      # not a sensed field
    assert np.abs(seen[:, S["phi"]] - x[:, S["phi"]]).max() > 0.02                # latency and bias both seen


def test_effect_text_form():
    spec = parse_effect("servo2@cyclic+tail=20,0.7")
    f = spec.build(DT)
    assert spec.side == "command" and f.cols == (1, 2, 3)
    assert parse_effect("latency=0.02").side == "sensor"
    assert isinstance(parse_effect("delay=0.012").build(DT), Delay)
    for bad, why in (("delay", "expected KIND"), ("wobble=1", "unknown kind"), ("delay=a", "numbers"),
                     ("servo2=20", "takes 2"), ("delay@rotor=0.1", "unknown command group"),
                     ("bias=0.1", "needs the state fields"), ("bias@zz=0.1", "unknown state field"),
                     ("delay=nan", "finite"), ("delay=-0.1", ">= 0")):
        with pytest.raises(ValueError, match=why):
            parse_effect(bad)


def test_the_mean_output_equals_the_gap_engines_servo_filters():
    """Two implementations of a servo seen by an RK4 step: the effects' output="mean" and the gap engine's
    lfilter on zoh_mean_tf (heli_sitl.gap.engine) agree on a random walk of commands."""
    from scipy import signal

    from heli_sitl.gap.engine import zoh_mean_tf
    u = np.cumsum(np.random.default_rng(1).normal(0.0, 1e-3, (2000, 4)), axis=0)
    for num, den, ours in (([25.0], [1.0, 25.0], lagged(u, DT, 0.04, output="mean")),
                           ([400.0], [1.0, 28.0, 400.0], servo2(u, DT, 20.0, 0.7, output="mean"))):
        b, a = zoh_mean_tf(num, den, DT)
        theirs, _ = signal.lfilter(b, a, u, axis=0, zi=signal.lfilter_zi(b, a)[:, None] * u[0][None, :])
        err = np.abs(ours - theirs).max()
        print(f"{len(den) - 1}-pole servo, mean over the step: max difference {err:.1e}")
        assert err < 1e-13
