"""`heli-sitl serve`: run the SITL loop for PX4, ArduPilot or a ground station, with a live status line.

    heli-sitl serve --autopilot px4|ardupilot|none --gcs udpout:127.0.0.1:14550 [options]

``--autopilot px4``: HIL over TCP (``--px4 tcpin:127.0.0.1:4560``), lockstep. ``ardupilot``: the JSON interface on
UDP 9002, lockstep. ``none``: the ground station's RC (RC_CHANNELS_OVERRIDE / RC_CHANNELS) flies the model
through the RC map, paced in real time. The status line shows sim time, real-time factor, each link's state,
messages/s in and out and the reject counters. Ctrl-C (SIGINT) or SIGTERM stops it, closes the recordings and
prints the counters (a second Ctrl-C interrupts at once).

Recording (docs/bridge.md): ``--tlog FILE`` writes every MAVLink frame the sim sends and receives on its MAVLink
links (PX4 HIL, GCS) into one .tlog (:class:`TlogTap`); ``--rrd FILE`` writes the run to a Rerun recording
(:class:`RunRecorder` through heli_sitl.recording.Recorder): state, outputs, delta, RC PWM, sensor outputs,
autopilot actuator outputs and link counters.

Composition (docs/bridge.md, "How serve is put together"): ``ServeConfig.from_args`` turns the parsed command line
into one typed, checked configuration (instance offsets applied, defaults resolved); :func:`build` composes the
simulator, sensors, bridges, loop and recordings from it. Each bridge offers its recorded channels through a
public tap (``tap_channels()``, ``tap(frame)``), so the recorder needs nothing else of it.

Logging: the long-running part reports through the ``heli_sitl`` loggers (``heli_sitl.serve``): a link that
comes up or is lost, refused peers, rejected input, RC failsafes, real-time overruns, as they happen
(:class:`EventLog`, checked every 0.25 s of wall time). ``-v`` adds debug records, ``-q`` keeps warnings only,
``-qq`` errors only; the status line and the exit counters are the command's output and stay as they are.
"""
from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np

from heli_sitl.basics import DEFAULT_HOME
from heli_sitl.model import CHOICES, SimOptions
from heli_sitl.resources import data_path
from heli_sitl.swashplate import SWASH_KINDS
from heli_sitl.verbosity import add_verbosity, log_level, setup_logging

if TYPE_CHECKING:
    from heli_sitl.effects import EffectSpec

DEFAULT_MIXER = data_path("params/px4_heli.toml")
DEFAULT_RC_MAP = data_path("params/rc/mode2.toml")
DEFAULT_ARDUPILOT_PARAMS = data_path("params/ardupilot/heli.parm")
# ArduPilot's pre-arm check wants its gyro rate (1 / the JSON timestamp step) >= 1.8 x its loop rate (400 Hz
# copter): 250 Hz frames are refused, 1000 Hz pass with margin (and are a whole number of 1 ms RK4 steps)
DEFAULT_SENSOR_HZ = {"ardupilot": 1000.0}
DEFAULT_SENSOR_HZ_OTHER = 250.0

Autopilot = Literal["px4", "ardupilot", "none"]
Pacing = Literal["realtime", "lockstep", "afap"]
AUTOPILOTS: tuple[Autopilot, ...] = ("px4", "ardupilot", "none")
PACINGS: tuple[Pacing, ...] = ("realtime", "lockstep", "afap")
RC_FAILSAFES = ("hold", "neutral", "collective_down")

LOG = logging.getLogger("heli_sitl.serve")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from heli_sitl.safeio import non_negative_rate, positive_seconds
    p.add_argument("--autopilot", choices=AUTOPILOTS, default="none")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550",
                   help="ground-station link URI (udpin/udpout/tcpin/tcp:HOST:PORT) or 'none'")
    p.add_argument("--gcs-sysid", type=int, default=1, help="system id of the sim's telemetry (default 1)")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="SITL instance N: ports 4560+N (PX4), 9002+10N (ArduPilot), 14550+N (GCS), sysid N+1")
    p.add_argument("--rc-sysid", type=int, action="append", default=None,
                   help="system id(s) accepted for RC_CHANNELS_OVERRIDE (default 255)")
    p.add_argument("--px4", default="tcpin:127.0.0.1:4560", help="PX4 HIL link URI (PX4 connects to it)")
    p.add_argument("--px4-takeover", action="store_true",
                   help="let a new PX4 connection from the same host replace the connected one (a restart whose "
                        "old process still holds the port); default: the first client keeps the port")
    p.add_argument("--gcs-peer-sysid", type=int, action="append", default=None,
                   help="udpin ground-station link: only a sender of MAVLink from this system id (repeatable) "
                        "becomes the peer (default: the first sender of valid MAVLink)")
    p.add_argument("--px4-mixer", default=str(DEFAULT_MIXER), help="PX4 helicopter mixer params (TOML)")
    p.add_argument("--px4-loss-hold", type=float, default=1.0, metavar="S",
                   help="PX4 lost mid-run: hold its last command this many s of sim time, then the default "
                        "command (motor off; 0 = at once). docs/px4.md")
    p.add_argument("--ardupilot-host", default="127.0.0.1")
    p.add_argument("--ardupilot-port", type=int, default=9002)
    p.add_argument("--ardupilot-params", default=None, metavar="FILE",
                   help="ArduPilot parameter file (.parm) that defines the servo outputs, collective range and "
                        "rotor speed set point (H_SW_TYPE, H_COL_*, H_RSC_SETPOINT, SERVOn_*); default: the "
                        "shipped params/ardupilot/heli.parm, the file ArduPilot is started with")
    p.add_argument("--ardupilot-allow-remote", action="store_true",
                   help="let --ardupilot-host be beyond loopback (the JSON interface has no authentication)")
    p.add_argument("--swash", choices=SWASH_KINDS, default=None,
                   help="ArduPilot swashplate type, overriding the parameter file's H_SW_TYPE")
    p.add_argument("--params", default=None, help="airframe params TOML (default params/ikarus_eco.toml)")
    p.add_argument("--rc-map", default=str(DEFAULT_RC_MAP))
    p.add_argument("--rc-failsafe", choices=RC_FAILSAFES, default="collective_down")
    p.add_argument("--rc-timeout", type=positive_seconds, default=0.5, help="RC loss failsafe after this many s")
    p.add_argument("--pacing", choices=PACINGS, default=None,
                   help="default: lockstep with an autopilot, realtime without")
    p.add_argument("--speed", type=float, default=None, help="real-time factor for pacing (default 1 / as fast "
                   "as the autopilot answers in lockstep)")
    p.add_argument("--sensor-hz", type=float, default=None,
                   help="sensor / frame rate (default 1000 with --autopilot ardupilot, else 250)")
    p.add_argument("--gps-hz", type=float, default=10.0)
    p.add_argument("--telemetry-hz", type=float, default=20.0)
    p.add_argument("--flybar", choices=CHOICES["flybar"], default=SimOptions.flybar)
    p.add_argument("--inflow", choices=CHOICES["inflow"], default=None,
                   help="main rotor inflow (default: 'descent' for hand flying with --autopilot none, the "
                        "paper's 'none' with an autopilot; docs/bridge.md)")
    p.add_argument("--sensor-profile", default="jmavsim")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--home", default=",".join(map(str, DEFAULT_HOME)), help="lat_deg,lon_deg,alt_m of the NED origin")
    p.add_argument("--signing-key", default=None,
                   help="MAVLink 2 signing key file (64 hex digits or a passphrase); required to bind beyond "
                        "loopback")
    p.add_argument("--duration", type=positive_seconds, default=None,
                   help="stop after this many s of sim time (default: run until Ctrl-C)")
    p.add_argument("--status-hz", type=non_negative_rate, default=2.0, help="status line refresh rate (0: off)")
    p.add_argument("--tlog", default=None, metavar="FILE",
                   help="record every MAVLink frame sent and received (PX4 HIL, GCS) to this .tlog; timestamps "
                        "= start wall time + sim time, us")
    p.add_argument("--rrd", default=None, metavar="FILE",
                   help="record the run (state, outputs, delta, RC, sensors, actuators, link counters) to this "
                        ".rrd for the Rerun viewer")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="run the loop under SCHED_FIFO with this priority (Linux, root or CAP_SYS_NICE); "
                        "keeps real-time jitter low on a busy machine")
    p.add_argument("--effect", action="append", default=None, metavar="KIND[@GROUPS]=VALUE",
                   help="a servo effect between the autopilot (or RC) and the model, repeatable, applied in order: "
                        "delay=S (transport delay), lag=TAU, servo2=WN,ZETA, slew=RATE, offset=VALUE; @GROUPS "
                        "limits it to collective, cyclic, tail ('+'-joined), e.g. delay@cyclic=0.04 "
                        "(docs/bridge.md)")
    add_verbosity(p)


class ServeError(ValueError):
    pass


@dataclass(frozen=True)
class ServeConfig:
    """Everything `serve` composes, typed and checked. :meth:`from_args` builds it from the parsed command line:
    the instance offsets applied (autopilot_bridge.instance), the defaults that depend on other choices resolved
    (pacing, sensor rate, inflow), the home and the files checked. Paths stay paths; the files are read by
    :func:`build`."""
    autopilot: Autopilot = "none"
    gcs: str | None = "udpout:127.0.0.1:14550"     # None: no ground-station link
    gcs_sysid: int = 1
    instance: int = 0
    rc_sysids: tuple[int, ...] = (255,)
    gcs_peer_sysids: tuple[int, ...] | None = None
    px4: str = "tcpin:127.0.0.1:4560"
    px4_takeover: bool = False
    px4_mixer: Path = DEFAULT_MIXER
    px4_loss_hold_s: float = 1.0
    ardupilot_host: str = "127.0.0.1"
    ardupilot_port: int = 9002
    ardupilot_params: Path = DEFAULT_ARDUPILOT_PARAMS
    swash: str | None = None
    params: Path | None = None                      # None: the shipped airframe
    rc_map: Path = DEFAULT_RC_MAP
    rc_failsafe: str = "collective_down"
    rc_timeout_s: float = 0.5
    pacing: Pacing = "realtime"
    speed: float | None = None
    sensor_hz: float = DEFAULT_SENSOR_HZ_OTHER
    gps_hz: float = 10.0
    telemetry_hz: float = 20.0
    flybar: str = SimOptions.flybar
    inflow: str = "descent"
    sensor_profile: str = "jmavsim"
    seed: int = 0
    home: tuple[float, float, float] = tuple(DEFAULT_HOME)
    signing_key: Path | None = None
    duration_s: float | None = None
    status_hz: float = 2.0
    tlog: Path | None = None
    rrd: Path | None = None
    rt_priority: int = 0
    log_level: int = logging.INFO
    effects: tuple[EffectSpec, ...] = ()            # servo effects (--effect), in order

    @classmethod
    def from_args(cls, args) -> "ServeConfig":
        """The configuration of parsed ``serve`` arguments; a bad value is a ServeError naming the flag."""
        from autopilot_bridge.instance import apply_instance
        from autopilot_bridge.uri import is_loopback
        args = argparse.Namespace(**vars(args))     # apply_instance rewrites ports: leave the caller's alone
        apply_instance(args)
        hold = float(args.px4_loss_hold)
        if args.autopilot == "px4" and not (math.isfinite(hold) and 0.0 <= hold <= 60.0):
            raise ServeError(f"--px4-loss-hold {hold}: expected 0 to 60 s")
        host = args.ardupilot_host
        if args.autopilot == "ardupilot" and not is_loopback(host) and not args.ardupilot_allow_remote:
            raise ServeError(f"--ardupilot-host {host}: ArduPilot's JSON interface has no authentication; add "
                             "--ardupilot-allow-remote to listen beyond loopback anyway")
        tlog, rrd = (Path(p) if p is not None else None for p in (getattr(args, "tlog", None),
                                                                  getattr(args, "rrd", None)))
        for opt, path in (("--tlog", tlog), ("--rrd", rrd)):
            if path is not None and not path.resolve().parent.is_dir():
                raise ServeError(f"{opt} {path}: folder {path.resolve().parent} does not exist")
        if tlog is not None and rrd is not None and tlog.resolve() == rrd.resolve():
            raise ServeError(f"--tlog and --rrd name the same file {tlog}")
        gcs = args.gcs if args.gcs and args.gcs != "none" else None
        effects = servo_effects(getattr(args, "effect", None) or ())
        return cls(
            autopilot=args.autopilot, gcs=gcs, gcs_sysid=int(args.gcs_sysid), instance=int(args.instance or 0),
            rc_sysids=tuple(args.rc_sysid or (255,)),
            gcs_peer_sysids=tuple(args.gcs_peer_sysid) if getattr(args, "gcs_peer_sysid", None) else None,
            px4=args.px4, px4_takeover=bool(getattr(args, "px4_takeover", False)), px4_mixer=Path(args.px4_mixer),
            px4_loss_hold_s=hold, ardupilot_host=host, ardupilot_port=int(args.ardupilot_port),
            ardupilot_params=Path(getattr(args, "ardupilot_params", None) or DEFAULT_ARDUPILOT_PARAMS),
            swash=getattr(args, "swash", None), params=Path(args.params) if args.params else None,
            rc_map=Path(args.rc_map), rc_failsafe=args.rc_failsafe, rc_timeout_s=float(args.rc_timeout),
            pacing=args.pacing or ("lockstep" if args.autopilot != "none" else "realtime"), speed=args.speed,
            sensor_hz=sensor_rate_hz(args), gps_hz=float(args.gps_hz), telemetry_hz=float(args.telemetry_hz),
            flybar=args.flybar, inflow=serve_inflow(args), sensor_profile=args.sensor_profile,
            seed=int(args.seed), home=_home(args.home),
            signing_key=Path(args.signing_key) if args.signing_key else None, duration_s=args.duration,
            status_hz=float(args.status_hz), tlog=tlog, rrd=rrd, rt_priority=int(args.rt_priority),
            log_level=log_level(getattr(args, "verbose", 0) + getattr(args, "top_verbose", 0),
                                getattr(args, "quiet", 0) + getattr(args, "top_quiet", 0)),
            effects=effects)


def servo_effects(texts) -> tuple:
    """``--effect`` texts -> EffectSpecs (heli_sitl.effects.parse_effect); a bad one is a ServeError of one line.
    Sensor effects (latency, bias) are refused: serve's sensors are its sensor profile (--sensor-profile), and
    what the autopilot reads is built from the state in several places (IMU, GPS, the ArduPilot JSON)."""
    from heli_sitl.effects import parse_effect
    out = []
    for text in texts:
        try:
            spec = parse_effect(text)
        except ValueError as exc:
            raise ServeError(f"--effect: {exc}") from None
        if spec.side != "command":
            raise ServeError(f"--effect {text!r}: {spec.kind.value} is a sensor effect; serve applies servo "
                             "effects only (delay, lag, servo2, slew, offset)")
        out.append(spec)
    return tuple(out)


def effect_text(spec) -> str:
    """An EffectSpec in the --effect form (``delay@cyclic=0.04``)."""
    where = "@" + "+".join(spec.where) if spec.where else ""
    return f"{spec.kind.value}{where}=" + ",".join(f"{v:g}" for v in spec.values)


class CommandEffects:
    """The servo effects of ``--effect`` on the command in force, one sample per loop frame (a SitlLoop
    ``command_effects``): the model gets ``effects(delta)``; throttle, source and armed pass unchanged. The
    effects start at rest at the first command."""

    def __init__(self, specs, frame_s: float):
        from heli_sitl.effects import Chain
        self.specs = tuple(specs)
        self.chain = Chain([spec.build(frame_s) for spec in self.specs])
        self.chain.reset()

    def __call__(self, cmd):
        from heli_sitl.loop import Command
        return Command(self.chain.push(cmd.delta), cmd.throttle, cmd.source, cmd.armed)


def sensor_rate_hz(args) -> float:
    """--sensor-hz, or the default for the autopilot (ArduPilot's pre-arm check needs 1000 Hz)."""
    if getattr(args, "sensor_hz", None) is not None:
        return float(args.sensor_hz)
    return DEFAULT_SENSOR_HZ.get(args.autopilot, DEFAULT_SENSOR_HZ_OTHER)


def ardupilot_swash(args):
    """The ArduPilot servo map from --ardupilot-params (default: the shipped heli.parm); --swash, when
    given, overrides the file's H_SW_TYPE. A bad file is a ValueError naming file, line and value."""
    from heli_sitl.swashplate import H_SW_TYPE, ArduPilotSwash, load_ardupilot_parm
    path = getattr(args, "ardupilot_params", None) or DEFAULT_ARDUPILOT_PARAMS
    params = load_ardupilot_parm(path)
    if getattr(args, "swash", None):
        params["H_SW_TYPE"] = H_SW_TYPE[args.swash]
        params.lines.pop("H_SW_TYPE", None)
    return ArduPilotSwash.from_ardupilot_params(params, str(path))


def serve_inflow(args) -> str:
    """--inflow, or its default: hand flying (no autopilot) gets "descent" (lambda = -nu: the climb and descent
    rate changes the blade's inflow, the heave damping a real rotor has; the hover trims stay the paper's, so
    the RC map's centre is still the hover), an autopilot the paper's "none" (lambda = 0), on which the shipped
    PX4 and ArduPilot setups were tuned and tested. With "none", 10 % stick above hover climbs at 19 m/s."""
    if args.inflow is not None:
        return args.inflow
    return "descent" if args.autopilot == "none" else "none"


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ServeError(f"--home {text!r}: expected LAT_DEG,LON_DEG,ALT_M") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise ServeError(f"--home {text!r}: out of range")
    return lat, lon, alt


class TlogTap:
    """Writes every frame of the served MAVLink links into one .tlog (heli_sitl.logs.tlog.TlogWriter).

    Installed as ``MavLink.tap`` on each link: outgoing frames after a successful write, incoming frames as
    received (valid ones; rejects are only counted). Timestamp (8-byte big-endian us) = ``epoch_us`` + the
    loop's sim time ``loop.t_us`` at the moment of the send or the poll: sim time, anchored at the wall time of
    the start (the HIL_GPS anchor), so tools show a plausible date and differences are exact sim time.
    An answer polled at sim time t is stamped t, the time from which the loop applies it: replaying the
    HIL_ACTUATOR_CONTROLS of the file with heli_sitl.replay reproduces the run. The file is flushed every
    ``flush_wall_s`` of wall time (loop clock), so a killed run loses at most that much.
    """

    def __init__(self, path, loop, epoch_us: int, flush_wall_s: float = 0.25):
        from heli_sitl.logs.tlog import TlogWriter
        self.writer = TlogWriter(path)
        self.path = self.writer.path
        self.loop = loop
        self.epoch_us = int(epoch_us)
        self.flush_wall_s = float(flush_wall_s)
        self._next_flush = None

    def __call__(self, frame: bytes, outgoing: bool) -> None:
        self.writer.write(frame, self.epoch_us + self.loop.t_us)

    @property
    def count(self) -> int:
        return self.writer.count

    def on_frame(self, _frame) -> None:
        now = self.loop.clock.now()
        if self._next_flush is None:
            self._next_flush = now + self.flush_wall_s
        elif now >= self._next_flush:
            self.writer.flush()
            self._next_flush = now + self.flush_wall_s

    def close(self) -> None:
        self.writer.close()


# the counters a recording follows, per participant (the MAVLink link's LinkCounters first, then the bridge's own)
LINK_COUNTERS = ("rx_msgs", "tx_msgs", "rx_rejects", "tx_dropped", "connects")
BRIDGE_COUNTERS = {
    "px4": ("actuator_rejected", "actuator_unsolicited", "actuator_stale", "reconnects", "loss_holds"),
    "gcs": ("rc_override_msgs", "rc_wrong_sender", "rc_expired"),
    "ardupilot": ("rx_packets", "rejects", "rx_resends", "rx_restarts", "lost", "servo_clamped", "rx_refused_peer"),
}


class RunRecorder:
    """The .rrd of a served run: one ``Recorder.log`` per loop frame (a ``SitlLoop.frame_hooks`` entry).

    Per frame: state, model outputs and the delta in force (the Recorder's own entities), and the extra channels
    ``commands/throttle``; the IMU as sent (``sensors/accel_{x,y,z}_m_s2``, ``sensors/gyro_{x,y,z}_rad_s``,
    ``sensors/mag_{x,y,z}_gauss``); ``baro/abs_pressure_hpa``, ``baro/pressure_alt_m``; on GPS frames
    ``gps/lat_deg``, ``gps/lon_deg``, ``gps/alt_m``, ``gps/v{n,e,d}_m_s``, ``gps/fix_type``; and what each
    participant's public tap gives (``tap(frame)``, its names declared up front by ``tap_channels()``): the
    autopilot's outputs while they drive the model (PX4: ``actuators/N`` = HIL_ACTUATOR_CONTROLS.controls[N] after
    the bridge's clipping, for the channels the mixer reads, and ``actuators/armed``; ArduPilot:
    ``actuators/servoN_us``, N = 1..16), the ground station's live RC ``rc/chN_us``. On the first frame and
    then ``counters_hz`` (2 Hz, the status line's rate) of sim time: ``link/<participant>/<counter>`` for
    LINK_COUNTERS and BRIDGE_COUNTERS (e.g. ``link/px4/rx_rejects``, ``link/px4/actuator_rejected``).

    Cost: the Recorder sends one ``send_columns`` per channel per block, so the channel count, not the sample
    count, sets the cost; hence the curated set (docs/bridge.md has the figures).
    """

    def __init__(self, recorder, participants, extra: dict | None = None, counters_hz: float = 2.0):
        self.rec = recorder
        self.participants = list(participants)
        self.frames = 0
        self._counters_us = round(1e6 / counters_hz)
        self._next_counters_us = 0           # the first frame, then every 1 / counters_hz of sim time
        self._taps = [p for p in self.participants if callable(getattr(p, "tap", None))]
        self._counters = []
        for p in self.participants:
            lk = getattr(p, "link", None)
            if lk is not None and hasattr(lk, "counters"):
                self._counters += [(f"link/{p.name}/{k}", lk.counters, k) for k in LINK_COUNTERS]
            c = getattr(p, "counters", None)
            if c is not None:
                self._counters += [(f"link/{p.name}/{k}", c, k) for k in BRIDGE_COUNTERS.get(p.name, ())
                                   if hasattr(c, k)]
        names = ["commands/throttle"] + [f"gps/{n}" for n in ("lat_deg", "lon_deg", "alt_m")]
        for p in self._taps:
            names += list(p.tap_channels())
        self._declare(names)

    def _declare(self, names) -> None:
        """Make channels known before the first block, so that the blueprint (sent with the first block) has a
        view for each group, also when the first sample comes later (actuators before the autopilot's first
        answer, RC before the first override)."""
        for n in names:
            self.rec.declare(n)

    def channels(self, frame) -> dict:
        """The extra channels of one frame (name -> float; absent = no sample)."""
        ex: dict = {}
        cmd = frame.command
        ex["commands/throttle"] = cmd.throttle
        imu = frame.imu
        ex["sensors/accel_x_m_s2"], ex["sensors/accel_y_m_s2"], ex["sensors/accel_z_m_s2"] = imu.accel_frd.tolist()
        ex["sensors/gyro_x_rad_s"], ex["sensors/gyro_y_rad_s"], ex["sensors/gyro_z_rad_s"] = imu.gyro_frd.tolist()
        ex["sensors/mag_x_gauss"], ex["sensors/mag_y_gauss"], ex["sensors/mag_z_gauss"] = imu.mag_frd_gauss.tolist()
        ex["baro/abs_pressure_hpa"] = imu.abs_pressure_hpa
        ex["baro/pressure_alt_m"] = imu.pressure_alt_m
        gps = frame.gps
        if gps is not None:
            ex["gps/lat_deg"], ex["gps/lon_deg"], ex["gps/alt_m"] = gps.lat_deg, gps.lon_deg, gps.alt_m
            ex["gps/vn_m_s"], ex["gps/ve_m_s"], ex["gps/vd_m_s"] = gps.v_ned.tolist()
            ex["gps/fix_type"] = gps.fix_type
        for p in self._taps:                 # each bridge's own channels (autopilot outputs, RC)
            ex.update(p.tap(frame))
        if frame.time_usec >= self._next_counters_us:
            while self._next_counters_us <= frame.time_usec:
                self._next_counters_us += self._counters_us
            for name, obj, attr in self._counters:
                ex[name] = getattr(obj, attr)
        return ex

    def __call__(self, frame) -> None:
        self.rec.log(frame.t_s, frame.state, frame.step.out, frame.command.delta, self.channels(frame))
        self.frames += 1

    def close(self) -> None:
        self.rec.close()


@dataclass
class Served:
    """Everything `serve` builds, for tests that drive it in-process. ``tlog`` / ``recorder``: the
    :class:`TlogTap` / :class:`RunRecorder` when ``--tlog`` / ``--rrd`` was given. ``close()`` closes the
    participants and links, then the recordings (the .rrd footer is written: ``rerun rrd verify`` passes)."""
    loop: object
    sim: object
    participants: list
    links: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    tlog: TlogTap | None = None
    recorder: RunRecorder | None = None
    config: ServeConfig | None = None

    def close(self) -> None:
        try:
            for p in self.participants:
                c = getattr(p, "close", None)
                if c is not None:
                    c()
            for link in self.links:
                link.close()
        finally:
            if self.tlog is not None:
                self.tlog.close()
            if self.recorder is not None:
                self.recorder.close()


def build(config, *, clock=None, wall_clock: Callable[[], float] = time.time) -> Served:
    """Compose the simulator, sensors, bridges, loop and recordings from a :class:`ServeConfig` (or parsed
    arguments, turned into one). On an error nothing stays open (links closed, no recording file created)."""
    from autopilot_bridge.signing import load_signing_key
    from heli_sitl.compile_notice import compiling
    from heli_sitl.loop import LoopRates
    from heli_sitl.params import load_params
    from heli_sitl.rc import load_rc_map
    from heli_sitl.sensors import SensorSuite
    from heli_sitl.sim import Simulator

    cfg = config if isinstance(config, ServeConfig) else ServeConfig.from_args(config)
    key = load_signing_key(str(cfg.signing_key)) if cfg.signing_key is not None else None
    epoch_s = wall_clock()   # sim time 0 in wall time: HIL_GPS time_usec and the .tlog timestamps
    params = load_params(cfg.params) if cfg.params is not None else load_params()
    options = SimOptions(flybar=cfg.flybar, inflow=cfg.inflow, rotor="governor")
    sim = Simulator(params, options)
    sim.reset()
    rates = LoopRates(sensor_hz=cfg.sensor_hz, gps_hz=cfg.gps_hz, telemetry_hz=cfg.telemetry_hz)
    sensors = SensorSuite(cfg.sensor_profile, rng=np.random.default_rng(cfg.seed), home=cfg.home,
                          imu_rate_hz=cfg.sensor_hz, gps_rate_hz=cfg.gps_hz)
    rc_map = load_rc_map(str(cfg.rc_map))
    served = Served(None, sim, [], config=cfg)
    try:
        gcs = _open_gcs(cfg, served, key, wall_clock, rc_map, params)
        if cfg.autopilot == "px4":
            _open_px4(cfg, served, key, wall_clock, epoch_s, gcs)
        elif cfg.autopilot == "ardupilot":
            _open_ardupilot(cfg, served)
        if gcs is not None:
            served.participants.append(gcs)
        served.loop = _make_loop(cfg, sim, sensors, rates, served.participants, clock)
        _attach_recordings(cfg, served, epoch_s, params)
    except BaseException:
        served.close()
        raise
    try:    # the first start of a fresh checkout compiles here (after every argument check), on throwaway objects
        with compiling("the helicopter model"):
            warm = Simulator(params, options)
            warm.reset()
            out = warm.step(np.zeros(4), n=1, throttle=0.0)
            warm_sensors = SensorSuite("ideal", rng=np.random.default_rng(0), home=cfg.home)
            warm_sensors.imu(0.0, out.state, out)
            warm_sensors.gps(0.0, out.state)      # the first GPS frame (0.1 s in) would compile it mid-flight
            if gcs is not None:                   # and the first GLOBAL_POSITION_INT its geodetic position
                from heli_sitl.frames import ned_to_geodetic
                ned_to_geodetic(0.0, 0.0, 0.0, *cfg.home)
            if cfg.autopilot == "px4":
                from autopilot_bridge.px4_hil import warm_up
                warm_up()
    except BaseException:
        served.close()
        raise
    return served


def _open_link(flag: str, uri: str, **kw):
    """MavLink(uri): a socket error (an unknown host, a port in use) becomes a ServeError naming the flag and URI."""
    from autopilot_bridge.link import MavLink
    try:
        return MavLink(uri, **kw)
    except OSError as exc:
        raise ServeError(f"{flag} {uri}: {exc.strerror or exc}") from None


def _open_gcs(cfg: ServeConfig, served: Served, key, wall_clock, rc_map, params):
    """The ground-station link and bridge (None with ``--gcs none``); its RC flies the model without an
    autopilot."""
    from autopilot_bridge.gcs import GcsBridge
    from heli_sitl.rc import RcInput
    if cfg.gcs is None:
        return None
    gl = _open_link("--gcs", cfg.gcs, system_id=cfg.gcs_sysid, component_id=1, signing_key=key,
                    wall_clock=wall_clock, name="gcs", peer_sysids=cfg.gcs_peer_sysids)
    served.links.append(gl)
    rc_input = RcInput(rc_map, timeout_s=cfg.rc_timeout_s, failsafe=cfg.rc_failsafe) \
        if cfg.autopilot == "none" else None
    gcs = GcsBridge(gl, rc_map=rc_map, rc_input=rc_input, home=cfg.home, rc_sysids=cfg.rc_sysids, params=params)
    served.extra["gcs"] = gcs
    return gcs


def _open_px4(cfg: ServeConfig, served: Served, key, wall_clock, epoch_s: float, gcs) -> None:
    from autopilot_bridge.px4_hil import Px4HilBridge
    from autopilot_bridge.swashplate import load_px4_mixer
    pl = _open_link("--px4", cfg.px4, system_id=cfg.instance + 1, component_id=51, signing_key=key,
                    wall_clock=wall_clock, name="px4", takeover=cfg.px4_takeover)
    served.links.append(pl)
    mixer = load_px4_mixer(str(cfg.px4_mixer))
    px4 = Px4HilBridge(pl, mixer, home=cfg.home, rc_source=(gcs.rc_pwm if gcs is not None else None),
                       unix_epoch_s=epoch_s, loss_hold_s=cfg.px4_loss_hold_s,
                       lockstep_pacing=cfg.pacing == "lockstep")
    served.participants.append(px4)
    served.extra["px4"] = px4


def _open_ardupilot(cfg: ServeConfig, served: Served) -> None:
    from autopilot_bridge.ardupilot_json import ArduPilotJsonBridge
    ap = ArduPilotJsonBridge(ardupilot_swash(cfg), host=cfg.ardupilot_host, port=cfg.ardupilot_port,
                             allow_remote=True)      # from_args checked --ardupilot-allow-remote
    served.participants.append(ap)
    served.extra["ardupilot"] = ap


def _make_loop(cfg: ServeConfig, sim, sensors, rates, participants, clock):
    from heli_sitl.loop import SitlLoop
    loop = SitlLoop(sim, sensors, participants, rates=rates, pacing=cfg.pacing, speed=cfg.speed, clock=clock)
    if cfg.effects:
        loop.command_effects = CommandEffects(cfg.effects, loop.frame_us * 1e-6)
    return loop


def _attach_recordings(cfg: ServeConfig, served: Served, epoch_s: float, params) -> None:
    """--tlog: a tap on every MAVLink link; --rrd: a frame hook. Both after everything else is open."""
    loop = served.loop
    if cfg.tlog is not None:
        served.tlog = TlogTap(cfg.tlog, loop, round(epoch_s * 1e6))
        for link in served.links:
            link.tap = served.tlog
        loop.frame_hooks.append(served.tlog.on_frame)
    if cfg.rrd is not None:
        from heli_sitl.recording import Recorder
        # blocks of 0.5 s of sim time but at most 0.25 s of wall time (a SIGKILL loses at most that): in
        # real time the wall bound applies, in a fast lockstep run the blocks (and sends) are fewer
        served.recorder = RunRecorder(Recorder(cfg.rrd, params=params, block_s=0.5, block_wall_s=0.25),
                                      served.participants)
        loop.frame_hooks.append(served.recorder)


def jitter_text(loop) -> str:
    """'jitter p50 .. p99 .. max .. ms' of the real-time frames' step period ('' before there are any)."""
    j = loop.stats.jitter()
    if j["n"] == 0:
        return ""
    return (f"jitter p50 {j['p50_s'] * 1e3:.3f} p99 {j['p99_s'] * 1e3:.3f} max {j['max_s'] * 1e3:.3f} ms")


class StatusLine:
    """sim time, real-time factor, per-link state, messages/s in/out, rejects; refreshed at ``hz`` wall."""

    def __init__(self, served: Served, hz: float, out=sys.stderr):
        self.s = served
        self.period = 1.0 / hz if hz > 0 else math.inf
        self.out = out
        self.clock = served.loop.clock
        self._t_wall = None
        self._t_sim = 0.0
        self._prev: dict = {}

    def line(self) -> str:
        loop = self.s.loop
        now = self.clock.now()
        t_sim = loop.t_us * 1e-6
        dt_wall = (now - self._t_wall) if self._t_wall is not None else 0.0
        rtf = (t_sim - self._t_sim) / dt_wall if dt_wall > 0 else float("nan")
        parts = [f"t {t_sim:9.2f} s", f"rtf {rtf:5.2f}", f"cmd {loop.last_command.source}"]
        for p in self.s.participants:
            st = p.status()
            prev = self._prev.get(p.name, st)
            rx_s = (st["rx"] - prev["rx"]) / dt_wall if dt_wall > 0 else 0.0
            tx_s = (st["tx"] - prev["tx"]) / dt_wall if dt_wall > 0 else 0.0
            parts.append(f"{p.name}: {st['link']} in {rx_s:6.0f}/s out {tx_s:6.0f}/s rej {st['rejects']}")
            self._prev[p.name] = st
        j = jitter_text(loop)
        if j:
            parts.append(j)
        self._t_wall, self._t_sim = now, t_sim
        return " | ".join(parts)

    def maybe_print(self, frame=None) -> None:
        """After a frame, and every wait slice of a lockstep wait (the line keeps its rate while the loop
        waits for an answer)."""
        now = self.clock.now()
        if self._t_wall is None:
            self.line()
            return
        if now - self._t_wall >= self.period:
            self.out.write("\r" + self.line() + "\x1b[K")
            self.out.flush()


@dataclass(frozen=True)
class Watch:
    """One counter :class:`EventLog` follows: ``attr`` of the participant's ``counters`` (``on="bridge"``) or of
    its link's (``on="link"``); a rise is logged at ``level`` as ``"<participant>: <text>"`` (``{n}``: by how
    much, ``{total}``: the count so far)."""
    attr: str
    level: int
    text: str
    on: Literal["bridge", "link"] = "bridge"


WATCHES: tuple[Watch, ...] = (
    Watch("connects", logging.INFO, "connected ({total} so far)", "link"),
    Watch("disconnects", logging.WARNING, "disconnected", "link"),
    Watch("refused_peers", logging.WARNING, "refused {n} connection(s) of another client (the first keeps the port)",
          "link"),
    Watch("rx_foreign", logging.WARNING, "ignored {n} datagram(s) from other addresses than its peer", "link"),
    Watch("rx_flood_dropped", logging.WARNING, "dropped {n} datagram(s) of a flood unread", "link"),
    Watch("rx_bad_crc", logging.WARNING, "{n} frame(s) with a bad CRC", "link"),
    Watch("rx_bad_signature", logging.WARNING, "{n} frame(s) unsigned or wrongly signed (refused)", "link"),
    Watch("rx_bad_timestamp", logging.WARNING, "{n} signed frame(s) with a replayed or out-of-range timestamp",
          "link"),
    Watch("reconnects", logging.WARNING, "PX4 reconnected ({total} so far)"),
    Watch("loss_holds", logging.WARNING, "PX4 lost in flight: holding its last command (--px4-loss-hold)"),
    Watch("loss_failsafes", logging.WARNING, "PX4 still lost: the default command (motor off)"),
    Watch("actuator_rejected", logging.WARNING, "{n} HIL_ACTUATOR_CONTROLS rejected (wrong length, non-finite)"),
    Watch("actuator_clamped", logging.WARNING, "{n} actuator control(s) outside -1..1 clamped"),
    Watch("lost", logging.WARNING, "ArduPilot silent for 1 s: lockstep released, real time until it returns"),
    Watch("peer_changes", logging.WARNING, "a new ArduPilot address took the port over (the old one was lost)"),
    Watch("rx_restarts", logging.INFO, "ArduPilot restarted (its frame count went back)"),
    Watch("rx_refused_peer", logging.WARNING, "refused {n} servo packet(s) from other local sockets"),
    Watch("rx_refused_dropped", logging.WARNING, "the kernel dropped {n} datagram(s) of other local sockets"),
    Watch("rx_bad_size", logging.WARNING, "{n} datagram(s) of a wrong size"),
    Watch("rx_bad_magic", logging.WARNING, "{n} datagram(s) with a wrong magic number"),
    Watch("rx_bad_pwm", logging.WARNING, "{n} servo packet(s) the swashplate could not map"),
    Watch("servo_clamped", logging.WARNING, "{n} servo pulse(s) outside SERVOn_MIN..MAX clamped"),
    Watch("rc_wrong_sender", logging.WARNING, "{n} RC message(s) from a system id not accepted (--rc-sysid)"),
    Watch("rc_expired", logging.WARNING, "RC lost: failsafe ({total} so far)"),
)


class EventLog:
    """serve's warnings as they happen: every ``period_s`` of wall time (the loop's clock; after frames and
    during lockstep waits) it compares the :data:`WATCHES` counters of each participant with their last values
    and logs each rise as one record of the ``heli_sitl.serve`` logger, and the loop's real-time overruns."""

    def __init__(self, served: Served, period_s: float = 0.25, logger: logging.Logger = LOG):
        self.s = served
        self.period_s = float(period_s)
        self.log = logger
        self.clock = served.loop.clock
        self._next = None
        self._last: dict = {}
        self._items = []
        for p in served.participants:
            for w in WATCHES:
                obj = getattr(getattr(p, "link", None), "counters", None) if w.on == "link" else \
                    getattr(p, "counters", None)
                if obj is not None and hasattr(obj, w.attr):
                    self._items.append((p.name, obj, w))
                    self._last[(p.name, w.attr, w.on)] = getattr(obj, w.attr)
        self._overruns = served.loop.stats.overruns

    def check(self, _frame=None) -> None:
        """Log what rose since the last look, at most every ``period_s`` (a loop ``on_checkpoint`` / ``on_wait``)."""
        now = self.clock.now()
        if self._next is not None and now < self._next:
            return
        self._next = now + self.period_s
        self.flush()

    def flush(self) -> None:
        """Log what rose since the last look, now (at the end of a run, before the summary)."""
        for name, obj, w in self._items:
            k = (name, w.attr, w.on)
            v = getattr(obj, w.attr)
            n = v - self._last[k]
            if n > 0:
                self._last[k] = v
                self.log.log(w.level, f"{name}: " + w.text.format(n=n, total=v))
        st = self.s.loop.stats
        if st.overruns > self._overruns:
            self.log.warning(f"loop: {st.overruns - self._overruns} overrun(s): a frame more than "
                             f"{self.s.loop.max_lag_s:g} s late, the real-time schedule restarted "
                             f"({st.lost_s:.3f} s lost so far)")
            self._overruns = st.overruns


def _chain(*fns):
    fns = [f for f in fns if f is not None]
    if len(fns) == 1:
        return fns[0]

    def both(*a):
        for f in fns:
            f(*a)
    return both


def main(args) -> int:
    from autopilot_bridge.uri import LinkError
    status_on = getattr(args, "status_hz", 0) > 0
    setup_logging(log_level(getattr(args, "verbose", 0) + getattr(args, "top_verbose", 0),
                            getattr(args, "quiet", 0) + getattr(args, "top_quiet", 0)),
                  prog="heli-sitl serve", status_line=status_on)
    try:
        cfg = ServeConfig.from_args(args)
        served = build(cfg)
    except (LinkError, ServeError, ValueError, OSError) as exc:
        print(f"heli-sitl serve: {exc}", file=sys.stderr)
        return 2
    loop = served.loop
    if cfg.rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.rt_priority))
        except (PermissionError, AttributeError, OSError) as exc:
            LOG.warning(f"--rt-priority refused ({exc}); using the default scheduler")
    status = StatusLine(served, cfg.status_hz) if cfg.status_hz > 0 else None
    events = EventLog(served)
    # rate-limited by the wall clock: at the loop's checkpoints (not every frame, so the compiled frames run)
    loop.on_checkpoint = _chain(status.maybe_print if status is not None else None, events.check)
    loop.on_wait = _chain(status.maybe_print if status is not None else None, events.check)

    def _stop(signum, _frame):
        loop.stop()
        if signum == signal.SIGINT:   # a second Ctrl-C interrupts at once
            signal.signal(signal.SIGINT, signal.default_int_handler)

    old = signal.signal(signal.SIGTERM, _stop)
    old_int = signal.signal(signal.SIGINT, _stop)
    print(f"heli-sitl serve: autopilot={cfg.autopilot} gcs={cfg.gcs or 'none'} pacing={loop.pacing} "
          f"frame {loop.frame_us} us x {loop.substeps} physics steps"
          + (" effects " + " ".join(effect_text(e) for e in cfg.effects) if cfg.effects else ""), file=sys.stderr)
    try:
        loop.run(cfg.duration_s)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        signal.signal(signal.SIGINT, old_int)
        events.flush()                       # what happened since the last check, before the summary
        st = loop.stats
        print(f"\nheli-sitl serve: stopped at t = {loop.t_us * 1e-6:.3f} s after {st.frames} frames "
              f"({st.lockstep_frames} lockstep)", file=sys.stderr)
        j = jitter_text(loop)
        if j:
            print(f"  step period {j} over {st.period_err.n} periods; behind real time "
                  f"{loop.realtime_lag_s() * 1e3:.3f} ms, overruns {st.overruns}", file=sys.stderr)
        for p in served.participants:
            c = getattr(p, "counters", None)
            lk = getattr(p, "link", None)
            d = dict(c.as_dict()) if c is not None else {}
            if lk is not None:
                d.update({f"link_{k}": v for k, v in lk.counters.as_dict().items()})
            print(f"  {p.name}: " + ", ".join(f"{k}={v}" for k, v in d.items() if v), file=sys.stderr)
        served.close()
        if served.tlog is not None:
            errs = sum(lk.tap_errors for lk in served.links)
            print(f"  tlog: {served.tlog.count} frames -> {served.tlog.path}"
                  + (f" ({errs} write errors)" if errs else ""), file=sys.stderr)
        if served.recorder is not None:
            print(f"  rrd: {served.recorder.frames} frames -> {served.recorder.rec.path}", file=sys.stderr)
    return 0
