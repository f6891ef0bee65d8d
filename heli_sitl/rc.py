"""RC channels: PWM (us) <-> normalised sticks <-> the four commands delta, through an RC map file.

Kim & Tilbury (2004) section 3.2: the four model inputs are the four stick positions of the radio. Mode 2
(the paper's): left stick throttle/collective (up/down) and yaw (left/right), right stick pitch cyclic
(up/down) and roll cyclic (left/right). Mode 1 swaps the up/down axes (left: pitch, right: throttle).

Data flow:  pwm_us (16,) --endpoints, reverse--> sticks (roll, pitch, throttle, yaw)
            --expo, throws, curves--> delta = (delta_o rad, delta_phi m, delta_theta m, delta_psi rad), throttle

Stick conventions (after endpoints and reverse): roll +1 = stick right, pitch +1 = stick forward (away from
the pilot), yaw +1 = stick right, throttle 0 = bottom .. 1 = top. Sign convention of delta (docs/api.md):
right roll stick -> delta_phi > 0 (rolls right); pitch stick forward -> nose down -> delta_theta < 0;
right yaw stick -> delta_psi above its centre (yaws right); throttle stick up -> more collective.

Map file (params/rc/*.toml, format "heli-rc-map/1"); unknown or missing keys are errors naming file and key:

    [meta]     format = "heli-rc-map/1", name = "..."
    [layout]   mode = 1 | 2, order = "AETR"  (letter i = function of channel i+1: A roll, E pitch, T throttle,
               R yaw, "-" unused; 4..16 letters)
    [roll] [pitch] [yaw]   min_us, trim_us, max_us, reverse, expo (0 <= expo < 1; out = (1-e) s + e s^3)
    [throttle] min_us, max_us, reverse
    [throws]   delta_phi_max_m, delta_theta_max_m, delta_psi_deg = [full left, centre, full right]
    [curves]   collective_deg = [N >= 2 points, strictly increasing, equally spaced over throttle 0..1]
               throttle = [N >= 2 points in 0..1, equally spaced over the throttle stick 0..1]

Bad input never raises: a finite PWM outside 800-2200 us is clamped to the channel endpoint and counted;
a NaN/inf or missing channel is rejected (the channel keeps its last good value) and counted.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from heli_sitl.basics import DEG, interpolate_n, invert_curve, is_finite_number
from heli_sitl.limits import clamp_counted
from heli_sitl.resources import data_path, find

FUNCTIONS = ("roll", "pitch", "throttle", "yaw")   # order of RcResult.sticks
LETTERS = {"A": "roll", "E": "pitch", "T": "throttle", "R": "yaw"}
N_CHANNELS = 16
PWM_VALID_MIN_US = 800.0
PWM_VALID_MAX_US = 2200.0
UNUSED_CHANNEL_US = 1500.0   # what delta_to_pwm writes on channels the map does not use
FORMAT = "heli-rc-map/1"

# physical stick axes -> function, per transmitter mode (section 3.2: mode 2 is the paper's "type II")
STICK_LAYOUTS = {
    1: {"left_x": "yaw", "left_y": "pitch", "right_x": "roll", "right_y": "throttle"},
    2: {"left_x": "yaw", "left_y": "throttle", "right_x": "roll", "right_y": "pitch"},
}

DEFAULT_DIR = data_path("params/rc")


class RcMapError(ValueError):
    """An RC map file that cannot be used; the message names the file and the key."""


@dataclasses.dataclass(frozen=True)
class AxisCal:
    """Endpoints of one channel (us); trim only matters for the centred axes (roll, pitch, yaw)."""
    min_us: float
    trim_us: float
    max_us: float
    reverse: bool
    expo: float = 0.0


@dataclasses.dataclass(frozen=True)
class RcResult:
    """One decoded RC frame.

    delta: (4,) [delta_o rad, delta_phi m, delta_theta m, delta_psi rad]; throttle: 0..1 (motor/governor
    target); sticks: (4,) normalised (roll, pitch, throttle, yaw) as in FUNCTIONS, before expo;
    ok: no channel was rejected in this frame; clamped / rejected: counts in this frame.
    """
    delta: np.ndarray
    throttle: float
    sticks: np.ndarray
    ok: bool
    clamped: int
    rejected: int


# ---------------------------------------------------------------------------------------------------------
# pure helpers (each has an exact inverse)
# ---------------------------------------------------------------------------------------------------------
def expo_apply(s: float, e: float) -> float:
    """RC expo: out = (1 - e) s + e s^3, monotonic for 0 <= e < 1."""
    return (1.0 - e) * s + e * s * s * s


def expo_invert(out: float, e: float) -> float:
    """Inverse of expo_apply: the one real root of e s^3 + (1 - e) s - out = 0 (Cardano), Newton-polished."""
    if e == 0.0:
        return out
    if e < 1e-3:                       # nearly linear: Cardano cancels badly, Newton from s = out converges
        s = out
        for _ in range(4):
            s -= (expo_apply(s, e) - out) / ((1.0 - e) + 3.0 * e * s * s)
        return s
    p = (1.0 - e) / e
    q = -out / e
    disc = math.sqrt(q * q / 4.0 + p * p * p / 27.0)
    s = math.copysign(abs(-q / 2 + disc) ** (1 / 3), -q / 2 + disc) + \
        math.copysign(abs(-q / 2 - disc) ** (1 / 3), -q / 2 - disc)
    for _ in range(2):
        f = expo_apply(s, e) - out
        s -= f / ((1.0 - e) + 3.0 * e * s * s)
    return s


def _centred_norm(us: float, cal: AxisCal) -> float:
    """PWM -> -1..1 around trim (piecewise linear, so asymmetric endpoints are exact), then reverse."""
    if us >= cal.trim_us:
        s = (us - cal.trim_us) / (cal.max_us - cal.trim_us)
    else:
        s = (us - cal.trim_us) / (cal.trim_us - cal.min_us)
    s = min(max(s, -1.0), 1.0)
    return -s if cal.reverse else s


def _centred_pwm(s: float, cal: AxisCal) -> float:
    s = -s if cal.reverse else s
    return cal.trim_us + s * ((cal.max_us - cal.trim_us) if s >= 0 else (cal.trim_us - cal.min_us))


def _throttle_norm(us: float, cal: AxisCal) -> float:
    t = (us - cal.min_us) / (cal.max_us - cal.min_us)
    t = min(max(t, 0.0), 1.0)
    return 1.0 - t if cal.reverse else t


def _throttle_pwm(t: float, cal: AxisCal) -> float:
    t = 1.0 - t if cal.reverse else t
    return cal.min_us + t * (cal.max_us - cal.min_us)


# ---------------------------------------------------------------------------------------------------------
class RcMap:
    """A loaded RC map. `pwm_to_delta` keeps the last good value of each mapped channel (state), so a
    rejected channel holds; `reset()` returns every channel to neutral (centred sticks, throttle bottom)."""

    def __init__(self, *, name: str, mode: int, channels: dict[str, int], axes: dict[str, AxisCal],
                 delta_phi_max_m: float, delta_theta_max_m: float, delta_psi_rad: Sequence[float],
                 collective_rad: Sequence[float], throttle_curve: Sequence[float], source: str = "<code>"):
        self.name = name
        self.mode = int(mode)
        self.channels = dict(channels)          # function -> 0-based channel index
        self.axes = dict(axes)                  # function -> AxisCal
        self.delta_phi_max_m = float(delta_phi_max_m)
        self.delta_theta_max_m = float(delta_theta_max_m)
        self.delta_psi_rad = np.array(delta_psi_rad, dtype=float)       # (3,) left, centre, right
        self.collective_rad = np.array(collective_rad, dtype=float)     # (N,)
        self.throttle_curve = np.array(throttle_curve, dtype=float)     # (N,)
        self.source = source
        self._last_us = np.empty(4)
        self.reset()

    # -- state ------------------------------------------------------------------------------------------
    def neutral_pwm(self) -> np.ndarray:
        """(4,) PWM per function (FUNCTIONS order): trims, throttle stick at the bottom."""
        return np.array([self.axes["roll"].trim_us, self.axes["pitch"].trim_us,
                         _throttle_pwm(0.0, self.axes["throttle"]), self.axes["yaw"].trim_us])

    def reset(self) -> None:
        self._last_us[:] = self.neutral_pwm()

    # -- sticks <-> delta --------------------------------------------------------------------------------
    def sticks_to_delta(self, sticks) -> tuple[np.ndarray, float]:
        """(roll, pitch, throttle, yaw) normalised sticks -> (delta (4,), throttle 0..1)."""
        roll, pitch, thr, yaw = (float(v) for v in sticks)
        r = expo_apply(roll, self.axes["roll"].expo)
        p = expo_apply(pitch, self.axes["pitch"].expo)
        y = expo_apply(yaw, self.axes["yaw"].expo)
        lo, mid, hi = self.delta_psi_rad
        delta = np.array([
            interpolate_n(thr, self.collective_rad),
            r * self.delta_phi_max_m,                  # right stick -> rolls right
            -p * self.delta_theta_max_m,               # stick forward -> nose down -> delta_theta < 0
            mid + y * ((hi - mid) if y >= 0 else (mid - lo)),
        ])
        return delta, interpolate_n(thr, self.throttle_curve)

    def delta_to_sticks(self, delta) -> np.ndarray:
        """Inverse of sticks_to_delta (delta outside the throws is clamped to them)."""
        d_o, d_phi, d_theta, d_psi = (float(v) for v in delta)
        lo, mid, hi = self.delta_psi_rad
        y = (d_psi - mid) / ((hi - mid) if d_psi >= mid else (mid - lo))
        r = min(max(d_phi / self.delta_phi_max_m, -1.0), 1.0)
        p = min(max(-d_theta / self.delta_theta_max_m, -1.0), 1.0)
        y = min(max(y, -1.0), 1.0)
        return np.array([expo_invert(r, self.axes["roll"].expo), expo_invert(p, self.axes["pitch"].expo),
                         invert_curve(d_o, self.collective_rad), expo_invert(y, self.axes["yaw"].expo)])

    # -- PWM <-> sticks ----------------------------------------------------------------------------------
    def pwm_to_sticks(self, pwm_func_us) -> np.ndarray:
        """(4,) PWM in FUNCTIONS order (already validated) -> normalised sticks."""
        a = self.axes
        return np.array([_centred_norm(pwm_func_us[0], a["roll"]), _centred_norm(pwm_func_us[1], a["pitch"]),
                         _throttle_norm(pwm_func_us[2], a["throttle"]), _centred_norm(pwm_func_us[3], a["yaw"])])

    def sticks_to_pwm(self, sticks) -> np.ndarray:
        """Normalised sticks (FUNCTIONS order) -> (16,) channel PWM (unused channels at 1500 us)."""
        a = self.axes
        s = [min(max(float(v), lo), 1.0) for v, lo in zip(sticks, (-1.0, -1.0, 0.0, -1.0))]
        per_func = (_centred_pwm(s[0], a["roll"]), _centred_pwm(s[1], a["pitch"]),
                    _throttle_pwm(s[2], a["throttle"]), _centred_pwm(s[3], a["yaw"]))
        out = np.full(N_CHANNELS, UNUSED_CHANNEL_US)
        for f, us in zip(FUNCTIONS, per_func):
            out[self.channels[f]] = us
        return out

    # -- physical sticks (joystick / gamepad axes) ------------------------------------------------------
    def physical_to_sticks(self, left_x: float, left_y: float, right_x: float, right_y: float) -> np.ndarray:
        """Physical stick axes in -1..1 (x right, y up/forward) -> sticks by this map's mode (1 or 2)."""
        axes = {"left_x": left_x, "left_y": left_y, "right_x": right_x, "right_y": right_y}
        by_func = {f: axes[a] for a, f in STICK_LAYOUTS[self.mode].items()}
        return np.array([by_func["roll"], by_func["pitch"], 0.5 * (by_func["throttle"] + 1.0), by_func["yaw"]])

    def sticks_to_physical(self, sticks) -> dict[str, float]:
        """Inverse of physical_to_sticks."""
        by_func = {"roll": sticks[0], "pitch": sticks[1], "throttle": 2.0 * sticks[2] - 1.0, "yaw": sticks[3]}
        return {a: float(by_func[f]) for a, f in STICK_LAYOUTS[self.mode].items()}

    # -- the two public directions ----------------------------------------------------------------------
    def pwm_to_delta(self, pwm_us) -> RcResult:
        """Channel PWM (us; a sequence of up to 16 values, channel 1 first) -> RcResult. Never raises."""
        try:
            values = list(pwm_us) if pwm_us is not None else []
        except TypeError:
            values = []
        n = len(values)
        raw = [values[self.channels[f]] if self.channels[f] < n else None for f in FUNCTIONS]
        # the range policy shared with the PX4 and ArduPilot paths (heli_sitl.limits): 800..2200 us is what a
        # receiver decodes; beyond it the channel saturates (at its endpoint: the same stick) and is counted
        vals, clamped, rejected = clamp_counted(raw, PWM_VALID_MIN_US, PWM_VALID_MAX_US)
        for k, v in enumerate(vals):
            if v == v:                              # a NaN (rejected) keeps self._last_us[k]
                self._last_us[k] = v
        sticks = self.pwm_to_sticks(self._last_us)
        delta, throttle = self.sticks_to_delta(sticks)
        return RcResult(delta=delta, throttle=throttle, sticks=sticks, ok=rejected == 0,
                        clamped=clamped, rejected=rejected)

    def delta_to_pwm(self, delta, throttle: float = 1.0) -> np.ndarray:
        """Exact inverse of pwm_to_delta for delta within the throws: -> (16,) PWM (us).

        The throttle stick is recovered from delta_o through the (strictly increasing) collective curve, so
        the throttle it implies is throttle_curve(stick); the `throttle` argument is accepted for symmetry
        with the other mappings and does not change the result.
        """
        del throttle
        return self.sticks_to_pwm(self.delta_to_sticks(delta))


# ---------------------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------------------
_SECTIONS = {
    "meta": {"format", "name"},
    "layout": {"mode", "order"},
    "roll": {"min_us", "trim_us", "max_us", "reverse", "expo"},
    "pitch": {"min_us", "trim_us", "max_us", "reverse", "expo"},
    "yaw": {"min_us", "trim_us", "max_us", "reverse", "expo"},
    "throttle": {"min_us", "max_us", "reverse"},
    "throws": {"delta_phi_max_m", "delta_theta_max_m", "delta_psi_deg"},
    "curves": {"collective_deg", "throttle"},
}


def _num(src: str, key: str, v) -> float:
    if not is_finite_number(v):
        raise RcMapError(f"{src}: key '{key}' must be a finite number, got {v!r}")
    return float(v)


def _num_list(src: str, key: str, v, n_min: int, n_max: int) -> np.ndarray:
    if not isinstance(v, list) or not (n_min <= len(v) <= n_max):
        raise RcMapError(f"{src}: key '{key}' must be a list of {n_min}..{n_max} numbers, got {v!r}")
    return np.array([_num(src, f"{key}[{i}]", x) for i, x in enumerate(v)])


def rc_map_from_mapping(data: dict, source: str = "<mapping>") -> RcMap:
    """Validate a parsed RC map (TOML tables) and build the RcMap."""
    src = source
    if not isinstance(data, dict):
        raise RcMapError(f"{src}: top level must be a table")
    for sec, keys in _SECTIONS.items():
        if sec not in data:
            raise RcMapError(f"{src}: missing section '[{sec}]'")
        if not isinstance(data[sec], dict):
            raise RcMapError(f"{src}: '{sec}' must be a table")
        for k in data[sec]:
            if k not in keys:
                raise RcMapError(f"{src}: unknown key '{sec}.{k}' (known: {', '.join(sorted(keys))})")
        need = keys - {"name"} if sec == "meta" else keys
        for k in sorted(need):
            if k not in data[sec]:
                raise RcMapError(f"{src}: missing key '{sec}.{k}'")
    for sec in data:
        if sec not in _SECTIONS:
            raise RcMapError(f"{src}: unknown section '[{sec}]' (known: {', '.join(_SECTIONS)})")
    if data["meta"]["format"] != FORMAT:
        raise RcMapError(f"{src}: key 'meta.format' must be '{FORMAT}', got {data['meta']['format']!r}")

    lay = data["layout"]
    mode = lay["mode"]
    if isinstance(mode, bool) or mode not in STICK_LAYOUTS:
        raise RcMapError(f"{src}: key 'layout.mode' must be 1 or 2, got {mode!r}")
    order = lay["order"]
    if not isinstance(order, str) or not (4 <= len(order) <= N_CHANNELS) \
            or sorted(c for c in order.upper() if c != "-") != sorted(LETTERS):
        raise RcMapError(f"{src}: key 'layout.order' must hold each of A, E, T, R once (and '-' for unused "
                         f"channels), 4..16 letters, got {order!r}")
    channels = {LETTERS[c]: i for i, c in enumerate(order.upper()) if c != "-"}

    axes: dict[str, AxisCal] = {}
    for f in FUNCTIONS:
        t = data[f]
        mn = _num(src, f"{f}.min_us", t["min_us"])
        mx = _num(src, f"{f}.max_us", t["max_us"])
        tr = _num(src, f"{f}.trim_us", t["trim_us"]) if f != "throttle" else 0.5 * (mn + mx)
        if not isinstance(t["reverse"], bool):
            raise RcMapError(f"{src}: key '{f}.reverse' must be true or false, got {t['reverse']!r}")
        for k, v in (("min_us", mn), ("max_us", mx), ("trim_us", tr)):
            if not (PWM_VALID_MIN_US <= v <= PWM_VALID_MAX_US):
                raise RcMapError(f"{src}: key '{f}.{k}' must be within {PWM_VALID_MIN_US:.0f}.."
                                 f"{PWM_VALID_MAX_US:.0f} us, got {v!r}")
        if not (mn < tr < mx):
            raise RcMapError(f"{src}: keys '{f}.min_us' < '{f}.trim_us' < '{f}.max_us' required, got "
                             f"{mn!r}, {tr!r}, {mx!r}")
        expo = 0.0
        if f != "throttle":
            expo = _num(src, f"{f}.expo", t["expo"])
            if not (0.0 <= expo < 1.0):
                raise RcMapError(f"{src}: key '{f}.expo' must be in [0, 1), got {expo!r}")
        axes[f] = AxisCal(mn, tr, mx, t["reverse"], expo)

    th = data["throws"]
    phi_max = _num(src, "throws.delta_phi_max_m", th["delta_phi_max_m"])
    theta_max = _num(src, "throws.delta_theta_max_m", th["delta_theta_max_m"])
    for k, v in (("delta_phi_max_m", phi_max), ("delta_theta_max_m", theta_max)):
        if not (0.0 < v <= 0.05):
            raise RcMapError(f"{src}: key 'throws.{k}' must be in (0, 0.05] m of swashplate travel, got {v!r}")
    psi = _num_list(src, "throws.delta_psi_deg", th["delta_psi_deg"], 3, 3)
    if not (psi[0] < psi[1] < psi[2]):
        raise RcMapError(f"{src}: key 'throws.delta_psi_deg' must be increasing [left, centre, right], "
                         f"got {th['delta_psi_deg']!r}")

    cv = data["curves"]
    coll = _num_list(src, "curves.collective_deg", cv["collective_deg"], 2, 17)
    if np.any(np.diff(coll) <= 0):
        raise RcMapError(f"{src}: key 'curves.collective_deg' must be strictly increasing (its inverse "
                         f"recovers the throttle stick), got {cv['collective_deg']!r}")
    thr = _num_list(src, "curves.throttle", cv["throttle"], 2, 17)
    if np.any(thr < 0) or np.any(thr > 1):
        raise RcMapError(f"{src}: key 'curves.throttle' values must be in [0, 1], got {cv['throttle']!r}")

    return RcMap(name=str(data["meta"].get("name", Path(src).stem)), mode=mode, channels=channels, axes=axes,
                 delta_phi_max_m=phi_max, delta_theta_max_m=theta_max, delta_psi_rad=psi * DEG,
                 collective_rad=coll * DEG, throttle_curve=thr, source=src)


def load_rc_map(path: str | Path | None = None) -> RcMap:
    """Load an RC map TOML (default params/rc/mode2.toml). A bare name ("mode1") means params/rc/<name>.toml."""
    if path is None:
        path = DEFAULT_DIR / "mode2.toml"
    path = find(path)
    if not path.suffix and not path.exists():
        path = DEFAULT_DIR / f"{path.name}.toml"
    from heli_sitl.safeio import read_toml
    _, data = read_toml(path, "RC map", RcMapError)
    return rc_map_from_mapping(data, str(path))


# ---------------------------------------------------------------------------------------------------------
# live input with loss failsafe
# ---------------------------------------------------------------------------------------------------------
FAILSAFES = ("hold", "neutral", "collective_down")


class RcInput:
    """RC frames in, delta out, with a loss failsafe. Time is passed in (sim or injected clock), never read.

    failsafe after `timeout_s` without a frame (and before the first frame):
      "hold"             the last decoded delta and throttle (before any frame: as "collective_down", so a
                         helicopter waiting for its pilot sits on the ground with the motor off);
      "neutral"          cyclic and yaw centred, throttle stick at mid (near the hover collective);
      "collective_down"  cyclic and yaw centred, throttle stick at the bottom (lowest collective and throttle).
    """

    def __init__(self, rc_map: RcMap, timeout_s: float = 0.5, failsafe: str = "hold"):
        if failsafe not in FAILSAFES:
            raise ValueError(f"RcInput: failsafe must be one of {', '.join(FAILSAFES)}, got {failsafe!r}")
        if not (is_finite_number(timeout_s) and timeout_s > 0):
            raise ValueError(f"RcInput: timeout_s must be a positive number, got {timeout_s!r}")
        self.rc_map = rc_map
        self.timeout_s = float(timeout_s)
        self.failsafe = failsafe
        self._t_last: float | None = None
        self._last: RcResult | None = None
        self.counters = {"clamped": 0, "rejected": 0, "failsafe_active": False, "updates": 0,
                         "failsafe_events": 0, "bad_time": 0}

    def update(self, pwm_us, t_s: float) -> RcResult | None:
        """Feed one frame received at t_s (s). A frame with a non-finite time is counted and dropped."""
        try:
            t = float(t_s)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            self.counters["bad_time"] += 1
            return None
        res = self.rc_map.pwm_to_delta(pwm_us)
        self.counters["clamped"] += res.clamped
        self.counters["rejected"] += res.rejected
        self.counters["updates"] += 1
        self._last = res
        self._t_last = t
        return res

    def _failsafe_value(self) -> tuple[np.ndarray, float]:
        if self.failsafe == "hold" and self._last is not None:
            return self._last.delta.copy(), self._last.throttle
        thr_stick = 0.5 if self.failsafe == "neutral" else 0.0
        return self.rc_map.sticks_to_delta((0.0, 0.0, thr_stick, 0.0))

    def active(self, t_s: float) -> bool:
        """True while the failsafe is in force at t_s."""
        return self._t_last is None or not (float(t_s) - self._t_last <= self.timeout_s)

    def delta(self, t_s: float) -> tuple[np.ndarray, float]:
        """(delta (4,), throttle) in force at t_s (s)."""
        fs = self.active(t_s)
        if fs and not self.counters["failsafe_active"]:
            self.counters["failsafe_events"] += 1
        self.counters["failsafe_active"] = fs
        if fs:
            return self._failsafe_value()
        return self._last.delta.copy(), self._last.throttle
