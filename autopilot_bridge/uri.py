"""Link URIs: which transport, which address (autopilot_bridge.link's connections are chosen by them).

| URI                    | meaning                                                              |
|------------------------|----------------------------------------------------------------------|
| ``udpin:HOST:PORT``    | bind HOST:PORT, answer the first sender that speaks MAVLink          |
| ``udpout:HOST:PORT``   | send to HOST:PORT from an ephemeral port, accept the replies          |
| ``tcpin:HOST:PORT``    | listen on HOST:PORT; the first client keeps it while connected        |
| ``tcp:HOST:PORT``      | connect to HOST:PORT, reconnect when it goes away                     |

Port 0 binds a free port (tests, listeners only).
"""
from __future__ import annotations

import ipaddress
from dataclasses import dataclass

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
