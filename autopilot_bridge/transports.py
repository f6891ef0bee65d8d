"""The socket side of a MAVLink link: the four transports (udpin, udpout, tcpin, tcp; autopilot_bridge.uri), their
peer rules, bounded reads and writes. :class:`SocketTransport` is the base of autopilot_bridge.link.MavLink, which
adds the MAVLink side (framing, signing, decoding, sending): the reads hand their bytes to its ``_parse`` /
``_parse_rx``, and the writes count in its ``counters``."""
from __future__ import annotations

import select
import socket
from dataclasses import dataclass

from autopilot_bridge.uri import is_loopback

ACCEPT_PERIOD_S = 0.02      # a tcpin listener is looked at this often (wall time): accept() costs a syscall
ACCEPT_NOW = -1e300         # _next_accept_t while a client knocks (or before the first poll): the next poll accepts



@dataclass
class _Peer:
    addr: tuple | None = None
    sock: socket.socket | None = None


class SocketTransport:
    """Opening, peers, reads and writes of one link's socket(s), by its endpoint's scheme (the attributes it
    uses are set by MavLink.__init__)."""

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
            self._next_accept_t = ACCEPT_NOW       # a client is knocking: accept at the next poll
        return bool(r)

    # ----------------------------------------------------------------- public

    def _poll_udp(self, out: list) -> None:
        c = self.counters
        budget = self.max_rx_bytes
        self._msg_budget = self.max_rx_msgs
        drained = 0
        udpin = self.endpoint.scheme == "udpin"
        clock = self.clock
        deadline = clock() + self.max_poll_s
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
                self._next_accept_t = now + ACCEPT_PERIOD_S
                self._accept()
        elif ep.scheme == "tcp" and self._peer.sock is None:
            self._try_connect()
        s = self._peer.sock
        if s is None:
            return
        # into one preallocated buffer: recv_into, no bytes object per read unless the generic framing needs one
        mv = self._rx_view
        budget = min(self.max_rx_bytes, len(mv))
        n, self._rx_have = self._rx_have, 0      # bytes the compiled frame loop read and left to this framing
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
        view = None         # a memoryview only when the first send was partial (the usual case sends it all)
        deadline = None
        while True:
            try:
                n = s.send(buf if view is None else view)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                return False
            if view is None:
                if n == len(buf):
                    return True
                view = memoryview(buf)
            view = view[n:]
            if not view:
                return True
            if deadline is None:
                deadline = self.clock() + self.send_timeout_s
            rem = deadline - self.clock()
            if rem <= 0:
                return False
            try:
                select.select([], [s], [], rem)
            except (OSError, ValueError):
                return False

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
