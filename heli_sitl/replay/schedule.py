"""A log's input streams (heli_sitl.logs) -> an InputSchedule: delta per log row, by the stream's meaning: the
CSV delta columns, RC pulse widths through an RC map (heli_sitl.rc), PX4 actuator outputs through the PX4
mixer or ArduPilot servo outputs through the swashplate (heli_sitl.swashplate, as the live links)."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from heli_sitl.logs.flightlog import THROTTLE_COL, FlightLogError, read_flight_log
from heli_sitl.logs.streams import InputStream, LogFormatError, StreamKind
from heli_sitl.swashplate import SWASH_KINDS, ArduPilotSwash, MixerConfigError, Px4HeliMixer, load_px4_mixer

SOURCES = ("auto", "delta", "rc", "actuators")
SERVO_PWM = ("ardupilot", "px4")
Source = Literal["auto", "delta", "rc", "actuators"]
ServoPwm = Literal["ardupilot", "px4"]


class ScheduleKind(enum.Enum):
    """What a schedule's delta came from."""
    DELTA = "delta columns"
    RC = "RC through an RC map"
    PX4_MIXER = "actuator outputs through the PX4 mixer"
    ARDUPILOT_SWASH = "servo outputs through the ArduPilot swashplate"

    @property
    def from_autopilot(self) -> bool:
        """An autopilot's outputs: its throttle is a rotor-speed command (the governor model applies)."""
        return self in (ScheduleKind.PX4_MIXER, ScheduleKind.ARDUPILOT_SWASH)


class ReplayError(ValueError):
    """A log or option replay cannot use; the message names the file and what is wrong."""


# ------------------------------------------------------------------------------------------------ actuators
def px4_mixer(spec=None) -> Px4HeliMixer:
    """The PX4 mixer for actuator logs: None -> params/px4_heli.toml, a path -> that px4_heli.toml-style file,
    or a Px4HeliMixer as is. A bad file is a ReplayError naming the file and key."""
    if isinstance(spec, Px4HeliMixer):
        return spec
    if spec is not None and not isinstance(spec, (str, Path)):
        raise ReplayError(f"replay: actuator_map must be a px4_heli.toml-style path or a Px4HeliMixer, got "
                          f"{type(spec).__name__}")
    try:
        return load_px4_mixer(spec)
    except MixerConfigError as exc:
        raise ReplayError(str(exc)) from None


def ardupilot_swash(spec=None) -> ArduPilotSwash:
    """The ArduPilot swashplate for servo PWM logs: None -> H3_120, a kind (H3_120, H3_140, H1) with the
    bridge's default geometry, or an ArduPilotSwash as is."""
    if isinstance(spec, ArduPilotSwash):
        return spec
    kind = "H3_120" if spec is None else spec
    if kind not in SWASH_KINDS:
        raise ReplayError(f"replay: swash must be one of {', '.join(SWASH_KINDS)} or an ArduPilotSwash, got {spec!r}")
    return ArduPilotSwash(kind)


def _px4_schedule(act: InputStream, mixer: Px4HeliMixer, path, pwm: bool) -> InputSchedule:
    """PX4 outputs -> delta exactly as the live HIL link (autopilot_bridge.px4_hil) does: a row with a non-finite
    value is rejected (the previous row stays in force), controls are clipped to -1..1, mixed by
    Px4HeliMixer.actuators_to_delta, and the throttle is 0 while the row says disarmed."""
    vals = act.values
    if pwm:
        vals = np.array([mixer.pwm_to_controls(v) for v in vals]).reshape(len(act), -1)
    if vals.shape[1] < 16:
        vals = np.hstack([vals, np.full((len(act), 16 - vals.shape[1]), np.nan)])
    vals = vals[:, :16]
    # HIL_ACTUATOR_CONTROLS: the link rejects a message with any non-finite control; other logs leave unused
    # outputs absent (NaN), so only the channels the mixer reads must be finite
    used = list(range(16)) if act.source == "HIL_ACTUATOR_CONTROLS" else \
        [mixer.ch_motor1, mixer.ch_tail, *mixer.ch_swash.tolist()]
    ok = np.all(np.isfinite(vals[:, used]), axis=1)
    if not ok.any():
        raise ReplayError(f"{path}: no {act.source} row has finite values on the mixer's channels "
                          f"{[c + 1 for c in used]}")
    armed = np.ones(len(act), dtype=bool) if act.armed is None else act.armed
    idx = np.nonzero(ok)[0]
    delta = np.empty((len(idx), 4))
    thr = np.empty(len(idx))
    for j, i in enumerate(idx):
        d, t = mixer.actuators_to_delta(np.clip(vals[i], -1.0, 1.0))
        delta[j] = d
        thr[j] = min(max(float(t), 0.0), 1.0) if armed[i] else 0.0
    notes = list(act.notes)
    if (~ok).sum():
        notes.append(f"{path}: {int((~ok).sum())} {act.source} row(s) with non-finite values rejected "
                     "(previous row held)")
    what = "PX4 PWM -> " if pwm else ""
    return InputSchedule(act.t_s[idx], delta, thr, f"{act.source} via {what}PX4 mixer {mixer.source}", Path(path),
                         None, act.rejected + int((~ok).sum()), notes, kind=ScheduleKind.PX4_MIXER)


def _ardupilot_schedule(act: InputStream, swash: ArduPilotSwash, path) -> InputSchedule:
    """ArduPilot servo PWM -> delta exactly as the live JSON link (autopilot_bridge.ardupilot_json):
    ArduPilotSwash.pwm_to_delta on servos 1..16 (servo 8 the rotor speed output, interlock included)."""
    n = len(act)
    delta = np.empty((n, 4))
    thr = np.empty(n)
    rej0 = swash.rejected
    for i in range(n):
        delta[i], thr[i] = swash.pwm_to_delta(act.values[i, :16])
    notes = list(act.notes)
    if swash.rejected > rej0:
        notes.append(f"{path}: {swash.rejected - rej0} servo PWM value(s) on servos 1-4, 8 missing or non-finite "
                     "(read as neutral: 1500 us, rotor speed 1000 us)")
    return InputSchedule(act.t_s, delta, thr, f"{act.source} via ArduPilot {swash.kind} swashplate", Path(path),
                         None, act.rejected, notes, kind=ScheduleKind.ARDUPILOT_SWASH)


# ------------------------------------------------------------------------------------------------ schedule
@dataclass
class InputSchedule:
    """Commands per log row: t_s (N,) from 0, delta (N, 4), throttle (N,). ``rc_us`` (N, 16) when RC-derived."""

    t_s: np.ndarray
    delta: np.ndarray
    throttle: np.ndarray
    source: str
    path: Path | None = None
    rc_us: np.ndarray | None = None
    rejected: int = 0
    notes: list[str] = field(default_factory=list)
    log: object | None = None       # the FlightLog when read from a CSV
    kind: ScheduleKind = ScheduleKind.DELTA

    def __post_init__(self):
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.delta = np.asarray(self.delta, dtype=float).reshape(-1, 4)
        self.throttle = np.asarray(self.throttle, dtype=float).reshape(-1)
        if not (len(self.t_s) == len(self.delta) == len(self.throttle)) or len(self.t_s) == 0:
            raise ReplayError(f"{self.path}: schedule arrays must be non-empty and aligned")
        if np.any(np.diff(self.t_s) <= 0):
            raise ReplayError(f"{self.path}: schedule times must strictly increase")

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])


def _rc_schedule(t, pwm, rc_map, source, path, notes, rejected) -> InputSchedule:
    if rc_map is None:
        from heli_sitl.rc import load_rc_map
        rc_map = load_rc_map()
    elif isinstance(rc_map, (str, Path)):
        from heli_sitl.rc import load_rc_map
        rc_map = load_rc_map(rc_map)
    rc_map.reset()
    n = len(t)
    pwm16 = np.full((n, 16), np.nan)
    k = min(16, pwm.shape[1])
    pwm16[:, :k] = pwm[:, :k]
    delta = np.empty((n, 4))
    thr = np.empty(n)
    clamped = rej = 0
    for i in range(n):
        r = rc_map.pwm_to_delta(pwm16[i])
        delta[i], thr[i] = r.delta, r.throttle
        clamped += r.clamped
        rej += r.rejected
    notes = list(notes)
    if clamped:
        notes.append(f"{path}: {clamped} RC value(s) outside 800-2200 us clamped")
    if rej:
        notes.append(f"{path}: {rej} RC value(s) missing or non-finite (channel held)")
    return InputSchedule(t, delta, thr, f"{source} via RC map {getattr(rc_map, 'name', '?')}", Path(path),
                         pwm16, rejected, notes, kind=ScheduleKind.RC)


def _merge_override(rc: InputStream | None, ov: InputStream) -> InputStream:
    """RC_CHANNELS with RC_CHANNELS_OVERRIDE layered on top (NaN = keep the previous override, -1 = release)."""
    times = ov.t_s if rc is None else np.union1d(rc.t_s, ov.t_s)
    n_ch = ov.values.shape[1]
    out = np.full((len(times), n_ch), np.nan)
    cur_rc = np.full(n_ch, np.nan)
    cur_ov = np.full(n_ch, np.nan)
    i_rc = i_ov = 0
    for k, t in enumerate(times):
        while rc is not None and i_rc < len(rc.t_s) and rc.t_s[i_rc] <= t:
            cur_rc[:] = rc.values[i_rc, :n_ch]
            i_rc += 1
        while i_ov < len(ov.t_s) and ov.t_s[i_ov] <= t:
            v = ov.values[i_ov]
            set_ = ~np.isnan(v)
            cur_ov[set_] = v[set_]
            i_ov += 1
        row = np.where(np.isnan(cur_ov) | (cur_ov < 0), cur_rc, cur_ov)
        out[k] = row
    return InputStream("rc_us", times, out, source="RC_CHANNELS+OVERRIDE" if rc is not None else "RC_CHANNELS_OVERRIDE",
                       rejected=ov.rejected, notes=list(ov.notes))


def schedule_from_streams(streams: dict[str, InputStream], path, source: Source = "auto", rc_map=None,
                          actuator_map=None, swash=None, servo_pwm: ServoPwm = "ardupilot") -> InputSchedule:
    """Pick the input stream (module docstring) and convert it to delta.

    actuator_map: the PX4 mixer (see :func:`px4_mixer`) for HIL_ACTUATOR_CONTROLS and actuator_outputs;
    swash: the ArduPilot swashplate (see :func:`ardupilot_swash`) for SERVO_OUTPUT_RAW and RCOU;
    servo_pwm: "ardupilot" (SERVO_OUTPUT_RAW / RCOU are ArduPilot servo outputs) or "px4" (PX4 PWM outputs,
    read through the PX4 mixer)."""
    if source not in SOURCES:
        raise ReplayError(f"replay: source must be one of {', '.join(SOURCES)}, got {source!r}")
    if servo_pwm not in SERVO_PWM:
        raise ReplayError(f"replay: servo_pwm must be one of {', '.join(SERVO_PWM)}, got {servo_pwm!r}")
    act = streams.get("actuator_norm") or streams.get("px4_pwm_us") or streams.get("servo_us")
    rc = streams.get("rc_us")
    ov = streams.get("rc_override_us")
    if ov is not None:
        rc = _merge_override(rc, ov)
    if source == "auto":
        source = "delta" if "delta" in streams else ("actuators" if act is not None else "rc")
    if source == "delta":
        s = streams.get("delta")
        if s is None:
            raise ReplayError(f"{path}: no delta inputs in the log (source='delta')")
        thr = np.ones(len(s))
        return InputSchedule(s.t_s, s.values, thr, "delta columns", Path(path), None, s.rejected, list(s.notes))
    if source == "actuators":
        if act is None:
            raise ReplayError(f"{path}: no actuator outputs in the log (HIL_ACTUATOR_CONTROLS, SERVO_OUTPUT_RAW, "
                              "RCOU, actuator_outputs)")
        if act.kind is StreamKind.ACTUATOR_NORM:
            return _px4_schedule(act, px4_mixer(actuator_map), path, pwm=False)
        if act.kind is StreamKind.PX4_PWM_US or servo_pwm == "px4":
            return _px4_schedule(act, px4_mixer(actuator_map), path, pwm=True)
        return _ardupilot_schedule(act, ardupilot_swash(swash), path)
    if rc is None:
        raise ReplayError(f"{path}: no RC input in the log (RC_CHANNELS, RC_CHANNELS_OVERRIDE, RCIN, input_rc, "
                          "rc*_us columns)")
    return _rc_schedule(rc.t_s, rc.values, rc_map, rc.source, path, rc.notes, rc.rejected)


def load_schedule(path, source: Source = "auto", rc_map=None, actuator_map=None, swash=None,
                  servo_pwm: ServoPwm = "ardupilot") -> InputSchedule:
    """Read any supported log (by suffix) into an InputSchedule. Errors are ReplayError naming the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            log = read_flight_log(path)
            streams = {}
            t = log.t_s - log.t_s[0]
            if log.has_delta:
                streams["delta"] = InputStream("delta", t, log.delta(), "CSV delta columns")
            if log.has_rc:
                streams["rc_us"] = InputStream("rc_us", t, log.rc_us(), "CSV rc columns")
            if rc_map is None and log.meta_path("rc_map") is not None:
                rc_map = log.meta_path("rc_map")
            sched = schedule_from_streams(streams, path, source, rc_map, actuator_map, swash, servo_pwm)
            if THROTTLE_COL in log.inputs and sched.kind is ScheduleKind.DELTA:
                sched.throttle = log.inputs[THROTTLE_COL].copy()
            sched.log = log
            return sched
        if suffix == ".tlog":
            from heli_sitl.logs.tlog import tlog_input_streams
            streams = tlog_input_streams(path)
        elif suffix == ".bin":
            from heli_sitl.logs.dataflash import dataflash_input_streams
            streams = dataflash_input_streams(path)
        elif suffix == ".ulg":
            from heli_sitl.logs.ulog import ulog_input_streams
            streams = ulog_input_streams(path)
        else:
            raise ReplayError(f"{path}: unknown log type {suffix!r} (expected .csv, .tlog, .bin or .ulg)")
    except (FlightLogError, LogFormatError) as exc:
        raise ReplayError(str(exc)) from None
    return schedule_from_streams(streams, path, source, rc_map, actuator_map, swash, servo_pwm)


