"""MAVLink 2 connections chosen by URI, with heartbeat, signing and robustness counters.

URIs (cflib style: the transport is picked by the scheme):

| URI                    | meaning                                                              |
|------------------------|----------------------------------------------------------------------|
| ``udpin:HOST:PORT``    | bind HOST:PORT, answer the first sender that speaks MAVLink          |
| ``udpout:HOST:PORT``   | send to HOST:PORT from an ephemeral port, accept the replies          |
| ``tcpin:HOST:PORT``    | listen on HOST:PORT; the first client keeps it while connected        |
| ``tcp:HOST:PORT``      | connect to HOST:PORT, reconnect when it goes away                     |

Port 0 binds a free port (tests); ``.local_port`` tells which.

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

import bisect
import hashlib
import ipaddress
import re
import select
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pymavlink.dialects.v20 import common as mavlink2

from heli_sitl.jit import njit

__all__ = ["LinkError", "Endpoint", "parse_uri", "load_signing_key", "MavLink", "LinkCounters", "Packer", "Unpacker",
           "mavlink2", "is_loopback", "signing_timestamp", "SigningState", "classify_starts"]

SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01T00:00:00Z, MAVLink 2 signing timestamp origin
SCHEMES = ("udpin", "udpout", "tcpin", "tcp")


class LinkError(ValueError):
    """A bad URI, key file or bind policy violation (the message names the offending value)."""


@dataclass(frozen=True)
class Endpoint:
    scheme: str
    host: str
    port: int

    @property
    def listens(self) -> bool:
        return self.scheme in ("udpin", "tcpin")

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_uri(uri: str) -> Endpoint:
    """'udpout:127.0.0.1:14550' -> Endpoint('udpout', '127.0.0.1', 14550); 'tcpout:' is an alias of 'tcp:'."""
    if not isinstance(uri, str):
        raise LinkError(f"link URI must be a string, got {uri!r}")
    parts = uri.strip().split(":")
    if len(parts) != 3:
        raise LinkError(f"link URI {uri!r}: expected SCHEME:HOST:PORT with SCHEME in {SCHEMES}")
    scheme, host, port_s = parts
    scheme = scheme.lower()
    if scheme == "tcpout":
        scheme = "tcp"
    if scheme not in SCHEMES:
        raise LinkError(f"link URI {uri!r}: unknown scheme {scheme!r}, expected one of {SCHEMES}")
    if not host:
        raise LinkError(f"link URI {uri!r}: empty host")
    try:
        port = int(port_s)
    except ValueError:
        raise LinkError(f"link URI {uri!r}: port {port_s!r} is not an integer") from None
    if not 0 <= port <= 65535:
        raise LinkError(f"link URI {uri!r}: port {port} out of range 0..65535")
    if port == 0 and not (scheme in ("udpin", "tcpin")):
        raise LinkError(f"link URI {uri!r}: port 0 (any free port) only makes sense for a listener")
    return Endpoint(scheme, host, port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def load_signing_key(path: str) -> bytes:
    """Read a MAVLink 2 signing key file: 64 hex digits (the 32-byte key), else a passphrase whose
    SHA-256 is the key (MAVProxy's `signing setup PASSPHRASE` convention). Errors name the file."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise LinkError(f"signing key file {path}: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise LinkError(f"signing key file {path}: not UTF-8 text (expected 64 hex digits or a passphrase)") from None
    if not text:
        raise LinkError(f"signing key file {path}: empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp: units of 10 us since 2015-01-01."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_TS = struct.Struct("<BQ")
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)   # pymavlink's own CRC (fastcrc) when it has it


def _crc16(buf: bytes) -> int:
    if _mcrf4xx is not None:
        return _mcrf4xx(buf, 0xFFFF)
    return mavlink2.x25crc(buf).crc


class Packer:
    """MAVLink 2 framing of one message type from its field values in wire order (arrays flattened: the
    arguments of the class's ``unpacker.pack``), byte for byte what pymavlink's ``msg.pack(mav)`` gives:
    header with ``mav.seq`` / ``srcSystem`` / ``srcComponent``, payload with its trailing zero bytes cut (at
    least one kept), CRC-16/MCRF4XX with the message's crc_extra, and the signature (link id, timestamp,
    SHA-256 of key + frame, timestamp + 1) when ``mav.signing.sign_outgoing``. Saves pymavlink's message object
    and its generic _pack (the per-frame messages of the lockstep loop: HIL_SENSOR, HIL_STATE_QUATERNION);
    tests/test_fast_codec.py compares the bytes with pymavlink's."""

    __slots__ = ("msg_cls", "msg_id", "_payload", "_id_lo", "_id_hi", "_extra")

    def __init__(self, msg_cls):
        self.msg_cls = msg_cls
        self.msg_id = int(msg_cls.id)
        self._payload = msg_cls.unpacker            # struct.Struct of the wire order
        self._id_lo, self._id_hi = self.msg_id & 0xFFFF, self.msg_id >> 16
        self._extra = bytes((msg_cls.crc_extra,))

    def pack(self, mav, values) -> bytes:
        payload = self._payload.pack(*values)
        n = len(payload.rstrip(b"\0"))
        if n < len(payload):
            payload = payload[:n or 1]
        signing = mav.signing
        signed = signing.sign_outgoing
        frame = _HEADER_V2.pack(253, len(payload), 1 if signed else 0, 0, mav.seq, mav.srcSystem,
                                mav.srcComponent, self._id_lo, self._id_hi) + payload
        frame += _CRC.pack(_crc16(frame[1:] + self._extra))
        if signed:
            frame += _SIGN_TS.pack(signing.link_id, signing.timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp += 1
        return frame


class Unpacker:
    """Decoding of one message type from an unsigned MAVLink 2 frame: the message object pymavlink's
    ``MAVLink.decode`` makes of it (same class, fields, _msgbuf, _payload, _crc, header; test), without its
    generic per-field loops. Only for the plain case: a frame it does not take (signed, bad CRC, a payload
    longer than the message) returns None and goes to pymavlink, which counts and rescues as before."""

    __slots__ = ("msg_cls", "msg_id", "_struct", "_size", "_extra", "_fields")

    def __init__(self, msg_cls):
        if any(t.startswith("char") for t in msg_cls.fieldtypes):
            raise ValueError(f"Unpacker: {msg_cls.msgname} has a string field (not supported)")
        self.msg_cls = msg_cls
        self.msg_id = int(msg_cls.id)
        self._struct = msg_cls.unpacker
        self._size = self._struct.size
        self._extra = bytes((msg_cls.crc_extra,))
        lengths = list(msg_cls.lengths)
        fields = []        # per declared field: (start, end) in the unpacked tuple, end None = a scalar
        for order in msg_cls.orders:
            tip = sum(lengths[:order])
            fields.append((tip, None) if lengths[order] == 1 else (tip, tip + lengths[order]))
        self._fields = tuple(fields)

    def decode(self, data: bytes, i: int, end: int):
        """The message of the frame data[i:end] (unsigned, end - i = 12 + payload length), or None."""
        mlen = end - i - 12
        if mlen > self._size:
            return None
        frame = data[i:end]
        crc = frame[-2] | (frame[-1] << 8)
        if _crc16(frame[1:-2] + self._extra) != crc:
            return None
        payload = frame[10:-2]
        if mlen < self._size:
            payload += bytes(self._size - mlen)
        t = self._struct.unpack(payload)
        m = self.msg_cls(*[t[a] if b is None else list(t[a:b]) for a, b in self._fields])
        m._signed = False
        m._msgbuf = bytearray(frame)
        m._payload = m._msgbuf[6:-2]     # sic: pymavlink's decode slices from 6 for MAVLink 2 frames as well
        m._crc = crc
        m._header = mavlink2.MAVLink_header(self.msg_id, 0, frame[3], mlen, frame[4], frame[5], frame[6])
        return m


# ------------------------------------------------------------------------------------------- framing
# Every message of the dialect: id -> (crc_extra, longest payload). A frame start is *plausible* when its
# header names a known message, a payload length 1..longest and (MAVLink 2) no unknown incompat flag; only a
# plausible start costs a CRC. The classification is compiled (one pass, a small fixed cost per read), so the cost
# per byte does not depend on the bytes or the read size: a run of 0xFD or 0xFE (every byte a frame start) costs
# what random bytes do.
_MSG_INFO = {int(mid): (int(cls.crc_extra), int(cls.unpacker.size)) for mid, cls in mavlink2.mavlink_map.items()}
_MAXLEN = np.zeros(1 << 16, np.int16)          # longest payload per id (0 = unknown); every id is < 2^16
for _mid, (_x, _size) in _MSG_INFO.items():
    _MAXLEN[_mid] = _size
_EXTRA = bytes(_MSG_INFO.get(i, (0, 0))[0] for i in range(max(_MSG_INFO) + 1))
_START = re.compile(rb"[\xfd\xfe]")
C_OK, C_SHORT, C_UNKNOWN, C_LENGTH, C_INCOMPAT = 0, 1, 2, 3, 4   # codes of a frame start


def _classify_py(buf: bytes):
    n = len(buf)
    pos, codes, bad, bad_codes = [], [], [], []
    maxlen = _MAXLEN
    for m in _START.finditer(buf):
        s = m.start()
        if buf[s] == 0xFD:
            if n - s < 10:
                code = C_SHORT
            elif buf[s + 2] & 0xFE:
                code = C_INCOMPAT
            elif buf[s + 1] == 0:
                code = C_LENGTH
            else:
                mid = buf[s + 7] | (buf[s + 8] << 8) | (buf[s + 9] << 16)
                ml = int(maxlen[mid]) if mid < 65536 else 0
                code = C_UNKNOWN if ml == 0 else (C_OK if 1 <= buf[s + 1] <= ml else C_LENGTH)
        elif n - s < 6:
            code = C_SHORT
        else:
            ml = int(maxlen[buf[s + 5]])
            code = C_UNKNOWN if ml == 0 else (C_OK if 1 <= buf[s + 1] <= ml else C_LENGTH)
        if code <= C_SHORT:
            pos.append(s)
            codes.append(code)
        else:
            bad.append(s)
            bad_codes.append(code)
    return pos, codes, _Rejects(bad, bad_codes)


@njit(cache=True)
def _walk(a, maxlen, lo: int, hi: int, store: bool, pos, codes, rej) -> int:
    """_classify_py compiled, over the starts s in [lo, hi) of the read a: with ``store``, the starts worth a look
    (C_OK, C_SHORT) into pos / codes (returns how many); always, the rejected ones counted per code into rej
    (5,). Nothing is stored per rejected start, so a read full of 0xFD / 0xFE writes no more memory than one of
    random bytes."""
    n = a.shape[0]
    k = 0
    for s in range(lo, hi):
        b = a[s]
        if b < 0xFD or b == 0xFF:
            continue
        if b == 0xFD:
            if n - s < 10:
                code = C_SHORT
            elif a[s + 2] & 0xFE:
                code = C_INCOMPAT
            elif a[s + 1] == 0:
                code = C_LENGTH
            else:
                mid = int(a[s + 7]) | (int(a[s + 8]) << 8) | (int(a[s + 9]) << 16)
                ml = int(maxlen[mid]) if mid < 65536 else 0
                code = C_UNKNOWN if ml == 0 else (C_OK if 1 <= a[s + 1] <= ml else C_LENGTH)
        elif n - s < 6:
            code = C_SHORT
        else:
            ml = int(maxlen[a[s + 5]])
            code = C_UNKNOWN if ml == 0 else (C_OK if 1 <= a[s + 1] <= ml else C_LENGTH)
        if code > C_SHORT:
            rej[code] += 1
        elif store:
            pos[k] = s
            codes[k] = code
            k += 1
    return k


@njit(cache=True)
def _excluded(a, maxlen, spans, keep: int, rej) -> None:
    """The rejected starts that are no rejects of the read, counted per code into rej: those inside a taken
    frame (spans (m, 2): sorted, disjoint [start, end)) before keep, and those from keep on (an incomplete
    frame kept for the next read). Walks only those bytes."""
    none = np.empty(0, np.int64)
    for j in range(spans.shape[0]):
        _walk(a, maxlen, spans[j, 0], min(spans[j, 1], keep), False, none, none, rej)
    _walk(a, maxlen, keep, a.shape[0], False, none, none, rej)


_NO_SPANS = np.zeros((0, 2), np.int64)


_WARM: list = []


def warm_up() -> None:
    """Compile (or load from the cache) the framing kernels, once a process (the first MavLink does it, so
    that no poll pays it: a UDP poll has a 1 ms budget)."""
    if _WARM:
        return
    from heli_sitl.compile_notice import compiling
    with compiling("the MAVLink framing"):
        _, _, rej = classify_starts(b"\xfd\x00" * 8)
        rej.counts([(0, 2)], 16)
    _WARM.append(True)


class _Rejects:
    """The rejected frame starts of one read. From the compiled classification: the read (``arr``) and the
    number of rejected starts per code in all of it (``totals``); from the Python reference: positions and
    codes. ``counts`` gives the number per code of those before ``keep`` and not inside a frame taken (a 0xFD
    inside a valid frame's payload is no reject)."""

    __slots__ = ("pos", "codes", "arr", "totals")

    def __init__(self, pos, codes, arr=None, totals=None):
        self.pos, self.codes, self.arr, self.totals = pos, codes, arr, totals

    def counts(self, spans: list, keep: int) -> list:
        if self.arr is not None:
            ex = np.zeros(5, np.int64)
            if spans or keep < len(self.arr):
                _excluded(self.arr, _MAXLEN, np.array(spans, np.int64) if spans else _NO_SPANS, keep, ex)
            return (self.totals - ex).tolist()
        k = [0] * 5
        for p, code in zip(self.pos, self.codes):
            if p < keep and not _inside(spans, p):
                k[code] += 1
        return k


def _inside(spans: list, p: int) -> bool:
    i = bisect.bisect_right(spans, (p, 1 << 62)) - 1
    return i >= 0 and p < spans[i][1]


def classify_starts(buf: bytes):
    """The bytes 0xFD / 0xFE of buf, classified as frame starts: (positions, codes) of those worth a look,
    C_OK (plausible: known message, payload length 1..its longest, no unknown incompat flag) or C_SHORT (the
    header is not complete yet), and the rejected ones (:class:`_Rejects`): C_UNKNOWN (unknown message id),
    C_LENGTH (payload length 0 or longer than the message), C_INCOMPAT (unknown MAVLink 2 incompat flags).
    Compiled (:func:`_walk`; :func:`_classify_py` is the reference it is tested against)."""
    a = np.frombuffer(buf, np.uint8)
    n = len(buf)
    pos, codes, totals = np.empty(n, np.int64), np.empty(n, np.int64), np.zeros(5, np.int64)
    k = _walk(a, _MAXLEN, 0, n, True, pos, codes, totals)
    return pos[:k].tolist(), codes[:k].tolist(), _Rejects(None, None, a, totals)


def frame_length(buf, s: int) -> int:
    """Bytes of the frame that starts at s (its header complete)."""
    if buf[s] == 0xFD:
        return 12 + buf[s + 1] + (13 if buf[s + 2] & 1 else 0)
    return 8 + buf[s + 1]


def crc_ok(buf, s: int, total: int) -> bool:
    """CRC-16/MCRF4XX of the frame buf[s:s+total] with its message's crc_extra."""
    if buf[s] == 0xFD:
        mid = buf[s + 7] | (buf[s + 8] << 8) | (buf[s + 9] << 16)
        end = s + 10 + buf[s + 1]
    else:
        mid = buf[s + 5]
        end = s + 6 + buf[s + 1]
    return _crc16(buf[s + 1:end] + _EXTRA[mid:mid + 1]) == (buf[end] | (buf[end + 1] << 8))


SIGNING_FUTURE_LIMIT = 6_000_000   # 1 minute in signing-timestamp units (10 us)


class SigningState:
    """MAVLink 2 signing state of one key (the signing spec's rules), kept as long as the key, whatever happens
    to the connection (bad frames, reconnects, new UDP peers):

    - the signature (first 6 bytes of SHA-256(key + frame up to the signature)) is checked *first*: a frame
      that does not carry it changes nothing (a keyless sender cannot move a stream's timestamp);
    - per stream (system id, component id, link id): a timestamp not after the stream's last one is a replay;
    - a new stream's timestamp may be at most 1 minute behind the local timestamp, and any timestamp at most 1
      minute ahead of it;
    - the local timestamp is the largest of the wall clock, what was sent and what was accepted.
    ``check`` returns None (accepted, state updated) or the reason."""

    def __init__(self, key: bytes, wall_clock: Callable[[], float]):
        self.key = key
        self.wall_clock = wall_clock
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = signing_timestamp(wall_clock())

    def local_timestamp(self) -> int:
        ts = signing_timestamp(self.wall_clock())
        if ts > self.timestamp:
            self.timestamp = ts
        return self.timestamp

    def check(self, frame: bytes, sysid: int, compid: int) -> str | None:
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return "signature"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        now = self.local_timestamp()
        if ts > now + SIGNING_FUTURE_LIMIT:
            return "future"
        key = (sysid, compid, link_id)
        last = self.streams.get(key)
        if last is None:
            if ts + SIGNING_FUTURE_LIMIT < now:
                return "old"
        elif ts <= last:
            return "replay"
        self.streams[key] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        return None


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


@dataclass
class _Peer:
    addr: tuple | None = None
    sock: socket.socket | None = None


class MavLink:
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
    dropped (``rx_flood_dropped``, at most ``max_drain`` datagrams a poll); a UDP poll ends after
    ``max_poll_s`` of the link's clock whatever is left (the kernel drops what overflows its buffer), so the
    caller's loop never falls behind. TCP is never dropped (the lockstep answers): what is over the budget waits in the kernel.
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
        self._poll_deadline = float("inf")
        self._msg_budget = self.max_rx_msgs
        self.send_timeout_s = float(send_timeout_s)
        self.peer_sysids = None if peer_sysids is None else frozenset(int(s) for s in peer_sysids)
        self.peer_timeout_s = float(peer_timeout_s)
        self.takeover = bool(takeover)
        self._peer_t = -1e300           # last time the udpin peer sent a valid frame (clock)
        self._pending = b""              # TCP: the bytes of an incomplete frame, waiting for the rest
        self._batch: list | None = None
        self._next_accept_t = -1e300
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

    # ------------------------------------------------------------- transport
    def _open(self) -> None:
        ep = self.endpoint
        if ep.scheme == "udpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((ep.host, ep.port))
            s.setblocking(False)
            self._udp = s
        elif ep.scheme == "udpout":
            addr = (socket.gethostbyname(ep.host), ep.port)     # before the socket: an unknown host leaks none
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1" if is_loopback(ep.host) else "0.0.0.0", 0))
            s.setblocking(False)
            self._udp = s
            self._peer.addr = addr
        elif ep.scheme == "tcpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((ep.host, ep.port))
            s.listen(4)
            s.setblocking(False)
            self._listen = s
        else:  # tcp client
            self._try_connect()

    @property
    def local_port(self) -> int:
        s = self._listen or self._udp or self._peer.sock
        return s.getsockname()[1] if s is not None else 0

    @property
    def connected(self) -> bool:
        """A peer to talk to: a TCP connection, the UDP target, or a udpin sender seen."""
        if self._stream:
            return self._peer.sock is not None
        return self._peer.addr is not None

    def _try_connect(self) -> None:
        now = self.clock()
        if now < self._next_connect_t:
            return
        self._next_connect_t = now + 0.5
        ep = self.endpoint
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.2)
        try:
            s.connect((ep.host, ep.port))
        except OSError:
            s.close()
            return
        self._attach(s, (ep.host, ep.port))

    def _attach(self, s: socket.socket, addr) -> None:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
        if self._peer.sock is not None:
            self._drop_peer()
        self._peer = _Peer(addr=addr, sock=s)
        self.generation += 1
        self.counters.connects += 1
        self._pending = b""

    def _drop_peer(self) -> None:
        if self._peer.sock is not None:
            try:
                self._peer.sock.close()
            except OSError:
                pass
            self.counters.disconnects += 1
        self._peer = _Peer()
        self._pending = b""

    def _peer_alive(self) -> bool:
        """The TCP peer has not closed its end (a closed one shows EOF to a non-blocking peek)."""
        s = self._peer.sock
        if s is None:
            return False
        try:
            return s.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) != b""
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False

    def _accept(self) -> None:
        while True:
            try:
                s, addr = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self._peer.sock is not None and self._peer_alive():
                same_host = self._peer.addr is not None and addr[0] == self._peer.addr[0]
                if not (self.takeover and same_host):
                    self.counters.refused_peers += 1   # the flying autopilot keeps the port
                    try:
                        s.close()
                    except OSError:
                        pass
                    continue
            self._attach(s, addr)  # the first client, the next after a disconnect, or a takeover

    def fileno_list(self) -> list[socket.socket]:
        socks = [s for s in (self._listen, self._udp, self._peer.sock) if s is not None]
        return socks

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until something may be readable (or timeout). Returns True if select fired."""
        socks = self.fileno_list()
        if not socks:
            return False
        try:
            r, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return False
        if self._listen is not None and self._listen in r:
            self._next_accept_t = -1e300           # a client is knocking: accept at the next poll
        return bool(r)

    # ----------------------------------------------------------------- public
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

    def _poll_udp(self, out: list) -> None:
        c = self.counters
        budget = self.max_rx_bytes
        self._msg_budget = self.max_rx_msgs
        drained = 0
        udpin = self.endpoint.scheme == "udpin"
        clock = self.clock
        deadline = self._poll_deadline = clock() + self.max_poll_s
        first = True
        while True:
            if not first and clock() > deadline:
                c.rx_truncated_polls += 1
                break
            first = False
            try:
                data, addr = self._udp.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # e.g. ICMP port unreachable reported on a udpout socket
            c.rx_bytes += len(data)
            if addr != self._peer.addr and (not udpin or (self._peer.addr is not None and
                                                           self.clock() - self._peer_t <= self.peer_timeout_s)):
                c.rx_foreign += 1        # a stranger (udpout: anyone but the target; udpin: while the peer lives)
                continue
            if budget <= 0 or self._msg_budget <= 0:
                c.rx_flood_dropped += 1
                drained += 1
                if drained >= self.max_drain:
                    break
                continue
            budget -= len(data)
            if addr == self._peer.addr:
                k = len(out)
                self._parse(data, out, True)
                if udpin and self._speaks(out, k):
                    self._peer_t = self.clock()
                continue
            tmp: list = []           # udpin, no live peer: this sender becomes the peer if it speaks MAVLink
            tap, self.tap = self.tap, None
            try:
                self._parse(data, tmp, True)
            finally:
                self.tap = tap
            if self._speaks(tmp, 0):
                self._peer.addr = addr
                self._peer_t = self.clock()
                self.generation += 1
                c.connects += 1
                out += tmp
                if tap is not None:
                    for m in tmp:
                        self._tap(m.get_msgbuf(), False)
            else:
                c.rx_foreign += 1
                c.rx_msgs -= len(tmp)
        if budget <= 0:
            c.rx_truncated_polls += 1
        self._poll_deadline = float("inf")      # a direct _parse (tests, benchmarks) has no deadline

    def _speaks(self, msgs: list, k: int) -> bool:
        ids = self.peer_sysids
        for m in msgs[k:]:
            if ids is None or m.get_srcSystem() in ids:
                return True
        return False

    def _poll_stream(self, out: list) -> None:
        ep = self.endpoint
        if ep.scheme == "tcpin":
            now = self.clock()
            if now >= self._next_accept_t:      # accept() costs a syscall and an exception when idle
                self._next_accept_t = now + 0.02
                self._accept()
        elif ep.scheme == "tcp" and self._peer.sock is None:
            self._try_connect()
        s = self._peer.sock
        if s is None:
            return
        # into one preallocated buffer: recv_into, no bytes object per read unless the generic framing needs one
        mv = self._rx_view
        budget = min(self.max_rx_bytes, len(mv))
        n = 0
        eof = False
        while n < budget:
            want = budget - n
            try:
                k = s.recv_into(mv[n:] if n else mv, want, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                k = 0
            if k == 0:
                eof = True
                break
            n += k
            if k < want:   # the receive queue is empty now: spare the recv that would say so
                break      # (a syscall and an exception per poll); an EOF shows at the next poll
        else:
            self.counters.rx_truncated_polls += 1
        if n:
            self.counters.rx_bytes += n
            self._parse_rx(n, out)      # the peer's last bytes count (its last answer)
        if eof:
            self._drop_peer()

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
                if self._msg_budget <= 0 or self.clock() > self._poll_deadline:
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

    def _write_now(self, buf: bytes, n_msgs: int, frames=()) -> None:
        c = self.counters
        if self._udp is not None:
            if self._peer.addr is None:
                c.tx_dropped += 1
                return
            try:
                self._udp.sendto(buf, self._peer.addr)
            except OSError:
                c.tx_dropped += n_msgs
                return
        else:
            s = self._peer.sock
            if s is None:
                c.tx_dropped += n_msgs
                return
            if not self._send_tcp(s, buf):  # timeout (peer stopped reading), reset, broken pipe
                c.tx_dropped += n_msgs
                self._drop_peer()
                return
        c.tx_msgs += n_msgs
        c.tx_bytes += len(buf)
        if self.tap is not None:
            for f in frames:
                self._tap(f, True)

    def _send_tcp(self, s: socket.socket, buf: bytes) -> bool:
        try:
            n = s.send(buf)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            return False
        if n == len(buf):                    # the usual case: all of it at once
            return True
        view = memoryview(buf)[n:]
        deadline = None
        while view:
            try:
                n = s.send(view)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                return False
            view = view[n:]
            if view:
                if deadline is None:
                    deadline = self.clock() + self.send_timeout_s
                rem = deadline - self.clock()
                if rem <= 0:
                    return False
                try:
                    select.select([], [s], [], rem)
                except (OSError, ValueError):
                    return False
        return True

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

    def disconnect_peer(self) -> None:
        """Forget the current peer (TCP: close the connection)."""
        self._drop_peer()

    def close(self) -> None:
        self._closed = True
        for s in (self._peer.sock, self._listen, self._udp):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._peer = _Peer()
        self._listen = self._udp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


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


# integer MAVLink fields, saturated (pymavlink raises on a float or an out-of-range value)
def i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def u16(v: float) -> int:
    return int(max(0, min(65534, round(v))))


def i32(v: float) -> int:
    return int(max(-2147483648, min(2147483647, round(v))))
