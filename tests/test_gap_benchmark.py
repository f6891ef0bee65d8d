"""Reduced withheld-effect benchmark (the full one: benchmarks/bench_gap.py): logs flown with an effect the
diagnosis does not know, written as flight-log v1 and read back, must be diagnosed right; effect-free logs must
not get an effect.

The heave log is 40 s (the benchmark's stand length): at 24 s it had three held-out segments, and the paired
per-segment evidence rule (docs/gap.md 3b) cannot reach 2 standard errors with three, however large the gain (a
98.8 % reduction, concentrated in the segment nearest the ground, read "unexplained")."""
from __future__ import annotations

import pytest

from heli_sitl.gap.data import GapData
from heli_sitl.gap.diagnose import diagnose
from heli_sitl.testing.generator import generate
from heli_sitl.logs.flightlog import read_flight_log
from heli_sitl.params import load_params

CASES = [((), "roll", 11, 24.0), (("servo_delay",), "roll", 12, 24.0), (("input_offset",), "pitch", 13, 24.0),
         (("ground_effect",), "heave", 14, 40.0), (("wind",), "free", 15, 30.0), ((), "free", 16, 30.0)]


@pytest.mark.slow
@pytest.mark.parametrize("effects,stand,seed,dur", CASES, ids=[f"{'+'.join(c[0]) or 'none'}-{c[1]}" for c in CASES])
def test_withheld_effect_is_named(tmp_path, effects, stand, seed, dur):
    g = generate(list(effects), stand=stand, seed=seed, duration_s=dur)
    path = g.write(tmp_path / "log.csv")
    data = GapData.from_log(read_flight_log(path))
    assert data.stand == stand
    dg = diagnose(data, load_params())
    if not effects:
        assert dg.verdict in ("no effect", "unexplained"), (dg.named, dg.rounds[0][:3])
        assert dg.named == []
    else:
        assert dg.verdict == "effect"
        assert effects[0] in dg.groups[0], (dg.groups, [(f.candidate, f.gain) for f in dg.rounds[0][:4]])
        if len(dg.groups[0]) > 1:
            assert any(effects[0] in (a, b) for a, b, _ in dg.ambiguous)
        assert dg.shrink_pct > 40.0
        assert dg.gap_shrink_pct > 70.0
