"""Replay a log's inputs through the model, segment by segment (multiple shooting), for many hypotheses at once.

Each segment starts from the measured state at its first instant (a local cubic fit over the rows around it:
values for the measured channels, derivatives for unmeasured rates and velocities), the fast unmeasured states
(flybar tip-path plane, collective, inflow) at their quasi-steady values, and runs the log's commands for
`seg_len_s`. All segments of all hypotheses of one call go into one compiled `heli_sitl.sim.simulate_batch`.

Residual = (measured - predicted) / sigma_channel at every log row inside a segment; angles are wrapped.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.linalg import expm

from heli_sitl.frames import wrap_pi as wrap
from heli_sitl.gap.candidates import Case
from heli_sitl.gap.data import ANGLES, NOISE_FLOOR, GapData, nanmean
from heli_sitl.gap.kinds import Lag1, Lag2, Slew1, servo_spec
from heli_sitl.jit import njit
from heli_sitl.model import SimOptions, derivative
from heli_sitl.params import PV, HeliParams, to_vector
from heli_sitl.runner import window_rows, zoh_index
from heli_sitl.sim import simulate_batch
from heli_sitl.stands import STANDS
from heli_sitl.state import N_STATE, S, zero_state
from heli_sitl.submodels import body_rates, collective_discrete, collective_history, flybar_history, governor_history

# local fit windows for a segment's initial state, [te - before, te + after] about the time te it is evaluated at
# (t0; t0 + tau under a sensor latency tau: the same window, shifted): the long one (less noise through the initial
# states, so longer segments) unless its bias is not negligible against the noise (choose_segment_length)
INIT_WINDOWS_S = ((0.15, 0.30), (0.075, 0.15))
BIAS_SHARE = 0.25      # the long window's extra bias may be at most this share of the noise floor (the "no effect"
                       # level is 1.5x the floor: the bias may take half of that margin, the rest is the spread)
QUIET_BEFORE_S = 0.03  # the same for a channel at its noise floor: a near-interpolating fit
QUIET_AFTER_S = 0.18
Z_UNMEASURED = -10.0   # height used when the log has no z (out of ground effect and contact)
CONTACT_SMOOTH_S = 0.25  # the measured height and attitude are averaged over this long before the skids' clearance
                         # is read (at 2 deg noise a 50 Hz height sample spreads by 7 cm, the average by 2)
SEG_LADDER_S = (20.0, 10.0, 5.0, 3.0, 2.0, 1.0)
SKIP_S = 0.2         # rows of a segment's first 0.2 s are not scored (errors-in-variables bias of the initial state)
LEAD_IN_S = 0.5      # history before the first segment (about six flybar time constants)
NOISE_DRAWS = 8      # noise re-draws averaged for the noise-only expectation: its standard error 2-6 % of the floor
                     # on the tuning half's 2 deg free-flight logs (one draw: 5-18 %); ~0.1 s a draw


@dataclass
class Context:
    """What a candidate may look at: params, stand, options, measured channels."""
    params: HeliParams
    base_options: SimOptions
    stand: str
    channels_all: tuple
    u_median: tuple = (0.0, 0.0, 0.0, 0.0)   # the log's median command (the dead-zone candidate's centre)


def _fill_nan(y: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    if ok.all():
        return y
    idx = np.arange(len(y))
    return np.interp(idx, idx[ok], y[ok])


@njit(cache=True)
def _lag_slew_run(u, a, tau_h, step, y):
    """First-order servo with a rate limit, per channel, as the mean output over each step: the state moves by
    clip((1 - a)(u_k - x_k), -step, step) over step k (x_0 = u_0: at rest at the first command); y_k is the
    mean over the step (mid-ramp when slewing, the lag's exact mean otherwise). u, y (G, 4); step = rate h."""
    c = tau_h * (1.0 - a)
    for j in range(u.shape[1]):
        x = u[0, j]
        for k in range(u.shape[0]):
            d = (1.0 - a) * (u[k, j] - x)
            if d > step[j]:
                y[k, j] = x + 0.5 * step[j]            # slewing: a ramp, its mean at mid-step
                x += step[j]
            elif d < -step[j]:
                y[k, j] = x - 0.5 * step[j]
                x -= step[j]
            else:
                y[k, j] = u[k, j] + (x - u[k, j]) * c  # the lag's exact mean over the step
                x += d


_FIT_IDS = itertools.count()
SIM_CACHE_BYTES = 64 * 2 ** 20   # remembered trajectories per engine (oldest dropped first)


def _frozen(v):
    """An exact, hashable image of a hypothesis (arrays by their bytes), or None when some part is not."""
    if isinstance(v, np.ndarray):
        return ("nd", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, dict):
        items = [(k, _frozen(x)) for k, x in v.items()]
        return None if any(x is None for _, x in items) else ("d", tuple(sorted(items)))
    if isinstance(v, (list, tuple)):
        items = [_frozen(x) for x in v]
        return None if any(x is None for x in items) else (type(v).__name__, tuple(items))
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        body = _frozen({f.name: getattr(v, f.name) for f in dataclasses.fields(v)})
        return None if body is None else (type(v).__name__, body)
    if v is None or isinstance(v, (bool, int, float, str, np.floating, np.integer)):
        return (type(v).__name__, v)
    return None


RES_CAP = 1e4        # weighted residual cap (sigmas): a diverged hypothesis scores this per sample


def zoh_mean_tf(num, den, h: float):
    """Discrete transfer function (b, a) from a command held over each step of h to the continuous system's
    output averaged over that step (exact: the system augmented with the integral of its output, ZOH)."""
    A, B, C, D = signal.tf2ss(num, den)
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n + 1] = A, B[:, 0]
    M[n, :n], M[n, n + 1] = C[0], D[0, 0]
    E = expm(M * h)
    Ad, Bd = E[:n, :n], E[:n, n + 1:n + 2]
    Cm, Dm = E[n, :n][None] / h, np.array([[E[n, n + 1] / h]])
    b, a = signal.ss2tf(Ad, Bd, Cm, Dm)
    return np.ravel(b), np.ravel(a)


class Engine:
    """The compiled replay of one log under hypotheses (Cases)."""

    def __init__(self, data: GapData, params: HeliParams, options: SimOptions | None = None,
                 dt: float | None = None):
        self.data = data
        self.params = params
        opt = options or SimOptions(flybar="averaged")
        self.options = opt.replace(stand=data.stand, **({} if dt is None else {"dt": dt}))
        self.h = self.options.step_s
        self.ctx = Context(params, self.options, data.stand, data.channels,
                           tuple(float(v) for v in np.median(data.delta, axis=0)))
        t = data.t_s
        self.n_grid = int(math.floor(t[-1] / self.h + 1e-9)) + 1
        self.t_grid = np.arange(self.n_grid) * self.h
        rows = zoh_index(t, self.t_grid, self.h)          # the row in force at each step (one ZOH rule)
        self.u_grid = data.delta[rows]
        self.thr_grid = None if data.throttle is None else data.throttle[rows]
        self.channels = data.channels
        self.ch_idx = np.array([S[c] for c in self.channels])
        self.sigma = np.array([data.noise[c] for c in self.channels])
        self.is_angle = np.array([c in ANGLES for c in self.channels])
        self.meas = np.column_stack([data.meas[c] for c in self.channels])   # (N, nch)
        self._fast_cache: dict = {}
        self._coll_cache: dict = {}
        self._pv_cache: dict = {}
        self._sim_cache: dict = {}       # (hypothesis, segments) -> trajectories (simulate_cases)
        self._sim_bytes = 0
        self._fit_version = -1           # a new id whenever the segments' initial-state fits change
        self._shift_fits: dict = {}      # (fit version, latency) -> initial-state fits about t0 + latency
        self.noise_ms = 1.0
        self.noise_ms_raw = 1.0          # the floor without the initial-state whitening (the window choice's scale)
        self._white: dict | None = None  # segment -> (U, a): the initial-state whitening (build_state_whitening)
        self.init_window = INIT_WINDOWS_S[0]     # (before, after) of the initial-state fit (choose_segment_length)
        self.window_choice: dict = {}
        # per channel: expected mean square of a perfect model, and a weight on top of 1/sigma (ones unless
        # set_noise_weights(whiten=True): the residual whitened by what noise alone leaves)
        self.chan_ms = np.ones(len(self.channels))
        self.chan_w = np.ones(len(self.channels))
        # store every k-th step when the rows sit on multiples of k steps (a uniform log): less to copy
        k = max(1, int(round(data.dt_row_s / self.h)))
        on_grid = np.allclose(t / (k * self.h), np.round(t / (k * self.h)), atol=1e-6)
        self.every = k if on_grid else 1
        self.set_segments(None)

    # ------------------------------------------------------------------------------------------------
    # segments
    # ------------------------------------------------------------------------------------------------
    def set_segments(self, seg_len_s: float | None) -> None:
        """Lay out equal segments of seg_len_s (None: the whole log as one segment, open-loop replay)."""
        # a lead-in before the first segment: the filtered histories (flybar, servo, collective) settle
        lead = int(round(LEAD_IN_S / self.h))
        lead -= lead % self.every
        total = self.n_grid - 1 - lead
        lg = total if seg_len_s is None else max(1, min(total, int(round(seg_len_s / self.h))))
        lg = max(self.every, lg - lg % self.every)
        nseg = max(1, total // lg)
        self.seg_len_s = lg * self.h
        self.lg = lg
        self.starts = lead + np.arange(nseg) * lg
        t = self.data.t_s
        t0 = self.t_grid[self.starts]
        # rows scored in each segment: t0 + skip < t <= t0 + lg h
        skip = min(SKIP_S, 0.2 * self.seg_len_s)   # the first rows carry the initial-state noise: not scored
        r_lo, r_hi = window_rows(t, t0 + skip, t0 + lg * self.h, open_lo=True)
        seg_rows = [np.arange(a, b) for a, b in zip(r_lo, r_hi)]
        self.seg_rows = seg_rows
        self._white = None               # laid out anew: the whitening belongs to the old segments
        self.seg_contact = np.zeros(nseg, dtype=bool)     # segments cut at a ground contact (_contact_cut)
        self.contact_rows = 0                             # scored rows the cut took away
        self._seg_empty = None
        self._init_fit(t0)
        if seg_len_s is not None:
            self._contact_cut(t0)

    def clearance(self, z, phi, theta):
        """Height (m) of the lowest of the four skid points above the ground (z = 0, NED down), from the CG's
        height and the attitude (any shape; yaw does not matter)."""
        p = self.params
        pts = np.array([[sx, sy, p.skid_z_m] for sx in (p.skid_x_m, -p.skid_x_m) for sy in (p.skid_y_m, -p.skid_y_m)])
        down = (-np.sin(theta)[..., None] * pts[:, 0] + (np.sin(phi) * np.cos(theta))[..., None] * pts[:, 1]
                + (np.cos(phi) * np.cos(theta))[..., None] * pts[:, 2])
        return np.min(-np.asarray(z)[..., None] - down, axis=-1)

    def contact_rows_mask(self) -> np.ndarray:
        """Per log row: do the skids touch the ground in the data? The lowest skid point (`clearance`) of the
        measured height and attitude, each averaged over CONTACT_SMOOTH_S, at or below the ground. All False
        on a stand, with the ground off, or without a measured height and attitude."""
        meas = self.data.meas
        n = len(self.data.t_s)
        if (self.data.stand != "free" or not self.options.ground
                or not all(c in meas for c in ("z", "phi", "theta"))):
            return np.zeros(n, dtype=bool)
        k = max(1, int(round(CONTACT_SMOOTH_S / max(self.data.dt_row_s, 1e-9))))

        def smooth(y):                  # centred moving mean over k rows, NaN rows left out (NaN where none)
            y = np.asarray(y, dtype=float)
            ok = np.isfinite(y)
            c = np.concatenate(([0.0], np.cumsum(np.where(ok, y, 0.0))))
            m = np.concatenate(([0], np.cumsum(ok)))
            lo = np.clip(np.arange(len(y)) - k // 2, 0, len(y))
            hi = np.clip(lo + k, 0, len(y))
            cnt = m[hi] - m[lo]
            return np.where(cnt > 0, (c[hi] - c[lo]) / np.maximum(cnt, 1), np.nan)

        with np.errstate(invalid="ignore"):
            return self.clearance(smooth(meas["z"]), smooth(meas["phi"]), smooth(meas["theta"])) <= 0.0

    def _contact_cut(self, t0: np.ndarray) -> None:
        """In each segment, the rows from the data's first ground contact on are not scored (nor fitted, nor in
        the floor); a segment left without rows is not used at all. Ground contact is not in the paper's model
        (heli_sitl's spring-damper skids with Coulomb friction let a flight start and end on the ground), its
        stiffness and friction are no parameters the paper identifies, and the replay through a contact is not
        a smooth function of its initial state (a skid touches or not, sticks or slides), so the noise floor,
        which carries the initial states' noise through the replay as a linear map, does not hold after it. Up
        to the contact the replay is smooth and keeps what it shows (a ground effect acts just there). The data's
        contact only: where the nominal replay sinks to the ground and the data does not (a missing ground
        effect, say), that is the model error to be found. On heli_sitl's own effect-free 60 s free flight of
        tuning seed 403 at 2 deg, the segments of its two touchdowns held 22.8, 6.4, 5.2 and 2.4 noise variances
        a cell against a median 1.8 for the other 25 (docs/gap.md, section 1)."""
        touch = self.contact_rows_mask()
        if not touch.any():
            return
        t = self.data.t_s
        lo, hi = window_rows(t, t0, t0 + self.lg * self.h)     # the whole segment: the first 0.2 s included
        for i in range(len(t0)):
            hit = np.nonzero(touch[lo[i]:hi[i]])[0]
            if not hit.size:
                continue
            first = lo[i] + hit[0]
            rows = self.seg_rows[i]
            keep = rows[rows < first]
            self.contact_rows += len(rows) - len(keep)
            self.seg_rows[i] = keep
            self.seg_contact[i] = True
        self._seg_empty = np.array([len(r) == 0 for r in self.seg_rows])
        self.seg_ok &= ~self._seg_empty

    def _init_fit(self, t0: np.ndarray) -> None:
        """Cubic fit per segment and channel of the rows around t0: coefficients (nseg, nch, 4), t from t0."""
        self._fit_version = next(_FIT_IDS)     # unique: trajectories remembered under another fit never match
        t = self.data.t_s
        nseg, nch = len(t0), len(self.channels)
        coef = np.zeros((nseg, nch, 4))
        # a segment whose start has (nearly) no samples of some channel (a sensor dropout) gets no trustworthy
        # initial state: it is neither fitted nor scored (split() leaves it out)
        self.seg_ok = np.ones(nseg, dtype=bool)
        # each channel's own sample interval (a multi-rate log: position at 10 Hz in 50 Hz rows)
        dt_ch = []
        for j in range(nch):
            tf_all = t[np.isfinite(self.meas[:, j])]
            dt_ch.append(float(np.median(np.diff(tf_all))) if len(tf_all) > 1 else np.inf)
        quiet = [self.sigma[j] <= 1.5 * NOISE_FLOOR[c] for j, c in enumerate(self.channels)]
        self.quiet = np.array(quiet, dtype=bool)
        near = [1.5 * max(self.data.dt_row_s, d) for d in dt_ch]   # (dt_row_s is a median: computed once)
        for i, ts in enumerate(t0):
            a, b = window_rows(t, ts - self.init_window[0], ts + self.init_window[1])
            aq, bq = window_rows(t, ts - QUIET_BEFORE_S, ts + QUIET_AFTER_S)
            for j in range(nch):
                # a noise-free channel: near-interpolating cubic on the closest rows; a noisy one: smoothing
                lo, hi = (aq, bq) if quiet[j] else (a, b)
                tt = t[lo:hi] - ts
                y = self.meas[lo:hi, j]
                ok = np.isfinite(y)
                n = int(ok.sum())
                tf = tt[ok]
                if (n < (2 if quiet[j] else 4) or not np.any(tf <= 0.0) or not np.any(tf >= 0.0)
                        or np.min(np.abs(tf)) > near[j]):
                    # too few samples, all on one side of t0 (a cubic extrapolated), or none near t0
                    self.seg_ok[i] = False
                if n == 0:
                    # no sample nearby: the nearest finite sample
                    fin = np.nonzero(np.isfinite(self.meas[:, j]))[0]
                    k = fin[np.argmin(np.abs(t[fin] - ts))]
                    coef[i, j, 0] = self.meas[k, j]
                    continue
                deg = min(3, n - 1)
                c = np.polynomial.polynomial.polyfit(tt[ok], y[ok], deg)
                coef[i, j, :deg + 1] = c
        self.init_coef = coef
        empty = getattr(self, "_seg_empty", None)
        if empty is not None and len(empty) == nseg:
            self.seg_ok &= ~empty            # segments a ground contact left without scored rows (_contact_cut)

    def _shifted_fit(self, tau: float) -> np.ndarray:
        """The initial-state fits of every segment about t0 + tau (a sensor-latency hypothesis: the state at t0
        is what was measured tau later), with the window placed about that time as at tau = 0. Evaluating the
        tau = 0 fit at t0 + tau instead moved the point towards the window's centre (t0 + 75 ms), so the initial
        state's noise variance fell by a quarter from tau = 0 to 65 ms, and at 2 deg noise any log's held-out
        cost fell with a 40-70 ms latency (an effect-free log read "sensor_latency", a 2nd-order servo was a
        64 ms latency below the noise floor). Coefficients (nseg, nch, 4) in t - (t0 + tau); quiet channels are
        interpolated by initial_states."""
        key = (self._fit_version, float(tau))
        hit = self._shift_fits.get(key)
        if hit is not None:
            return hit
        if len(self._shift_fits) > 64:
            self._shift_fits.clear()
        t = self.data.t_s
        te_all = self.t_grid[self.starts] + tau
        nseg, nch = len(te_all), len(self.channels)
        coef = np.zeros((nseg, nch, 4))
        noisy = np.nonzero(~self.quiet)[0]
        for i, te in enumerate(te_all):
            a, b = window_rows(t, te - self.init_window[0], te + self.init_window[1])
            tt = t[a:b] - te
            Y = self.meas[a:b][:, noisy]
            fin = np.isfinite(Y)
            if len(tt) >= 4 and fin.all():
                # one design matrix for every channel (the usual case: no missing sample in the window)
                coef[i, noisy, :] = np.linalg.lstsq(np.vander(tt, 4, increasing=True), Y, rcond=None)[0].T
                continue
            for k, j in enumerate(noisy):
                ok = fin[:, k]
                n = int(ok.sum())
                if n == 0:
                    fj = np.nonzero(np.isfinite(self.meas[:, j]))[0]
                    coef[i, j, 0] = self.meas[fj[np.argmin(np.abs(t[fj] - te))], j]
                    continue
                deg = min(3, n - 1)
                coef[i, j, :deg + 1] = np.polynomial.polynomial.polyfit(tt[ok], Y[ok, k], deg)
        self._shift_fits[key] = coef
        return coef

    def split(self, fit_budget_s: float | None = None, stride: int = 2):
        """Training and held-out segment indices: alternate segments (even: train, odd: held out), so both
        cover the whole flight. fit_budget_s caps the training time (evenly thinned) for long logs."""
        n = len(self.starts)
        idx = np.arange(n)
        train, test = idx[idx % stride == 0], idx[idx % stride != 0]
        if n == 1:
            train = test = idx
        good = self.seg_ok
        if good[train].sum() >= 1 and good[test].sum() >= 1:
            train, test = train[good[train]], test[good[test]]
        if fit_budget_s is not None:
            cap = max(2, int(fit_budget_s / self.seg_len_s))
            if len(train) > cap:
                train = train[np.linspace(0, len(train) - 1, cap).round().astype(int)]
        return train, test

    # ------------------------------------------------------------------------------------------------
    # a hypothesis -> simulator inputs
    # ------------------------------------------------------------------------------------------------
    def pvec(self, case: Case) -> np.ndarray:
        """The parameter vector of this hypothesis (read-only; memoised by its parameter changes: a fit asks
        for the same vector once per segment batch and Jacobian column)."""
        key = (tuple(case.overrides.items()), tuple(case.scales.items()))
        try:
            hit = self._pv_cache.get(key)
        except TypeError:                 # an unhashable value: no memo
            key, hit = None, None
        if hit is not None:
            return hit
        ch = dict(case.overrides)
        for k, s in case.scales.items():
            ch[k] = ch.get(k, getattr(self.params, k)) * s
        p = self.params.replace(**ch) if ch else self.params
        pv = to_vector(p)
        pv.flags.writeable = False
        if key is not None:
            if len(self._pv_cache) > 512:
                self._pv_cache.clear()
            self._pv_cache[key] = pv
        return pv

    def sim_options(self, case: Case) -> SimOptions:
        return self.options.replace(**case.options) if case.options else self.options

    def inputs(self, case: Case) -> np.ndarray:
        """The command each RK4 step sees: offsets, dead zone, servo filters, transport delay (G, 4). Servo forms:
        heli_sitl.gap.kinds (Lag1, Lag2, Slew1, or their tagged tuples), each with an optional command mask (a
        per-command-group servo); without one it acts on all four."""
        u = self.u_grid + case.input_offset
        h = self.h
        if case.deadband is not None:
            half, centre = case.deadband
            e = u - centre
            u = centre + np.sign(e) * np.maximum(np.abs(e) - half, 0.0)
        for spec in case.servo:
            spec = servo_spec(spec)
            u_in = u
            if isinstance(spec, Slew1):
                y = np.empty_like(u)
                tau = max(spec.tau_s, 1e-6)
                a = math.exp(-h / tau)
                step = h * np.array([spec.coll_tail_rate, spec.cyclic_rate, spec.cyclic_rate, spec.coll_tail_rate])
                _lag_slew_run(np.ascontiguousarray(u), a, tau / h, step, y)
                u = y
            else:
                # the servo output averaged over each RK4 step (the step holds one value): the state at the
                # step's start alone would add h/2 of lag that a fitted tau absorbs (17 % at tau = 40 ms)
                key = dataclasses.replace(spec, mask=None)
                if key not in self._fast_cache:
                    if len(self._fast_cache) > 256:
                        self._fast_cache = {k: v for k, v in self._fast_cache.items()
                                            if not isinstance(k, (Lag1, Lag2))}
                    if isinstance(spec, Lag1):
                        w = 1.0 / max(spec.tau_s, 1e-6)
                        self._fast_cache[key] = zoh_mean_tf([w], [1.0, w], h)
                    else:
                        wn, zeta = spec.wn_rad_s, spec.zeta
                        self._fast_cache[key] = zoh_mean_tf([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn], h)
                b, den = self._fast_cache[key]
                zi = signal.lfilter_zi(b, den)[:, None] * u[0][None, :]
                u, _ = signal.lfilter(b, den, u, axis=0, zi=zi)
            if spec.mask is not None:
                u = np.where(np.array(spec.mask, dtype=bool)[None, :], u, u_in)
        delay = case.delay_s + np.asarray(case.delay_ch, dtype=float)
        if np.any(delay > 0.0):
            out = np.empty_like(u)
            for j in range(4):
                s = delay[j] / h
                n = int(math.floor(s))
                f = s - n
                idx0 = np.clip(np.arange(len(u)) - n, 0, None)
                idx1 = np.clip(idx0 - 1, 0, None)
                out[:, j] = (1.0 - f) * u[idx0, j] + f * u[idx1, j]
            u = out
        return u

    def _fast_states(self, opt: SimOptions, seg: np.ndarray, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Quasi-steady flybar tilt (A, C) and inflow of the nominal model at each segment start (cached per
        option set): Newton on d/dt = 0 for these states, the measured ones held."""
        key = (opt, tuple(seg))
        if key in self._fast_cache:
            return self._fast_cache[key]
        pv = to_vector(self.params)
        idx = []
        if opt.flybar == "averaged":
            idx += [S["fb_a"], S["fb_c"]]
        if opt.inflow == "dynamic":
            idx += [S["lambda_i"]]
        out = np.zeros((len(seg), len(idx)))
        if idx:
            for i in range(len(seg)):
                x = x0[i].copy()
                if opt.inflow == "dynamic":
                    x[S["lambda_i"]] = 0.04
                for _ in range(4):
                    f0 = derivative(pv, opt, x, u0[i])[0][idx]
                    if np.max(np.abs(f0)) < 1e-9:
                        break
                    J = np.empty((len(idx), len(idx)))
                    for j, k in enumerate(idx):
                        xp = x.copy()
                        dx = 1e-6
                        xp[k] += dx
                        J[:, j] = (derivative(pv, opt, xp, u0[i])[0][idx] - f0) / dx
                    try:
                        x[idx] -= np.linalg.solve(J, f0)
                    except np.linalg.LinAlgError:
                        break
                out[i] = x[idx]
        self._fast_cache[key] = (idx, out)
        return self._fast_cache[key]

    def initial_states(self, case: Case, seg: np.ndarray, u: np.ndarray, opt: SimOptions) -> np.ndarray:
        """(len(seg), N_STATE) initial states for these segments under this hypothesis."""
        tau = case.latency_s
        c = self.init_coef[seg] if tau == 0.0 else self._shifted_fit(tau)[seg]   # (ns, nch, 4), t from te
        val = c[..., 0].copy()                                    # (ns, nch)
        der = c[..., 1].copy()
        t_eval = self.t_grid[self.starts[seg]] + tau
        for j in np.nonzero(self.quiet)[0]:
            # a noise-free channel: its own samples, interpolated (no smoothing across a kink)
            ok = np.isfinite(self.meas[:, j])
            val[:, j] = np.interp(t_eval, self.data.t_s[ok], self.meas[ok, j])
        ch = {name: j for j, name in enumerate(self.channels)}
        for name, b in case.bias.items():
            if name in ch:
                val[:, ch[name]] -= b
        ns = len(seg)
        x0 = np.tile(zero_state(self.params.omega_rad_s), (ns, 1))
        x0[:, S["z"]] = Z_UNMEASURED
        for name, j in ch.items():
            x0[:, S[name]] = val[:, j]
        for pos, vel in (("x", "vx"), ("y", "vy"), ("z", "vz")):
            if vel not in ch and pos in ch:
                x0[:, S[vel]] = der[:, ch[pos]]
        if not all(r in ch for r in ("p", "q", "r")):
            g = lambda n: der[:, ch[n]] if n in ch else np.zeros(ns)   # noqa: E731
            p_, q_, r_ = body_rates(x0[:, S["phi"]], x0[:, S["theta"]], g("phi"), g("theta"), g("psi"))
            for name, v in (("p", p_), ("q", q_), ("r", r_)):
                if name not in ch:
                    x0[:, S[name]] = v
        if self.data.stand != "free":
            # the rig holds everything but its free axis: rates of the held axes are zero
            free = STANDS[self.data.stand].free_states
            for name in ("phi", "theta", "psi", "p", "q", "r", "vx", "vy", "vz"):
                if name not in free and name not in ch:
                    x0[:, S[name]] = 0.0
        u0 = u[self.starts[seg]]
        pv = self.pvec(case)
        # collective pitch (eq. 19) and governed rotor speed: linear filters of the command history, exact
        th, thd = self._collective_history(u[:, 0], pv)
        x0[:, S["theta_o"]] = th[self.starts[seg]]
        if pv[PV["relief"]] != 0.0:
            # a load-relieved linkage settles k_r T lower; T ~ the weight at the start (the rest of k_r T is
            # a transient of eq. 19 that decays within the unscored first rows of the segment)
            x0[:, S["theta_o"]] -= pv[PV["relief"]] * pv[PV["m"]] * pv[PV["g"]]
        x0[:, S["theta_o_dot"]] = thd[self.starts[seg]]
        if opt.rotor == "governor":
            x0[:, S["omega_rotor"]] = self._governor_history(u[:, 0], pv, case.throttle_scale)[self.starts[seg]]
        # flybar tip-path plane: its averaged equation driven by the measured body rates
        if opt.flybar == "averaged":
            fb = self._flybar_history()
            x0[:, S["fb_a"]] = fb[seg, 0]
            x0[:, S["fb_c"]] = fb[seg, 1]
        if opt.inflow == "dynamic":
            idx, fast = self._fast_states(opt, seg, x0, u0)
            x0[:, idx] = fast
        return x0

    def _collective_history(self, d_o: np.ndarray, pv: np.ndarray):
        """theta_o, theta_o' at every grid step from eq. 19 (heli_sitl.submodels.collective_history: linear,
        driven by delta_o alone, exact under the held commands); memoised by K4, K5, K6 and the history."""
        k4, k5, k6 = pv[PV["k4"]], pv[PV["k5"]], pv[PV["k6"]]
        key = (k4, k5, k6, float(d_o[0]), float(d_o.sum()), float(d_o[::7] @ d_o[::7]), float(d_o[-1]))
        hit = self._coll_cache.get(key)
        if hit is not None:
            return hit
        dkey = ("disc", k4, k5, k6)
        disc = self._fast_cache.get(dkey)
        if disc is None:
            disc = self._fast_cache[dkey] = collective_discrete(pv, self.h)
        th, thd = collective_history(d_o, pv, self.h, disc)
        if len(self._coll_cache) > 64:
            self._coll_cache.clear()
        self._coll_cache[key] = (th, thd)
        return th, thd

    def _governor_history(self, d_o: np.ndarray, pv: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """Rotor speed at every grid step under the governor (heli_sitl.submodels.governor_history), its set
        point (the log's throttle, or 1) times `scale`."""
        return governor_history(d_o, pv, self.h, self._throttle(scale))

    def _throttle(self, scale: float = 1.0):
        """The throttle at every grid step a hypothesis sees: the log's (None: 1) times its throttle_scale."""
        if scale == 1.0:
            return self.thr_grid
        return scale if self.thr_grid is None else scale * self.thr_grid

    def _flybar_history(self) -> np.ndarray:
        """(nseg, 2) averaged flybar (A, C) at each segment start: heli_sitl.submodels.flybar_history (the
        model's averaged flybar, RK4) over the log, driven by the measured (or angle-derived) body rates."""
        key = ("flybar", tuple(self.starts), self.lg)
        hit = self._fast_cache.get(key)
        if hit is not None:
            return hit
        t = self.data.t_s
        ch = {name: j for j, name in enumerate(self.channels)}
        rates = np.zeros((len(t), 3))
        for i, name in enumerate(("p", "q", "r")):
            if name in ch:
                rates[:, i] = _fill_nan(self.meas[:, ch[name]])
        if not all(n in ch for n in ("p", "q", "r")):
            ang = {n: (_fill_nan(self.meas[:, ch[n]]) if n in ch else np.zeros(len(t))) for n in ANGLES}
            der = {n: np.gradient(a, t) for n, a in ang.items()}
            pr = body_rates(ang["phi"], ang["theta"], der["phi"], der["theta"], der["psi"])
            for i, name in enumerate(("p", "q", "r")):
                if name not in ch:
                    rates[:, i] = pr[i]
        if self.data.stand != "free":
            free = STANDS[self.data.stand].free_states          # the rig holds the other rates at zero
            for i, name in enumerate(("p", "q", "r")):
                if name not in free:
                    rates[:, i] = 0.0
        dr = np.gradient(rates, t, axis=0)
        # each row's cyclic command holds until the next row (the log's own zero-order hold)
        ac = flybar_history(t, rates, dr[:, :2], self.data.delta[:, 1:3], self.pvec(Case()))
        t0 = self.t_grid[self.starts]
        out = np.column_stack([np.interp(t0, t, ac[:, 0]), np.interp(t0, t, ac[:, 1])])
        self._fast_cache[key] = out
        return out

    # ------------------------------------------------------------------------------------------------
    # simulate and compare
    # ------------------------------------------------------------------------------------------------
    def simulate_cases(self, cases: list[Case], seg: np.ndarray):
        """Simulate every case on segments seg. Returns X (len(cases), ns, lg+1, N_STATE).

        Memoised: a diagnosis asks for the same hypothesis on the same segments again (the nominal model, a
        fit's accepted step, a refit's start), about a fifth of its simulated steps; each vehicle of a batch is
        simulated on its own (heli_sitl.sim.simulate_batch), so a remembered trajectory is the same bits."""
        ns = len(seg)
        lg = self.lg
        nr = lg // self.every + 1
        X = np.empty((len(cases), ns, nr, N_STATE))
        where = (self._fit_version, lg, self.every, tuple(int(i) for i in seg))
        keys = [_frozen(c) for c in cases]
        by_opt: dict = {}
        for i, c in enumerate(cases):
            hit = None if keys[i] is None else self._sim_cache.get((keys[i], where))
            if hit is not None:
                X[i] = hit
            else:
                by_opt.setdefault(self.sim_options(c), []).append(i)
        win = self.starts[seg][:, None] + np.arange(lg)[None, :]          # (ns, lg) grid indices
        for opt, members in by_opt.items():
            m = len(members)
            delta = np.empty((m, ns, lg, 4))
            x0 = np.empty((m, ns, N_STATE))
            pv = np.empty((m, ns, len(to_vector(self.params))))
            wind = np.empty((m, ns, 1, 3))
            for a, i in enumerate(members):
                c = cases[i]
                u = self.inputs(c)
                delta[a] = u[win]
                x0[a] = self.initial_states(c, seg, u, opt)
                pv[a] = self.pvec(c)[None, :]
                wind[a] = np.asarray(c.wind_ned, dtype=float)[None, None, :]
            thr = None
            scales = [float(cases[i].throttle_scale) for i in members]
            if self.thr_grid is not None or any(s_ != 1.0 for s_ in scales):
                base = np.ones(len(self.u_grid)) if self.thr_grid is None else self.thr_grid
                thr = np.stack([s_ * base[win] for s_ in scales]).reshape(m * ns, lg)
            pv_, x0_, d_ = pv.reshape(m * ns, -1), x0.reshape(m * ns, N_STATE), delta.reshape(m * ns, lg, 4)
            w_ = None if not np.any(wind) else wind.reshape(m * ns, 1, 3)
            xs, _ = simulate_batch(pv_, opt, x0_, d_, wind_ned=w_, throttle=thr, every=self.every)
            X[members] = xs[:m * ns].reshape(m, ns, nr, N_STATE)
            for i in members:
                if keys[i] is not None:
                    self._remember((keys[i], where), X[i].copy())
        return X

    def _remember(self, key, value: np.ndarray) -> None:
        self._sim_cache[key] = value
        self._sim_bytes += value.nbytes
        while self._sim_bytes > SIM_CACHE_BYTES and self._sim_cache:
            old = self._sim_cache.pop(next(iter(self._sim_cache)))      # oldest first
            self._sim_bytes -= old.nbytes

    def _rows(self, seg):
        rows = [self.seg_rows[i] for i in seg]
        segpos = np.concatenate([np.full(len(r), k) for k, r in enumerate(rows)]) if rows else np.zeros(0, int)
        return np.concatenate(rows) if rows else np.zeros(0, int), segpos

    def predict(self, cases: list[Case], seg: np.ndarray, X=None):
        """Predicted measurements at the segments' rows: (rows (R,), pred (P, R, nch))."""
        if X is None:
            X = self.simulate_cases(cases, seg)
        rows, segk = self._rows(seg)
        t = self.data.t_s[rows]
        t0 = self.t_grid[self.starts[seg]][segk]
        P = len(cases)
        pred = np.empty((P, len(rows), len(self.channels)))
        for a, c in enumerate(cases):
            nr = self.lg // self.every
            pos = np.clip((t - c.latency_s - t0) / (self.h * self.every), 0.0, nr)
            i0 = np.minimum(np.floor(pos).astype(int), nr - 1)
            f = (pos - i0)[:, None]
            xa = X[a][segk, i0][:, self.ch_idx]
            xb = X[a][segk, i0 + 1][:, self.ch_idx]
            pr = (1.0 - f) * xa + f * xb
            for name, b in c.bias.items():
                if name in self.channels:
                    pr[:, self.channels.index(name)] += b
            pred[a] = pr
        return rows, pred

    def residuals(self, cases: list[Case], seg: np.ndarray) -> np.ndarray:
        """Weighted residuals (P, R*nch), NaN measurements as 0 (same length for every case)."""
        rows, pred = self.predict(cases, seg)
        meas = self.meas[rows][None]
        r = meas - pred
        r[..., self.is_angle] = wrap(r[..., self.is_angle])
        r = r * (self.chan_w / self.sigma)
        # a missing measurement scores nothing; a diverged prediction (non-finite, or beyond 1e4 sigma) scores
        # the cap: before, a NaN prediction scored 0 (perfect) and a divergent hypothesis could win
        r = np.where(np.isfinite(r), np.clip(r, -RES_CAP, RES_CAP), RES_CAP)
        r = np.where(np.isfinite(meas), r, 0.0)
        if self._white is not None:
            r = self._whiten(r, seg)
        return r.reshape(len(cases), -1)

    def _whiten(self, r: np.ndarray, seg) -> np.ndarray:
        """r (P, R, nch) at the rows of segments seg (in order) -> C^-1/2 r segment by segment (see
        build_state_whitening); cells without a measurement stay 0."""
        out = r.copy()
        P = r.shape[0]
        off = 0
        for i in seg:
            n = len(self.seg_rows[i])
            if n:
                U, a = self._white[int(i)]
                blk = out[:, off:off + n, :].reshape(P, -1)
                blk -= ((blk @ U) * a) @ U.T
                out[:, off:off + n, :] = blk.reshape(P, n, -1)
            off += n
        return out

    def residual_rows(self, case: Case, seg: np.ndarray):
        """(rows, residual (R, nch) unweighted, NaN kept, prediction (R, nch)) for the analysis and report."""
        rows, pred = self.predict([case], seg)
        r = self.meas[rows] - pred[0]
        r[:, self.is_angle] = wrap(r[:, self.is_angle])
        return rows, r, pred[0]

    # ------------------------------------------------------------------------------------------------
    # the initial states' noise: generalised least squares
    # ------------------------------------------------------------------------------------------------
    def _coef_noise_dirs(self) -> list:
        """The noise of the segments' initial-state fits as perturbations of init_coef, one standard deviation
        along independent directions: per noisy channel, its cubic's value (and slope, where the slope sets an
        unmeasured rate or velocity) at every segment start, whose covariance is sigma^2 (V'V)^-1 for the
        window's finite samples (V their cubic Vandermonde matrix); the factor L (L L' = that covariance) gives
        one direction per column. Returns a list of (nseg, nch, 4) arrays; channels are independent."""
        ch = {name: j for j, name in enumerate(self.channels)}
        rates = all(r in ch for r in ("p", "q", "r"))
        t = self.data.t_s
        nseg, nch = len(self.starts), len(self.channels)
        t0 = self.t_grid[self.starts]
        dirs = []
        for name, j in ch.items():
            if self.quiet[j]:
                continue
            slope = ((name in ("x", "y", "z") and "v" + name not in ch)
                     or (name in ("phi", "theta", "psi") and not rates))
            k = 2 if slope else 1
            D = np.zeros((k, nseg, nch, 4))
            fin = np.isfinite(self.meas[:, j])
            for i, ts in enumerate(t0):
                a, b = window_rows(t, ts - self.init_window[0], ts + self.init_window[1])
                tt = t[a:b][fin[a:b]] - ts
                deg = min(3, len(tt) - 1)
                if deg < k - 1 or deg < 0:
                    continue
                V = np.vander(tt, deg + 1, increasing=True)
                try:
                    cov = np.linalg.inv(V.T @ V)[:k, :k] * self.sigma[j] ** 2
                    L = np.linalg.cholesky(cov)
                except np.linalg.LinAlgError:
                    continue
                for c in range(k):
                    D[c, i, j, :k] = L[:, c]
            dirs.extend(D[c] for c in range(k))
        return dirs

    def build_state_whitening(self) -> None:
        """Generalised least squares for the initial states' noise, at the current segments. A perfect model's
        weighted residual on a segment is n - Q e (n the scored rows' noise, e the initial-state fit's noise in
        units of its standard deviations, Q the prediction's sensitivity to it, found here by one simulated
        perturbation per direction of `_coef_noise_dirs`), so its covariance is C = I + Q Q' and the residual
        scored from now on is C^-1/2 r (thin SVD Q = U S V': C^-1/2 = I - U diag(1 - (1 + s^2)^-1/2) U'). The
        same as minimising |r - Q e|^2 + |e|^2 over e: the initial state corrected within its own noise, not
        freely (a free correction took the drifts the vertical effects live in). Where an unstable hover
        grows the initial-state noise (free flight: 2.5-3.8 noise variances a row before), the noise-only
        cost falls to about one noise variance a row, and an effect's residual outside those few directions
        keeps its full weight. Q is taken for the nominal model and used for every hypothesis."""
        self._white = None
        seg = np.arange(len(self.starts))
        case = Case()
        opt = self.sim_options(case)
        u = self.inputs(case)
        coef0, fast0 = self.init_coef, self._fast_cache
        x0s = [self.initial_states(case, seg, u, opt)]
        try:
            for D in self._coef_noise_dirs():
                self.init_coef = coef0 + D
                self._fast_cache = {}
                x0s.append(self.initial_states(case, seg, u, opt))
        finally:
            self.init_coef, self._fast_cache = coef0, fast0
        m, ns, lg = len(x0s), len(seg), self.lg
        win = self.starts[seg][:, None] + np.arange(lg)[None, :]
        delta = np.ascontiguousarray(np.broadcast_to(u[win], (m, ns, lg, 4)).reshape(m * ns, lg, 4))
        pv = np.tile(self.pvec(case), (m * ns, 1))
        thr = None if self.thr_grid is None else np.tile(self.thr_grid[win], (m, 1))
        xs, _ = simulate_batch(pv, opt, np.stack(x0s).reshape(m * ns, N_STATE), delta, throttle=thr,
                               every=self.every)
        X = xs[:m * ns].reshape(m, ns, lg // self.every + 1, N_STATE)
        rows, pred = self.predict([case] * m, seg, X=X)
        G = pred[1:] - pred[0][None]
        G[..., self.is_angle] = wrap(G[..., self.is_angle])
        G = G * (self.chan_w / self.sigma)
        G = np.where(np.isfinite(G) & np.isfinite(self.meas[rows])[None], G, 0.0)
        white, off = {}, 0
        for i in seg:
            n = len(self.seg_rows[i])
            Q = G[:, off:off + n, :].reshape(m - 1, -1).T
            if Q.size:
                U, sv, _ = np.linalg.svd(Q, full_matrices=False)
                keep = sv > 1e-9
                white[int(i)] = (np.ascontiguousarray(U[:, keep]), 1.0 - 1.0 / np.sqrt(1.0 + sv[keep] ** 2))
            else:
                white[int(i)] = (np.zeros((n * len(self.channels), 0)), np.zeros(0))
            off += n
        self._white = white

    def n_finite(self, seg) -> int:
        rows, _ = self._rows(seg)
        return int(np.isfinite(self.meas[rows]).sum())

    # ------------------------------------------------------------------------------------------------
    def _redraw(self, rng):
        """One re-draw of the measurement noise n (sigma per channel) on top of the log, at the current segments:
        (n at the scored rows, the nominal prediction's change d, both in sigmas, angles of d wrapped; the
        scored rows' finite-measurement mask). The initial states are refitted to the re-drawn data."""
        seg = np.arange(len(self.starts))
        meas0 = self.meas
        rows, pred0 = self.predict([Case()], seg)
        fit0 = (self.init_coef, self.seg_ok, self.quiet, self._fit_version)   # restored below (the same fit)
        n = rng.standard_normal(meas0.shape) * self.sigma
        self.meas = meas0 + n
        self._init_fit(self.t_grid[self.starts])
        self._fast_cache = {}
        try:
            _, pred1 = self.predict([Case()], seg)
        finally:
            self.meas = meas0
            self.init_coef, self.seg_ok, self.quiet, self._fit_version = fit0
            self._fast_cache = {}
        d = pred1[0] - pred0[0]
        d[:, self.is_angle] = wrap(d[:, self.is_angle])
        ok = np.isfinite(meas0[rows])
        _, segk = self._rows(seg)
        if self.seg_ok.any():
            ok &= self.seg_ok[segk][:, None]       # segments without a trustworthy initial state are not scored
        return n[rows] / self.sigma, d / self.sigma, ok

    def noise_ratios(self, rng) -> np.ndarray:
        """Per channel, the rms change (in sigmas) of the nominal prediction at the current segments when the
        measurement noise is re-drawn: the noise's effect through the segments' initial states (one draw: the
        segment-length ladder's predictability test)."""
        _, d, _ = self._redraw(rng)
        ratio = np.sqrt(nanmean(d ** 2, axis=0))
        return np.where(np.isfinite(ratio), ratio, 0.0)

    def noise_expectation(self, rng, draws: int = NOISE_DRAWS) -> np.ndarray:
        """Per channel, the expected mean square (in noise variances) that a perfect model leaves at the current
        segments' scored rows: the Monte Carlo mean over `draws` re-draws n of the measurement noise of
        (n - d)^2, d the nominal prediction's change under n (the noise through the refitted initial states; the
        cross term counts the scored rows' own noise that the initial-state fit follows). For a model linear in
        its initial state, pred(y + n) - pred(y) = G n whatever noise y already carries, so (n - G n)^2 has the
        expectation of the real residual n0 - G n0 exactly (the data's own noise is not counted twice). One draw
        is too few: one draw's mean square spreads by 5-18 % of the value on the tuning half's 2 deg free-flight
        logs (heavy-tailed: a draw can give twice the mean in a channel), and with the fixed seed every log of
        one shape drew the same noise, so its error did not average out over logs (docs/gap.md, section 1)."""
        acc = np.zeros(len(self.channels))
        cnt = np.zeros(len(self.channels))
        for _ in range(max(1, int(draws))):
            e, d, ok = self._redraw(rng)
            r2 = (e - d) ** 2
            ok = ok & np.isfinite(r2)
            if self._white is not None:
                # the scored residual is whitened: so is the noise-only one
                r2 = self._whiten(np.where(ok, e - d, 0.0)[None] * self.chan_w,
                                  np.arange(len(self.starts)))[0] ** 2 / self.chan_w ** 2
            acc += np.where(ok, r2, 0.0).sum(axis=0)
            cnt += ok.sum(axis=0)
        ms = np.divide(acc, cnt, out=np.ones_like(acc), where=cnt > 0)
        return np.where(np.isfinite(ms), ms, 1.0)

    def set_noise_weights(self, chan_ms: np.ndarray, whiten: bool = False) -> None:
        """The expected mean square of a perfect model per channel, chan_ms (noise plus its effect through the
        initial states: `noise_expectation`). whiten: weight each channel by 1/sqrt(chan_ms), so that the
        residual of a perfect model has unit mean square in every channel (generalised least squares, channel by
        channel): free-flight position and velocity, whose residuals are mostly initial-state noise through an
        integrator, no longer outweigh the attitude and rate channels that carry the dynamics."""
        self.chan_ms = np.asarray(chan_ms, dtype=float).copy()
        self.chan_w = 1.0 / np.sqrt(self.chan_ms) if whiten else np.ones_like(self.chan_ms)
        self.noise_ms = float(np.mean(self.chan_ms * self.chan_w ** 2))

    def choose_segment_length(self, ladder=SEG_LADDER_S, min_segments: int = 8, limit: float = 3.0,
                              seed: int = 0, whiten: bool = False, choose_window: bool = True):
        """Multiple shooting: the longest segment length (s) over which the nominal model's prediction is still
        determined by the data, i.e. re-drawing the measurement noise (sigma per channel) changes the
        predictions, through the segments' initial states, by less than `limit` sigma rms in every channel (the
        predictability horizon: short for unstable free flight, long on stands). Returns (seg_len_s, table of
        (length, worst ratio))."""
        rng = np.random.default_rng(seed)
        table = []
        cands = [L for L in ladder if self.data.duration_s / L >= min_segments]
        if not cands:
            cands = [self.data.duration_s / min_segments]
        choice = None
        for L in cands:
            self.set_segments(L)
            worst = float(np.max(self.noise_ratios(rng)))
            table.append((self.seg_len_s, worst))
            if worst < limit:
                choice = L
                break
        if choice is None:
            choice = min(table, key=lambda lw: lw[1])[0]
        self.set_segments(choice)
        self.set_noise_weights(self.noise_expectation(rng), whiten=whiten)
        if choose_window and self.init_window == INIT_WINDOWS_S[0] and self.choose_init_window(rng):
            # the short window: more noise through the initial states, so the ladder is run again with it
            window_choice = self.window_choice
            table = self.choose_segment_length(ladder, min_segments, limit, seed + 1, whiten, choose_window=False)[1]
            self.window_choice = window_choice   # the table: the ladder at the window taken
        return self.seg_len_s, table

    def _pred_diff_ms(self, p_long, p_short, ok, sigma=None) -> float:
        """Mean square of p_long - p_short (angles wrapped) over the ok cells, in units of sigma (None: already
        in sigmas)."""
        d = p_long - p_short
        d[:, self.is_angle] = wrap(d[:, self.is_angle])
        d2 = (d if sigma is None else d / sigma) ** 2
        ok = ok & np.isfinite(d2)
        return float(np.sum(np.where(ok, d2, 0.0)) / max(1, int(ok.sum())))

    def choose_init_window(self, rng, draws: int = 4) -> bool:
        """The bias-variance choice of the initial-state fit's window, at the current segments. The nominal
        predictions from the long and the short window differ by G (b_long - b_short) + G (w_long - w_short) n0
        (b: a window's bias, w its noise weights, G the prediction's sensitivity to the initial state): their
        mean square in noise variances, less the noise part's expectation (the same re-drawn noise through both
        windows, as for the floor), is the long window's extra bias in the prediction, free of the scored rows'
        own noise (which a comparison of the two nominal costs carried: it spread by a quarter of the floor on
        one log). The long window is kept unless that extra bias exceeds BIAS_SHARE of its floor; then the short
        one is taken (returns True, the segments at it; the caller sets its floor). Where the flight curves faster
        than the long window follows (heli_sitl's 0.3 deg free flights: bias 8 noise variances against a floor of
        3) the short one wins; at 2 deg the bias is (2/0.3)^2 times smaller in noise variances and the long one
        stays (less initial-state noise, so longer segments). Recorded in window_choice."""
        L = self.seg_len_s
        seg = np.arange(len(self.starts))
        long_w, short_w = INIT_WINDOWS_S[0], INIT_WINDOWS_S[1]
        seeds = rng.integers(0, 2 ** 63, size=max(1, int(draws)))
        out = {}
        for w in (long_w, short_w):
            self.init_window = w
            self.set_segments(L)
            rows, pred = self.predict([Case()], seg)
            ds = [self._redraw(np.random.default_rng(int(k)))[1] for k in seeds]    # the same noise per draw
            out[w] = (pred[0], ds, self.seg_ok.copy())
        _, segk = self._rows(seg)
        ok = np.isfinite(self.meas[rows]) & (out[long_w][2] & out[short_w][2])[segk][:, None]
        total = self._pred_diff_ms(out[long_w][0], out[short_w][0], ok, self.sigma)
        noise = float(np.mean([self._pred_diff_ms(dl, dsh, ok) for dl, dsh in zip(out[long_w][1], out[short_w][1])]))
        extra = total - noise
        # a window too short for some channel's samples (a slower sensor, a dropout) would lose segments: not taken
        short = bool(extra > BIAS_SHARE * self.noise_ms) and bool(np.array_equal(out[long_w][2], out[short_w][2]))
        self.window_choice = dict(window_s=short_w if short else long_w, seg_len_s=L, pred_diff_ms=total,
                                  noise_part=noise, extra_bias_long=extra, floor_long=self.noise_ms)
        if not short:
            self.init_window = long_w
            self.set_segments(L)
        return short
