"""The MAVLink 2 codec of the links: fixed-layout packing and unpacking of the hot messages (byte for byte what
pymavlink gives; pymavlink stays the reference and decodes everything else), the CRC, the framing of a byte
stream into frame starts (a compiled pass whose cost per byte does not depend on the bytes), and the saturated
integer fields."""
from __future__ import annotations

import hashlib
import struct

import numpy as np

from pymavlink.dialects.v20 import common as mavlink2

from heli_sitl.jit import njit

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
C_OK, C_SHORT, C_UNKNOWN, C_LENGTH, C_INCOMPAT = 0, 1, 2, 3, 4   # codes of a frame start


@njit(cache=True)
def _walk(a, maxlen, lo: int, hi: int, store: bool, pos, codes, rej) -> int:
    """The classification, compiled, over the starts s in [lo, hi) of the read a: with ``store``, the starts worth
    a look (C_OK, C_SHORT) into pos / codes (returns how many); always, the rejected ones counted per code into
    rej (5,). Nothing is stored per rejected start, so a read full of 0xFD / 0xFE writes no more memory than one of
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
    """The rejected frame starts of one read: the read (``arr``) and the number of rejected starts per code in all
    of it (``totals``). ``counts`` gives the number per code of those before ``keep`` and not inside a frame
    taken (a 0xFD inside a valid frame's payload is no reject)."""

    __slots__ = ("arr", "totals")

    def __init__(self, arr, totals):
        self.arr, self.totals = arr, totals

    def counts(self, spans: list, keep: int) -> list:
        ex = np.zeros(5, np.int64)
        if spans or keep < len(self.arr):
            _excluded(self.arr, _MAXLEN, np.array(spans, np.int64) if spans else _NO_SPANS, keep, ex)
        return (self.totals - ex).tolist()


def classify_starts(buf: bytes):
    """The bytes 0xFD / 0xFE of buf, classified as frame starts: (positions, codes) of those worth a look,
    C_OK (plausible: known message, payload length 1..its longest, no unknown incompat flag) or C_SHORT (the
    header is not complete yet), and the rejected ones (:class:`_Rejects`): C_UNKNOWN (unknown message id),
    C_LENGTH (payload length 0 or longer than the message), C_INCOMPAT (unknown MAVLink 2 incompat flags).
    Compiled (:func:`_walk`; tests/test_link_hardening.py holds the Python reference it is tested against)."""
    a = np.frombuffer(buf, np.uint8)
    n = len(buf)
    pos, codes, totals = np.empty(n, np.int64), np.empty(n, np.int64), np.zeros(5, np.int64)
    k = _walk(a, _MAXLEN, 0, n, True, pos, codes, totals)
    return pos[:k].tolist(), codes[:k].tolist(), _Rejects(a, totals)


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


# integer MAVLink fields, saturated (pymavlink raises on a float or an out-of-range value)
def i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def u16(v: float) -> int:
    return int(max(0, min(65534, round(v))))


def i32(v: float) -> int:
    return int(max(-2147483648, min(2147483647, round(v))))
