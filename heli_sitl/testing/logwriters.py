"""Minimal writers of the autopilot log formats the replay reads, for test fixtures: PX4 ULog (.ulg, read back
by pyulog in heli_sitl.logs.ulog) and ArduPilot DataFlash (.bin, read back by pymavlink's DFReader in
heli_sitl.logs.dataflash). The layouts are in those readers' module docstrings."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from heli_sitl.logs.dataflash import _CHARS, _FMT_STRUCT, FMT_TYPE, HEAD, RC_COLUMNS, RC_FORMAT
from heli_sitl.logs.ulog import _TYPES, ACTUATOR_OUTPUTS_FIELDS, INPUT_RC_FIELDS, MAGIC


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


class DataFlashWriter:
    """Write a DataFlash .bin: ``add_format(type_id, name, fmt, columns)`` then ``write(name, *values)``."""

    def __init__(self, path):
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._formats: dict[str, tuple[int, struct.Struct]] = {}
        # the FMT message describes itself first, as ArduPilot does
        self._f.write(HEAD + bytes([FMT_TYPE]) + _FMT_STRUCT.pack(FMT_TYPE, 89, b"FMT", b"BBnNZ",
                                                                 b"Type,Length,Name,Format,Columns"))

    def add_format(self, type_id: int, name: str, fmt: str, columns: str) -> None:
        if not 0 <= type_id < 256 or type_id == FMT_TYPE:
            raise ValueError(f"DataFlashWriter: bad message type id {type_id}")
        bad = [c for c in fmt if c not in _CHARS]
        if bad:
            raise ValueError(f"DataFlashWriter: format letter {bad[0]!r} not supported")
        if len(columns.split(",")) != len(fmt):
            raise ValueError(f"DataFlashWriter: {name}: {len(fmt)} format letters but columns {columns!r}")
        st = struct.Struct("<" + "".join(_CHARS[c] for c in fmt))
        self._formats[name] = (type_id, st)
        self._f.write(HEAD + bytes([FMT_TYPE]) + _FMT_STRUCT.pack(type_id, 3 + st.size, name.encode(),
                                                                 fmt.encode(), columns.encode()))

    def write(self, name: str, *values) -> None:
        type_id, st = self._formats[name]
        self._f.write(HEAD + bytes([type_id]) + st.pack(*values))

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> "DataFlashWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_dataflash_rc(path, t_us, rcin_us=None, rcou_us=None) -> Path:
    """A .bin holding RCIN (and/or RCOU) rows: t_us (N,) integer microseconds, *_us (N, <=14) pulse widths."""
    t_us = np.asarray(t_us, dtype=np.int64)
    with DataFlashWriter(path) as w:
        for type_id, name, vals in ((65, "RCIN", rcin_us), (66, "RCOU", rcou_us)):
            if vals is None:
                continue
            v = np.asarray(vals)
            if v.ndim != 2 or v.shape[0] != t_us.size or v.shape[1] > 14:
                raise ValueError(f"write_dataflash_rc: {name} must be (N, <=14) with N = len(t_us)")
            full = np.zeros((v.shape[0], 14), dtype=np.int64)
            full[:, :v.shape[1]] = np.nan_to_num(v, nan=0.0)
            w.add_format(type_id, name, RC_FORMAT, RC_COLUMNS)
            for k in range(t_us.size):
                w.write(name, int(t_us[k]), *(int(c) for c in full[k]))
    return Path(path)


__all__ = ["DataFlashWriter", "ULogWriter", "write_dataflash_rc", "write_ulog_rc"]
