"""PX4 ULog (.ulg): input_rc and actuator_outputs for replay (read through pyulog), and a minimal ULog writer
for test fixtures.

ULog layout (PX4 docs, "ULog File Format"): a 16-byte header (magic ``ULog`` 0x01 0x12 0x35, version 1,
uint64 timestamp us), then messages ``uint16 size, uint8 type, payload``: 'B' flag bits, 'F' formats
(``name:type field;type field;...``), 'I' info, then 'A' add-logged-message (multi_id, msg_id, name) and 'D'
data (msg_id, packed fields, little endian, first field ``uint64_t timestamp``).

Streams: ``input_rc.values[0..17]`` (us; channels >= channel_count are absent) -> rc_us;
``actuator_outputs.output[0..15]`` (instance 0) -> px4_pwm_us when the values look like PWM (any > 100: a real
vehicle's PWM outputs), else actuator_norm (PX4 SITL's normalised outputs).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from heli_sitl.logs.streams import InputStream, LogFormatError

MAGIC = b"ULog\x01\x12\x35"
_TYPES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I", "int32_t": "i",
          "uint64_t": "Q", "int64_t": "q", "float": "f", "double": "d", "bool": "?", "char": "c"}
INPUT_RC_FIELDS = [("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_last_signal", 1),
                   ("uint16_t", "values", 18), ("uint8_t", "channel_count", 1), ("uint8_t", "rc_lost", 1)]
ACTUATOR_OUTPUTS_FIELDS = [("uint64_t", "timestamp", 1), ("uint32_t", "noutputs", 1), ("float", "output", 16)]


class ULogWriter:
    """``ULogWriter(path)``; ``add_format(name, fields)`` with fields [(type, name, count)] ('timestamp' first);
    ``info(key, value)``; ``add_subscription(name, multi_id=0) -> msg_id``; ``write(msg_id, *values)`` (arrays
    as sequences). Definitions (formats, info) must come before the first subscription."""

    def __init__(self, path, timestamp_us: int = 0):
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._f.write(MAGIC + bytes([1]) + struct.pack("<Q", int(timestamp_us)))
        # flag bits: no compat/incompat flags, no appended data
        self._msg(b"B", bytes(8) + bytes(8) + bytes(24))
        self._formats: dict[str, tuple[struct.Struct, list]] = {}
        self._subs: dict[int, tuple[struct.Struct, list]] = {}
        self._data_started = False

    def _msg(self, kind: bytes, payload: bytes) -> None:
        self._f.write(struct.pack("<HB", len(payload), kind[0]) + payload)

    def add_format(self, name: str, fields) -> None:
        if self._data_started:
            raise ValueError("ULogWriter: formats must be written before data")
        if fields[0][:2] != ("uint64_t", "timestamp"):
            raise ValueError("ULogWriter: the first field must be uint64_t timestamp")
        code = "<"
        parts = []
        for typ, fname, count in fields:
            if typ not in _TYPES:
                raise ValueError(f"ULogWriter: type {typ!r} not supported")
            code += (str(count) if count > 1 else "") + _TYPES[typ]
            parts.append(f"{typ}[{count}] {fname}" if count > 1 else f"{typ} {fname}")
        self._formats[name] = (struct.Struct(code), list(fields))
        self._msg(b"F", (name + ":" + ";".join(parts) + ";").encode())

    def info(self, key: str, value: str) -> None:
        k = f"char[{len(value)}] {key}".encode()
        self._msg(b"I", bytes([len(k)]) + k + value.encode())

    def add_subscription(self, name: str, multi_id: int = 0) -> int:
        self._data_started = True
        msg_id = len(self._subs)
        self._subs[msg_id] = self._formats[name]
        self._msg(b"A", struct.pack("<BH", multi_id, msg_id) + name.encode())
        return msg_id

    def write(self, msg_id: int, *values) -> None:
        st, fields = self._subs[msg_id]
        flat = []
        for (typ, _, count), v in zip(fields, values):
            if count > 1:
                v = list(v)
                if len(v) != count:
                    raise ValueError(f"ULogWriter.write: field needs {count} values, got {len(v)}")
                flat.extend(v)
            else:
                flat.append(v)
        self._msg(b"D", struct.pack("<H", msg_id) + st.pack(*flat))

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> "ULogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_ulog_rc(path, t_us, input_rc_us=None, actuator_outputs=None) -> Path:
    """A .ulg holding input_rc (N, <=18 us) and/or actuator_outputs (N, <=16) rows at t_us (N,) integer us."""
    t_us = np.asarray(t_us, dtype=np.int64)
    with ULogWriter(path) as w:
        w.info("sys_name", "heli_sitl")
        w.add_format("input_rc", INPUT_RC_FIELDS)
        w.add_format("actuator_outputs", ACTUATOR_OUTPUTS_FIELDS)
        ids = {}
        if input_rc_us is not None:
            ids["rc"] = w.add_subscription("input_rc")
        if actuator_outputs is not None:
            ids["act"] = w.add_subscription("actuator_outputs")
        rc = None if input_rc_us is None else np.asarray(input_rc_us, dtype=float)
        act = None if actuator_outputs is None else np.asarray(actuator_outputs, dtype=float)
        for k in range(t_us.size):
            if rc is not None:
                vals = np.zeros(18, dtype=np.int64)
                vals[:rc.shape[1]] = np.nan_to_num(rc[k], nan=0.0)
                w.write(ids["rc"], int(t_us[k]), int(t_us[k]), [int(v) for v in vals], rc.shape[1], 0)
            if act is not None:
                out = np.zeros(16)
                out[:act.shape[1]] = act[k]
                w.write(ids["act"], int(t_us[k]), act.shape[1], out.tolist())
    return Path(path)


def ulog_input_streams(path) -> dict[str, InputStream]:
    """input_rc -> rc_us; actuator_outputs (instance 0) -> px4_pwm_us or actuator_norm. Times relative to the first
    row of either."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open: {exc.strerror}") from None
    if head[:7] != MAGIC:
        raise LogFormatError(f"{path}: byte 0: not a ULog file (bad magic {head[:7]!r})")
    if len(head) < 16:
        raise LogFormatError(f"{path}: truncated header ({len(head)} of 16 bytes)")
    from pyulog import ULog

    try:
        ul = ULog(str(path), ["input_rc", "actuator_outputs"], disable_str_exceptions=True)
    except Exception as exc:
        raise LogFormatError(f"{path}: ULog could not be parsed ({exc})") from None
    notes = []
    if getattr(ul, "file_corruption", False):
        notes.append(f"{path}: pyulog reports file corruption (some data skipped)")
    found = {}
    for d in ul.data_list:
        if d.multi_id != 0:
            continue
        found[d.name] = d
    if not found:
        raise LogFormatError(f"{path}: no input_rc or actuator_outputs messages")
    t0 = min(int(d.data["timestamp"][0]) for d in found.values() if len(d.data["timestamp"]))
    out = {}
    if "input_rc" in found:
        d = found["input_rc"].data
        n = sum(1 for k in d if k.startswith("values["))
        vals = np.column_stack([d[f"values[{i}]"] for i in range(n)]).astype(float)
        if "channel_count" in d:
            cc = d["channel_count"].astype(int)
            vals[np.arange(n)[None, :] >= cc[:, None]] = np.nan
        vals[vals == 0] = np.nan
        out["rc_us"] = InputStream("rc_us", (d["timestamp"].astype(np.int64) - t0) * 1e-6, vals, "input_rc",
                                   notes=list(notes)).cleaned()
    if "actuator_outputs" in found:
        d = found["actuator_outputs"].data
        n = sum(1 for k in d if k.startswith("output["))
        vals = np.column_stack([d[f"output[{i}]"] for i in range(n)]).astype(float)
        if "noutputs" in d:
            no = d["noutputs"].astype(int)
            vals[np.arange(n)[None, :] >= no[:, None]] = np.nan
        kind = "px4_pwm_us" if np.nanmax(np.abs(vals)) > 100.0 else "actuator_norm"
        out[kind] = InputStream(kind, (d["timestamp"].astype(np.int64) - t0) * 1e-6, vals, "actuator_outputs",
                                notes=list(notes)).cleaned()
    return out


__all__ = ["ULogWriter", "write_ulog_rc", "ulog_input_streams", "LogFormatError"]
