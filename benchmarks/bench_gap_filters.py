"""The gap engine's servo forms against heli_sitl.effects' (docs/gap.md, "Decisions"): the same commands through
both, their largest difference, and the median time of each over repeats.

The engine turns every hypothesis into the command each RK4 step sees: a first- or second-order servo as one
vectorised scipy lfilter over all four columns (zoh_mean_tf: the exact mean over the held step), a transport
delay as a fractional-sample shift. heli_sitl.effects gives the same forms as streaming effects whose array face
runs the streaming step over the rows (`lagged`/`servo2` with output="mean", `delayed`). A fit evaluates these
for every hypothesis it tries, so the faster form is the one the engine keeps.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_gap_filters.py [--rows 4000] [--repeats 30]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from heli_sitl.effects.arrays import delayed, lagged, servo2  # noqa: E402
from heli_sitl.gap.candidates import Case  # noqa: E402
from heli_sitl.gap.data import GapData  # noqa: E402
from heli_sitl.gap.engine import Engine  # noqa: E402
from heli_sitl.gap.kinds import Lag1, Lag2  # noqa: E402
from heli_sitl.params import load_params  # noqa: E402


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=4000, help="RK4 steps of the command sequence (10 ms each)")
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    n = args.rows
    rng = np.random.default_rng(1)
    t = np.arange(n // 2) * 0.02                      # a 50 Hz log; the engine's grid is 10 ms
    d = np.cumsum(rng.normal(0.0, 1e-3, (len(t), 4)), axis=0) + np.array([0.1, 0.0, 0.0, 0.0])
    eng = Engine(GapData.from_arrays(t, d, {"phi": np.zeros(len(t)), "p": np.zeros(len(t))}, stand="roll"),
                 load_params(), dt=0.01)
    u, h = eng.u_grid, eng.h
    forms = (("first-order servo, tau 40 ms", Case(servo=[Lag1(0.04)]), lambda: lagged(u, h, 0.04, output="mean")),
             ("second-order servo, wn 20, zeta 0.7", Case(servo=[Lag2(20.0, 0.7)]),
              lambda: servo2(u, h, 20.0, 0.7, output="mean")),
             ("transport delay 47 ms", Case(delay_s=0.047), lambda: delayed(u, h, 0.047)))
    print(f"{len(u)} steps x 4 commands, median of {args.repeats}")
    for name, case, other in forms:
        ours = eng.inputs(case)
        theirs = other()
        eng.inputs(case)                              # warm the engine's filter memo, as a fit does
        t_eng = median_time(lambda: eng.inputs(case), args.repeats)
        t_eff = median_time(other, args.repeats)
        print(f"  {name}: max difference {np.abs(ours - theirs).max():.1e}; engine {1e3 * t_eng:.2f} ms, "
              f"heli_sitl.effects {1e3 * t_eff:.2f} ms ({t_eff / t_eng:.0f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
