"""ArduPilot DataFlash .bin logs: RCIN / RCOU for replay (read through pymavlink's DFReader). The fixture
writer is heli_sitl.testing.logwriters.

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


__all__ = ["dataflash_input_streams", "LogFormatError"]
