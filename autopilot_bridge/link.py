"""MAVLink 2 connections chosen by URI, with heartbeat, signing and robustness counters.

URIs (cflib style: the transport is picked by the scheme): udpin, udpout, tcpin, tcp (autopilot_bridge.uri);
port 0 binds a free port (tests); ``.local_port`` tells which.

Modules: autopilot_bridge.uri (URIs), .transports (the sockets), .codec (packing, CRC, framing), .signing (keys
and signing state); this one puts them together as :class:`MavLink` and keeps every public name importable
from here.

Safety: a listener (udpin, tcpin) that binds anything but a loopback address needs a signing key
(``signing_key=``): every incoming message must then carry a valid MAVLink 2 signature and every
outgoing one is signed (:class:`SigningState`: replay protection per stream for as long as the key).
Garbage, truncated frames, bad CRC, bad signatures and unknown message ids are counted in ``.counters`` and
never raise. Reads are bounded per poll (``max_rx_bytes``) so a flood cannot stall the caller; the framing
costs the same per byte whatever the bytes are.

Recording: ``link.tap = fn(frame_bytes, outgoing)`` is called with every raw frame the link accepted (as
received, signature included) and every frame it wrote successfully (after the write; a dropped send is not
tapped). Rejected bytes are counted, not tapped. ``heli-sitl serve --tlog`` puts a .tlog writer there.

pymavlink encodes and decodes; the transport, the framing and the signature check are ours (mavutil's udpin
cannot send before it has received, its tcpin does not notice a disconnect, its parser's resync costs up to
~40x more on some bytes, and pymavlink 2.4.50 stores a stream's timestamp before it checks the signature). The
MAVLink 2 dialect module is imported directly, so no MAVLINK20 variable is needed (mavutil, which reads it, is
not used).
"""
from __future__ import annotations

import socket
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from autopilot_bridge.codec import (C_INCOMPAT, C_LENGTH, C_OK, C_SHORT, C_UNKNOWN, Packer, Unpacker,  # noqa: F401
                                    classify_starts, crc_ok, frame_length, i16, i32, mavlink2, u16, warm_up)
from autopilot_bridge.signing import (SIGNING_EPOCH_UNIX_S, SIGNING_FUTURE_LIMIT, SigningState,  # noqa: F401
                                      load_signing_key, signing_timestamp)
from autopilot_bridge.transports import ACCEPT_NOW, SocketTransport, _Peer
from autopilot_bridge.uri import SCHEMES, Endpoint, LinkError, is_loopback, parse_uri  # noqa: F401

__all__ = ["LinkError", "Endpoint", "parse_uri", "load_signing_key", "MavLink", "LinkCounters", "Packer", "Unpacker",
           "mavlink2", "is_loopback", "signing_timestamp", "SigningState", "classify_starts", "RateLimiter",
           "i16", "u16", "i32"]


@dataclass
class LinkCounters:
    """What came in and what was thrown away. Every reject has its own counter."""
    rx_bytes: int = 0
    rx_msgs: int = 0          # valid, accepted messages
    rx_garbage: int = 0       # runs of bytes skipped between frames (not a frame, or a false frame start)
    rx_bad_crc: int = 0
    rx_bad_length: int = 0
    rx_bad_signature: int = 0  # unsigned or wrongly signed while signing is required
    rx_bad_timestamp: int = 0  # correctly signed, but a replayed, too old or too far future timestamp
    rx_bad_other: int = 0     # any other decode failure
    rx_unknown_id: int = 0
    rx_rejected: int = 0      # valid frames that a consumer refused (wrong sender, wrong type, bad value)
    rx_truncated_polls: int = 0  # polls that hit max_rx_bytes (a flood): TCP waits, UDP drops the rest
    rx_flood_dropped: int = 0  # UDP datagrams from the peer dropped unread in a flood (over max_rx_bytes a poll)
    rx_stale_partial: int = 0  # incomplete frames dropped (a datagram's end, or a false start: a valid frame
    #                            was found inside the bytes it claims)
    rx_foreign: int = 0       # UDP datagrams from another address than the peer (not parsed)
    refused_peers: int = 0    # TCP clients refused while the first one is connected
    tx_msgs: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0       # sends with nobody to send to, or a failed write
    connects: int = 0
    disconnects: int = 0

    @property
    def rx_rejects(self) -> int:
        return (self.rx_garbage + self.rx_bad_crc + self.rx_bad_length + self.rx_bad_signature
                + self.rx_bad_timestamp + self.rx_bad_other + self.rx_unknown_id + self.rx_rejected
                + self.rx_stale_partial + self.rx_foreign + self.refused_peers + self.rx_flood_dropped)

    def as_dict(self) -> dict[str, int]:
        d = {k: v for k, v in self.__dict__.items()}
        d["rx_rejects"] = self.rx_rejects
        return d


class _Sink:
    """File-like object pymavlink writes packed frames into; forwards to the transport."""

    __slots__ = ("link",)

    def __init__(self, link: "MavLink"):
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link._write(bytes(buf))


class MavLink(SocketTransport):
    """One MAVLink 2 connection (see module docstring for URIs and policy).

    poll() -> list of valid pymavlink messages, never raises on bad input; send(msg) -> bool.
    ``clock`` is the monotonic clock used for reconnect back-off and the UDP peer timeout; ``wall_clock``
    (Unix seconds) gives the signing timestamp. Both are injected for reproducible tests.

    Peers: udpin keeps the first sender of a valid MAVLink frame (from one of ``peer_sysids`` when given):
    garbage does not make a peer, and datagrams from other addresses are counted (``rx_foreign``) and not
    parsed, until the peer has been silent ``peer_timeout_s``. tcpin keeps its first client: a second one is
    closed and counted (``refused_peers``) while the first is connected, unless ``takeover`` is set and it comes
    from the same host (a restarted autopilot whose old process still holds the connection).
    Floods: one poll parses at most ``max_rx_bytes``; over UDP also at most ``max_rx_msgs`` valid frames (a
    datagram full of valid frames costs ~10 us a frame to decode; 32 a poll is 8,000/s at 250 Hz, far more
    than a ground station sends), and the rest of the queue is read and
    dropped (``rx_flood_dropped``, at most ``max_drain`` datagrams a poll); a UDP poll reads no further
    datagram once ``max_poll_s`` of the link's clock has passed: the rest waits in the kernel for the next poll
    (the kernel drops what overflows its buffer), so the caller's loop never falls behind. A datagram already read is
    parsed whole (within the frame budget): a time cut there would lose frames a later poll could have taken.
    TCP is never dropped (the lockstep answers): what is over the budget waits in the kernel.
    With ``peer_sysids``, frames of other system ids are also refused before they are decoded (``rx_rejected``).
    """

    def __init__(self, uri: str | Endpoint, *, system_id: int = 1, component_id: int = 1,
                 signing_key: bytes | None = None, allow_unsigned: Callable[[int], bool] | None = None,
                 max_rx_bytes: int = 65536, max_rx_msgs: int = 32, max_drain: int = 1024,
                 max_poll_s: float = 0.001, send_timeout_s: float = 1.0,
                 peer_sysids=None, peer_timeout_s: float = 5.0, takeover: bool = False,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time,
                 name: str = ""):
        self.endpoint = uri if isinstance(uri, Endpoint) else parse_uri(uri)
        warm_up()
        ep = self.endpoint
        self._stream = ep.scheme in ("tcpin", "tcp")
        if ep.listens and not is_loopback(ep.host) and signing_key is None:
            raise LinkError(f"{ep}: binding beyond loopback ({ep.host}) requires MAVLink 2 signing "
                            "(give a signing key file)")
        if signing_key is not None and len(signing_key) != 32:
            raise LinkError(f"{ep}: signing key must be 32 bytes, got {len(signing_key)}")
        self.name = name or str(ep)
        self.system_id = system_id
        self.component_id = component_id
        self.signing_key = signing_key
        self._allow_unsigned = allow_unsigned
        self.max_rx_bytes = int(max_rx_bytes)
        self.max_drain = int(max_drain)
        self.max_rx_msgs = int(max_rx_msgs)
        self.max_poll_s = float(max_poll_s)
        self._msg_budget = self.max_rx_msgs
        self.send_timeout_s = float(send_timeout_s)
        self.peer_sysids = None if peer_sysids is None else frozenset(int(s) for s in peer_sysids)
        self.peer_timeout_s = float(peer_timeout_s)
        self.takeover = bool(takeover)
        self._peer_t = -1e300           # last time the udpin peer sent a valid frame (clock)
        self._pending = b""              # TCP: the bytes of an incomplete frame, waiting for the rest
        self._batch: list | None = None
        self._next_accept_t = ACCEPT_NOW
        self.clock = clock
        self.wall_clock = wall_clock
        self.counters = LinkCounters()
        self.generation = 0  # increments on every new connection (tcp) or new peer (udpin)
        self._peer = _Peer()
        self._listen: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._next_connect_t = -1e300
        self._closed = False
        self.tap: Callable[[bytes, bool], None] | None = None
        self.tap_errors = 0
        self._fast_rx: dict[int, Unpacker] = {}
        # stream reads: one buffer for the link's life; fast_scan(buf_array, n, out) -> (bytes used, frames)
        self._rx_buf = bytearray(max(1, min(int(max_rx_bytes), 1 << 20)))
        self._rx_view = memoryview(self._rx_buf)
        self._rx_arr = np.frombuffer(self._rx_buf, np.uint8)
        self.fast_scan: Callable | None = None
        self._rx_have = 0       # bytes already in the receive buffer (read by autopilot_bridge.px4_frames)
        self.signing = SigningState(signing_key, wall_clock) if signing_key is not None else None
        self.mav = self._new_codec()         # the encoder (sequence numbers, outgoing signature): one per link
        self._decoder = mavlink2.MAVLink(None)   # decodes frames the link has checked (keyless, stateless)
        self._open()

    # ------------------------------------------------------------------ codec
    def _new_codec(self):
        mav = mavlink2.MAVLink(_Sink(self), srcSystem=self.system_id, srcComponent=self.component_id)
        mav.robust_parsing = True
        if self.signing is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = self.signing.timestamp
        return mav

    def _sync_sign_timestamp(self) -> None:
        """Outgoing timestamps: after what this link sent and accepted, and not behind the wall clock (a peer
        that starts a new stream refuses one more than a minute old)."""
        s = self.mav.signing
        s.timestamp = max(s.timestamp, self.signing.local_timestamp())


    def poll(self) -> list:
        """Read what is there (bounded), frame, check, decode, count rejects; return the valid messages in order.

        Framing is ours (pymavlink only decodes checked frames): a frame start is taken when its header is
        plausible and its CRC holds, else the scan goes on at the next 0xFD/0xFE byte, so a valid frame behind
        a false start (a lockstep answer behind garbage) is found, at a cost linear in the bytes. TCP is a stream:
        an incomplete frame waits for its bytes however long they take (no timer), unless a complete valid
        frame starts inside the bytes it claims (then it was a false start). UDP: a frame never spans
        datagrams; what is left at a datagram's end is counted and dropped.
        """
        if self._closed:
            return []
        out: list = []
        if self._udp is not None:
            self._poll_udp(out)
        else:
            self._poll_stream(out)
        return out

    def _parse_rx(self, n: int, out: list) -> None:
        """Frame the n bytes read into the receive buffer: the compiled scanner first (``fast_scan``: unsigned
        link, nothing pending), then the generic framing for whatever it left."""
        i = 0
        scan = self.fast_scan
        if scan is not None and self.signing is None and not self._pending:
            i, nframes = scan(self._rx_arr, n, out)
            if nframes:
                self.counters.rx_msgs += nframes
                if self.tap is not None:
                    a, arr = 0, self._rx_arr
                    while a < i:
                        e = a + 12 + int(arr[a + 1])
                        self._tap(self._rx_buf[a:e], False)
                        a = e
            if i == n:
                return
        self._parse(bytes(self._rx_view[i:n]), out)

    def fast_decode(self, *msg_classes) -> None:
        """Decode these message types with :class:`Unpacker` when a read starts with their plain frames (an
        unsigned link, nothing pending in the parser): the hot messages of a lockstep link
        (HIL_ACTUATOR_CONTROLS). Everything else, and any frame it does not take, goes through pymavlink."""
        for cls in msg_classes:
            self._fast_rx[int(cls.id)] = Unpacker(cls)

    def _parse_fast(self, data: bytes, out: list) -> int:
        """Take the plain frames of the fast types at the start of data; returns how many bytes were used."""
        fast = self._fast_rx
        c = self.counters
        i, n, k = 0, len(data), 0
        while n - i >= 12 and data[i] == 253 and data[i + 2] == 0:
            end = i + data[i + 1] + 12
            if end > n:
                break
            u = fast.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
            m = None if u is None else u.decode(data, i, end)
            if m is None:
                break
            c.rx_msgs += 1
            out.append(m)
            if self.tap is not None:
                self._tap(m._msgbuf, False)
            i = end
            k += 1
        return i

    def _parse(self, data: bytes, out: list, final: bool = False) -> None:
        """Frame data (after the pending bytes of an incomplete frame, TCP) into out. ``final``: no more bytes
        will follow (a datagram): an incomplete frame at the end is dropped."""
        if self._fast_rx and self.signing is None and not self._pending:
            i = self._parse_fast(data, out)
            if i:
                if i == len(data):
                    return
                data = data[i:]
        buf = self._pending + data if self._pending else data
        self._pending = b""
        try:
            keep = self._scan(buf, final, out)
        except Exception:  # noqa: BLE001 - framing must never kill the loop; count and drop the read
            self.counters.rx_bad_other += 1
            keep = len(buf)
        if keep < len(buf):
            self._pending = bytes(buf[keep:])

    def _scan(self, buf: bytes, final: bool, out: list) -> int:
        """Take the valid frames of buf; returns where the bytes to keep (an incomplete frame) start."""
        c = self.counters
        n = len(buf)
        pos, codes, rejects = classify_starts(buf)
        done = 0                                   # end of the last frame taken
        keep = cut = n                            # cut: where a UDP frame budget ran out (the rest dropped)
        spans: list = []
        j, m = 0, len(pos)
        while j < m:
            s, code = pos[j], codes[j]
            j += 1
            if s < done:
                continue                           # inside a frame already taken
            if code == C_SHORT:
                if final:
                    c.rx_stale_partial += 1
                    continue
                keep = s
                break
            total = frame_length(buf, s)
            if s + total > n:
                if final or self._valid_inside(buf, pos, codes, j, s + total):
                    c.rx_stale_partial += 1            # a false start (or cut by the datagram's end)
                    continue
                keep = s
                break
            if not crc_ok(buf, s, total):
                c.rx_bad_crc += 1
                continue
            if final:                              # UDP: a budget of frames a poll (see the class doc)
                if self._msg_budget <= 0:
                    c.rx_flood_dropped += 1
                    cut = s
                    break
                self._msg_budget -= 1
            if s > done:
                c.rx_garbage += 1
            self._take(buf[s:s + total], out)
            done = s + total
            spans.append((s, done))
        if min(keep, cut) > done:
            c.rx_garbage += 1
        k = rejects.counts(spans, min(keep, cut))
        c.rx_unknown_id += k[C_UNKNOWN]
        c.rx_bad_length += k[C_LENGTH]
        c.rx_bad_other += k[C_INCOMPAT]
        return keep

    @staticmethod
    def _valid_inside(buf: bytes, pos: list, codes: list, j: int, end: int) -> bool:
        """A complete frame with a valid CRC starts among pos[j:] before end (the claimed end of an incomplete
        frame): then that frame start was false."""
        n = len(buf)
        for k in range(j, len(pos)):
            s = pos[k]
            if s >= end:
                return False
            if codes[k] == C_OK:
                total = frame_length(buf, s)
                if s + total <= n and crc_ok(buf, s, total):
                    return True
        return False

    def _take(self, frame: bytes, out: list) -> None:
        """One framed, CRC-checked frame: signature policy, then decode."""
        c = self.counters
        v2 = frame[0] == 0xFD
        signed = v2 and bool(frame[2] & 1)
        if v2:
            sysid, compid, mid = frame[5], frame[6], frame[7] | (frame[8] << 8) | (frame[9] << 16)
        else:
            sysid, compid, mid = frame[3], frame[4], frame[5]
        if self.peer_sysids is not None and sysid not in self.peer_sysids:
            c.rx_rejected += 1
            return
        if self.signing is not None:
            if signed:
                reason = self.signing.check(frame, sysid, compid)
                if reason is not None:
                    if reason == "signature":
                        c.rx_bad_signature += 1
                    else:
                        c.rx_bad_timestamp += 1
                    return
            elif self._allow_unsigned is None or not self._allow_unsigned(mid):
                c.rx_bad_signature += 1
                return
        u = None if signed else self._fast_rx.get(mid)
        try:
            msg = u.decode(frame, 0, len(frame)) if u is not None and v2 else None
            if msg is None:
                msg = self._decoder.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - pymavlink's MAVError or a bad field
            c.rx_bad_other += 1
            return
        if signed and self.signing is not None:
            msg._signed = True
            msg._link_id = frame[-13]
        c.rx_msgs += 1
        out.append(msg)
        if self.tap is not None:
            self._tap(frame, False)

    def begin_batch(self) -> None:
        """Collect the following sends and write them with one system call at end_batch() (one frame's
        messages in one TCP segment / fewer wake-ups of the peer)."""
        self._batch = []

    def end_batch(self) -> bool:
        batch, self._batch = self._batch, None
        if not batch:
            return True
        n = len(batch)
        before = self.counters.tx_dropped
        self._write_now(b"".join(batch), n, batch)
        return self.counters.tx_dropped == before

    def _write(self, buf: bytes) -> None:
        if self._batch is not None:
            self._batch.append(buf)
            return
        self._write_now(buf, 1, (buf,))

    def _tap(self, frame: bytes, outgoing: bool) -> None:
        """Hand one raw frame to the tap (a .tlog writer); a failing tap is counted, never fatal."""
        try:
            self.tap(bytes(frame), outgoing)
        except Exception:  # noqa: BLE001 - recording must not stop the link
            self.tap_errors += 1

    def _ready_to_send(self) -> bool:
        """Connected (a TCP client retries its connection here); a message with nobody to take it is counted."""
        if self._closed or not self.connected:
            if self.endpoint.scheme == "tcp" and not self._closed:
                self._try_connect()
            if not self.connected:
                self.counters.tx_dropped += 1
                return False
        if self.signing is not None:
            self._sync_sign_timestamp()
        return True

    def send_values(self, packer: Packer, values) -> bool:
        """As send(), for a message given as a Packer and its wire-order values (the same bytes, the same
        sequence numbers and counters as pymavlink's MAVLink.send; no message object)."""
        if not self._ready_to_send():
            return False
        return self._send_packed(packer.pack(self.mav, values))

    def send_packed(self, buf: bytes) -> bool:
        """As send(), for one frame already packed with this link's next sequence number (``mav.seq``) and
        system/component ids, unsigned (a compiled encoder's output: px4_kernels); sequence and counters move
        as for send_values."""
        if not self._ready_to_send():
            return False
        return self._send_packed(buf)

    def _send_packed(self, buf: bytes) -> bool:
        mav = self.mav
        before = self.counters.tx_msgs
        if self._batch is not None:
            self._batch.append(buf)
        else:
            self._write_now(buf, 1, (buf,))
        mav.seq = (mav.seq + 1) % 256      # after the write, on this codec: as pymavlink's MAVLink.send
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return self._batch is not None or self.counters.tx_msgs > before

    def send(self, msg) -> bool:
        """Pack (sequence, signature) and send one pymavlink message. False if nobody to send to."""
        if not self._ready_to_send():
            return False
        if self._batch is not None:
            self.mav.send(msg)
            return True
        before = self.counters.tx_msgs
        self.mav.send(msg)
        return self.counters.tx_msgs > before

    def heartbeat(self, mav_type: int, autopilot: int, base_mode: int = 0, custom_mode: int = 0,
                  system_status: int = mavlink2.MAV_STATE_STANDBY) -> bool:
        return self.send(self.mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, system_status))


@dataclass
class RateLimiter:
    """Fires every ``period_s`` of the time it is given (sim time), without drift: next += period."""
    period_s: float
    next_t: float = field(default=-1.0)

    def due(self, t_s: float) -> bool:
        if self.period_s <= 0:
            return False
        if self.next_t < 0:
            self.next_t = t_s + self.period_s
            return True
        if t_s + 1e-9 >= self.next_t:
            self.next_t += self.period_s
            if self.next_t <= t_s:  # fell far behind (e.g. after a pause): re-anchor
                self.next_t = t_s + self.period_s
            return True
        return False
