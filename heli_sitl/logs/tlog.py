"""MAVLink telemetry logs (.tlog): a writer for the simulator's own traffic and a reader for replay.

A .tlog is a sequence of records: an 8-byte big-endian microsecond timestamp, then one raw MAVLink frame
(v1: 0xFE, v2: 0xFD, with or without a signature). This is what QGroundControl and MAVProxy write and what
``pymavlink.mavutil.mavlink_connection("x.tlog")`` reads.

The reader parses the frames itself with pymavlink's codec (so timestamps stay exact integers): a frame with a
bad CRC, an unknown message id or a truncated tail is a counted reject (``TlogData.rejected``, with a note naming
the byte offset); garbage between records is skipped byte by byte until a record parses. A file holding no valid
record is a :class:`LogFormatError` naming the file.

Input streams for replay (:func:`tlog_input_streams`): RC_CHANNELS (rc_us, 18 channels, UINT16_MAX = absent;
without it RC_CHANNELS_RAW port 0, 8 channels),
RC_CHANNELS_OVERRIDE (rc_override_us: UINT16_MAX = ignore -> NaN; 0 on channels 1-8 or UINT16_MAX-1 on 9-18 =
release -> -1), HIL_ACTUATOR_CONTROLS (actuator_norm, 16; ``armed`` from mode & MAV_MODE_FLAG_SAFETY_ARMED) and
SERVO_OUTPUT_RAW (servo_us, 16; port p shifts the channels by 8 p... ports above 0 are kept apart as a second stream: only port 0 is used).
"""
from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # a superset of common

from heli_sitl.logs.streams import InputStream, LogFormatError

UINT16_MAX = 65535
MODE_FLAG_ARMED = 128                 # MAV_MODE_FLAG_SAFETY_ARMED in HIL_ACTUATOR_CONTROLS.mode
_TS = struct.Struct(">Q")


class TlogWriter:
    """Append timestamped MAVLink frames to a .tlog: ``TlogWriter(path).write(msg_bytes, t_us)``.

    msg_bytes: the raw frame (bytes/bytearray) or a pymavlink message that has been packed/sent (its
    ``get_msgbuf()``). t_us: integer microseconds (sim time or Unix time, the caller's choice; readers only
    use differences). Thread-safe; ``flush()`` pushes data to the OS; use as a context manager or ``close()``.
    """

    def __init__(self, path, append: bool = False, buffering: int = 65536):
        self.path = Path(path)
        self._f = open(self.path, "ab" if append else "wb", buffering=buffering)
        self._lock = threading.Lock()
        self.count = 0
        self.last_t_us: int | None = None

    def write(self, msg_bytes, t_us: int) -> None:
        if not isinstance(msg_bytes, (bytes, bytearray, memoryview)):
            msg_bytes = msg_bytes.get_msgbuf()
        if isinstance(t_us, float):
            if t_us != t_us or t_us < 0:
                raise ValueError(f"TlogWriter.write: bad timestamp {t_us!r}")
            t_us = int(round(t_us))
        t_us = int(t_us)
        if not 0 <= t_us < 2 ** 64:
            raise ValueError(f"TlogWriter.write: timestamp {t_us} out of range")
        if len(msg_bytes) < 8 or msg_bytes[0] not in (0xFE, 0xFD):
            raise ValueError("TlogWriter.write: not a MAVLink frame (must start with 0xFE or 0xFD)")
        with self._lock:
            if self._f is None:
                raise ValueError(f"TlogWriter: {self.path} is closed")
            self._f.write(_TS.pack(t_us) + bytes(msg_bytes))
            self.count += 1
            self.last_t_us = t_us

    def flush(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class TlogData:
    path: Path
    t_us: list[int] = field(default_factory=list)
    messages: list = field(default_factory=list)   # pymavlink message objects, aligned with t_us
    rejected: int = 0
    unknown: int = 0          # well-formed frames of message ids the dialect does not know (skipped)
    notes: list[str] = field(default_factory=list)

    def of_type(self, name: str):
        """(t_us array, list of messages) for one message type, e.g. 'RC_CHANNELS'."""
        idx = [i for i, m in enumerate(self.messages) if m.get_type() == name]
        return np.array([self.t_us[i] for i in idx], dtype=np.int64), [self.messages[i] for i in idx]


def _frame_length(buf: bytes, pos: int) -> int | None:
    """Length of the MAVLink frame starting at buf[pos], or None if the header is not there."""
    if pos + 2 > len(buf):
        return None
    magic = buf[pos]
    if magic == 0xFE:
        return 6 + buf[pos + 1] + 2
    if magic == 0xFD:
        if pos + 3 > len(buf):
            return None
        sig = 13 if buf[pos + 2] & 0x01 else 0
        return 10 + buf[pos + 1] + 2 + sig
    return None


def read_tlog(path) -> TlogData:
    """Parse a .tlog into (t_us, message) pairs; corrupt frames are counted rejects (see module docstring)."""
    path = Path(path)
    try:
        buf = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open: {exc.strerror}") from None
    out = TlogData(path=path)
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = False
    pos, n = 0, len(buf)
    skipped_from = None
    while pos + 8 < n:
        flen = _frame_length(buf, pos + 8)
        if flen is None:
            if skipped_from is None:
                skipped_from = pos
            pos += 1
            continue
        if pos + 8 + flen > n:
            if skipped_from is None:
                out.rejected += 1
                out.notes.append(f"{path}: byte {pos}: truncated final record ({n - pos - 8} of {flen} frame bytes)")
            break
        frame = buf[pos + 8: pos + 8 + flen]
        try:
            msg = mav.decode(bytearray(frame))
        except Exception as exc:  # pymavlink raises MAVError (bad CRC, bad length) or struct errors
            nxt = pos + 8 + flen
            if skipped_from is None:
                out.notes.append(f"{path}: byte {pos}: rejected frame ({str(exc).splitlines()[0][:80]})")
                out.rejected += 1
                if nxt == n or (nxt + 8 < n and _frame_length(buf, nxt + 8) is not None):
                    pos = nxt   # a well-framed record with a bad CRC: skip it whole
                    continue
                skipped_from = pos
            pos += 1
            continue
        if msg.get_type().startswith("UNKNOWN"):
            # pymavlink cannot check the CRC of an unknown id (no CRC_EXTRA for it): trust one only in sync and when a record follows
            nxt = pos + 8 + flen
            if skipped_from is None and (nxt == n or (nxt + 8 < n and _frame_length(buf, nxt + 8) is not None)):
                out.unknown += 1
                pos = nxt
                continue
            if skipped_from is None:
                skipped_from = pos
            pos += 1
            continue
        if skipped_from is not None and skipped_from != pos:
            out.notes.append(f"{path}: bytes {skipped_from}..{pos}: skipped {pos - skipped_from} byte(s) of garbage")
        skipped_from = None
        out.t_us.append(_TS.unpack_from(buf, pos)[0])
        out.messages.append(msg)
        pos += 8 + flen
    if skipped_from is not None and pos + 8 >= n and skipped_from < n:
        out.notes.append(f"{path}: bytes {skipped_from}..{n}: trailing garbage skipped")
    if not out.messages:
        if n == 0:
            raise LogFormatError(f"{path}: empty file (no tlog records)")
        raise LogFormatError(f"{path}: no valid MAVLink record found in {n} bytes (not a .tlog?)")
    return out


def _rc_values(msgs, n: int, prefix: str) -> np.ndarray:
    v = np.array([[getattr(m, f"{prefix}{i}_raw", UINT16_MAX) for i in range(1, n + 1)] for m in msgs], dtype=float)
    return v.reshape(len(msgs), n)


def tlog_input_streams(path, data: TlogData | None = None) -> dict[str, InputStream]:
    """The replay input streams in a .tlog, by kind (only kinds present). Times in seconds from the first record."""
    data = data or read_tlog(path)
    t0 = data.t_us[0]
    streams: dict[str, InputStream] = {}

    def add(kind, name, t_us, values, armed=None):
        if len(t_us):
            s = InputStream(kind, (np.asarray(t_us, dtype=np.int64) - t0) * 1e-6, values, source=name,
                            armed=armed).cleaned()
            streams[kind] = s

    t, msgs = data.of_type("RC_CHANNELS")
    if msgs:
        v = _rc_values(msgs, 18, "chan")
        for k, m in enumerate(msgs):  # channels beyond chancount are absent
            if m.chancount and m.chancount < 18:
                v[k, m.chancount:] = UINT16_MAX
        v[v == UINT16_MAX] = np.nan
        add("rc_us", "RC_CHANNELS", t, v)
    else:
        # older autopilots (and ArduPilot telemetry) send RC_CHANNELS_RAW: 8 channels, port 0 = channels 1-8
        t, msgs = data.of_type("RC_CHANNELS_RAW")
        keep = [i for i, m in enumerate(msgs) if m.port == 0]
        if keep:
            v = np.full((len(keep), 18), np.nan)
            v[:, :8] = _rc_values([msgs[i] for i in keep], 8, "chan")
            v[(v == 0) | (v == UINT16_MAX)] = np.nan
            add("rc_us", "RC_CHANNELS_RAW", t[keep], v)
    t, msgs = data.of_type("RC_CHANNELS_OVERRIDE")
    if msgs:
        v = _rc_values(msgs, 18, "chan")
        out = v.copy()
        out[:, :8][v[:, :8] == 0] = -1.0              # release (channels 1-8)
        out[:, 8:][v[:, 8:] == UINT16_MAX - 1] = -1.0  # release (channels 9-18)
        out[:, 8:][v[:, 8:] == 0] = np.nan             # ignore
        out[v == UINT16_MAX] = np.nan                  # ignore
        add("rc_override_us", "RC_CHANNELS_OVERRIDE", t, out)
    t, msgs = data.of_type("HIL_ACTUATOR_CONTROLS")
    if msgs:
        add("actuator_norm", "HIL_ACTUATOR_CONTROLS", t, np.array([list(m.controls) for m in msgs], dtype=float),
            armed=[bool(int(m.mode) & MODE_FLAG_ARMED) for m in msgs])
    t, msgs = data.of_type("SERVO_OUTPUT_RAW")
    if msgs:
        keep = [i for i, m in enumerate(msgs) if m.port == 0]
        v = _rc_values([msgs[i] for i in keep], 16, "servo")
        v[v == 0] = np.nan
        add("servo_us", "SERVO_OUTPUT_RAW", t[keep], v)
    for s in streams.values():
        s.rejected += data.rejected
        s.notes = data.notes + s.notes
    return streams
