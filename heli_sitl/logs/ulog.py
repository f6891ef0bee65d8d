"""PX4 ULog (.ulg): input_rc and actuator_outputs for replay (read through pyulog). The fixture writer is
heli_sitl.testing.logwriters.

ULog layout (PX4 docs, "ULog File Format"): a 16-byte header (magic ``ULog`` 0x01 0x12 0x35, version 1,
uint64 timestamp us), then messages ``uint16 size, uint8 type, payload``: 'B' flag bits, 'F' formats
(``name:type field;type field;...``), 'I' info, then 'A' add-logged-message (multi_id, msg_id, name) and 'D'
data (msg_id, packed fields, little endian, first field ``uint64_t timestamp``).

Streams: ``input_rc.values[0..17]`` (us; channels >= channel_count are absent) -> rc_us;
``actuator_outputs.output[0..15]`` (instance 0) -> px4_pwm_us or actuator_norm. The ULog does not say which unit
the output driver wrote (a real vehicle's PWM driver: us; PX4 SITL: normalised -1..1), so the caller may say
(``actuator_units="us"`` or ``"norm"``); with ``"auto"`` (the default) the values decide: any above 100 is a
pulse width, since no normalised output exceeds 1, and the stream's notes say which was taken and why.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from heli_sitl.logs.streams import InputStream, LogFormatError, StreamKind

MAGIC = b"ULog\x01\x12\x35"
_TYPES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I", "int32_t": "i",
          "uint64_t": "Q", "int64_t": "q", "float": "f", "double": "d", "bool": "?", "char": "c"}
INPUT_RC_FIELDS = [("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_last_signal", 1),
                   ("uint16_t", "values", 18), ("uint8_t", "channel_count", 1), ("uint8_t", "rc_lost", 1)]
ACTUATOR_OUTPUTS_FIELDS = [("uint64_t", "timestamp", 1), ("uint32_t", "noutputs", 1), ("float", "output", 16)]


ActuatorUnits = Literal["auto", "us", "norm"]


def ulog_input_streams(path, actuator_units: ActuatorUnits = "auto") -> dict[str, InputStream]:
    """input_rc -> rc_us; actuator_outputs (instance 0) -> px4_pwm_us (``actuator_units="us"``) or actuator_norm
    (``"norm"``; ``"auto"``: see the module docstring). Times relative to the first row of either."""
    if actuator_units not in ("auto", "us", "norm"):
        raise ValueError(f"actuator_units {actuator_units!r}: expected 'auto', 'us' or 'norm'")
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
        act_notes = list(notes)
        if actuator_units == "auto":
            top = float(np.nanmax(np.abs(vals))) if np.isfinite(vals).any() else 0.0
            actuator_units = "us" if top > 100.0 else "norm"
            what = "pulse widths (us)" if actuator_units == "us" else "normalised outputs"
            act_notes.append(f"{path}: actuator_outputs taken as {what}: the largest |value| is {top:g} "
                             f"({'>' if actuator_units == 'us' else '<='} 100)")
        kind = StreamKind.PX4_PWM_US if actuator_units == "us" else StreamKind.ACTUATOR_NORM
        out[kind] = InputStream(kind, (d["timestamp"].astype(np.int64) - t0) * 1e-6, vals, "actuator_outputs",
                                notes=act_notes).cleaned()
    return out


__all__ = ["ulog_input_streams", "LogFormatError"]
