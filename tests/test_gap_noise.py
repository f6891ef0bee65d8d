"""The gap diagnosis' per-channel noise estimate (heli_sitl.gap.data.robust_noise) against the sigma the noise was
drawn with: pure white noise (analytic: the estimate is unbiased), and noise-free flights of both truth sources
(tuning-half seeds) with seeded white noise added at the benchmark's two levels, where the flight's own curvature
and the command kinks are in the differences. The old estimator (MAD of 2nd differences) is computed alongside to
show what moved (docs/gap.md section 1, "The noise floor")."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks.truth2 import fly as t2fly
from benchmarks.truth2 import generate as generate2
from heli_sitl.gap.data import robust_noise, sample_differences
from heli_sitl.testing.generator import generate
from heli_sitl.testing.generator.fly import NOISE as HELI_NOISE

BOUND = 0.03          # the stated bound: |mean estimate / true sigma - 1| over a log's draws, every channel
# heli_sitl's free flight has stick noise (a fresh random command every 50 Hz row: heli_sitl.pilot stick_noise),
# so its rates and vz get a kick every row; that roughness is the flight's, not the sensor's, and no difference
# filter tells it from white noise (the k-th difference of a random walk keeps about 1/4 of the noise's variance
# for every k). At 0.3 deg it stays visible; these are its stated, looser bounds (new estimator per log, seeds
# 400-403: r 1.12-1.27, vz 1.03-1.05, p 1.01-1.03; the old one r 1.28-1.45, vz 1.16-1.20, p 1.03-1.05)
ROUGH = {("heli", "free", "low", "r"): 0.35, ("heli", "free", "low", "vz"): 0.08, ("heli", "free", "low", "p"): 0.05}
DRAWS = 16        # one draw of a 2000-row channel spreads ~2.6 %: the mean of 16 ~0.7 %, so the bound is on the bias


def old_noise(y):
    """The previous estimator: MAD of the 2nd differences over the finite samples, / sqrt(6)."""
    y = y[np.isfinite(y)]
    d2 = np.diff(y, 2)
    return float(np.median(np.abs(d2 - np.median(d2))) / 0.6745 / np.sqrt(6.0))


def true_sigma(src, c, level):
    if src == "heli":
        return HELI_NOISE[c] * {"low": 1.0, "high": 2.0 / 0.3}[level]     # bench_gap.NOISE_SCALE
    return t2fly.NOISE[level][t2fly.KIND[c]]


def test_white_noise_is_read_without_bias():
    rng = np.random.default_rng(11)
    est = [robust_noise(0.02 * rng.standard_normal(20000)) / 0.02 for _ in range(5)]
    print("white noise, 20000 samples, 5 draws:", np.round(est, 4))
    assert np.mean(est) == pytest.approx(1.0, abs=0.01)          # spread of one draw 0.8 %: mean of 5 ~0.35 %
    assert max(abs(e - 1) for e in est) < 0.03               # 3.8x the spread of one draw


def test_white_noise_at_a_slower_rate_with_a_dropout_and_spikes():
    rng = np.random.default_rng(12)
    y = rng.standard_normal(50000)
    slow = y.copy()
    slow[np.arange(y.size) % 5 != 0] = np.nan                  # 10 Hz in 50 Hz rows: 10000 samples
    # the differences are taken between a channel's own samples: 4 per run less, none across the dropout
    drop = y.copy()
    drop[20000:20400] = np.nan
    assert sample_differences(drop).size == y.size - 400 - 2 * 4
    assert sample_differences(slow).size == 10000 - 4
    spikes = y[:20000].copy()
    k = rng.choice(spikes.size, 200, replace=False)             # 1 % of the samples 20 sigma off
    spikes[k] += 20.0 * rng.choice([-1.0, 1.0], k.size)
    got = {"slow": robust_noise(slow), "drop": robust_noise(drop), "spikes": robust_noise(spikes),
           "spikes_old": old_noise(spikes)}
    print("unit white noise:", {k: round(v, 4) for k, v in got.items()})
    assert got["slow"] == pytest.approx(1.0, abs=0.03)          # 10000 samples: spread ~1.2 %
    assert got["drop"] == pytest.approx(1.0, abs=0.02)
    # a spike touches the 5 differences around it: 5 % of them, most beyond the trim; the rest lifts it 2-3 %
    assert got["spikes"] == pytest.approx(1.0, abs=0.05)


@pytest.fixture(scope="module")
def flights():
    """Noise-free flights (tuning-half seeds; truth2 flown with a zero noise level added to its table)."""
    out = {}
    for st, seed, dur in (("pitch", 301, 30.0), ("free", 400, 40.0)):
        g = generate([], stand=st, seed=seed, duration_s=dur, noise_scale=0.0)
        out[("heli", st, seed)] = g.meas
    saved = dict(t2fly.NOISE)
    t2fly.NOISE["zero"] = {k: 0.0 for k in t2fly.NOISE["low"]}
    try:
        for st, seed, dur in (("roll", 800, 30.0), ("free", 900, 40.0)):
            g = generate2([], stand=st, seed=seed, duration_s=dur, noise="zero")
            out[("truth2", st, seed)] = g.meas
    finally:
        t2fly.NOISE.clear()
        t2fly.NOISE.update(saved)
    return out


def _ratios(flights, level, slow=False):
    """(source, stand, level, channel) -> (old, new) mean estimate / true sigma over DRAWS seeded noise draws."""
    rng = np.random.default_rng({"low": 21, "high": 22}[level] + (10 if slow else 0))
    res = {}
    for (src, st, seed), meas in flights.items():
        for c, v in meas.items():
            if slow and c not in ("x", "y", "z", "vx", "vy", "vz"):
                continue
            v = np.unwrap(v) if c == "psi" else np.asarray(v, dtype=float)
            s = true_sigma(src, c, level)
            old, new = [], []
            for _ in range(DRAWS):
                y = v + s * rng.standard_normal(v.size)
                if slow:
                    y[np.arange(y.size) % 5 != 0] = np.nan
                old.append(old_noise(y) / s)
                new.append(robust_noise(y) / s)
            res[(src, st, level, c)] = (float(np.mean(old)), float(np.mean(new)))
    return res


@pytest.mark.parametrize("level", ["low", "high"])
def test_noise_free_flights_plus_white_noise(flights, level):
    res = _ratios(flights, level)
    for k, (o, n) in res.items():
        print(f"{'/'.join(k)}: old {o:.3f} new {n:.3f}")
    for k, (o, n) in res.items():
        assert abs(n - 1) < ROUGH.get(k, BOUND), (k, o, n)
    # the rough channels: the new estimate is the closer one, and the old was outside the bound there
    for k in ROUGH:
        if k in res:
            o, n = res[k]
            assert abs(n - 1) < abs(o - 1) and abs(o - 1) > BOUND, (k, o, n)
    if level == "low":
        worst_old = max(abs(o - 1) for o, _ in res.values())
        worst_new = max(abs(n - 1) for k, (_, n) in res.items() if k not in ROUGH)
        worst_old_smooth = max(abs(o - 1) for k, (o, _) in res.items() if k not in ROUGH)
        print(f"0.3 deg: worst |old - 1| {worst_old:.3f} (outside the rough channels {worst_old_smooth:.3f}), "
              f"worst |new - 1| outside the rough channels {worst_new:.3f}")
        assert worst_old > BOUND > worst_new


def test_ten_hertz_position_and_velocity(flights):
    """Position and velocity at 10 Hz in the 50 Hz rows (NaN between): the curvature per sample interval is 25x
    larger and the 2nd differences read it; the 4th differences remove most of it (not vz: the row-by-row kicks,
    ROUGH, and truth2's own, add up over five rows)."""
    res = _ratios(flights, "low", slow=True)
    for k, (o, n) in res.items():
        print(f"10 Hz {'/'.join(k)}: old {o:.3f} new {n:.3f}")
    z_old, z_new = res[("heli", "free", "low", "z")]
    assert z_old > 1.2 and abs(z_new - 1) < 0.07
    for k, (o, n) in res.items():
        if k[3] == "vz":
            assert n < o, (k, o, n)            # vz at 10 Hz stays high (1.5-3.4x): the kicks of five rows
        else:
            # 400 samples per channel: a 16-draw mean spreads ~1.5 %; heli_sitl's vx, vy carry five rows of kicks
            assert abs(n - 1) < 0.07, (k, o, n)
