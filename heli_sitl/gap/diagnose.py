"""Which effect is missing: fit every candidate on training segments, score it on held-out segments, add the best
greedily while it pays, and name together the effects the data cannot tell apart.

Score of a candidate = relative reduction of the held-out weighted sum of squares minus a complexity penalty per
fitted parameter. A candidate is accepted when its score passes ACCEPT and its absolute reduction is
statistically clear (SIGNIF per parameter, in units of the noise variance). Nothing accepted: "no effect" when the
nominal residual is at the noise level, else "unexplained". Near-ties between effects of different classes (the
runner-up leaves a held-out cost within TIE of the best's; and, more leniently, the structural pairs servo delay /
sensor latency and input offset / sensor bias) are reported as ambiguous, naming both.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from heli_sitl.gap.candidates import (PARTNERS, STRUCTURAL_PAIRS, Candidate, Case, NominalRefit, Pinned, build_case,
                                     library)
from heli_sitl.gap.data import GapData, GapInputError, nanmean
from heli_sitl.gap.engine import RES_CAP as RES_CAP_D, Engine, wrap as wrap_angle
from heli_sitl.gap.fit import fit
from heli_sitl.gap.kinds import Lag1, Verdict

NominalRefitFields = NominalRefit.FIELDS

PENALTY = 0.01        # per fitted parameter, in relative held-out reduction
ACCEPT = 0.10         # relative held-out reduction (after penalty) a candidate must reach
SIGNIF = 30.0         # absolute held-out reduction per parameter, in noise variances
TIE = 0.05            # runner-up of another class leaving a held-out cost within 5 % of the best's: ambiguous
TIE_STRUCTURAL = 0.15 # the same for the structural pairs (servo delay / sensor latency, offset / bias)
TIE_Z = 2.0           # paired test: cost difference within this many standard errors is a tie
SCREEN_TRAIN_S = 12.0 # screening stage: training data per candidate, s
SCREEN_TEST_S = 30.0  # screening stage: held-out data, s
SCREEN_KEEP = 4       # candidates refitted on the full budget after the screening
NOISE_LEVEL = 1.5     # nominal held-out mean square, relative to the noise-only expectation, below which the
                      # nominal model "fits" (engine.noise_ms: noise plus its effect through the initial states)
MIN_GAP_FRACTION = 0.25  # the first effect must explain this fraction of the nominal gap above the noise floor
EVIDENCE_Z = 2.0      # ... and its held-out reduction must be this many standard errors (paired over held-out
                      # segments) above zero
EVIDENCE_Z_QUIET = 4.0  # the same when the nominal model already fits within the "no effect" level: a claim
                        # against a fit at noise level needs stronger evidence (tuning half: a latency "found" in
                        # an effect-free free-flight log at 2 deg noise, nominal 1.34 x the noise level)
FURTHER_GAP = 0.30    # after the named effects, a remaining gap above noise beyond this share of the nominal one
                      # (and beyond the "no effect" level) is reported as "a further unexplained gap remains"
# classes whose forms all act as a timing of the command-to-measurement path: a tie among them is never split by
# the frequency-response statistic (a 2nd-order servo within the tie rule of a delay stays in its group)
TIMING = {"servo_delay", "sensor_latency", "servo_bandwidth"}
DELAY_PAIR = ("servo_delay", "sensor_latency")
CUR_GAP_FRACTION = 0.5   # a second or third one this fraction of the gap still left above the noise floor
FR_Z = 2.0            # a tied runner-up with a frequency-response misfit this many standard errors below the best's
                      # is ranked first
FR_DROP_Z = 3.0       # a tied runner-up (not a structural partner) with a misfit this many standard errors above the
                      # first's is told apart: not named
MAX_EFFECTS = 3
DIAG_DT = 0.01       # RK4 step of the averaged-flybar replay (fast states are well inside its stability limit)
FIT_BUDGET_S = 40.0   # seconds of training data used by the fits (long logs are thinned evenly)


@dataclass
class EffectFit:
    candidate: str
    effect: str
    param_names: tuple
    param_units: tuple
    theta: np.ndarray
    ci95: np.ndarray
    train_cost: float
    test_cost: float
    gain: float              # relative held-out reduction against the model before it
    score: float
    n_params: int
    n_eval: int
    screened: bool = False   # only screened (stage A), not refitted
    fr_misfit: float = np.nan  # held-out residual power coherent with the nominal response (noise variances)
    at_bound: tuple = ()     # names of parameters fitted at a search bound (not a diagnosis)
    evidence_z: float = np.nan  # held-out reduction against the model before it, in paired standard errors

    def params_dict(self) -> dict:
        return {n: (float(v), float(c), u) for n, v, c, u in zip(self.param_names, self.theta, self.ci95,
                                                                  self.param_units)}


@dataclass
class Diagnosis:
    verdict: Verdict                 # effect, no effect, unexplained (a string enum)
    named: list                      # effect classes named, best first (ambiguous partners included)
    groups: list                     # [[effect, partner...], ...] per accepted step
    ambiguous: list                  # [(effect_a, effect_b, why)]
    accepted: list                   # [EffectFit] in order of acceptance (the part this step added)
    rounds: list                     # per round: [EffectFit] ranked
    seg_len_s: float
    seg_table: list
    n_train: int
    n_test: int
    test_cost_nominal: float
    test_cost_final: float
    rms_before: dict                 # channel -> held-out rms (SI)
    rms_after: dict
    noise: dict
    timings: dict = field(default_factory=dict)
    parts: list = field(default_factory=list)   # [(Candidate, theta)] of the final model
    noise_ms: float = 1.0            # expected held-out mean square of a perfect model (noise variances)
    n_test_obs: int = 0
    notes: list = field(default_factory=list)   # plain sentences: bound rejections, what is left, detectability
    at_bound_best: str = ""          # the best candidate, rejected because a parameter sat at a search bound
    detectable: dict = field(default_factory=dict)   # smallest delay (s), lag (s), inertia change (fraction),
    #                                                  dead zone (m, rad), steady wind (m/s): detectable_forms
    contact_t0_s: list = field(default_factory=list)  # start times of the segments cut at a ground contact
    contact_rows: int = 0                             # scored rows the cuts left out
    contact_line: str = ""                            # the line saying so (notes, report): empty where none

    @property
    def remaining_gap_pct(self) -> float:
        """Mean square above the noise floor left after the named effects, % of the nominal one."""
        floor = self.noise_ms * self.n_test_obs
        before = self.test_cost_nominal - floor
        if before <= 0:
            return 0.0
        return 100.0 * max(self.test_cost_final - floor, 0.0) / before

    @property
    def further_gap(self) -> bool:
        floor = self.noise_ms * self.n_test_obs
        return (self.verdict == Verdict.EFFECT and self.test_cost_final > NOISE_LEVEL * floor
                and self.remaining_gap_pct > 100.0 * FURTHER_GAP)

    @property
    def answer(self) -> str:
        """One line: the named groups, or the verdict (with the best candidate rejected at its bound)."""
        if self.verdict == Verdict.EFFECT:
            s = "; then ".join(" / ".join(g) for g in self.groups)
            return s + ("; a further unexplained gap remains" if self.further_gap else "")
        if self.verdict == Verdict.UNEXPLAINED and self.at_bound_best:
            return f"unexplained (best candidate {self.at_bound_best} at its bound)"
        return str(self.verdict)

    @property
    def gap_shrink_pct(self) -> float:
        """Shrink of the gap proper: the held-out mean square above the noise-only expectation."""
        floor = self.noise_ms * self.n_test_obs
        before = self.test_cost_nominal - floor
        if before <= 0:
            return 0.0
        after = max(self.test_cost_final - floor, 0.0)
        return 100.0 * (1.0 - np.sqrt(after / before))

    @property
    def shrink_pct(self) -> float:
        """Held-out weighted rms reduction, %."""
        if self.test_cost_nominal <= 0:
            return 0.0
        return 100.0 * (1.0 - np.sqrt(self.test_cost_final / self.test_cost_nominal))

    @property
    def top(self) -> str:
        if self.named:
            return self.named[0]
        return "none" if self.verdict == Verdict.NO_EFFECT else str(Verdict.UNEXPLAINED)

    def is_ambiguous(self, effect: str) -> bool:
        return any(effect in (a, b) for a, b, _ in self.ambiguous)


def _thin(idx: np.ndarray, cap: int) -> np.ndarray:
    if len(idx) <= cap:
        return idx
    return idx[np.linspace(0, len(idx) - 1, cap).round().astype(int)]


def _paired(seg_cost: dict, a: str, b: str) -> tuple[float, float]:
    """Paired comparison over the held-out segments: (sum of cost(a) - cost(b), its standard error)."""
    d = seg_cost[a] - seg_cost[b]
    return float(d.sum()), (float(np.sqrt(len(d)) * np.std(d)) if len(d) > 1 else np.inf)


N_TESTS = 3           # evidence: the larger of three tests (_evidence_z), each at 1/N_TESTS of the level


def _evidence_z(before: np.ndarray, after: np.ndarray, r_before=None, r_after=None, segk=None) -> float:
    """Evidence that `after` leaves less than `before` on the held-out segments, in standard errors: the largest of
    three statistics with the segments as the independent units, each judged at 1/N_TESTS of the level
    (Bonferroni; EVIDENCE_Z and _QUIET are the one-test levels, `_z_two` converts them).
    (1) The paired t statistic of the segment cost differences: right when an effect removes a similar amount
    from every segment.
    (2) The same on the log cost ratios: the costs of one log span orders of magnitude (in free flight a manoeuvre
    segment carries most of the gap) and a right effect shrinks each segment's gap by a similar factor; on the
    differences the few large segments set the standard error (an 80 % held-out reduction scored 1.5-1.9 standard
    errors on the tuning half).
    (3) The held-out residual before, regressed on the prediction change D = r_before - r_after: the cost falls by
    |D|^2 (2 beta - 1), so the reduction is significant when the slope beta is above 1/2; its standard error is
    cluster-robust with the segments as clusters (the residuals within a segment are correlated) and a K / (K - 1)
    small-sample factor. It weighs each segment by how much the hypothesis changes there: an effect seen in a few
    segments only (ground effect near the ground, a lag in the manoeuvres) and nowhere else is evidence, not
    scatter."""
    ok = (before > 0) & (after > 0) & np.isfinite(before) & np.isfinite(after)
    if ok.sum() < 2:
        return 0.0

    def t(x):
        se = float(np.std(x, ddof=1)) / np.sqrt(len(x))
        m = float(x.mean())
        return m / se if se > 0 else (np.inf if m > 0 else -np.inf if m < 0 else 0.0)

    zs = [t(before[ok] - after[ok]), t(np.log(before[ok] / after[ok]))]
    if r_before is not None:
        D = (r_before - r_after).ravel()
        r0 = r_before.ravel()
        clus = np.repeat(segk, r_before.shape[1]) if r_before.ndim == 2 else segk
        den = float(D @ D)
        K = int(len(np.unique(clus)))
        if den > 0 and K >= 2:
            beta = float(D @ r0) / den
            sc = np.bincount(clus, weights=D * (r0 - beta * D))
            var = K / (K - 1) * float(sc @ sc) / den ** 2
            zs.append((beta - 0.5) / np.sqrt(var) if var > 0 else (np.inf if beta > 0.5 else -np.inf))
    return max(zs)


def _z_two(z_one: float, n_tests: int = N_TESTS) -> float:
    """The level z_one (one-sided, one test) for the largest of n_tests tests: each at 1/n_tests of its tail."""
    from scipy.stats import norm
    return float(norm.isf(norm.sf(z_one) / n_tests))


def _delay_pair_first(tied: list, seg_cost: dict) -> list:
    """The order of servo delay and sensor latency within one named group, by a stated rule: the data cannot order
    them (the same system in (command, measurement) data, open or closed loop: the loop sees the measurement
    either way), so their held-out costs differ only by how the replay sets up each hypothesis (the initial state
    is taken tau later for a latency), and ranking by cost made the first name a coin flip that changed with the
    noise draw. When both are in the group and the latency is first, the servo delay goes first (and is the fit
    kept) unless the latency's held-out cost is lower beyond the structural tie rule (TIE_Z
    standard errors, paired, and TIE_STRUCTURAL relative): the actuator side is named first by convention, and
    the report names both, flagged. A per-group delay told apart from the latency (only that command group
    late) is evidence and keeps its place."""
    eff = [f[0].effect for f in tied]
    if eff[0] != "sensor_latency" or "servo_delay" not in eff:
        return tied
    i = eff.index("servo_delay")
    lat, dl = tied[0][0], tied[i][0]
    dsum, se = _paired(seg_cost, lat.candidate, dl.candidate)
    if dsum < -TIE_Z * se and lat.test_cost < (1.0 - TIE_STRUCTURAL) * dl.test_cost:
        return tied
    return [tied[i], tied[0]] + [f for k, f in enumerate(tied) if k not in (0, i)]


def _pair_structural(a: str, b: str) -> bool:
    return any({a, b} == p for p in STRUCTURAL_PAIRS)


@dataclass
class _Search:
    """What the greedy search carries from round to round."""
    n_test_obs: int
    floor: float                     # held-out cost of a perfect model (noise-only expectation)
    j_nom: float                     # held-out cost of the nominal model
    j_cur: float                     # ... of the model with the accepted effects
    j_cur_a: float                   # ... on the screening's held-out subset
    notes: list
    accepted: list = field(default_factory=list)   # [(Candidate, theta)] in the model
    rounds: list = field(default_factory=list)
    acc_fits: list = field(default_factory=list)
    groups: list = field(default_factory=list)
    ambiguous: list = field(default_factory=list)
    named: list = field(default_factory=list)
    used_effects: set = field(default_factory=set)
    at_bound_best: str = ""

    @classmethod
    def start(cls, d: "Diagnoser") -> "_Search":
        n_obs = d.engine.n_finite(d.test)
        j_nom = d.cost([], d.test)
        return cls(n_test_obs=n_obs, floor=d.engine.noise_ms * n_obs, j_nom=j_nom, j_cur=j_nom,
                   j_cur_a=d.cost([], d.test_a),
                   notes=[f"{n}: {', '.join(ps)} held at no effect (even at its search bound it moves the held-out "
                          f"prediction by less than {SIGNIF:.0f} noise variances)" for n, ps in d.pinned])


class Diagnoser:
    def __init__(self, data: GapData, params, options=None, seg_len_s: float | None = None,
                 fit_budget_s: float = FIT_BUDGET_S, max_iter: int = 10, dt: float | None = DIAG_DT,
                 gls: bool = False):
        t0 = time.perf_counter()
        self.data = data
        self.engine = Engine(data, params, options, dt=dt)
        if seg_len_s is None:
            self.seg_len_s, self.seg_table = self.engine.choose_segment_length()
        else:
            self.engine.set_segments(seg_len_s)
            rng = np.random.default_rng(0)
            self.engine.set_noise_weights(self.engine.noise_expectation(rng), whiten=False)
            if self.engine.choose_init_window(rng):       # the initial-state window (the floor taken through it)
                self.engine.set_noise_weights(self.engine.noise_expectation(rng), whiten=False)
            self.seg_len_s, self.seg_table = self.engine.seg_len_s, []
        self.gls = bool(gls)   # generalised least squares for the initial states' noise: an option (docs/gap.md 1)
        if self.gls:
            # every cost from here on is whitened for the initial states' noise (Engine.build_state_whitening),
            # and so is the floor it is compared with
            self.engine.noise_ms_raw = self.engine.noise_ms
            self.engine.build_state_whitening()
            self.engine.set_noise_weights(self.engine.noise_expectation(np.random.default_rng(1)), whiten=False)
        empty = self.engine._seg_empty
        if empty is not None and int(np.sum(~empty)) < 2:
            raise GapInputError(
                f"{data.source or 'log'}: {int(empty.sum())} of {len(empty)} {self.engine.seg_len_s:.1f} s segments "
                f"have the skids on the ground from their start: ground contact is not scored (not in the paper's "
                f"model), too little flight is left to diagnose")
        self.train, self.test = self.engine.split(fit_budget_s)
        self.train_a = _thin(self.train, max(2, int(SCREEN_TRAIN_S / self.engine.seg_len_s)))
        self.test_a = _thin(self.test, max(2, int(SCREEN_TEST_S / self.engine.seg_len_s)))
        self.max_iter = max_iter
        self._fr_nom = None
        self.timings = {"segments_s": time.perf_counter() - t0}
        self.pinned: list = []   # (candidate, parameter names held at their null value: the log cannot see them)
        lib = [c for c in library(data.stand, data.channels) if c.n_params and c.relevant(self.engine.ctx)]
        self.library = [c for c in (self._observable(c) for c in lib) if c.n_params and c.relevant(self.engine.ctx)]

    # ------------------------------------------------------------------------------------------------
    def _observable(self, cand: Candidate) -> Candidate:
        """Hold at its null value every parameter that cannot pay on this log: moved alone to the end of its range
        farthest from the null, it changes the held-out prediction by less than SIGNIF noise variances, the least
        reduction a parameter must bring to be accepted (rule (b)); so even a true value at its bound could not be
        named, and a free parameter without a gradient only drifts (to a search bound, which then withholds the
        whole candidate). Only parameters with a null value (biases, offsets, wind, re-fit scales) are held."""
        nulls = np.array([p.null for p in cand.params], dtype=float)
        if not cand.params or not np.all(np.isfinite(nulls)):
            return cand
        far = np.array([p.lo if abs(p.lo - p.null) >= abs(p.hi - p.null) else p.hi for p in cand.params])
        th = np.tile(nulls, (len(nulls) + 1, 1))
        th[np.arange(1, len(nulls) + 1), np.arange(len(nulls))] = far
        r = self.engine.residuals(self._cases([], [cand], th), self.test)
        reach = np.sum((r[1:] - r[0]) ** 2, axis=1)
        keep = reach >= SIGNIF
        if keep.all():
            return cand
        pc = Pinned(cand, keep)
        self.pinned.append((cand.name, pc.pinned))
        return pc

    def _cases(self, parts_fixed, cands, Theta):
        out = []
        for th in np.atleast_2d(Theta):
            parts, i = [], 0
            for c in cands:
                parts.append((c, th[i:i + c.n_params]))
                i += c.n_params
            out.append(build_case(list(parts_fixed) + parts, self.engine.ctx))
        return out

    def cost(self, parts, seg) -> float:
        r = self.engine.residuals([build_case(parts, self.engine.ctx)], seg)[0]
        return float(r @ r)

    def seg_costs(self, parts, seg) -> np.ndarray:
        """Held-out cost per segment (for the paired test between two hypotheses)."""
        r, segk = self.seg_resid(parts, seg)
        return np.bincount(segk, weights=np.sum(r * r, axis=1), minlength=len(seg))

    def seg_resid(self, parts, seg):
        """(weighted residuals (R, nch), segment index of each row) of this hypothesis on these segments."""
        eng = self.engine
        r = eng.residuals([build_case(parts, eng.ctx)], seg)[0].reshape(-1, len(eng.channels))
        _, segk = eng._rows(seg)
        return r, segk

    def fr_spectra(self, parts, seg):
        """Per-segment spectra for the frequency-response test: (S (K, F, nch) of the nominal prediction,
        R (K, F, nch) of this hypothesis' weighted residual), Hann-windowed, each segment detrended."""
        eng = self.engine
        if self._fr_nom is None or self._fr_nom[0] is not seg:
            rows, pred = eng.predict([build_case([], eng.ctx)], seg)
            _, segk = eng._rows(seg)
            self._fr_nom = (seg, segk, self._spec(pred[0] / eng.sigma, segk))
        _, segk, S = self._fr_nom
        r = eng.residuals([build_case(parts, eng.ctx)], seg)[0].reshape(-1, len(eng.channels))
        return S, self._spec(r, segk)

    @staticmethod
    def _spec(y, segk):
        ks = [np.nonzero(segk == k)[0] for k in range(int(segk.max()) + 1)] if len(segk) else []
        ks = [k for k in ks if len(k) >= 8]
        if not ks:
            return np.zeros((0, 0, y.shape[1]))
        L = min(len(k) for k in ks)
        Y = np.stack([y[k[:L]] for k in ks])                      # (K, L, nch)
        Y = np.where(np.isfinite(Y), Y, 0.0)
        tt = np.arange(L) - (L - 1) / 2.0
        Y = Y - Y.mean(axis=1, keepdims=True)
        Y = Y - tt[None, :, None] * (np.sum(Y * tt[None, :, None], axis=1, keepdims=True) / np.sum(tt * tt))
        return np.fft.rfft(Y * np.hanning(L)[None, :, None], axis=1)[:, 1:]

    @classmethod
    def fr_z(cls, S, R_hi, R_lo) -> float:
        """(misfit(R_hi) - misfit(R_lo)) in jackknife (leave one segment out) standard errors."""
        K = S.shape[0]
        d = cls.fr_misfit_of(S, R_hi) - cls.fr_misfit_of(S, R_lo)
        idx = np.arange(K)
        dk = np.array([cls.fr_misfit_of(S, R_hi, idx != k) - cls.fr_misfit_of(S, R_lo, idx != k) for k in range(K)])
        se = float(np.sqrt((K - 1) / K * np.sum((dk - dk.mean()) ** 2)))
        return d / se if se > 0 else (np.inf if d > 0 else -np.inf if d < 0 else 0.0)

    @staticmethod
    def fr_misfit_of(S, R, keep=None) -> float:
        """Residual power linearly coherent with the nominal prediction, summed over frequencies and channels:
        sum |sum_k conj(S) R|^2 / sum_k |S|^2. It is what a wrong frequency response (gain and phase) of the
        hypothesis leaves; residual power that no linear filter of the commanded response explains (noise,
        initial-state errors) drops out. keep: segment indices (jackknife)."""
        if S.size == 0:
            return np.nan
        if keep is not None:
            S, R = S[keep], R[keep]
        num = np.abs(np.sum(np.conj(S) * R, axis=0)) ** 2
        den = np.sum(np.abs(S) ** 2, axis=0)
        return float(np.sum(np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)))

    def fit_candidate(self, accepted, cand: Candidate, train, warm=None) -> tuple:
        """Joint fit of the accepted effects (warm) and cand on the training segments `train`. warm: parts of
        an earlier fit of the same candidate to start from."""
        cands = [c for c, _ in accepted] + [cand]
        lo = np.concatenate([c.lo for c in cands])
        hi = np.concatenate([c.hi for c in cands])
        if warm is not None:
            starts = np.concatenate([th for _, th in warm])[None, :]
        else:
            w = np.concatenate([th for _, th in accepted]) if accepted else np.zeros(0)
            starts = np.array([np.concatenate([w, s]) for s in cand.starts()])
        eng = self.engine
        res = fit(lambda Th: eng.residuals(self._cases([], cands, Th), train), lo, hi, starts,
                  max_iter=self.max_iter, nch=len(eng.channels))
        parts, i = [], 0
        for c in cands:
            parts.append((c, res.theta[i:i + c.n_params]))
            i += c.n_params
        return parts, res

    def run(self) -> Diagnosis:
        """The greedy search: per round, screen every candidate not yet named, refit the best, drop fits at a
        search bound, accept the best if it pays, with its tie group; then the verdict and what is left."""
        t0 = time.perf_counter()
        st = _Search.start(self)
        for _ in range(MAX_EFFECTS):
            if st.acc_fits and st.j_cur <= NOISE_LEVEL * st.floor:
                # what is left is within noise (the "no effect" level): a further effect would fit noise and
                # model-form residue (seen: a 0.7 deg psi "bias" after a delay, on 100 Hz logs)
                break
            pool = [c for c in self.library if c.effect not in st.used_effects]
            if not pool:
                break
            screened = self._screen(st, pool)
            keep = self._to_refit(screened)
            fits, seg_cost, fr_R = self._refit(st, keep)
            st.rounds.append(self._ranked(fits, screened, keep))
            if not fits:
                break
            fits = self._drop_at_bound(st, fits)
            if not fits or not self._pays(st, fits[0][0]):
                break
            tied = self._frequency_order(self._near_ties(fits, seg_cost), fr_R)
            tied = _delay_pair_first(self._with_delay_partner(tied, fits, seg_cost, st.notes), seg_cost)
            self._accept(st, tied)
        self.timings["fit_s"] = time.perf_counter() - t0
        return self._diagnosis(st)

    # the search's steps, in the order run() takes them ------------------------------------------------
    def _screen(self, st: "_Search", pool: list) -> list:
        """Stage A: every candidate fitted on a small training subset, scored on a held-out subset; best first.
        [(relative held-out reduction, candidate, parts)]."""
        screened = []
        for cand in pool:
            parts, res = self.fit_candidate(st.accepted, cand, self.train_a)
            j_a = self.cost(parts, self.test_a)
            screened.append(((st.j_cur_a - j_a) / st.j_cur_a if st.j_cur_a > 0 else 0.0, cand, parts))
        screened.sort(key=lambda s_: -s_[0])
        return screened

    @staticmethod
    def _to_refit(screened: list) -> list:
        """The screened candidates refitted on the full budget: the best SCREEN_KEEP, the structural partner of
        the best (a pair must be compared fully), and both of servo delay and sensor latency when either is in
        (they are named as one group)."""
        keep = list(screened[:SCREEN_KEEP])
        partner = PARTNERS.get(screened[0][1].effect)
        for item in screened[SCREEN_KEEP:]:
            if item[1].effect == partner:
                keep.append(item)
        if any(k[1].effect in DELAY_PAIR for k in keep):
            for e in DELAY_PAIR:
                if not any(k[1].effect == e for k in keep):
                    extra = [it for it in screened if it[1].effect == e]
                    if extra:
                        keep.append(extra[0])
        return keep

    def _refit(self, st: "_Search", keep: list):
        """Stage B: each kept candidate refitted (jointly with the accepted effects) on the full training budget
        and scored on every held-out segment. (fits [(EffectFit, parts, LM result)] best score first, held-out
        cost per segment by candidate, residual spectra by candidate)."""
        fits = []
        seg_cost: dict = {}
        fr_R: dict = {}
        r_cur, segk_t = self.seg_resid(st.accepted, self.test)
        seg_cur = np.bincount(segk_t, weights=np.sum(r_cur * r_cur, axis=1), minlength=len(self.test))
        for gain_a, cand, parts_a in keep:
            parts, res = self.fit_candidate(st.accepted, cand, self.train, warm=parts_a)
            r_c, _ = self.seg_resid(parts, self.test)
            sc = np.bincount(segk_t, weights=np.sum(r_c * r_c, axis=1), minlength=len(self.test))
            S_fr, R_fr = self.fr_spectra(parts, self.test)
            fr_R[cand.name] = R_fr
            j_test = float(sc.sum())
            seg_cost[cand.name] = sc
            k_eff = int(res.identified[-cand.n_params:].sum()) if cand.n_params else 0
            gain = (st.j_cur - j_test) / st.j_cur if st.j_cur > 0 else 0.0
            score = gain - PENALTY * k_eff
            bound = tuple(pr.name for c_, th_ in parts for pr, v in zip(c_.params, th_)
                          if pr.at_search_bound(float(v)))
            fits.append((EffectFit(cand.name, cand.effect, tuple(p.name for p in cand.params),
                                   tuple(p.unit for p in cand.params), res.theta[-cand.n_params:],
                                   res.ci95[-cand.n_params:], res.cost, j_test, gain, score, k_eff,
                                   res.n_eval, fr_misfit=self.fr_misfit_of(S_fr, R_fr), at_bound=bound,
                                   evidence_z=_evidence_z(seg_cur, sc, r_cur, r_c, segk_t)),
                         parts, res))
        fits.sort(key=lambda f: -f[0].score)
        return fits, seg_cost, fr_R

    @staticmethod
    def _ranked(fits: list, screened: list, keep: list) -> list:
        """The round's ranking for the report: the refitted fits, then the screened-only candidates."""
        ranked = [f[0] for f in fits]
        for gain_a, cand, _ in [x for x in screened if all(x is not k for k in keep)]:
            ranked.append(EffectFit(cand.name, cand.effect, tuple(p.name for p in cand.params),
                                    tuple(p.unit for p in cand.params), np.full(cand.n_params, np.nan),
                                    np.full(cand.n_params, np.nan), np.nan, np.nan, gain_a,
                                    gain_a - PENALTY * cand.n_params, cand.n_params, 0, screened=True))
        return ranked

    @staticmethod
    def _pays(st: "_Search", f: EffectFit) -> bool:
        """The acceptance rules (a)-(d) of docs/gap.md section 3 for a fit against the model before it."""
        gain_abs = st.j_cur - f.test_cost
        quiet = st.j_nom <= NOISE_LEVEL * st.floor
        return (f.score >= ACCEPT and gain_abs >= SIGNIF * max(f.n_params, 1)
                and f.evidence_z >= _z_two(EVIDENCE_Z_QUIET if quiet else EVIDENCE_Z)
                and (gain_abs >= MIN_GAP_FRACTION * max(st.j_nom - st.floor, 0.0) if not st.acc_fits
                     else gain_abs >= CUR_GAP_FRACTION * max(st.j_cur - st.floor, 0.0)))

    def _drop_at_bound(self, st: "_Search", fits: list) -> list:
        """A fit with a parameter at a search bound is not a diagnosis: it is left out (and said so when it
        would have paid); the best of the rest may still be named if it pays on its own."""
        if fits[0][0].at_bound and self._pays(st, fits[0][0]):
            b0 = fits[0][0]
            if not st.acc_fits and not st.at_bound_best:
                st.at_bound_best = b0.candidate
            st.notes.append(f"{b0.candidate} ({b0.effect}) fitted best but with {', '.join(b0.at_bound)} at its "
                            f"search bound: not named")
        return [f for f in fits if not f[0].at_bound]

    @staticmethod
    def _near_ties(fits: list, seg_cost: dict) -> list:
        """The best and the runner-ups of other classes whose held-out cost is not significantly above the best's
        (paired over the held-out segments, TIE_Z standard errors) or within TIE (TIE_STRUCTURAL for a
        structural pair) of it. The parameter penalty only breaks near-ties: a tied runner-up whose held-out
        cost is significantly lower and lower by more than TIE goes first (near 100 % reduction the score
        compresses a 3x cost ratio into less than the penalty of three parameters)."""
        best = fits[0][0]
        tied, seen = [fits[0]], {best.effect}
        for f in fits[1:]:
            other = f[0]
            if other.effect in seen:
                continue
            seen.add(other.effect)
            tie = TIE_STRUCTURAL if _pair_structural(best.effect, other.effect) else TIE
            dsum, se = _paired(seg_cost, other.candidate, best.candidate)
            if other.gain > 0 and (other.test_cost <= best.test_cost * (1.0 + tie) or dsum <= TIE_Z * se):
                tied.append(f)
        if len(tied) > 1:
            low = min(tied, key=lambda f: f[0].test_cost)
            if low is not tied[0]:
                dsum, se = _paired(seg_cost, low[0].candidate, tied[0][0].candidate)
                if dsum < -TIE_Z * se and low[0].test_cost < (1.0 - TIE) * tied[0][0].test_cost:
                    tied.remove(low)
                    tied.insert(0, low)
        return tied

    def _frequency_order(self, tied: list, fr_R: dict) -> list:
        """The physical signature within a tie: the member leaving the least residual linearly coherent with the
        commanded response (a wrong gain / phase vs frequency) goes first when it is FR_Z jackknife standard
        errors below the first's; a member FR_DROP_Z above the (new) first's is told apart. Structural partners
        and timing forms are never split this way (the statistic cannot separate them)."""
        S_nom = self._fr_nom[2] if self._fr_nom is not None else np.zeros(0)
        if not (len(tied) > 1 and S_nom.size and S_nom.shape[0] >= 4):
            return tied
        tied = list(tied)
        win = min(tied, key=lambda f: f[0].fr_misfit)
        first = tied[0]
        if win is not first and not _pair_structural(win[0].effect, first[0].effect):
            if self.fr_z(S_nom, fr_R[first[0].candidate], fr_R[win[0].candidate]) > FR_Z:
                tied.remove(win)
                tied.insert(0, win)
        first = tied[0]
        kept = [first]
        for f in tied[1:]:
            if _pair_structural(f[0].effect, first[0].effect) or {f[0].effect, first[0].effect} <= TIMING:
                kept.append(f)
                continue
            if self.fr_z(S_nom, fr_R[f[0].candidate], fr_R[first[0].candidate]) <= FR_DROP_Z:
                kept.append(f)
        return kept

    @staticmethod
    def _with_delay_partner(tied: list, fits: list, seg_cost: dict, notes: list) -> list:
        """Servo delay and sensor latency are the same system in (command, measurement) data: whichever is
        named, the other is named with it (flagged) unless the data separate them: a delay of one command
        group only, significantly better than a latency of every channel (said in the notes)."""
        tied = list(tied)
        best = tied[0][0]
        te = {f[0].effect for f in tied}
        for a, b in (DELAY_PAIR, DELAY_PAIR[::-1]):
            if a in te and b not in te:
                partner = [f for f in fits if f[0].effect == b]
                if not partner:
                    continue
                pf = partner[0]
                if best.candidate.startswith("servo_delay_") and a == "servo_delay":
                    dsum, se = _paired(seg_cost, best.candidate, pf[0].candidate)
                    if dsum < -TIE_Z * se and best.test_cost < (1.0 - TIE) * pf[0].test_cost:
                        notes.append(f"{best.candidate} told apart from sensor_latency: only that command "
                                     f"group is late (held-out cost {best.test_cost / pf[0].test_cost:.2f} x "
                                     f"the latency's, {-dsum / se:.1f} standard errors)")
                        continue
                tied.append(pf)
        return tied

    def _accept(self, st: "_Search", tied: list) -> None:
        """Name the group (the first member's fit is kept in the model), with why each partner stays."""
        best, parts, _ = tied[0]
        group = [best.effect]
        for other, _, _ in tied[1:]:
            group.append(other.effect)
            why = ("the same system in (command, measurement) data" if _pair_structural(best.effect, other.effect)
                   else "both time the command-to-measurement path within the tie rule"
                   if {best.effect, other.effect} <= TIMING
                   else "no frequency-response difference beyond its uncertainty")
            st.ambiguous.append((best.effect, other.effect,
                                 f"held-out cost left {other.test_cost / best.test_cost:.3f} x the best's "
                                 f"(reductions {100 * other.gain:.0f}% vs {100 * best.gain:.0f}%), coherent "
                                 f"residual {other.fr_misfit:.0f} vs {best.fr_misfit:.0f}: {why}"))
        st.groups.append(group)
        for e in group:
            if e not in st.named:
                st.named.append(e)
        st.used_effects.update(group)
        st.accepted = parts
        st.acc_fits.append(best)
        st.j_cur = best.test_cost
        st.j_cur_a = self.cost(st.accepted, self.test_a)

    def _diagnosis(self, st: "_Search") -> Diagnosis:
        """The verdict, rms before and after, what is left, and (no effect named) what could have been seen."""
        eng = self.engine
        if st.acc_fits:
            verdict = Verdict.EFFECT
        else:
            verdict = (Verdict.NO_EFFECT if st.j_nom / max(st.n_test_obs, 1) <= NOISE_LEVEL * eng.noise_ms
                       else Verdict.UNEXPLAINED)
        before = self._rms(build_case([], eng.ctx))
        after = self._rms(build_case(st.accepted, eng.ctx))
        dg = Diagnosis(verdict=verdict, named=st.named, groups=st.groups, ambiguous=st.ambiguous,
                       accepted=st.acc_fits, rounds=st.rounds, seg_len_s=self.seg_len_s, seg_table=self.seg_table,
                       n_train=len(self.train), n_test=len(self.test), test_cost_nominal=st.j_nom,
                       test_cost_final=st.j_cur, rms_before=before, rms_after=after, noise=dict(self.data.noise),
                       timings=dict(self.timings), parts=st.accepted, noise_ms=eng.noise_ms,
                       n_test_obs=st.n_test_obs, notes=st.notes,
                       at_bound_best=st.at_bound_best if not st.acc_fits else "")
        dg.contact_t0_s = [float(eng.t_grid[eng.starts[i]]) for i in np.nonzero(eng.seg_contact)[0]]
        dg.contact_rows = int(eng.contact_rows)
        if dg.contact_t0_s:
            dg.contact_line = _contact_note(dg.contact_t0_s, len(eng.starts), dg.seg_len_s, dg.contact_rows,
                                            sum(len(r) for r in eng.seg_rows) + dg.contact_rows)
            dg.notes.append(dg.contact_line)
        if verdict == Verdict.EFFECT:
            dg.notes.append(f"left after the named effects: {dg.remaining_gap_pct:.0f}% of the nominal gap above "
                            f"noise (held-out mean square {st.j_cur / max(st.n_test_obs, 1) / eng.noise_ms:.2f} x "
                            f"the noise-only level)" + ("; a further unexplained gap remains" if dg.further_gap
                                                        else ""))
        t1 = time.perf_counter()
        dg.detectable = self.detectable(st.j_nom)
        self.timings["detectable_s"] = time.perf_counter() - t1
        dg.timings = dict(self.timings)
        if verdict != Verdict.EFFECT and dg.detectable:
            dg.notes.append("smallest effects this log could have shown: " + ", ".join(
                f"{k.replace('_', ' ')} {_fmt_det(k, v)}" for k, v in dg.detectable.items()))
        return dg

    # ------------------------------------------------------------------------------------------------
    DET_LADDER = {"servo_delay_s": (0.002, 0.005, 0.01, 0.02, 0.04, 0.08, 0.15, 0.25),
                  "servo_lag_s": (0.002, 0.005, 0.01, 0.02, 0.04, 0.08, 0.15, 0.3),
                  "inertia_change": (0.02, 0.05, 0.1, 0.2, 0.4, 0.8, 1.5, 3.0),
                  "deadband_cyclic_m": (1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 4e-4, 8e-4, 1.5e-3),
                  "deadband_tail_rad": (5e-4, 1e-3, 2e-3, 4e-3, 8e-3, 0.016, 0.032, 0.064),
                  "wind_m_s": (0.2, 0.5, 1.0, 2.0, 4.0, 8.0, 12.0, 15.0)}

    def detectable_forms(self) -> dict:
        """name -> [(ladder, size -> Case)]: the forms whose smallest detectable size a log reports; where a name
        has several alternatives (an inertia up or down, per axis; a wind from the north or the east) the size is
        the smallest over them: the change the log could have shown in its most favourable direction."""
        stand = self.data.stand
        inertia = [f for f in ("i_xx_kg_m2", "i_yy_kg_m2", "i_zz_kg_m2") if f in NominalRefitFields.get(stand, ())]
        L = self.DET_LADDER
        forms = {"servo_delay_s": [(L["servo_delay_s"], lambda v: Case(delay_s=v))],
                 "servo_lag_s": [(L["servo_lag_s"], lambda v: Case(servo=[Lag1(v)]))]}
        if inertia:
            # all the log's inertias together (the stand's one), and in free flight each axis alone; a factor
            # 1 + v up or down
            sets = [tuple(inertia)] + ([(f,) for f in inertia] if len(inertia) > 1 else [])
            for fs in sets:
                key = "inertia_change" if len(fs) == len(inertia) else "inertia_change_" + fs[0].split("_")[1]
                forms[key] = [(L["inertia_change"], lambda v, fs=fs, sg=sg: Case(scales={f: (1.0 + v) ** sg
                                                                                      for f in fs}))
                              for sg in (1.0, -1.0)]
        u_med = np.asarray(self.engine.ctx.u_median, dtype=float)
        if stand in ("free", "roll", "pitch"):
            forms["deadband_cyclic_m"] = [(L["deadband_cyclic_m"], lambda v: Case(
                deadband=(np.array([0.0, v, v, 0.0]), u_med)))]
        if stand in ("free", "yaw"):
            forms["deadband_tail_rad"] = [(L["deadband_tail_rad"], lambda v: Case(
                deadband=(np.array([0.0, 0.0, 0.0, v]), u_med)))]
        if stand == "free":
            forms["wind_m_s"] = [(L["wind_m_s"], lambda v, d=d: Case(wind_ned=v * np.asarray(d, dtype=float)))
                                 for d in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))]
        return forms

    def detectable(self, j_nom: float) -> dict:
        """The smallest effect of each form in `detectable_forms` the acceptance rules could have named on this
        log: the held-out prediction change (in noise variances) that a correct model would remove must reach
        max(SIGNIF, (ACCEPT + PENALTY) x nominal cost, MIN_GAP_FRACTION of the nominal gap). Found on a ladder of
        sizes (one batched replay per form), interpolated in log size; inf beyond the ladder."""
        eng = self.engine
        floor = eng.noise_ms * eng.n_finite(self.test)
        need = max(SIGNIF, (ACCEPT + PENALTY) * j_nom, MIN_GAP_FRACTION * max(j_nom - floor, 0.0))
        _, p0 = eng.predict([Case()], self.test)
        ok = np.isfinite(eng.meas[self.engine._rows(self.test)[0]])[None]
        out = {}
        for name, alts in self.detectable_forms().items():
            best = np.inf
            for ladder, make in alts:
                _, pr = eng.predict([make(v) for v in ladder], self.test)
                d = (pr - p0) / eng.sigma
                d[..., eng.is_angle] = (wrap_angle(d[..., eng.is_angle] * eng.sigma[eng.is_angle])
                                        / eng.sigma[eng.is_angle])
                d = np.where(np.isfinite(d), d, RES_CAP_D)
                dj = np.sum(np.where(ok, d * d, 0.0), axis=(1, 2))
                hit = np.nonzero(dj >= need)[0]
                if not len(hit):
                    continue
                if hit[0] == 0:
                    v = ladder[0]
                else:
                    i = hit[0]
                    f = ((np.log(need) - np.log(max(dj[i - 1], 1e-12)))
                         / (np.log(dj[i]) - np.log(max(dj[i - 1], 1e-12))))
                    v = float(np.exp(np.log(ladder[i - 1]) + f * (np.log(ladder[i]) - np.log(ladder[i - 1]))))
                best = min(best, v)
            out[name] = best
        return out

    def _rms(self, case) -> dict:
        _, r, _ = self.engine.residual_rows(case, self.test)
        return {c: float(np.sqrt(nanmean(r[:, j] ** 2))) for j, c in enumerate(self.engine.channels)}


def _contact_note(t0s: list, n_segments: int, seg_len_s: float, rows_cut: int, rows_all: int) -> str:
    """The line that says what ground contact took out of the scoring (Engine._contact_cut)."""
    shown = ", ".join(f"{t:.1f}" for t in t0s[:12]) + (", ..." if len(t0s) > 12 else "")
    return (f"ground contact: {len(t0s)} of {n_segments} segments cut at the skids' first touch in the data "
            f"(starting at {shown} s, {seg_len_s:.1f} s each; {rows_cut} of {rows_all} scored rows left out): "
            f"contact is not in the paper's model nor smooth in the initial state")


def _fmt_det(k, v) -> str:
    if not np.isfinite(v):
        return "beyond the tried range"
    if k.startswith("inertia_change"):
        return f"{100 * v:.0f}% (a factor {1 + v:.2f} up or down)"
    if k == "deadband_cyclic_m":
        return f"{1000 * v:.2f} mm half-width"
    if k == "deadband_tail_rad":
        return f"{1000 * v:.1f} mrad half-width"
    if k == "wind_m_s":
        return f"{v:.1f} m/s steady"
    return f"{1000 * v:.0f} ms"


def diagnose(data: GapData, params, options=None, **kw) -> Diagnosis:
    """The whole diagnosis of one log (see module docstring)."""
    return Diagnoser(data, params, options, **kw).run()
