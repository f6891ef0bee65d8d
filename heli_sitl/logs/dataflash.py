"""ArduPilot DataFlash .bin logs: RCIN / RCOU for replay (read through pymavlink's DFReader), and a minimal
writer for test fixtures and for exporting the simulator's inputs.

Binary format (ArduPilot AP_Logger): each message is ``0xA3 0x95 <type>`` then a little-endian payload whose
layout the log itself declares in FMT messages (type 128: Type B, Length B, Name char[4], Format char[16],
Columns char[64]; Length counts the 3 header bytes). Format letters used here: Q uint64, H uint16, f float,
I uint32, B uint8, n/N/Z char[4]/[16]/[64].

RCIN and RCOU (ArduPilot 4.x): ``TimeUS,C1..C14`` as ``QHHHHHHHHHHHHHH``; a 0 channel means "not present".
"""
from __future__ import annotations

import contextlib
import io
import struct
from pathlib import Path

import numpy as np

from heli_sitl.logs.streams import InputStream, LogFormatError

HEAD = b"\xa3\x95"
FMT_TYPE = 0x80
_FMT_STRUCT = struct.Struct("<BB4s16s64s")
_CHARS = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "n": "4s", "N": "16s",
          "Z": "64s", "q": "q", "Q": "Q", "M": "B", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i"}
RC_FORMAT = "Q" + "H" * 14
RC_COLUMNS = "TimeUS," + ",".join(f"C{i}" for i in range(1, 15))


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


def dataflash_input_streams(path) -> dict[str, InputStream]:
    """RCIN -> ``rc_us`` and RCOU -> ``servo_us`` streams (times from TimeUS, relative to the first row)."""
    from pymavlink import DFReader

    path = Path(path)
    if not path.exists():
        raise LogFormatError(f"{path}: cannot open: no such file")
    if path.stat().st_size == 0:
        raise LogFormatError(f"{path}: empty file")
    with open(path, "rb") as fh:
        head = fh.read(3)
    if head[:2] != HEAD:
        raise LogFormatError(f"{path}: byte 0: not a DataFlash log (expected 0xA3 0x95, got {head[:2].hex()})")
    err = io.StringIO()
    rows: dict[str, tuple[list, list]] = {"RCIN": ([], []), "RCOU": ([], [])}
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(err):
        try:
            log = DFReader.DFReader_binary(str(path), zero_time_base=False)
        except Exception as exc:
            raise LogFormatError(f"{path}: DataFlash log could not be indexed ({exc})") from None
        try:
            while True:
                try:
                    m = log.recv_match(type=["RCIN", "RCOU"])
                except Exception as exc:
                    raise LogFormatError(f"{path}: byte {log.offset}: DataFlash parse error ({exc})") from None
                if m is None:
                    break
                name = m.get_type()
                cols = [getattr(m, f"C{i}", 0) for i in range(1, 15)]
                rows[name][0].append(int(m.TimeUS))
                rows[name][1].append(cols)
            end_ofs, data_len = log.offset, log.data_len
        finally:  # DFReader keeps its file and mmap open
            for closer in (getattr(log, "data_map", None), getattr(log, "filehandle", None)):
                try:
                    closer.close()
                except Exception:
                    pass
    notes = [f"{path}: {line}" for line in err.getvalue().splitlines() if line.strip()][:20]
    if data_len - end_ofs >= 3:
        notes.append(f"{path}: byte {end_ofs}: {data_len - end_ofs} trailing byte(s) not parsed (truncated?)")
    if not rows["RCIN"][0] and not rows["RCOU"][0]:
        raise LogFormatError(f"{path}: no RCIN or RCOU messages in the log")
    t0 = min(r[0][0] for r in rows.values() if r[0])
    out = {}
    for name, kind in (("RCIN", "rc_us"), ("RCOU", "servo_us")):
        t, v = rows[name]
        if not t:
            continue
        vals = np.array(v, dtype=float)
        vals[vals == 0] = np.nan
        s = InputStream(kind, (np.array(t, dtype=np.int64) - t0) * 1e-6, vals, source=name, notes=list(notes))
        out[kind] = s.cleaned()
    return out


__all__ = ["DataFlashWriter", "write_dataflash_rc", "dataflash_input_streams", "LogFormatError"]
