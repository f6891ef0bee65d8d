"""ArduPilot's JSON external-simulator interface (SIM_JSON): binary servo packets in, compact JSON out.

ArduPilot (``--model JSON``) sends UDP to port 9002 (``127.0.0.1`` by default here):
    struct <HHI16H>: magic 18458, frame_rate (Hz), frame_count, pwm[16] (us)      (40 bytes)
    struct <HHI32H>: magic 29569, frame_rate, frame_count, pwm[32]                 (72 bytes)
and blocks until it gets the reply, sent back to the sender's address:
    "\\n" + {"timestamp":s,"imu":{"gyro":[p,q,r],"accel_body":[ax,ay,az]},"position":[n,e,d],
             "velocity":[vn,ve,vd],"quaternion":[w,x,y,z]} + "\\n"
with no spaces (its parser needs ``"key":value``), timestamp in seconds of sim time, strictly increasing
(a timestamp going backwards is a reset to ArduPilot). gyro FRD rad/s, accel_body FRD specific force m/s^2,
position/velocity NED m and m/s, quaternion body-to-NED (w, x, y, z).

ArduPilot's side (libraries/SITL/SIM_JSON.cpp): each scheduler tick it sends one servo packet and blocks
for a reply (100 ms receive timeout; after about 1 s without one it sends the same packet again, same
frame_count). Its frame_count goes up by one per reply it accepts. It takes the newest complete
newline-framed record, needs timestamp, imu/gyro, imu/accel_body, position, velocity and an attitude, and
advances its clock by the timestamp difference; that difference is also its IMU sample interval, so the
frame rate is the gyro rate its pre-arm check compares with 1.8 x its loop rate (400 Hz copter: a frame of
at most 1.39 ms, hence ``serve``'s 1000 Hz default for ArduPilot). A timestamp going backwards is a physics
reset to it; a step of 0.1 s or more is taken without pacing.

Lockstep: each new servo packet lets the loop step one frame; the reply carries the state after it. A
packet with the same frame_count as the last one is a resend: it is answered again without stepping. A
smaller frame_count is an ArduPilot restart: accepted, the sim goes on from its current time. Packets of the
wrong size or magic are counted and dropped. If no packet comes for ``lost_timeout_s`` (injected monotonic
clock, counted from the owner's last packet or the reply to it, whichever is later: a sim that takes long to
answer does not lose its ArduPilot) the bridge lets go of the clock and the loop goes back to real time until
ArduPilot returns.

Peers: the first address that sends a valid servo packet owns the port; packets from any other address are
counted (``rx_refused_peer``), never parsed into the model, never answered. When the owner has been lost
(``lost_timeout_s`` without a packet: a restarted ArduPilot sends from a new port) the next valid sender
takes the port over (``peer_changes``).

Floods: the owner gets a socket of its own, bound to the same address and ``connect``-ed to the owner, so the
kernel queues the owner's packets apart from everyone else's: a flood from other local sockets cannot push
the owner's packets out of a full receive buffer (a lost packet stalls ArduPilot 1 s, then it resends). The
listening socket keeps the strangers: while the owner flies, it is read at most every ``stranger_period_s`` for
at most ``max_poll_s`` (20 ms and 0.1 ms: 0.5 % of the time at most, whatever comes; reading them only counts
them), the datagrams read are counted, and the kernel drops what overflows its buffer (counted from the
socket's SO_MEMINFO where Linux has it, ``rx_refused_dropped``). SO_REUSEADDR is set on the two sockets only
while the owner's socket binds, so no other process can bind the port. Where the second bind fails, one socket
serves all (the owner's packets then compete with a flood for the buffer).

Servos (heli_sitl.swashplate.ArduPilotSwash, built from an ArduPilot .parm by ``serve --ardupilot-params``):
swashplate servos 1-3, tail, rotor speed (RSC) on the outputs SERVOn_FUNCTION names. Pulses outside
SERVOn_MIN..MAX are clamped and counted (``servo_clamped``), the policy of heli_sitl.limits.
"""
from __future__ import annotations

import math
import platform
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot_bridge.uri import LinkError, is_loopback
from heli_sitl.frames import quat_from_euler
from heli_sitl.loop import Command, Frame
from heli_sitl.state import S

MAGIC_16 = 18458
MAGIC_32 = 29569
PKT_16 = struct.Struct("<HHI16H")
PKT_32 = struct.Struct("<HHI32H")
DEFAULT_PORT = 9002


@dataclass
class JsonCounters:
    rx_packets: int = 0
    rx_bytes: int = 0
    rx_bad_size: int = 0
    rx_bad_magic: int = 0
    rx_bad_pwm: int = 0        # a packet whose servo values the swashplate refused
    rx_refused_peer: int = 0   # a packet from another address than the owner of the port
    rx_refused_dropped: int = 0  # strangers' packets the kernel dropped (listening socket full, SO_MEMINFO)
    peer_changes: int = 0      # a new owner after the old one was lost
    servo_clamped: int = 0     # servo pulses outside SERVOn_MIN..MAX, clamped (heli_sitl.limits)
    rx_resends: int = 0
    rx_restarts: int = 0
    rx_truncated_polls: int = 0
    tx_replies: int = 0
    tx_errors: int = 0
    lost: int = 0

    @property
    def rejects(self) -> int:
        return self.rx_bad_size + self.rx_bad_magic + self.rx_bad_pwm

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["rejects"] = self.rejects
        return d


# SO_MEMINFO (Linux >= 4.6, asm-generic value; not in Python's socket module): the socket's memory counters,
# the 9th of which (SK_MEMINFO_DROPS) is how many datagrams the kernel dropped from its full queue
_SO_MEMINFO = 55
_MEMINFO_DROPS = 8


def _kernel_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped from ``sock``'s full receive queue, None where it cannot say."""
    if not (sys.platform.startswith("linux") and platform.machine() in
            ("x86_64", "aarch64", "arm64", "i686", "armv7l", "riscv64", "ppc64le")):
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * (_MEMINFO_DROPS + 1))
    except OSError:
        return None
    if len(raw) < 4 * (_MEMINFO_DROPS + 1):
        return None
    return struct.unpack_from("I", raw, 4 * _MEMINFO_DROPS)[0]


def parse_servo_packet(data: bytes):
    """bytes -> (frame_rate, frame_count, pwm (16 or 32,) float array) or a reason string."""
    n = len(data)
    if n == PKT_16.size:
        magic, rate, count, *pwm = PKT_16.unpack(data)
        if magic != MAGIC_16:
            return "magic"
    elif n == PKT_32.size:
        magic, rate, count, *pwm = PKT_32.unpack(data)
        if magic != MAGIC_32:
            return "magic"
    else:
        return "size"
    return rate, count, np.asarray(pwm, dtype=float)


def _fmt(v: float) -> str:
    v = float(v)
    if not math.isfinite(v):
        v = 0.0
    return repr(round(v, 9))


def encode_state_json(t_s: float, state, accel_frd, gyro_frd) -> bytes:
    """The reply ArduPilot's SIM_JSON parser reads: compact JSON, no spaces, framed by newlines."""
    x = np.asarray(state, dtype=float)
    q = quat_from_euler(float(x[S["phi"]]), float(x[S["theta"]]), float(x[S["psi"]]))

    def vec(v):
        return "[" + ",".join(_fmt(c) for c in v) + "]"

    body = ('{"timestamp":' + _fmt(t_s)
            + ',"imu":{"gyro":' + vec(gyro_frd) + ',"accel_body":' + vec(accel_frd) + '}'
            + ',"position":' + vec((x[S["x"]], x[S["y"]], x[S["z"]]))
            + ',"velocity":' + vec((x[S["vx"]], x[S["vy"]], x[S["vz"]]))
            + ',"quaternion":' + vec(q) + '}')
    return ("\n" + body + "\n").encode("ascii")


class ArduPilotJsonBridge:
    """The ArduPilot participant of the SITL loop (heli_sitl.loop.Participant).

    ``swash``: autopilot_bridge.swashplate.ArduPilotSwash (``pwm_to_delta(pwm (16,)) -> (delta, throttle)``).
    ``host``/``port``: where to listen (port 0: a free port, see ``.local_port``). Binding beyond loopback
    needs ``allow_remote=True`` (the JSON protocol has no authentication).
    """

    name = "ardupilot"

    def __init__(self, swash, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, allow_remote: bool = False,
                 lost_timeout_s: float = 1.0, max_packets_per_poll: int = 4096, max_poll_s: float = 0.0001,
                 stranger_period_s: float = 0.02, clock: Callable[[], float] = time.monotonic,
                 budget_clock: Callable[[], float] = time.monotonic):
        if not is_loopback(host) and not allow_remote:
            raise LinkError(f"ArduPilot JSON on {host}:{port}: binding beyond loopback needs allow_remote "
                            "(the JSON interface has no signing)")
        self.swash = swash
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # the owner's socket binds beside it
            self.sock.bind((host, port))
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)   # ... and nobody else
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self._drops0 = _kernel_drops(self.sock)     # None: the platform does not say (no rx_refused_dropped)
        self._owner_sock: socket.socket | None = None    # connected to the owner (its own kernel queue)
        self.lost_timeout_s = float(lost_timeout_s)
        self.max_packets = int(max_packets_per_poll)
        self.max_poll_s = float(max_poll_s)
        self.stranger_period_s = float(stranger_period_s)
        self._next_strangers = -math.inf
        self.clock = clock                  # the lost-owner timeout
        self.budget_clock = budget_clock    # the strangers' share of the CPU (wall time whatever the tests inject)
        self.counters = JsonCounters()
        self.peer = None
        self.frame_rate = 0
        self._last_count: int | None = None
        self._pending = False        # a new servo packet waits to be stepped
        self._resend = False         # the last packet was a resend: answer it again
        self._pwm: np.ndarray | None = None
        self._delta = np.zeros(4)
        self._throttle = 0.0
        self._lockstep = False
        # the owner's turn began (its last packet, or our reply to it, whichever is later): the lost timeout counts
        # from here, so time the sim itself spends between a packet and its reply (a first-use compile, a stall)
        # is never charged to ArduPilot
        self._quiet_since: float | None = None
        self._last_reply: bytes | None = None
        self._last_t_s = -math.inf

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def servo_pwm(self) -> np.ndarray | None:
        """The servo outputs (us) of the last accepted packet (16 or 32), None before the first (recordings)."""
        return self._pwm

    # --------------------------------------------------------------------------------- incoming
    def _own(self, addr) -> None:
        """Give the owner ``addr`` a socket of its own: bound beside the listening one, connected to it."""
        self._close_owner()
        own = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            own.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            own.bind(self.sock.getsockname())
            own.connect(addr)
            own.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
            own.setblocking(False)
            self._owner_sock = own
        except OSError:
            own.close()                 # one socket serves all (the owner competes with floods for the buffer)
        finally:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
            except OSError:
                pass

    def _close_owner(self) -> None:
        if self._owner_sock is not None:
            try:
                self._owner_sock.close()
            except OSError:
                pass
            self._owner_sock = None

    def _take(self, data: bytes, addr) -> None:
        """One datagram that may step the model: the owner's, or anyone's while the port has no live owner."""
        c = self.counters
        r = parse_servo_packet(data)
        if isinstance(r, str):
            if r == "size":
                c.rx_bad_size += 1
            else:
                c.rx_bad_magic += 1
            return
        rate, count, pwm = r
        try:
            delta, throttle = self.swash.pwm_to_delta(pwm[:16])
            delta = np.asarray(delta, dtype=float)
            throttle = float(throttle)
            if delta.shape != (4,) or not np.all(np.isfinite(delta)) or not math.isfinite(throttle):
                raise ValueError("non-finite")
        except Exception:  # noqa: BLE001 - a packet the swashplate cannot map is a counted reject
            c.rx_bad_pwm += 1
            return
        c.servo_clamped += int(getattr(self.swash, "last_clamped", 0))
        c.rx_packets += 1
        if addr != self.peer:
            if self.peer is not None:
                c.peer_changes += 1             # the owner was lost; a restarted ArduPilot takes over
                self._last_count = None
            self.peer = addr
            self._own(addr)
        self.frame_rate = int(rate)
        self._quiet_since = self.clock()
        if self._last_count is not None and count == self._last_count:
            c.rx_resends += 1
            self._resend = True
            return
        if self._last_count is not None and count < self._last_count:
            c.rx_restarts += 1
        self._last_count = count
        self._pwm = pwm
        self._delta, self._throttle = delta, min(max(throttle, 0.0), 1.0)
        self._pending = True
        self._lockstep = True

    def poll(self, t_s: float) -> None:
        c = self.counters
        own = self._owner_sock
        if own is not None:                     # the owner's queue first, whole (ArduPilot sends one at a time)
            for _ in range(self.max_packets):
                try:
                    data, addr = own.recvfrom(2048)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break                       # e.g. ICMP port unreachable: the owner went away
                c.rx_bytes += len(data)
                if addr != self.peer:           # queued in the instant between its bind and connect
                    c.rx_refused_peer += 1
                    continue
                self._take(data, addr)
        now = self.budget_clock()
        if own is not None and self._lockstep and now < self._next_strangers:
            self._after_poll()
            return                              # strangers wait their turn (the kernel drops the overflow)
        self._next_strangers = now + self.stranger_period_s
        deadline = now + self.max_poll_s
        for i in range(self.max_packets):       # the listening socket: strangers, or a first / new owner
            if i and self.budget_clock() > deadline:
                c.rx_truncated_polls += 1
                break
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            c.rx_bytes += len(data)
            if self.peer is not None and addr != self.peer and self._lockstep:
                c.rx_refused_peer += 1          # the port has an owner that is still talking
                continue
            self._take(data, addr)
        else:
            c.rx_truncated_polls += 1
        if self._drops0 is not None:
            d = _kernel_drops(self.sock)
            if d is not None:
                c.rx_refused_dropped = d - self._drops0
        self._after_poll()

    def _after_poll(self) -> None:
        c = self.counters
        if self._resend and self._last_reply is not None and self.peer is not None:
            self._send(self._last_reply)
        self._resend = False
        if self._lockstep and self._quiet_since is not None and not self._pending:
            if self.clock() - self._quiet_since > self.lost_timeout_s:
                self._lockstep = False
                c.lost += 1

    # --------------------------------------------------------------------------- loop protocol
    def holds_clock(self) -> bool:
        return self._lockstep

    def answered(self) -> bool:
        return self._pending

    def wait(self, timeout_s: float) -> None:
        """Until the owner's next packet (in lockstep: strangers wait in their queue), or any, or timeout_s."""
        socks = [self._owner_sock] if (self._owner_sock is not None and self._lockstep) else \
            [s for s in (self._owner_sock, self.sock) if s is not None]
        try:
            select.select(socks, [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            pass

    def command(self, t_s: float) -> Command | None:
        if self._pwm is None:
            return None
        return Command(self._delta.copy(), self._throttle, "ardupilot", self._throttle > 0)

    def status(self) -> dict:
        c = self.counters
        state = "lockstep" if self._lockstep else ("seen" if self.peer else "waiting")
        return {"link": state, "rx": c.rx_packets, "tx": c.tx_replies, "rejects": c.rejects}

    # ------------------------------------------------------------------------------- recording
    def tap_channels(self) -> tuple[str, ...]:
        """The channels a recording declares up front (the first 8 servo outputs; :meth:`tap` gives 16)."""
        return tuple(f"actuators/servo{i + 1}_us" for i in range(8))

    def tap(self, frame: Frame) -> dict:
        """ArduPilot's servo outputs (us) behind this frame's command, while they drive the model."""
        if frame.command.source != self.name or self._pwm is None:
            return {}
        return {f"actuators/servo{i + 1}_us": v for i, v in enumerate(self._pwm[:16].tolist())}

    # -------------------------------------------------------------------------------- outgoing
    def _send(self, data: bytes) -> None:
        try:
            if self._owner_sock is not None:
                self._owner_sock.send(data)
            else:
                self.sock.sendto(data, self.peer)
            self.counters.tx_replies += 1
        except OSError:
            self.counters.tx_errors += 1

    def publish(self, frame: Frame) -> None:
        if self.peer is None or not self._pending:
            return  # only answer servo packets (ArduPilot blocks on its request, not on a stream)
        self._pending = False
        self._last_t_s = frame.t_s
        self._last_reply = encode_state_json(frame.t_s, frame.state, frame.imu.accel_frd, frame.imu.gyro_frd)
        self._send(self._last_reply)
        self._quiet_since = self.clock()

    def close(self) -> None:
        self._close_owner()
        try:
            self.sock.close()
        except OSError:
            pass
