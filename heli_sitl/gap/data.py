"""The measured side of the gap diagnosis: a flight log checked and put on the simulator's time grid.

`GapData.from_log(log)` turns a flight log v1 (heli_sitl.logs.flightlog) into
- the command on a uniform grid of RK4 steps (zero-order hold of the rows: a row's inputs are in force until the next row),
- the measured channels (state field names: "phi", "p", "z", ...) at the rows' own times,
- per channel a noise estimate (robust, from 4th differences between a channel's own samples) used as the
  weight of the residual.

Bad input raises GapInputError naming what is missing or wrong: no inputs, no output column, too short,
a gap in time, a channel that is all NaN.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from heli_sitl.stands import STANDS
from heli_sitl.state import DELTA_COLS, OUTPUT_TO_STATE

STATE_TO_OUTPUT = {v: k for k, v in OUTPUT_TO_STATE.items()}
ANGLES = ("phi", "theta", "psi")
# noise floors per channel kind (a noise-free log still needs finite weights): rad, rad/s, m, m/s
NOISE_FLOOR = {"phi": 2e-3, "theta": 2e-3, "psi": 2e-3, "p": 5e-3, "q": 5e-3, "r": 5e-3,
               "x": 5e-3, "y": 5e-3, "z": 5e-3, "vx": 1e-2, "vy": 1e-2, "vz": 1e-2}
# the state fields each stand leaves free (heli_sitl.stands; section 4 rigs)
STAND_CHANNELS = {name: s.free_states for name, s in STANDS.items()}
MIN_DURATION_S = 4.0
MIN_ROWS = 100
GAP_FACTOR = 3.0      # an interval longer than this times the median interval is a gap


class GapInputError(ValueError):
    """A log the gap diagnosis cannot use; the message names the file and what is missing or wrong."""


DIFF_ORDER = 4        # robust_noise: order of the differences (white noise: variance C(2k, k) sigma^2)
TRIM_SCALES = 3.0     # robust_noise: differences beyond this many (robust) scales are left out of the variance
# E[x^2 | |x| < c] for a unit normal x: the trimmed variance's correction (1 - 2 c phi(c) / (2 Phi(c) - 1))
_TRIM_FACTOR = 1.0 - 2.0 * TRIM_SCALES * np.exp(-0.5 * TRIM_SCALES ** 2) / np.sqrt(2.0 * np.pi) / \
    math.erf(TRIM_SCALES / np.sqrt(2.0))
_MAD_TO_SIGMA = 1.482602218505602      # 1 / Phi^-1(3/4)


def sample_differences(y: np.ndarray, k: int = DIFF_ORDER) -> np.ndarray:
    """k-th differences of a channel between consecutive samples at its own rate: the finite cells are split into
    runs at the channel's usual sample interval (in rows: 1 for a row-rate channel, 5 for 10 Hz in 50 Hz rows) and
    differenced within each run, so no difference spans a dropout. A channel with no usual interval (irregular
    sampling: runs hold under half its samples) is differenced over its samples in order."""
    y = np.asarray(y, dtype=float)
    idx = np.flatnonzero(np.isfinite(y))
    if idx.size < k + 1:
        return np.zeros(0)
    step = np.diff(idx)
    usual = int(np.median(step))
    cut = np.flatnonzero(step != usual) + 1
    runs = [r for r in np.split(idx, cut) if r.size > k]
    if sum(r.size for r in runs) < idx.size / 2:
        runs = [idx]
    return np.concatenate([np.diff(y[r], k) for r in runs])


def robust_noise(y: np.ndarray) -> float:
    """White-noise standard deviation of a sampled channel (NaN where it did not sample), from its 4th differences
    between consecutive samples (`sample_differences`): for white noise sigma the k-th difference has variance
    C(2k, k) sigma^2 (70 sigma^2 at k = 4), while a smooth flight's own part shrinks as (omega dt)^k, so the
    flight's curvature, which lifted the 2nd-difference estimate 6-8 % at 0.3 deg, is mostly gone (docs/gap.md,
    section 1, "The noise floor"). The scale is robust: a MAD start, then the variance of the differences within
    TRIM_SCALES of it (twice), corrected for the normal's truncation, so a spike or a kink is left out while pure
    white noise is read without bias and at near the variance's efficiency (2.3 % spread at 3000 rows against
    2.6 % for the MAD alone). 0.0 when the channel has too few samples (the caller's floor applies)."""
    d = sample_differences(y)
    if d.size < 8:
        return 0.0
    s = float(np.median(np.abs(d - np.median(d)))) * _MAD_TO_SIGMA
    for _ in range(2):
        if s <= 0.0:
            break
        keep = np.abs(d) < TRIM_SCALES * s
        s = float(np.sqrt(np.mean(d[keep] ** 2) / _TRIM_FACTOR))
    return s / math.sqrt(math.comb(2 * DIFF_ORDER, DIFF_ORDER))


@dataclass
class GapData:
    """A checked log. t_s (N,) row times from 0; delta (N, 4); throttle (N,) or None; meas: field -> (N,)
    (NaN where a sensor did not sample); noise: field -> sigma used as the residual weight; stand: rig name."""

    t_s: np.ndarray
    delta: np.ndarray
    meas: dict[str, np.ndarray]
    noise: dict[str, float]
    stand: str = "free"
    throttle: np.ndarray | None = None
    source: str = "<arrays>"
    t0_s: float = 0.0
    meta: dict = field(default_factory=dict)

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(self.meas)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def dt_row_s(self) -> float:
        return float(np.median(np.diff(self.t_s)))

    # ------------------------------------------------------------------------------------------------
    @classmethod
    def from_arrays(cls, t_s, delta, meas: dict, stand: str = "free", throttle=None, source: str = "<arrays>",
                    meta: dict | None = None) -> "GapData":
        """Check and build. meas keys are state field names (phi, p, z, ...) or flight-log column names."""
        src = source
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or t.size == 0:
            raise GapInputError(f"{src}: no rows (t_s is empty)")
        if delta is None:
            raise GapInputError(f"{src}: the log has no inputs (need {', '.join(DELTA_COLS)})")
        d = np.asarray(delta, dtype=float)
        if d.shape != (t.size, 4):
            raise GapInputError(f"{src}: inputs must be (N, 4) delta columns, got shape {d.shape}")
        if not np.all(np.isfinite(d)):
            k = int(np.nonzero(~np.all(np.isfinite(d), axis=1))[0][0])
            raise GapInputError(f"{src}: input row {k} (t = {t[k]:.3f} s) holds a non-finite value")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise GapInputError(f"{src}: t_s must be finite and strictly increasing")
        m: dict[str, np.ndarray] = {}
        for name, v in meas.items():
            fld = OUTPUT_TO_STATE.get(name, name)
            if fld not in NOISE_FLOOR:
                continue
            a = np.asarray(v, dtype=float)
            if a.shape != t.shape:
                raise GapInputError(f"{src}: output column {name!r} has shape {a.shape}, expected {t.shape}")
            if not np.any(np.isfinite(a)):
                raise GapInputError(f"{src}: output column {name!r} holds no finite value")
            m[fld] = a.copy()
        if stand not in ("free", *STAND_CHANNELS):
            raise GapInputError(f"{src}: unknown stand {stand!r} (free, roll, pitch, yaw, heave)")
        if stand != "free":
            m = {k: v for k, v in m.items() if k in STAND_CHANNELS[stand]}
        if not m:
            want = ", ".join(STATE_TO_OUTPUT[c] for c in (STAND_CHANNELS.get(stand) or NOISE_FLOOR))
            raise GapInputError(f"{src}: no output column to compare with the model (need any of {want})")
        if t.size < MIN_ROWS or t[-1] - t[0] < MIN_DURATION_S:
            raise GapInputError(f"{src}: too short: {t.size} rows over {t[-1] - t[0]:.2f} s; the diagnosis needs "
                                f">= {MIN_ROWS} rows and >= {MIN_DURATION_S:.0f} s (training and held-out segments)")
        dt = np.diff(t)
        med = float(np.median(dt))
        big = np.nonzero(dt > GAP_FACTOR * med)[0]
        if big.size:
            k = int(big[0])
            raise GapInputError(f"{src}: gap in time: {dt[k]:.3f} s between rows {k} and {k + 1} "
                                f"(t = {t[k]:.3f} -> {t[k + 1]:.3f} s; median interval {med:.4f} s); "
                                f"{big.size} gap(s) in all. Split the log at the gaps.")
        if "psi" in m:
            ok = np.isfinite(m["psi"])
            m["psi"][ok] = np.unwrap(m["psi"][ok])
        noise = {c: max(robust_noise(v), NOISE_FLOOR[c]) for c, v in m.items()}
        thr = None if throttle is None else np.asarray(throttle, dtype=float)
        return cls(t_s=t - t[0], delta=d, meas=m, noise=noise, stand=stand, throttle=thr, source=src,
                   t0_s=float(t[0]), meta=dict(meta or {}))

    @classmethod
    def from_log(cls, log) -> "GapData":
        """From a heli_sitl.logs.flightlog.FlightLog."""
        src = str(getattr(log, "path", None) or "<log>")
        if not all(c in log.inputs for c in DELTA_COLS):
            rc = [c for c in log.inputs if c.startswith("rc")]
            if rc:
                raise GapInputError(f"{src}: the log holds RC pulse widths ({', '.join(rc[:3])}, ...) but no delta "
                                    f"columns; convert it with `heli-sitl replay` (RC map) first")
            raise GapInputError(f"{src}: the log has no inputs (need {', '.join(DELTA_COLS)})")
        delta = np.column_stack([log.inputs[c] for c in DELTA_COLS])
        meta = dict(log.meta or {})
        return cls.from_arrays(log.t_s, delta, dict(log.outputs), stand=meta.get("stand", "free"),
                               throttle=log.inputs.get("throttle"), source=src, meta=meta)

    def slice_time(self, t_lo: float, t_hi: float) -> "GapData":
        """Rows with t_lo <= t < t_hi (used by the benchmark and tests)."""
        k = (self.t_s >= t_lo) & (self.t_s < t_hi)
        return GapData.from_arrays(self.t_s[k] + self.t0_s, self.delta[k], {c: v[k] for c, v in self.meas.items()},
                                   stand=self.stand, throttle=None if self.throttle is None else self.throttle[k],
                                   source=self.source, meta=self.meta)


def nanmean(x, axis=None):
    """np.nanmean that returns NaN for an all-NaN slice without a RuntimeWarning (a sensor dropout is legal
    data, not a reason to print warnings)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=axis)
