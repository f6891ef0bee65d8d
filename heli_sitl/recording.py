"""Rerun recordings of a run: entity paths, the 3D helicopter, the default blueprint, buffered send_columns.

Any run (the SITL loop, replay, a mission) writes a ``.rrd`` file through one :class:`Recorder`::

    from heli_sitl.recording import Recorder
    with Recorder("run.rrd", params=p) as rec:
        rec.log(t_s, x, y, delta, extra={"rc/ch1_us": 1500.0})      # one step
        rec.log_block(t_s, x, y, delta, extra={"link/rx_bad": n})   # many steps at once

Samples are buffered in numpy and sent with ``send_columns``, one call per entity per block; a block is sent
when it spans ``block_s`` of sim time or ``block_wall_s`` of wall time (injected clock), whichever comes
first, so a run killed with SIGKILL loses at most about half a second. ``close()`` writes the file footer
(``rerun rrd verify`` passes). Only the ``sim_time`` timeline is written (no wall-clock ``log_time``), so the
same run gives the same data. See docs/recording.md for the entity table and the design.

rerun-sdk 0.41 (pinned: .rrd files are tied to the SDK version).
"""
from __future__ import annotations

import atexit
import math
import re
import time
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from heli_sitl.state import EULER, N_OUT, N_STATE, O, POS, RATES, S, VEL

try:  # the lead's vectorised conversion; the scalar one is the contract (docs/api.md)
    from heli_sitl.frames import quat_from_euler_array as _quat_wxyz
except ImportError:  # pragma: no cover - older frames.py
    from heli_sitl.frames import quat_from_euler as _q1

    def _quat_wxyz(euler: np.ndarray) -> np.ndarray:
        e = np.asarray(euler, dtype=float).reshape(-1, 3)
        return np.array([_q1(*row) for row in e]).reshape(np.shape(euler)[:-1] + (4,))

TIMELINE = "sim_time"

# --- entity paths --------------------------------------------------------------------------------------------
# scalar time series: path -> (series names, RGB colours). Colours are distinct on purpose: the viewer test finds
# each view's data on screen by its colour.
SERIES: dict[str, tuple[tuple[str, ...], tuple[tuple[int, int, int], ...]]] = {
    "state/position": (("x_m", "y_m", "z_m"), ((230, 60, 60), (60, 200, 60), (70, 110, 255))),
    "state/velocity": (("vx_m_s", "vy_m_s", "vz_m_s"), ((255, 130, 130), (140, 255, 140), (140, 170, 255))),
    "state/euler": (("phi_rad", "theta_rad", "psi_rad"), ((255, 80, 40), (40, 220, 120), (60, 140, 255))),
    "state/quaternion": (("w", "x", "y", "z"), ((200, 200, 200), (255, 80, 40), (40, 220, 120), (60, 140, 255))),
    "state/rates": (("p_rad_s", "q_rad_s", "r_rad_s"), ((255, 170, 0), (0, 200, 200), (200, 90, 255))),
    "flybar/beta": (("beta_rad",), ((120, 120, 120),)),
    "flybar/beta_max": (("beta_max_rad",), ((255, 0, 220),)),
    "flybar/xi_max": (("xi_max_rad",), ((180, 140, 60),)),
    "flybar/a": (("a_rad",), ((0, 230, 255),)),
    "flybar/c": (("c_rad",), ((255, 230, 0),)),
    "rotor/theta_o": (("theta_o_rad",), ((255, 255, 255),)),
    "rotor/thrust": (("thrust_n",), ((255, 140, 0),)),
    "rotor/tail_thrust": (("tail_thrust_n",), ((0, 160, 255),)),
    "rotor/moments": (("m_phi_n_m", "m_theta_n_m", "m_psi_n_m"), ((255, 60, 120), (60, 255, 160), (120, 120, 255))),
    "rotor/omega": (("omega_rad_s",), ((170, 255, 0),)),
    "commands/delta_o": (("delta_o_rad",), ((255, 100, 0),)),
    "commands/delta_phi": (("delta_phi_m",), ((0, 190, 255),)),
    "commands/delta_theta": (("delta_theta_m",), ((120, 255, 0),)),
    "commands/delta_psi": (("delta_psi_rad",), ((230, 0, 255),)),
}
HELI = "world/heli"            # Transform3D: translation = CG position NED, quaternion = R_IB
ROTOR = "world/heli/rotor"     # Transform3D: hub above the CG, tilted by the flybar tip-path plane
RESERVED = frozenset(SERIES) | {"world", "meta"}

# the default blueprint: view name -> contents (one time-series view each), in screen order
CORE_VIEWS: dict[str, tuple[str, ...]] = {
    "attitude": ("/state/euler",),
    "rates": ("/state/rates",),
    "position": ("/state/position",),
    "velocity": ("/state/velocity",),
    "flybar": ("/flybar/**",),                      # xi_max (0..2 pi) is there but hidden: click its legend entry
    "commands": ("/commands/delta_o", "/commands/delta_psi", "/rotor/theta_o"),   # rad
    "cyclic": ("/commands/delta_phi", "/commands/delta_theta"),                     # m of swashplate travel
    "thrust": ("/rotor/thrust", "/rotor/tail_thrust"),
    "moments": ("/rotor/moments",),
}
HIDDEN = {"flybar/xi_max"}   # series logged but not shown by default (their scale would flatten the others)
VIEW_3D = "3D"
BODY_COLOR = (40, 170, 255)
ROTOR_COLOR = (255, 200, 0)

_EXTRA_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z0-9_.\-]+)+$")


# colours of extra channels: a fixed palette, picked by a stable hash of the name (same name, same colour)
EXTRA_PALETTE = ((255, 99, 71), (50, 205, 50), (30, 144, 255), (255, 215, 0), (218, 112, 214), (0, 206, 209),
                 (255, 140, 0), (154, 205, 50), (100, 149, 237), (255, 105, 180), (60, 179, 113), (210, 180, 140))


def extra_color(name: str) -> tuple[int, int, int]:
    """The series colour of an extra channel (stable across runs: crc32 of the name picks the palette entry)."""
    return EXTRA_PALETTE[zlib.crc32(name.encode()) % len(EXTRA_PALETTE)]


def extra_group(name: str) -> str:
    """The blueprint group (view) of an extra channel: its first path component ('rc/ch1_us' -> 'rc')."""
    return name.split("/", 1)[0]


def default_blueprint(extra_channels=()) -> rrb.Blueprint:
    """The recording's default layout: the 3D helicopter on the left, a grid of time-series views on the right.

    One view per entry of CORE_VIEWS, plus one per group of the extra channels (names like 'rc/ch1_us', or bare
    group names 'rc'): rc, sensors, actuators, link, ... An extra channel under one of the recorder's own
    groups ('commands/throttle') goes to a view named 'commands+' that shows just the extra channels."""
    own = {path.split("/", 1)[0] for path in SERIES}
    groups: dict[str, list[str]] = {}
    for name in extra_channels:
        groups.setdefault(extra_group(name), []).append(name)
    series = [rrb.TimeSeriesView(name=name, origin="/", contents=list(contents))
              for name, contents in CORE_VIEWS.items()]
    for g in sorted(groups):
        if g in own:
            paths = sorted({f"/{n}" for n in groups[g] if "/" in n})
            if paths:
                series.append(rrb.TimeSeriesView(name=f"{g}+", origin="/", contents=paths))
        else:
            series.append(rrb.TimeSeriesView(name=g, origin="/", contents=[f"/{g}/**"]))
    view3d = rrb.Spatial3DView(
        name=VIEW_3D, origin="/world", line_grid=rrb.LineGrid3D(visible=True, spacing=0.5),
        # an orbital camera that follows the helicopter (an explicit eye position would stop the tracking)
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, tracking_entity="/" + HELI))
    return rrb.Blueprint(
        rrb.Horizontal(view3d, rrb.Grid(*series, grid_columns=2), column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
        auto_views=False, auto_layout=False,
    )


def _ring(radius: float, n: int = 48, plane: str = "xy", centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    c, s = radius * np.cos(a), radius * np.sin(a)
    z = np.zeros_like(a)
    pts = np.stack([c, s, z], axis=1) if plane == "xy" else np.stack([c, z, s], axis=1)
    return pts + np.asarray(centre)


class RecordingError(ValueError):
    """Input the recorder cannot use; the message names the argument, its expected shape and what came."""


class Recorder:
    """Writes one run to a .rrd file through an explicit ``rr.RecordingStream`` (safe to use twice per process).

    path: the .rrd file (its folder must exist). app_id, recording_id: Rerun's store ids (recording_id None: a
    fresh random one). block_s: sim time per send block, s. params: HeliParams for the 3D geometry (rotor radius,
    tail boom, skids; default: params/ikarus_eco.toml). block_wall_s: the most wall time a sample waits in the
    buffer, s. clock: wall clock in seconds (injected; default time.monotonic). tilt_gain: magnification of the
    flybar tilt drawn in 3D (the series are never scaled). sends_per_log: log() sends a finished block's
    entities this many per call (about 25 send_columns spread over a few frames instead of one frame taking
    a few ms); 0 sends a block at once. log_block, flush and close always send everything.
    """

    def __init__(self, path, app_id: str = "heli_sitl", recording_id: str | None = None, block_s: float = 0.25,
                 params=None, *, block_wall_s: float = 0.25, clock: Callable[[], float] = time.monotonic,
                 tilt_gain: float = 5.0, sends_per_log: int = 2):
        if not (block_s > 0 and math.isfinite(block_s)):
            raise RecordingError(f"Recorder: block_s must be a positive number of seconds, got {block_s!r}")
        if not (block_wall_s > 0 and math.isfinite(block_wall_s)):
            raise RecordingError(f"Recorder: block_wall_s must be a positive number of seconds, got {block_wall_s!r}")
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise RecordingError(f"Recorder: folder of {str(self.path)!r} does not exist")
        if params is None:
            from heli_sitl.params import load_params
            params = load_params()
        self.params = params
        self.block_s = float(block_s)
        self.block_wall_s = float(block_wall_s)
        self.tilt_gain = float(tilt_gain)
        self.sends_per_log = max(0, int(sends_per_log))
        self._jobs: list = []
        self._clock = clock
        self._stream = rr.RecordingStream(app_id, recording_id=recording_id)
        self._stream.set_log_time_enabled(False)
        self._stream.set_log_tick_enabled(False)
        self._stream.save(str(self.path))
        self._closed = False
        self._blueprint_groups: set[str] | None = None   # None: blueprint not sent yet
        self.extra_groups: set[str] = set()
        self.rows_sent = 0
        self.blocks_sent = 0
        # buffers
        self._cap = 0
        self._n = 0
        self._t = self._x = self._y = self._d = None
        self._grow(256)
        self._extra: dict[str, tuple[list, list]] = {}
        self._block_t0: float | None = None
        self._block_wall0: float | None = None
        self._log_static()
        atexit.register(self.close)  # a run that forgets close() still gets its last block and the footer

    # --- public ---------------------------------------------------------------------------------------------
    def log(self, t_s: float, x, y, delta, extra: Mapping[str, float] | None = None) -> None:
        """One step. t_s: sim time s; x (N_STATE,) state; y (N_OUT,) outputs (heli_sitl/state.py); delta (4,)
        [delta_o rad, delta_phi m, delta_theta m, delta_psi rad]; extra: channel name -> float (NaN: no sample)."""
        if self._closed:
            raise RecordingError(f"Recorder({self.path}): log() after close()")
        t = float(t_s)
        if not math.isfinite(t):
            raise RecordingError(f"Recorder.log: t_s must be finite, got {t_s!r}")
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        d = np.asarray(delta, dtype=float)
        if x.shape != (N_STATE,) or y.shape != (N_OUT,) or d.shape != (4,):
            raise RecordingError(f"Recorder.log: expected x ({N_STATE},), y ({N_OUT},), delta (4,); "
                                 f"got {x.shape}, {y.shape}, {d.shape}")
        ex = []
        if extra:
            for name, v in extra.items():
                try:
                    v = float(v)
                except (TypeError, ValueError):
                    raise RecordingError(f"Recorder.log: extra[{name!r}] must be a number, got {v!r}") from None
                if v == v:  # not NaN
                    ex.append((self._extra_buf(name), v))
        if self._n == self._cap:
            self._grow(2 * self._cap)
        i = self._n
        self._t[i] = t
        self._x[i] = x
        self._y[i] = y
        self._d[i] = d
        self._n = i + 1
        for (bt, bv), v in ex:
            bt.append(t)
            bv.append(v)
        self._after_append(t, None, self.sends_per_log or None)

    def log_block(self, t_s, x, y, delta, extra: Mapping[str, np.ndarray] | None = None) -> None:
        """Many steps: t_s (N,), x (N, N_STATE), y (N, N_OUT), delta (N, 4), extra: name -> (N,) (NaN: no sample)."""
        if self._closed:
            raise RecordingError(f"Recorder({self.path}): log_block() after close()")
        t = np.asarray(t_s, dtype=float).reshape(-1)
        n = t.shape[0]
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        d = np.asarray(delta, dtype=float)
        if x.shape != (n, N_STATE) or y.shape != (n, N_OUT) or d.shape != (n, 4):
            raise RecordingError(f"Recorder.log_block: with t_s ({n},) expected x ({n}, {N_STATE}), y ({n}, {N_OUT}),"
                                 f" delta ({n}, 4); got {x.shape}, {y.shape}, {d.shape}")
        if not np.all(np.isfinite(t)):
            raise RecordingError(f"Recorder.log_block: t_s has {int(np.sum(~np.isfinite(t)))} non-finite values")
        if n == 0:
            return
        ex = {}
        for name, v in (extra or {}).items():
            try:
                v = np.asarray(v, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise RecordingError(f"Recorder.log_block: extra[{name!r}] must be numbers") from None
            if v.shape != (n,):
                raise RecordingError(f"Recorder.log_block: extra[{name!r}] has shape {v.shape}, expected ({n},)")
            ex[name] = v
        need = self._n + n
        if need > self._cap:
            self._grow(max(need, 2 * self._cap))
        sl = slice(self._n, need)
        self._t[sl] = t
        self._x[sl] = x
        self._y[sl] = y
        self._d[sl] = d
        self._n = need
        for name, v in ex.items():
            keep = ~np.isnan(v)
            bt, bv = self._extra_buf(name)
            bt.extend(t[keep].tolist())
            bv.extend(v[keep].tolist())
        self._after_append(float(t[-1]), float(t[0]))

    def flush(self) -> None:
        """Send what is buffered now (one send_columns per entity) and wait until it is in the file."""
        self._send()
        self._stream.flush()

    def close(self) -> None:
        """Send the rest and close the file (writes the footer). Safe to call twice."""
        if self._closed:
            return
        self._send()
        if self._blueprint_groups is None:
            self._send_blueprint()
        self._stream.flush()
        self._stream.disconnect()
        self._closed = True
        atexit.unregister(self.close)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def recording_id(self) -> str:
        return self._stream.get_recording_id()

    # --- buffering ------------------------------------------------------------------------------------------
    def _grow(self, cap: int) -> None:
        def g(a, shape):
            b = np.empty(shape)
            if a is not None:
                b[: self._n] = a[: self._n]
            return b
        self._t = g(self._t, (cap,))
        self._x = g(self._x, (cap, N_STATE))
        self._y = g(self._y, (cap, N_OUT))
        self._d = g(self._d, (cap, 4))
        self._cap = cap

    def declare(self, name: str) -> None:
        """Make an extra channel known before its first sample, so the default blueprint (sent with the first
        block) has a view for its group even when samples start later (e.g. actuators before the autopilot's
        first answer). Raises RecordingError for an unusable name."""
        self._extra_buf(name)

    def _extra_buf(self, name: str) -> tuple[list, list]:
        buf = self._extra.get(name)
        if buf is None:
            if not isinstance(name, str) or not _EXTRA_NAME.match(name) or name in RESERVED \
                    or name.split("/", 1)[0] == "world":
                raise RecordingError(
                    f"Recorder: extra channel name {name!r} is not usable: it must look like 'group/name' "
                    f"(letters, digits, _ . -), e.g. 'rc/ch1_us', and not be one of the recorder's own paths")
            buf = self._extra[name] = ([], [])
            self.extra_groups.add(extra_group(name))
            self._stream.log(name, rr.SeriesLines(names=[name.split("/", 1)[1]], colors=[extra_color(name)]),
                             static=True)
        return buf

    def _after_append(self, t_last: float, t_first: float | None = None, spread: int | None = None) -> None:
        if self._jobs:
            self._run_jobs(spread)
        now = self._clock()
        if self._block_t0 is None:
            self._block_t0 = t_last if t_first is None else t_first
            self._block_wall0 = now
        if t_last - self._block_t0 >= self.block_s or now - self._block_wall0 >= self.block_wall_s:
            self._send(spread)

    # --- sending --------------------------------------------------------------------------------------------
    def _send(self, spread: int | None = None) -> None:
        """Turn the buffer into send jobs (copies: the buffer is reused at once) and run them: all of them, or
        `spread` now and the rest `spread` per later log() call (the block's cost spread over a few frames)."""
        self._run_jobs(None)  # a previous block's leftovers go first: time order per entity
        n = self._n
        if n == 0 and not any(b[0] for b in self._extra.values()):
            return
        if self._blueprint_groups is None:
            self._send_blueprint()
        jobs = self._jobs
        if n:
            t = self._t[:n].copy()
            x = self._x[:n].copy()
            y = self._y[:n].copy()
            d = self._d[:n].copy()
            idx = [rr.TimeColumn(TIMELINE, duration=t)]
            q_ib = _quat_wxyz(x[:, EULER])
            # 3D: the body pose, and the rotor disc tilted like the flybar tip-path plane (section 3.6: the
            # moments go with -A = -beta_max cos xi_max about x_B and -C about y_B)
            g = self.tilt_gain
            tilt = np.zeros((n, 3))
            tilt[:, 0] = -g * y[:, O["fb_a_used"]]
            tilt[:, 1] = -g * y[:, O["fb_c_used"]]
            q_r = _quat_wxyz(tilt)
            hub = np.tile([-self.params.l_r_m, 0.0, -self.params.h_r_m], (n, 1))
            jobs.append((HELI, idx, "T", x[:, POS], q_ib[:, [1, 2, 3, 0]]))
            jobs.append((ROTOR, idx, "T", hub, q_r[:, [1, 2, 3, 0]]))
            cols = {
                "flybar/beta_max": y[:, O["beta_max"]], "flybar/a": y[:, O["fb_a_used"]], "flybar/c": y[:, O["fb_c_used"]],
                "flybar/xi_max": y[:, O["xi_max"]], "flybar/beta": x[:, S["beta"]],
                "state/position": x[:, POS], "state/velocity": x[:, VEL], "state/euler": x[:, EULER],
                "state/quaternion": q_ib, "state/rates": x[:, RATES],
                "rotor/theta_o": y[:, O["theta_o_used"]], "rotor/thrust": y[:, O["thrust"]],
                "rotor/tail_thrust": y[:, O["tail_thrust"]],
                "rotor/moments": y[:, [O["m_phi"], O["m_theta"], O["m_psi"]]],
                "rotor/omega": x[:, S["omega_rotor"]],
                "commands/delta_o": d[:, 0], "commands/delta_phi": d[:, 1],
                "commands/delta_theta": d[:, 2], "commands/delta_psi": d[:, 3],
            }
            jobs.extend((path, idx, "S", v, None) for path, v in cols.items())
            self.rows_sent += n
        for name, (bt, bv) in self._extra.items():
            if bt:
                jobs.append((name, [rr.TimeColumn(TIMELINE, duration=np.asarray(bt))], "S", np.asarray(bv), None))
                bt.clear()
                bv.clear()
        self.blocks_sent += 1
        self._n = 0
        self._block_t0 = None
        self._block_wall0 = None
        self._run_jobs(spread)

    def _run_jobs(self, k: int | None) -> None:
        jobs, st = self._jobs, self._stream
        m = len(jobs) if k is None else min(k, len(jobs))
        for path, idx, kind, a, b in jobs[:m]:
            if kind == "S":
                st.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=a))
            else:
                st.send_columns(path, indexes=idx, columns=rr.Transform3D.columns(translation=a, quaternion=b))
        del jobs[:m]

    def _send_blueprint(self) -> None:
        self._blueprint_groups = set(self.extra_groups)
        self._stream.send_blueprint(default_blueprint(list(self._extra)), make_active=True, make_default=True)

    def _log_static(self) -> None:
        st = self._stream
        p = self.params
        st.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        for path, (names, colors) in SERIES.items():
            st.log(path, rr.SeriesLines(names=list(names), colors=list(colors),
                                        visible_series=[path not in HIDDEN] * len(names)), static=True)
        # body (FRD, relative to the CG): fuselage box, tail boom, tail rotor, skids. Sizes not in the paper
        # are drawing choices; rotor radius, L_T, hub height and skid points come from the params.
        st.log("world/heli/body", rr.Boxes3D(centers=[[0.02, 0.0, 0.0]], half_sizes=[[0.22, 0.07, 0.09]],
                                             colors=[BODY_COLOR], fill_mode="solid"), static=True)
        zt = -0.04
        tail = [np.array([[-0.2, 0.0, zt], [-p.l_t_m, 0.0, zt]]),
                _ring(0.09, plane="xz", centre=(-p.l_t_m, 0.04, zt))]
        st.log("world/heli/tail", rr.LineStrips3D(tail, colors=[BODY_COLOR], radii=[0.012]), static=True)
        sx, sy, sz = p.skid_x_m, p.skid_y_m, p.skid_z_m
        skids = []
        for side in (-1.0, 1.0):
            skids.append(np.array([[-sx - 0.06, side * sy, sz], [sx + 0.08, side * sy, sz]]))
            for fx in (-sx, sx):
                skids.append(np.array([[fx, side * sy, sz], [fx, side * 0.05, 0.08]]))
        st.log("world/heli/skids", rr.LineStrips3D(skids, colors=[(200, 200, 200)], radii=[0.008]), static=True)
        st.log("world/heli/mast", rr.LineStrips3D([np.array([[-p.l_r_m, 0.0, 0.0], [-p.l_r_m, 0.0, -p.h_r_m]])],
                                                  colors=[(200, 200, 200)], radii=[0.01]), static=True)
        r = p.r_m
        disc = [_ring(r), np.array([[-r, 0, 0], [r, 0, 0]]), np.array([[0, -r, 0], [0, r, 0]])]
        st.log("world/heli/rotor/disc", rr.LineStrips3D(disc, colors=[ROTOR_COLOR], radii=[0.008]), static=True)
        fb = [_ring(p.r2_m, n=32), np.array([[0, -p.r2_m, 0], [0, p.r2_m, 0]])]
        st.log("world/heli/rotor/flybar", rr.LineStrips3D(fb, colors=[(255, 90, 0)], radii=[0.01]), static=True)
        text = p.to_toml() if hasattr(p, "to_toml") else repr(p)
        st.log("meta/params", rr.TextDocument(text), static=True)
        st.log("meta/recorder", rr.TextDocument(
            f"block_s = {self.block_s}\nblock_wall_s = {self.block_wall_s}\ntilt_gain = {self.tilt_gain}\n"
            "3D rotor disc: tilted by -tilt_gain*A about x_B and -tilt_gain*C about y_B (A, C of the flybar)\n"),
            static=True)
