"""`heli-sitl serve`: run the SITL loop for PX4, ArduPilot or a ground station, with a live status line.

    heli-sitl serve --autopilot px4|ardupilot|none --gcs udpout:127.0.0.1:14550 [options]

``--autopilot px4``: HIL over TCP (``--px4 tcpin:127.0.0.1:4560``), lockstep. ``ardupilot``: the JSON interface on
UDP 9002, lockstep. ``none``: the ground station's RC (RC_CHANNELS_OVERRIDE / RC_CHANNELS) flies the model
through the RC map, paced in real time. The status line shows sim time, real-time factor, each link's state,
messages/s in and out and the reject counters. Ctrl-C stops it and prints the counters.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DEFAULT_MIXER = REPO / "params" / "px4_heli.toml"
DEFAULT_RC_MAP = REPO / "params" / "rc" / "mode2.toml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--autopilot", choices=("px4", "ardupilot", "none"), default="none")
    p.add_argument("--gcs", default="udpout:127.0.0.1:14550",
                   help="ground-station link URI (udpin/udpout/tcpin/tcp:HOST:PORT) or 'none'")
    p.add_argument("--gcs-sysid", type=int, default=1, help="system id of the sim's telemetry (default 1)")
    p.add_argument("--rc-sysid", type=int, action="append", default=None,
                   help="system id(s) accepted for RC_CHANNELS_OVERRIDE (default 255)")
    p.add_argument("--px4", default="tcpin:127.0.0.1:4560", help="PX4 HIL link URI (PX4 connects to it)")
    p.add_argument("--px4-mixer", default=str(DEFAULT_MIXER), help="PX4 helicopter mixer params (TOML)")
    p.add_argument("--ardupilot-host", default="127.0.0.1")
    p.add_argument("--ardupilot-port", type=int, default=9002)
    p.add_argument("--swash", choices=("H3_120", "H3_140", "H1"), default="H3_120",
                   help="ArduPilot swashplate type (H_SW_TYPE)")
    p.add_argument("--params", default=None, help="airframe params TOML (default params/ikarus_eco.toml)")
    p.add_argument("--rc-map", default=str(DEFAULT_RC_MAP))
    p.add_argument("--rc-failsafe", choices=("hold", "neutral", "collective_down"), default="collective_down")
    p.add_argument("--rc-timeout", type=float, default=0.5, help="RC loss failsafe after this many s")
    p.add_argument("--pacing", choices=("realtime", "lockstep", "afap"), default=None,
                   help="default: lockstep with an autopilot, realtime without")
    p.add_argument("--speed", type=float, default=None, help="real-time factor for pacing (default 1 / as fast "
                   "as the autopilot answers in lockstep)")
    p.add_argument("--sensor-hz", type=float, default=250.0, help="HIL_SENSOR / frame rate")
    p.add_argument("--gps-hz", type=float, default=10.0)
    p.add_argument("--telemetry-hz", type=float, default=20.0)
    p.add_argument("--flybar", choices=("rotating", "averaged", "none"), default="rotating")
    p.add_argument("--inflow", choices=("none", "uniform", "dynamic"), default="none")
    p.add_argument("--sensor-profile", default="jmavsim")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--home", default="47.397742,8.545594,488.0", help="lat_deg,lon_deg,alt_m of the NED origin")
    p.add_argument("--signing-key", default=None,
                   help="MAVLink 2 signing key file (64 hex digits or a passphrase); required to bind beyond "
                        "loopback")
    p.add_argument("--duration", type=float, default=None, help="stop after this many s of sim time")
    p.add_argument("--status-hz", type=float, default=2.0, help="status line refresh rate (0: off)")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="run the loop under SCHED_FIFO with this priority (Linux, root or CAP_SYS_NICE); "
                        "keeps real-time jitter low on a busy machine")


class ServeError(ValueError):
    pass


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise ServeError(f"--home {text!r}: expected LAT_DEG,LON_DEG,ALT_M") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise ServeError(f"--home {text!r}: out of range")
    return lat, lon, alt


@dataclass
class Served:
    """Everything `serve` builds, for tests that drive it in-process."""
    loop: object
    sim: object
    participants: list
    links: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def close(self) -> None:
        for p in self.participants:
            c = getattr(p, "close", None)
            if c is not None:
                c()
        for link in self.links:
            link.close()


def build(args, *, clock=None, wall_clock=time.time) -> Served:
    """Compose the simulator, sensors, bridges and loop from parsed arguments."""
    from autopilot_bridge.gcs import GcsBridge
    from autopilot_bridge.link import MavLink, load_signing_key
    from heli_sitl.loop import LoopRates, SitlLoop
    from heli_sitl.model import SimOptions
    from heli_sitl.params import load_params
    from heli_sitl.rc import RcInput, load_rc_map
    from heli_sitl.sensors import SensorSuite
    from heli_sitl.sim import Simulator

    home = _home(args.home)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    params = load_params(args.params) if args.params else load_params()
    sim = Simulator(params, SimOptions(flybar=args.flybar, inflow=args.inflow, rotor="governor"))
    sim.reset()
    rates = LoopRates(sensor_hz=args.sensor_hz, gps_hz=args.gps_hz, telemetry_hz=args.telemetry_hz)
    sensors = SensorSuite(args.sensor_profile, rng=np.random.default_rng(args.seed), home=home,
                          imu_rate_hz=args.sensor_hz, gps_rate_hz=args.gps_hz)
    rc_map = load_rc_map(args.rc_map)
    participants, links = [], []
    extra: dict = {}
    gcs = None
    if args.gcs and args.gcs != "none":
        gl = MavLink(args.gcs, system_id=args.gcs_sysid, component_id=1, signing_key=key, wall_clock=wall_clock,
                     name="gcs")
        links.append(gl)
        rc_input = RcInput(rc_map, timeout_s=args.rc_timeout, failsafe=args.rc_failsafe) \
            if args.autopilot == "none" else None
        gcs = GcsBridge(gl, rc_map=rc_map, rc_input=rc_input, home=home,
                        rc_sysids=tuple(args.rc_sysid or (255,)))
        extra["gcs"] = gcs
    if args.autopilot == "px4":
        from autopilot_bridge.px4_hil import Px4HilBridge
        from autopilot_bridge.swashplate import load_px4_mixer
        pl = MavLink(args.px4, system_id=1, component_id=51, signing_key=key, wall_clock=wall_clock, name="px4")
        links.append(pl)
        mixer = load_px4_mixer(args.px4_mixer)
        px4 = Px4HilBridge(pl, mixer, home=home, rc_source=(gcs.rc_pwm if gcs is not None else None),
                           unix_epoch_s=wall_clock())
        participants.append(px4)
        extra["px4"] = px4
    elif args.autopilot == "ardupilot":
        from autopilot_bridge.ardupilot_json import ArduPilotJsonBridge
        from autopilot_bridge.swashplate import ArduPilotSwash
        ap = ArduPilotJsonBridge(ArduPilotSwash(kind=args.swash), host=args.ardupilot_host,
                                 port=args.ardupilot_port, allow_remote=key is not None)
        participants.append(ap)
        extra["ardupilot"] = ap
    if gcs is not None:
        participants.append(gcs)
    pacing = args.pacing or ("lockstep" if args.autopilot != "none" else "realtime")
    loop = SitlLoop(sim, sensors, participants, rates=rates, pacing=pacing, speed=args.speed, clock=clock)
    return Served(loop, sim, participants, links, extra)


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
        self._t_wall, self._t_sim = now, t_sim
        return " | ".join(parts)

    def maybe_print(self, frame) -> None:
        now = self.clock.now()
        if self._t_wall is None:
            self.line()
            return
        if now - self._t_wall >= self.period:
            self.out.write("\r" + self.line() + "\x1b[K")
            self.out.flush()


def main(args) -> int:
    from autopilot_bridge.link import LinkError
    try:
        served = build(args)
    except (LinkError, ServeError, ValueError, OSError) as exc:
        print(f"heli-sitl serve: {exc}", file=sys.stderr)
        return 2
    loop = served.loop
    if args.rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except (PermissionError, AttributeError, OSError) as exc:
            print(f"heli-sitl serve: --rt-priority refused ({exc}); using the default scheduler", file=sys.stderr)
    status = StatusLine(served, args.status_hz) if args.status_hz > 0 else None
    if status is not None:
        loop.on_frame = status.maybe_print

    def _stop(signum, _frame):
        loop.stop()

    old = signal.signal(signal.SIGTERM, _stop)
    print(f"heli-sitl serve: autopilot={args.autopilot} gcs={args.gcs} pacing={loop.pacing} "
          f"frame {loop.frame_us} us x {loop.substeps} physics steps", file=sys.stderr)
    try:
        loop.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        st = loop.stats
        print(f"\nheli-sitl serve: stopped at t = {loop.t_us * 1e-6:.3f} s after {st.frames} frames "
              f"({st.lockstep_frames} lockstep)", file=sys.stderr)
        for p in served.participants:
            c = getattr(p, "counters", None)
            lk = getattr(p, "link", None)
            d = dict(c.as_dict()) if c is not None else {}
            if lk is not None:
                d.update({f"link_{k}": v for k, v in lk.counters.as_dict().items()})
            print(f"  {p.name}: " + ", ".join(f"{k}={v}" for k, v in d.items() if v), file=sys.stderr)
        served.close()
    return 0
