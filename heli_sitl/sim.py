"""Simulation API (docs/api.md): a stateful `Simulator` for the live loop, `simulate` / `simulate_batch` for
arrays of inputs (replay, identification, gap fitting), and the hover-trim solver.

The live loop and the replay path call the same compiled RK4 (heli_sitl/integrate.py).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .integrate import n_rows, new_aux, rk4_batch, rk4_batch_parallel, rk4_hold, rk4_run
from .model import N_DIST, N_U, SimOptions, derivative
from .params import HeliParams, N_PV, to_vector
from .state import N_OUT, N_STATE, O, S, Named, zero_state


def _pvec(p) -> np.ndarray:
    if isinstance(p, HeliParams):
        return to_vector(p)
    v = np.ascontiguousarray(p, dtype=np.float64)
    if v.shape != (N_PV,):
        raise ValueError(f"params vector must have shape ({N_PV},), got {v.shape}")
    return v


def _check_finite(name, a):
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name} has a non-finite value at index {tuple(int(i) for i in bad)}")


def pack_inputs(n: int, delta_seq, force_b=None, moment_b=None, wind_ned=None, throttle=None):
    """Broadcast per-step inputs to the contiguous arrays of the compiled loop: U (n, 5), D (n, 6), W (n, 3)."""
    U = np.empty((n, N_U))
    U[:, :4] = np.broadcast_to(np.asarray(delta_seq, dtype=float), (n, 4))
    U[:, 4] = 1.0 if throttle is None else np.broadcast_to(np.asarray(throttle, dtype=float), (n,))
    D = np.zeros((n, N_DIST))
    if force_b is not None:
        D[:, :3] = np.broadcast_to(np.asarray(force_b, dtype=float), (n, 3))
    if moment_b is not None:
        D[:, 3:] = np.broadcast_to(np.asarray(moment_b, dtype=float), (n, 3))
    W = np.zeros((n, 3))
    if wind_ned is not None:
        W[:] = np.broadcast_to(np.asarray(wind_ned, dtype=float), (n, 3))
    for name, a in (("delta", U), ("disturbance", D), ("wind", W)):
        _check_finite(name, a)
    return U, D, W


def simulate(p, options: SimOptions, x0, delta_seq, force_b=None, moment_b=None, wind_ned=None, throttle=None,
             every: int = 1, aux=None):
    """Run len(delta_seq) RK4 steps of options.step_s from x0. Returns (X, Y): X (rows, N_STATE) states and
    Y (rows, N_OUT) outputs, row k at step k*every, last row the end state (rows = n_rows(N, every))."""
    delta_seq = np.asarray(delta_seq, dtype=float)
    if delta_seq.ndim != 2 or delta_seq.shape[1] != 4:
        raise ValueError(f"delta_seq must have shape (N, 4), got {delta_seq.shape}")
    n = delta_seq.shape[0]
    U, D, W = pack_inputs(n, delta_seq, force_b, moment_b, wind_ned, throttle)
    x0 = np.ascontiguousarray(x0, dtype=float)
    _check_finite("x0", x0)
    rows = n_rows(n, every)
    X = np.empty((rows, N_STATE))
    Y = np.empty((rows, N_OUT)) if n > 0 else np.zeros((rows, N_OUT))   # every stored row is written in full
    rk4_run(x0, U, D, W, _pvec(p), options.to_vector(), new_aux() if aux is None else aux, options.step_s,
            X, Y, int(every))
    return X, Y


def simulate_batch(p, options: SimOptions, x0, delta, force_b=None, moment_b=None, wind_ned=None, throttle=None,
                   every: int = 1, threads: int | None = None):
    """M vehicles in one compiled call. p: HeliParams, (N_PV,) or (M, N_PV); x0 (M, N_STATE);
    delta (M, N, 4); force_b/moment_b/wind_ned broadcastable to (M, N, 3); throttle to (M, N).
    threads: vehicles are spread over this many of numba's threads (None: all of them, numba.get_num_threads();
    1: the serial loop). Every thread count gives bit for bit the same arrays.
    Returns X (M, rows, N_STATE), Y (M, rows, N_OUT); vehicle m equals simulate(...) of its own inputs."""
    delta = np.asarray(delta, dtype=float)
    if delta.ndim != 3 or delta.shape[2] != 4:
        raise ValueError(f"delta must have shape (M, N, 4), got {delta.shape}")
    M, n = delta.shape[:2]
    X0 = np.array(np.broadcast_to(np.asarray(x0, dtype=float), (M, N_STATE)), order="C")
    if isinstance(p, HeliParams):
        PVm = np.array(np.broadcast_to(to_vector(p), (M, N_PV)), order="C")
    else:
        PVm = np.array(np.broadcast_to(np.asarray(p, dtype=float), (M, N_PV)), order="C")
    U = np.empty((M, n, N_U))
    U[..., :4] = delta
    U[..., 4] = 1.0 if throttle is None else np.broadcast_to(np.asarray(throttle, dtype=float), (M, n))
    D = np.zeros((M, n, N_DIST))
    if force_b is not None:
        D[..., :3] = np.broadcast_to(np.asarray(force_b, dtype=float), (M, n, 3))
    if moment_b is not None:
        D[..., 3:] = np.broadcast_to(np.asarray(moment_b, dtype=float), (M, n, 3))
    W = np.zeros((M, n, 3))
    if wind_ned is not None:
        W[:] = np.broadcast_to(np.asarray(wind_ned, dtype=float), (M, n, 3))
    for name, a in (("delta", U), ("disturbance", D), ("wind", W), ("x0", X0), ("params", PVm)):
        _check_finite(name, a)
    rows = n_rows(n, every)
    X = np.empty((M, rows, N_STATE))
    Y = np.empty((M, rows, N_OUT)) if n > 0 else np.zeros((M, rows, N_OUT))
    AUX = np.array(np.broadcast_to(new_aux(), (M, new_aux().size)), order="C")   # writable per vehicle
    args = (X0, U, D, W, PVm, options.to_vector(), AUX, options.step_s, X, Y, int(every))
    k = batch_threads(threads, M)
    if k == 1:
        rk4_batch(*args)
    else:
        import numba
        before = numba.get_num_threads()
        numba.set_num_threads(k)
        # vehicles handed out one at a time: a thread that loses its core to another process does not hold
        # back a fixed share of the batch (one vehicle is thousands of steps, the hand-out cost is nothing)
        chunk_before = numba.set_parallel_chunksize(1)
        try:
            rk4_batch_parallel(*args)
        finally:
            numba.set_parallel_chunksize(chunk_before)
            numba.set_num_threads(before)
    return X, Y


def batch_threads(threads: int | None, m: int) -> int:
    """Threads simulate_batch uses for m vehicles: `threads` (None: numba's count, NUMBA_NUM_THREADS or every
    core), never more than m; 1 runs the serial loop."""
    import numba
    if threads is None:
        threads = numba.config.NUMBA_NUM_THREADS
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return max(1, min(threads, m, numba.config.NUMBA_NUM_THREADS))


@dataclasses.dataclass(frozen=True)
class StepOutput:
    """What one `Simulator.step` exposes (docs/api.md)."""
    t: float
    state: np.ndarray
    out: np.ndarray

    def __getattr__(self, name):
        if name in O:
            return float(self.out[O[name]])
        if name in S:
            return float(self.state[S[name]])
        raise AttributeError(name)

    @property
    def moments_b(self):
        return self.out[[O["tau_x"], O["tau_y"], O["tau_z"]]]

    @property
    def force_b(self):
        return self.out[[O["f_x"], O["f_y"], O["f_z"]]]

    @property
    def specific_force_b(self):
        return self.out[[O["sf_x"], O["sf_y"], O["sf_z"]]]

    @property
    def named(self) -> Named:
        return Named(self.state, S)


@dataclasses.dataclass(frozen=True)
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray

    @property
    def named_x(self) -> Named:
        return Named(self.x, S)

    @property
    def named_y(self) -> Named:
        return Named(self.y, O)


class Simulator:
    """One vehicle, stepped by the live loop or by arrays. Any parameter can be overridden:
    `Simulator(params.replace(i_xx_kg_m2=0.15))`."""

    def __init__(self, params: HeliParams, options: SimOptions | None = None):
        self.params = params
        self.options = options or SimOptions()
        self.dt = self.options.step_s
        self._pv = to_vector(params)
        self._opt = self.options.to_vector()
        self._aux = new_aux()
        self._x = ground_state(params, self.options)
        self._t = 0.0
        self._u1 = np.zeros(N_U)
        self._d1 = np.zeros(N_DIST)
        self._w1 = np.zeros(3)

    @property
    def t(self) -> float:
        return self._t

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    def reset(self, state=None, t: float = 0.0):
        x = ground_state(self.params, self.options) if state is None else np.array(state, dtype=float)
        if x.shape != (N_STATE,):
            raise ValueError(f"state must have shape ({N_STATE},), got {x.shape}")
        _check_finite("state", x)
        self._x = x
        self._t = float(t)
        self._aux = new_aux()
        if self.options.flybar == "rotating":
            a, c = x[S["fb_a"]], x[S["fb_c"]]
            self._aux[0], self._aux[1] = math.hypot(a, c), math.atan2(c, a) % (2 * math.pi)

    def step(self, delta, n: int = 1, force_b=None, moment_b=None, wind_ned=None, throttle: float = 1.0):
        """Advance n RK4 steps with inputs held; returns the StepOutput at the new state."""
        u, d, w = self._u1, self._d1, self._w1
        u[:4] = delta
        u[4] = throttle
        d[:3] = 0.0 if force_b is None else force_b
        d[3:] = 0.0 if moment_b is None else moment_b
        w[:] = 0.0 if wind_ned is None else wind_ned
        y = np.empty(N_OUT)
        if not rk4_hold(self._x, u, d, w, self._pv, self._opt, self._aux, self.dt, int(n), y):
            raise ValueError("non-finite input to Simulator.step (delta, force, moment, wind or throttle)")
        self._t += n * self.dt
        return StepOutput(self._t, self._x.copy(), y)

    def run(self, delta_seq, force_b=None, moment_b=None, wind_ned=None, throttle=None, every: int = 1) -> Trajectory:
        """Advance one RK4 step per row of delta_seq (N, 4); returns the Trajectory, leaves the sim at its end."""
        X, Y = simulate(self._pv, self.options, self._x, delta_seq, force_b, moment_b, wind_ned, throttle,
                        every=every, aux=self._aux)
        n = len(delta_seq)
        t_rows = self._t + self.dt * np.minimum(np.arange(X.shape[0]) * every, n)
        self._x = X[-1].copy()
        self._t += n * self.dt
        return Trajectory(t_rows, X, Y)


# ----------------------------------------------------------------------------------------------------------
# initial states and trim
# ----------------------------------------------------------------------------------------------------------
def ground_state(p: HeliParams, options: SimOptions | None = None, psi: float = 0.0) -> np.ndarray:
    """Resting on the skids (static compression of the contact springs), rotor at speed unless the governor
    model is selected (then stopped)."""
    options = options or SimOptions()
    x = zero_state(0.0 if options.rotor == "governor" else p.omega_rad_s)
    if options.stand == "free" and options.ground:
        x[S["z"]] = -p.skid_z_m + p.m_kg * p.g_m_s2 / (4.0 * p.k_n_per_m)
    else:
        x[S["z"]] = -2.0
    x[S["psi"]] = psi
    return x


@dataclasses.dataclass(frozen=True)
class Trim:
    delta: np.ndarray          # (4,) delta_o rad, delta_phi m, delta_theta m, delta_psi rad
    state: np.ndarray          # (N_STATE,)
    thrust: float
    tail_thrust: float
    residual: float            # max |acceleration| left, SI

    @property
    def delta_o_deg(self) -> float:
        return math.degrees(self.delta[0])

    @property
    def delta_psi_deg(self) -> float:
        return math.degrees(self.delta[3])


_TRIM_RESID = ("vx", "vy", "vz", "p", "q", "r", "fb_a", "fb_c")


def hover_trim(p: HeliParams, options: SimOptions | None = None, *, psi: float = 0.0, z: float = -2.0,
               tol: float = 1e-12, max_iter: int = 50) -> Trim:
    """Hover trim: collective, cyclic, tail pitch, roll and pitch angles (and the flybar tilt) with every
    acceleration zero, by Newton's method on the averaged model (the rotating flybar has the same fixed point:
    beta = A cos xi + C sin xi). Stands: upright (phi = theta = 0, the rig carries the forces), collective
    from the free trim, cyclic and tail pitch zero the moments."""
    options = options or SimOptions()
    solve_opts = options.replace(flybar="averaged" if options.flybar != "none" else "none", stand="free",
                                 ground=False, beta_max_method="demod",
                                 inflow="uniform" if options.inflow == "dynamic" else options.inflow)
    pv = to_vector(p)
    x = zero_state(p.omega_rad_s)
    x[S["z"]] = z
    x[S["psi"]] = psi
    x[S["lambda_i"]] = 0.04
    k_static = p.k4_per_s2 / p.k6_per_s2
    relief = p.pitch_relief_rad_per_n
    # unknowns: delta_o, delta_phi, delta_theta, delta_psi, phi, theta, A, C, Omega (governor: droop under load)
    zv = np.array([math.radians(2.0), 0.0, 0.0, math.radians(4.0), 0.0, 0.0, 0.0, 0.0, p.omega_rad_s])
    use_ac = solve_opts.flybar == "averaged"
    gov = solve_opts.rotor == "governor"
    res_names = list(_TRIM_RESID[:6]) + (["fb_a", "fb_c"] if use_ac else []) + (["omega_rotor"] if gov else [])
    unknowns = [0, 1, 2, 3, 4, 5] + ([6, 7] if use_ac else []) + ([8] if gov else [])
    idx = [S[n] for n in res_names]

    def build(zv_):
        xx = x.copy()
        xx[S["phi"]], xx[S["theta"]] = zv_[4], zv_[5]
        xx[S["fb_a"]], xx[S["fb_c"]] = zv_[6], zv_[7]
        xx[S["theta_o"]] = k_static * zv_[0]
        xx[S["omega_rotor"]] = zv_[8]
        if relief != 0.0:
            # load-relieved linkage: solve g(theta_o) = theta_o - K4/K6 delta_o + k_r T(theta_o) = 0 (secant)
            def g(th):
                xx[S["theta_o"]] = th
                return th - k_static * zv_[0] + relief * derivative(pv, solve_opts, xx, zv_[:4])[1][O["thrust"]]
            a, b = k_static * zv_[0], k_static * zv_[0] * 0.9 - 1e-4
            ga, gb = g(a), g(b)
            for _ in range(60):
                if gb == ga or abs(gb) < 1e-16:
                    break
                a, b, ga = b, b - gb * (b - a) / (gb - ga), gb
                gb = g(b)
            xx[S["theta_o"]] = b
        return xx

    def resid(zv_):
        xx = build(zv_)
        xdot, out = derivative(pv, solve_opts, xx, zv_[:4])
        if solve_opts.inflow == "uniform":
            x[S["lambda_i"]] = out[O["lambda_total"]]   # warm start the inflow Newton
        return xdot[idx]

    nz = len(idx)
    r = resid(zv)
    for _ in range(max_iter):
        if np.max(np.abs(r)) < tol:
            break
        J = np.empty((nz, nz))
        for col, j in enumerate(unknowns):
            h = 1e-7 * max(1.0, abs(zv[j]))
            zp, zm = zv.copy(), zv.copy()
            zp[j] += h
            zm[j] -= h
            J[:, col] = (resid(zp) - resid(zm)) / (2 * h)
        zv[unknowns] += np.linalg.lstsq(J, -r, rcond=None)[0]
        r = resid(zv)
    if options.stand != "free":
        # upright on the rig; keep the free collective (the heave rig re-solves it for zero vertical
        # acceleration), re-solve cyclic and tail pitch for zero moments
        zv[4] = zv[5] = 0.0
        mom = [S["p"], S["q"], S["r"]] + ([S["fb_a"], S["fb_c"]] if use_ac else [])
        unk = [1, 2, 3] + ([6, 7] if use_ac else [])
        if options.stand == "heave":
            mom.append(S["vz"])
            unk.append(0)
        if gov:
            mom.append(S["omega_rotor"])
            unk.append(8)

        def resid2(sub):
            zz = zv.copy()
            zz[unk] = sub
            xdot, _ = derivative(pv, solve_opts, build(zz), zz[:4])
            return xdot[mom]

        sub = zv[unk].copy()
        for _ in range(max_iter):
            r2 = resid2(sub)
            if np.max(np.abs(r2)) < tol:
                break
            J = np.empty((len(unk), len(unk)))
            for j in range(len(unk)):
                h = 1e-7 * max(1.0, abs(sub[j]))
                sp, sm = sub.copy(), sub.copy()
                sp[j] += h
                sm[j] -= h
                J[:, j] = (resid2(sp) - resid2(sm)) / (2 * h)
            sub = sub + np.linalg.lstsq(J, -r2, rcond=None)[0]
        zv[unk] = sub
    xs = build(zv)
    xdot, out = derivative(pv, solve_opts, xs, zv[:4])
    xs[S["lambda_i"]] = out[O["lambda_total"]] if options.inflow in ("uniform", "dynamic") else 0.0
    if options.flybar == "rotating":
        # beta = A cos xi + C sin xi at xi = 0
        a, c = xs[S["fb_a"]], xs[S["fb_c"]]
        xs[S["beta"]], xs[S["beta_dot"]] = a, p.omega_rad_s * c
    if options.stand == "free" and options.ground and z > -p.skid_z_m:
        raise ValueError(f"hover_trim: z = {z} m puts the skids in the ground")
    acc = xdot[[S["vx"], S["vy"], S["vz"], S["p"], S["q"], S["r"]]]
    if options.stand != "free":
        acc = xdot[[S["vz"], S["p"], S["q"], S["r"]] if options.stand == "heave" else [S["p"], S["q"], S["r"]]]
    return Trim(delta=zv[:4].copy(), state=xs, thrust=float(out[O["thrust"]]), tail_thrust=float(out[O["tail_thrust"]]),
                residual=float(np.max(np.abs(acc))))
