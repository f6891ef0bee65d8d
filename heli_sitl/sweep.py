"""Monte Carlo sweeps: a mission flown over parameter samples, every check evaluated per sample (docs/scale.md).

A sweep is three pure steps, so that the same table comes out in process, on a LocalCluster or on a cluster:

1. ``draw_samples``: the unit-cube design (seeded numpy Generator: random, Latin hypercube or grid) mapped to
   parameter values: the airframe's ``[uncertainty]`` table (the paper's Table II standard deviations about
   the mission's values, normal truncated at +-4 sigma or uniform with the same sigma) and ``--vary`` ranges.
2. ``fly_chunk``: a chunk of samples flown with the compiled batch path (heli_sitl.sim.simulate_batch: one
   call per variant for the whole chunk) when the mission is open loop, or sample by sample through
   heli_sitl.missions.run_variant when it has a pilot (closed loop in Python). It returns the check values.
3. ``summarise``: pass rate and quantiles per check; ``write_table`` writes Parquet (pyarrow) and CSV.

Batched runs hold exactly the states of ``heli-sitl run`` (same compiled steps, same inputs); the outputs row
at the first step of each command period holds the new command's outputs (the batch stores each step's start),
where ``run`` keeps the previous command's, so a check on an output signal can differ there in the last bits.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from heli_sitl.missions import (Mission, Run, _base, _disturbances, _initial, _options_params, _script,
                                evaluate_checks, run_variant, variant_names)

TRUNC_SIGMA = 4.0           # normal samples are truncated at +-4 sigma: Table II's inertias stay > 0 (I_yy's
                            # mean is 4.6 sigma from zero) and the tails beyond hold 6e-5 of the mass
DISTRIBUTIONS = ("normal", "uniform")
METHODS = ("random", "lhs", "grid")


class SweepError(ValueError):
    """Input a sweep cannot use; the message is one line for the terminal."""


# ------------------------------------------------------------------------------------------------ design
@dataclass(frozen=True)
class Axis:
    name: str
    kind: str            # "normal" | "uniform" (mean, sigma) or "range" (lo, hi)
    a: float             # mean or lo
    b: float             # sigma or hi

    def value(self, u: np.ndarray) -> np.ndarray:
        """Map unit-cube coordinates u in [0, 1) to parameter values."""
        if self.kind == "range":
            return self.a + (self.b - self.a) * u
        if self.kind == "uniform":
            return self.a + self.b * math.sqrt(3.0) * (2.0 * u - 1.0)
        from scipy.special import ndtr, ndtri
        lo = ndtr(-TRUNC_SIGMA)
        return self.a + self.b * ndtri(lo + (1.0 - 2.0 * lo) * u)


def parse_vary(text: str) -> tuple[str, float, float]:
    """``name=lo:hi`` -> (name, lo, hi); SweepError on anything else."""
    name, eq, rng = text.partition("=")
    lo_s, colon, hi_s = rng.partition(":")
    if not eq or not colon or not name.strip():
        raise SweepError(f"--vary {text!r}: expected NAME=LO:HI, e.g. i_xx_kg_m2=0.12:0.16")
    try:
        lo, hi = float(lo_s), float(hi_s)
    except ValueError:
        raise SweepError(f"--vary {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SweepError(f"--vary {text!r}: LO and HI must be finite")
    if not lo < hi:
        raise SweepError(f"--vary {text!r}: empty range (LO must be below HI)")
    return name.strip(), lo, hi


def make_axes(params, uncertainty: str | None, dist: str = "normal", vary=()) -> list[Axis]:
    """The sweep's axes: every key of params.uncertainty (when uncertainty == "table2"), then --vary ranges
    (a --vary range replaces that parameter's uncertainty axis)."""
    from heli_sitl.params import FIELDS, ParamsError, _check_value
    axes: dict[str, Axis] = {}
    if uncertainty is not None:
        if uncertainty != "table2":
            raise SweepError(f"--uncertainty {uncertainty!r}: the one table known is 'table2' (the paper's Table II)")
        if dist not in DISTRIBUTIONS:
            raise SweepError(f"--uncertainty table2 {dist!r}: the distribution is normal or uniform")
        if not params.uncertainty:
            raise SweepError(f"{params.source}: no [uncertainty] table (Table II standard deviations)")
        for k, s in params.uncertainty.items():
            if s > 0:
                axes[k] = Axis(k, dist, float(getattr(params, k)), float(s))
    for item in vary:
        name, lo, hi = parse_vary(item) if isinstance(item, str) else item
        if name not in FIELDS:
            raise SweepError(f"--vary {name}: unknown parameter {name!r} (the keys of params/ikarus_eco.toml)")
        if name == "n_blades":
            raise SweepError("--vary n_blades: a whole number cannot be swept over a range")
        for v in (lo, hi):
            try:
                _check_value("--vary", name, v)
            except ParamsError as exc:
                raise SweepError(str(exc)) from None
        axes[name] = Axis(name, "range", lo, hi)
    if not axes:
        raise SweepError("nothing to vary: give --uncertainty table2 and/or --vary NAME=LO:HI")
    return list(axes.values())


def unit_design(axes: list[Axis], n: int, method: str, seed: int) -> np.ndarray:
    """(M, d) points in [0, 1). random: iid uniform; lhs: Latin hypercube; grid: a full grid over the --vary
    ranges (K = floor(n ** (1 / d_range)) points per range, ends included), the other axes drawn at random.
    Everything from one numpy Generator seeded with `seed`."""
    if n < 1:
        raise SweepError(f"--samples {n}: need at least one sample")
    if method not in METHODS:
        raise SweepError(f"method {method!r}: one of {', '.join(METHODS)}")
    rng = np.random.default_rng(seed)
    d = len(axes)
    if method == "lhs":
        from scipy.stats import qmc
        return qmc.LatinHypercube(d, seed=rng).random(n)
    if method == "random":
        return rng.random((n, d))
    cols = [i for i, a in enumerate(axes) if a.kind == "range"]
    if not cols:
        raise SweepError("--grid needs at least one --vary range")
    k = max(1, int(math.floor(n ** (1.0 / len(cols)) + 1e-9)))
    pts = np.linspace(0.0, 1.0, k) if k > 1 else np.array([0.5])
    mesh = np.stack(np.meshgrid(*([pts] * len(cols)), indexing="ij"), axis=-1).reshape(-1, len(cols))
    u = rng.random((mesh.shape[0], d))
    u[:, cols] = mesh
    return u


def draw_samples(axes: list[Axis], n: int, method: str = "random", seed: int = 0) -> np.ndarray:
    """(M, d) parameter values, column i for axes[i]."""
    u = unit_design(axes, n, method, seed)
    return np.column_stack([a.value(u[:, i]) for i, a in enumerate(axes)])


# ------------------------------------------------------------------------------------------------ flying
@dataclass
class Plan:
    """Everything a worker needs to fly samples (pickled to Dask workers): the parsed mission (its text and
    table, no file is read on the worker), each variant's options and base params, and the swept names."""
    mission: Mission
    names: tuple[str, ...]
    variants: dict = field(default_factory=dict)      # variant -> (SimOptions, HeliParams)

    @classmethod
    def build(cls, mission: Mission, names) -> "Plan":
        return cls(mission, tuple(names), {v: _options_params(mission, v) for v in variant_names(mission)})

    @property
    def check_names(self) -> list[str]:
        return [str(c.get("name", f"{c['op']} {c['signal']}")) for c in self.mission.data.get("checks", [])]

    @property
    def closed_loop(self) -> bool:
        return "pilot" in self.mission.data

    def overrides(self, row) -> dict[str, float]:
        return {k: float(v) for k, v in zip(self.names, row)}

    def bytes_per_sample(self) -> int:
        """Arrays one sample holds while its chunk flies: per variant states and outputs at every step plus
        the inputs of the batch call (U, D, W) and the copies the checks make."""
        from heli_sitl.model import N_DIST, N_U
        from heli_sitl.state import N_OUT, N_STATE
        total = 0
        for opts, _ in self.variants.values():
            n = int(round(self.mission.duration_s / opts.step_s))
            total += (n + 1) * (N_STATE + N_OUT + 4) * 8 + n * (N_U + N_DIST + 3) * 8
        return total


def _with_overrides(m: Mission, ov: dict) -> Mission:
    """The mission with the sample's values on top of its [params] and every variant's params."""
    data = copy.deepcopy(m.data)
    data.setdefault("params", {}).update(ov)
    for v in data.get("variants", {}).values():
        if "params" in v:
            v["params"].update(ov)
    return Mission(m.path, m.text, data, m.name, m.duration_s, m.seed, m.command_rate_hz)


def fly_runs(plan: Plan, rows: np.ndarray, threads: int | None = 1, timing: dict | None = None
             ) -> list[dict[str, Run] | str]:
    """The runs of each sample (variant -> Run), or the error text of a sample that could not be flown.
    timing, when given, gets "batch": the seconds spent in the compiled batch calls."""
    import time
    from heli_sitl.params import to_vector
    from heli_sitl.sim import simulate_batch
    m = plan.mission
    k = len(rows)
    out: list = [dict() for _ in range(k)]
    if plan.closed_loop:
        for i, row in enumerate(rows):
            mm = _with_overrides(m, plan.overrides(row))
            try:
                out[i] = {v: run_variant(mm, v) for v in plan.variants}
            except ValueError as exc:
                out[i] = f"{type(exc).__name__}: {exc}"
        return out
    for v, (opts, base_params) in plan.variants.items():
        dt = opts.step_s
        n = int(round(m.duration_s / dt))
        spc = max(1, int(round(1.0 / (m.command_rate_hz * dt))))
        n_cmd = int(math.ceil(n / spc))
        fb, mb, wn = _disturbances(m, dt, n)
        # the scripted inputs depend on the mission only (not on params or the trim): built once per variant
        add, hold = _script(m, base_params, opts, np.zeros(4), spc * dt, n_cmd)
        free = np.isnan(hold)
        ok, X0, U, P = [], [], [], []
        for i, row in enumerate(rows):
            if isinstance(out[i], str):
                continue
            try:
                params = base_params.replace(**plan.overrides(row))
                x0, trim = _initial(m, params, opts)
                base = _base(m, params, opts, trim)
            except ValueError as exc:
                out[i] = f"{type(exc).__name__}: {exc}"
                continue
            cmd = np.where(free, base + add, hold)
            ok.append((i, params, cmd))
            X0.append(x0)
            U.append(np.repeat(cmd, spc, axis=0)[:n])
            P.append(to_vector(params))
        if not ok:
            continue
        tb = time.perf_counter()
        X, Y = simulate_batch(np.array(P), opts, np.array(X0), np.array(U), force_b=fb, moment_b=mb, wind_ned=wn,
                              threads=threads)
        if timing is not None:
            timing["batch"] = timing.get("batch", 0.0) + time.perf_counter() - tb
        t = dt * np.arange(n + 1)
        for j, (i, params, cmd) in enumerate(ok):
            D = np.empty((n + 1, 4))
            D[:n] = U[j]
            D[n] = D[n - 1]
            out[i][v] = Run(v, t, X[j], Y[j], D, opts, params, wn, None)
    return out


@dataclass
class ChunkResult:
    start: int
    values: np.ndarray          # (k, n_checks) check values (NaN: not evaluated)
    passed: np.ndarray          # (k, n_checks) bool
    errors: list[str]           # "" or why the sample could not be flown
    worker: str = ""
    t_fly_s: float = 0.0        # time in the flights (trim, inputs, compiled batch) on the worker
    t_checks_s: float = 0.0     # time evaluating the checks
    t_batch_s: float = 0.0      # of t_fly_s, the time in the compiled batch calls


def fly_chunk(plan: Plan, start: int, rows: np.ndarray, threads: int | None = 1) -> ChunkResult:
    """Fly samples start .. start + len(rows) - 1 and evaluate every check (the unit of work of a sweep)."""
    import os
    import socket
    import time
    nc = len(plan.check_names)
    vals = np.full((len(rows), nc), np.nan)
    passed = np.zeros((len(rows), nc), dtype=bool)
    errs = []
    timing: dict = {}
    t0 = time.perf_counter()
    flown = fly_runs(plan, np.asarray(rows, dtype=float), threads, timing)
    t1 = time.perf_counter()
    for i, runs in enumerate(flown):
        if isinstance(runs, str):
            errs.append(runs)
            continue
        errs.append("")
        for j, c in enumerate(evaluate_checks(plan.mission, runs)):
            vals[i, j], passed[i, j] = c.value, c.passed
    return ChunkResult(start, vals, passed, errs, f"{socket.gethostname()}:{os.getpid()}", t1 - t0,
                       time.perf_counter() - t1, timing.get("batch", 0.0))


# ------------------------------------------------------------------------------------------------ results
@dataclass
class SweepResult:
    plan: Plan
    samples: np.ndarray         # (M, d)
    values: np.ndarray          # (M, n_checks)
    passed: np.ndarray          # (M, n_checks)
    errors: list[str]
    workers: list[str]          # the worker that flew each sample
    method: str = "random"
    seed: int = 0

    def margins(self) -> np.ndarray:
        """Per sample and check: how far inside its bound, in units of the tolerance (approx) or of the bound's
        size (above/below; 1 where the bound is 0); negative = failed, -inf = not evaluated."""
        checks = self.plan.mission.data.get("checks", [])
        mg = np.full(self.values.shape, np.inf)
        for j, c in enumerate(checks):
            v = self.values[:, j]
            if "approx" in c:
                mg[:, j] = np.minimum(mg[:, j], 1.0 - np.abs(v - float(c["approx"])) / max(float(c["tol"]), 1e-300))
            if "above" in c:
                a = float(c["above"])
                mg[:, j] = np.minimum(mg[:, j], (v - a) / (abs(a) or 1.0))
            if "below" in c:
                b = float(c["below"])
                mg[:, j] = np.minimum(mg[:, j], (b - v) / (abs(b) or 1.0))
        mg[~np.isfinite(self.values)] = -np.inf
        return mg

    def worst(self) -> int:
        """The sample with the most failed checks, ties broken by the smallest margin."""
        n_fail = np.sum(~self.passed, axis=1)
        mg = self.margins().min(axis=1) if self.values.shape[1] else np.zeros(len(self.samples))
        return int(np.lexsort((mg, -n_fail))[0])

    def summary(self, qs=(0.05, 0.25, 0.5, 0.75, 0.95)) -> list[dict]:
        rows = []
        for j, name in enumerate(self.plan.check_names):
            v = self.values[:, j]
            fin = v[np.isfinite(v)]
            q = np.quantile(fin, qs) if fin.size else np.full(len(qs), np.nan)
            rows.append({"check": name, "pass_rate": float(np.mean(self.passed[:, j])), "n": int(fin.size),
                         **{f"q{int(round(100 * a)):02d}": float(x) for a, x in zip(qs, q)},
                         "min": float(fin.min()) if fin.size else math.nan,
                         "max": float(fin.max()) if fin.size else math.nan})
        rows.append({"check": "all checks", "pass_rate": float(np.mean(np.all(self.passed, axis=1)))
                     if self.passed.size else 1.0, "n": len(self.samples)})
        return rows

    def table(self):
        """One row per sample: index, the swept values, each check's value and pass, all passed, error."""
        import pyarrow as pa
        cols = {"sample": pa.array(np.arange(len(self.samples)), pa.int64())}
        for i, name in enumerate(self.plan.names):
            cols[name] = pa.array(self.samples[:, i], pa.float64())
        for j, name in enumerate(self.plan.check_names):
            cols[f"value: {name}"] = pa.array(self.values[:, j], pa.float64())
            cols[f"pass: {name}"] = pa.array(self.passed[:, j], pa.bool_())
        cols["all passed"] = pa.array(np.all(self.passed, axis=1), pa.bool_())
        cols["error"] = pa.array(self.errors, pa.string())
        meta = {"mission": str(self.plan.mission.path), "method": self.method, "seed": str(self.seed)}
        return pa.table(cols).replace_schema_metadata(meta)


def assemble(plan: Plan, samples: np.ndarray, chunks: list[ChunkResult], method: str, seed: int) -> SweepResult:
    chunks = sorted(chunks, key=lambda c: c.start)
    nc = len(plan.check_names)
    vals = np.concatenate([c.values for c in chunks]) if chunks else np.zeros((0, nc))
    passed = np.concatenate([c.passed for c in chunks]) if chunks else np.zeros((0, nc), bool)
    errs = [e for c in chunks for e in c.errors]
    workers = [c.worker for c in chunks for _ in c.errors]
    if len(errs) != len(samples):
        raise RuntimeError(f"sweep: {len(errs)} results for {len(samples)} samples")
    return SweepResult(plan, samples, vals, passed, errs, workers, method, seed)


def chunk_rows(samples: np.ndarray, size: int):
    """(start, rows) pieces of at most `size` samples."""
    return [(s, samples[s:s + size]) for s in range(0, len(samples), max(1, int(size)))]


def run_in_process(plan: Plan, samples: np.ndarray, chunk: int, threads: int | None = None, method="random",
                   seed=0, progress=None) -> SweepResult:
    """The sweep in this process, each chunk on every core through simulate_batch's threads."""
    out = []
    for start, rows in chunk_rows(samples, chunk):
        out.append(fly_chunk(plan, start, rows, threads))
        if progress is not None:
            progress(out[-1])
    return assemble(plan, samples, out, method, seed)


def write_table(res: SweepResult, folder) -> dict[str, str]:
    """samples.parquet + samples.csv (one row per sample) and summary.csv (pass rate and quantiles)."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq
    from pathlib import Path
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t = res.table()
    pq.write_table(t, folder / "samples.parquet")
    pcsv.write_csv(t, folder / "samples.csv")
    summ = res.summary()
    keys = list(summ[0])
    st = pa.table({k: [r.get(k, math.nan) if k != "check" else r[k] for r in summ] for k in keys})
    pcsv.write_csv(st, folder / "summary.csv")
    return {"parquet": str(folder / "samples.parquet"), "csv": str(folder / "samples.csv"),
            "summary": str(folder / "summary.csv")}


def format_summary(res: SweepResult) -> str:
    rows = res.summary()
    w = max(12, max(len(r["check"]) for r in rows))
    lines = [f"{'check':{w}s} {'pass':>7s} {'q05':>10s} {'q50':>10s} {'q95':>10s} {'min':>10s} {'max':>10s}"]
    for r in rows:
        if r["check"] == "all checks":
            lines.append(f"{r['check']:{w}s} {100 * r['pass_rate']:6.1f}%")
            continue
        lines.append(f"{r['check']:{w}s} {100 * r['pass_rate']:6.1f}% " + " ".join(
            f"{r[k]:10.4g}" for k in ("q05", "q50", "q95", "min", "max")))
    return "\n".join(lines)


def check_signals(plan: Plan) -> list[tuple[str, str]]:
    """(variant, signal) of each distinct check signal, in check order."""
    seen = []
    first = next(iter(plan.variants))
    for c in plan.mission.data.get("checks", []):
        spec = c["signal"]
        v, s = spec.split(":", 1) if ":" in spec else (first, spec)
        if (v, s) not in seen:
            seen.append((v, s))
    return seen


def plot(res: SweepResult, folder) -> dict[str, str]:
    """histograms.png (one panel per check, its pass bounds marked) and worst.png (the worst sample's check
    signals over time beside the nominal run)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    from heli_sitl.missions import signal
    folder = Path(folder)
    checks = res.plan.mission.data.get("checks", [])
    nc = len(checks)
    files = {}
    if nc:
        cols = min(3, nc)
        rws = int(math.ceil(nc / cols))
        fig, axs = plt.subplots(rws, cols, figsize=(4.2 * cols, 3.0 * rws), squeeze=False)
        for j, c in enumerate(checks):
            ax = axs[j // cols][j % cols]
            v = res.values[:, j]
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=min(40, max(5, int(np.sqrt(v.size)))), color="tab:blue", alpha=0.8)
            for key, col in (("above", "tab:red"), ("below", "tab:red")):
                if key in c:
                    ax.axvline(float(c[key]), color=col, ls="--")
            if "approx" in c:
                a, tol = float(c["approx"]), float(c["tol"])
                ax.axvspan(a - tol, a + tol, color="tab:green", alpha=0.15)
            ax.set_title(f"{res.plan.check_names[j][:40]}\npass {100 * np.mean(res.passed[:, j]):.1f} %",
                         fontsize=8)
            ax.tick_params(labelsize=7)
        for j in range(nc, rws * cols):
            axs[j // cols][j % cols].axis("off")
        fig.suptitle(f"{res.plan.mission.name}: {len(res.samples)} samples ({res.method}, seed {res.seed})",
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(folder / "histograms.png", dpi=90)
        plt.close(fig)
        files["histograms"] = str(folder / "histograms.png")
    w = res.worst()
    worst_runs = fly_runs(res.plan, res.samples[w:w + 1], threads=1)[0]
    nominal = fly_runs(res.plan, np.array([[getattr(res.plan.variants[next(iter(res.plan.variants))][1], n)
                                             for n in res.plan.names]]), threads=1)[0]
    sigs = check_signals(res.plan)
    if sigs and isinstance(worst_runs, dict):
        fig, axs = plt.subplots(len(sigs), 1, figsize=(7, 2.2 * len(sigs)), squeeze=False, sharex=True)
        for ax, (v, s) in zip(axs[:, 0], sigs):
            if isinstance(nominal, dict):
                ax.plot(nominal[v].t, signal(nominal[v], s), color="0.6", ls="--", label="nominal")
            ax.plot(worst_runs[v].t, signal(worst_runs[v], s), color="tab:red", label=f"sample {w}")
            ax.set_ylabel(f"{v}:{s}", fontsize=7)
            ax.tick_params(labelsize=7)
        axs[0, 0].legend(fontsize=7)
        axs[-1, 0].set_xlabel("t [s]")
        import textwrap
        vals = textwrap.fill(", ".join(f"{n}={x:.4g}" for n, x in zip(res.plan.names, res.samples[w])), 110)
        fig.suptitle(f"worst sample {w}: {int(np.sum(~res.passed[w]))} check(s) failed\n{vals}", fontsize=7)
        fig.tight_layout()
        fig.savefig(folder / "worst.png", dpi=90)
        plt.close(fig)
        files["worst"] = str(folder / "worst.png")
    return files


__all__ = ["SweepError", "Axis", "parse_vary", "make_axes", "unit_design", "draw_samples", "Plan", "fly_runs",
           "fly_chunk", "ChunkResult", "SweepResult", "assemble", "chunk_rows", "run_in_process", "write_table",
           "format_summary", "plot"]
