"""MAVLink 2 connections chosen by URI, with heartbeat, signing and robustness counters.

URIs (cflib style: the transport is picked by the scheme):

| URI                    | meaning                                                              |
|------------------------|----------------------------------------------------------------------|
| ``udpin:HOST:PORT``    | bind HOST:PORT, answer the last sender (a GCS that sends first)      |
| ``udpout:HOST:PORT``   | send to HOST:PORT from an ephemeral port, accept the replies          |
| ``tcpin:HOST:PORT``    | listen on HOST:PORT; one client at a time, a new client replaces it   |
| ``tcp:HOST:PORT``      | connect to HOST:PORT, reconnect when it goes away                     |

Port 0 binds a free port (tests); ``.local_port`` tells which.

Safety: a listener (udpin, tcpin) that binds anything but a loopback address needs a signing key
(``signing_key=``): every incoming message must then carry a valid MAVLink 2 signature and every
outgoing one is signed. Garbage, truncated frames, bad CRC, bad signatures and unknown message ids are
counted in ``.counters`` and never raise. Reads are bounded per poll (``max_rx_bytes``) so a flood
cannot stall the caller.

Recording: ``link.tap = fn(frame_bytes, outgoing)`` is called with every raw frame the link accepted (as
received, signature included) and every frame it wrote successfully (after the write; a dropped send is not
tapped). Rejected bytes are counted, not tapped. ``heli-sitl serve --tlog`` puts a .tlog writer there.

pymavlink is the codec (the transport is ours: mavutil's udpin cannot send before it has received and
its tcpin does not notice a disconnect). The MAVLink 2 dialect module is imported directly, so no MAVLINK20
variable is needed (mavutil, which reads it, is not used).
"""
from __future__ import annotations

import hashlib
import ipaddress
import select
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["LinkError", "Endpoint", "parse_uri", "load_signing_key", "MavLink", "LinkCounters", "Packer", "Unpacker",
           "mavlink2", "is_loopback", "signing_timestamp"]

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


@dataclass
class LinkCounters:
    """What came in and what was thrown away. Every reject has its own counter."""
    rx_bytes: int = 0
    rx_msgs: int = 0          # valid, accepted messages
    rx_garbage: int = 0       # runs of bytes that were not a frame start ("bad prefix")
    rx_bad_crc: int = 0
    rx_bad_length: int = 0
    rx_bad_signature: int = 0  # unsigned or wrongly signed while signing is required
    rx_bad_other: int = 0     # any other decode failure
    rx_unknown_id: int = 0
    rx_rejected: int = 0      # valid frames that a consumer refused (wrong sender, wrong type, bad value)
    rx_truncated_polls: int = 0  # polls that hit max_rx_bytes (a flood): the rest waits for the next poll
    rx_stale_partial: int = 0  # incomplete frames dropped (datagram end, or no more bytes for stale_partial_s)
    tx_msgs: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0       # sends with nobody to send to, or a failed write
    connects: int = 0
    disconnects: int = 0

    @property
    def rx_rejects(self) -> int:
        return (self.rx_garbage + self.rx_bad_crc + self.rx_bad_length + self.rx_bad_signature
                + self.rx_bad_other + self.rx_unknown_id + self.rx_rejected + self.rx_stale_partial)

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
    ``clock`` is the monotonic clock used for reconnect back-off; ``wall_clock`` (Unix seconds) seeds the
    signing timestamp. Both are injected for reproducible tests.
    """

    def __init__(self, uri: str | Endpoint, *, system_id: int = 1, component_id: int = 1,
                 signing_key: bytes | None = None, allow_unsigned: Callable[[int], bool] | None = None,
                 max_rx_bytes: int = 65536, send_timeout_s: float = 1.0, stale_partial_s: float = 0.02,
                 clock: Callable[[], float] = time.monotonic, wall_clock: Callable[[], float] = time.time,
                 name: str = ""):
        self.endpoint = uri if isinstance(uri, Endpoint) else parse_uri(uri)
        ep = self.endpoint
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
        self.send_timeout_s = float(send_timeout_s)
        self.stale_partial_s = float(stale_partial_s)
        self._partial_since: float | None = None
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
        self.mav = self._new_codec()
        self._open()

    # ------------------------------------------------------------------ codec
    def _new_codec(self):
        mav = mavlink2.MAVLink(_Sink(self), srcSystem=self.system_id, srcComponent=self.component_id)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 0
            mav.signing.timestamp = signing_timestamp(self.wall_clock())
            if self._allow_unsigned is not None:
                cb = self._allow_unsigned
                mav.signing.allow_unsigned_callback = lambda _mav, msg_id: bool(cb(msg_id))
        return mav

    def _reset_codec(self) -> None:
        seq = self.mav.seq
        ts = self.mav.signing.timestamp
        self.mav = self._new_codec()
        self.mav.seq = seq
        self.mav.signing.timestamp = max(ts, self.mav.signing.timestamp)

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
        if self.endpoint.scheme in ("tcpin", "tcp"):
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
        self._reset_codec()

    def _drop_peer(self) -> None:
        if self._peer.sock is not None:
            try:
                self._peer.sock.close()
            except OSError:
                pass
            self.counters.disconnects += 1
        self._peer = _Peer()
        self._reset_codec()

    def _accept(self) -> None:
        while True:
            try:
                s, addr = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._attach(s, addr)  # a new client replaces the old one (a restarted PX4)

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

    def _recv_chunks(self) -> list[bytes]:
        chunks: list[bytes] = []
        budget = self.max_rx_bytes
        ep = self.endpoint
        if ep.scheme == "tcpin":
            now = self.clock()
            if now >= self._next_accept_t:      # accept() costs a syscall and an exception when idle
                self._next_accept_t = now + 0.02
                self._accept()
        elif ep.scheme == "tcp" and self._peer.sock is None:
            self._try_connect()
        if self._udp is not None:
            while budget > 0:
                try:
                    data, addr = self._udp.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # e.g. ICMP port unreachable reported on a udpout socket
                if ep.scheme == "udpin" and addr != self._peer.addr:
                    self._peer.addr = addr
                    self.generation += 1
                    self.counters.connects += 1
                    self._reset_codec()
                elif ep.scheme == "udpout" and addr != self._peer.addr:
                    self.counters.rx_rejected += 1  # datagram from a stranger
                    continue
                chunks.append(data)
                budget -= len(data)
            else:
                self.counters.rx_truncated_polls += 1
        elif self._peer.sock is not None:
            s = self._peer.sock
            while budget > 0:
                want = min(65536, budget)
                try:
                    data = s.recv(want, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop_peer()
                    break
                if not data:
                    self._drop_peer()
                    break
                chunks.append(data)
                budget -= len(data)
                if len(data) < want:   # the receive queue is empty now: spare the recv that would say so
                    break              # (a syscall and an exception per poll); an EOF shows at the next poll
            else:
                self.counters.rx_truncated_polls += 1
        return chunks

    # ----------------------------------------------------------------- public
    def poll(self) -> list:
        """Read what is there (bounded), decode, count rejects; return the valid messages in order.

        Resynchronisation: a false frame start (a 0xFD/0xFE byte inside garbage) makes a plain MAVLink parser
        swallow up to 280 following bytes, valid frames included, and report one bad CRC. Here the bytes of a
        rejected frame (bad CRC, bad length, unknown id) after its first byte are parsed again, so a valid
        frame hidden in them (a lockstep answer behind garbage) is still found.
        """
        if self._closed:
            return []
        out: list = []
        chunks = self._recv_chunks()
        udp = self._udp is not None
        for data in chunks:
            self.counters.rx_bytes += len(data)
            self._parse(data, out)
            if udp:
                self._flush_partial(out)   # a MAVLink frame never spans datagrams: what is left is garbage
        if self.mav.buf_len() > 0:
            now = self.clock()
            if chunks or self._partial_since is None:
                self._partial_since = now
            elif now - self._partial_since > self.stale_partial_s:
                self._flush_partial(out)
        else:
            self._partial_since = None
        return out

    def _flush_partial(self, out: list) -> None:
        """An incomplete frame that waits for bytes that are not coming (a false frame start near the end of
        the stream): drop its first byte and parse the rest again."""
        mav = self.mav
        while mav.buf_len() > 0:
            rest = bytes(mav.buf[mav.buf_index + 1:])
            self.counters.rx_stale_partial += 1
            self._reset_codec()
            mav = self.mav
            if not rest:
                break
            self._parse(rest, out)
            mav = self.mav
        self._partial_since = None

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
        if k:
            mav = self.mav
            mav.total_bytes_received += i
            mav.total_packets_received += k
        return i

    def _parse(self, data: bytes, out: list) -> None:
        if self._fast_rx and self.signing_key is None and self.mav.buf_len() == 0:
            i = self._parse_fast(data, out)
            if i:
                if i == len(data):
                    return
                data = data[i:]
        c = self.counters
        mav = self.mav
        try:
            m = mav.parse_char(data)
            while m is not None:
                t = m.get_type()
                rescue = None
                if t == "BAD_DATA":
                    reason = getattr(m, "reason", "") or ""
                    if "prefix" in reason:
                        c.rx_garbage += 1
                    elif "CRC" in reason:
                        c.rx_bad_crc += 1
                        rescue = m.data
                    elif "length" in reason or "Bad message" in reason or "incompat" in reason:
                        c.rx_bad_length += 1
                        rescue = m.data
                    elif "signature" in reason:
                        c.rx_bad_signature += 1
                    else:
                        c.rx_bad_other += 1
                        rescue = m.data
                elif t.startswith("UNKNOWN"):
                    c.rx_unknown_id += 1
                    rescue = m.data
                else:
                    c.rx_msgs += 1
                    out.append(m)
                    if self.tap is not None:
                        self._tap(m.get_msgbuf(), False)
                if rescue is not None and len(rescue) > 1:
                    rest = bytes(rescue[1:]) + bytes(mav.buf[mav.buf_index:])
                    self._reset_codec()
                    mav = self.mav
                    m = mav.parse_char(rest)
                else:
                    m = mav.parse_char(b"")
        except Exception:  # noqa: BLE001 - robust parsing should not raise; never let it kill the loop
            c.rx_bad_other += 1
            self._reset_codec()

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
        view = memoryview(buf)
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
        return True

    def send_values(self, packer: Packer, values) -> bool:
        """As send(), for a message given as a Packer and its wire-order values (the same bytes, the same
        sequence numbers and counters as pymavlink's MAVLink.send; no message object)."""
        if not self._ready_to_send():
            return False
        mav = self.mav
        buf = packer.pack(mav, values)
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
