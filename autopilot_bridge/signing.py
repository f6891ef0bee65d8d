"""MAVLink 2 signing: key files, the signing timestamp, and the per-key signing state that checks incoming
signed frames (signature first, then the per-stream replay and the 1-minute future rules)."""
from __future__ import annotations

import hashlib
from typing import Callable

from autopilot_bridge.uri import LinkError

SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01T00:00:00Z, MAVLink 2 signing timestamp origin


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
