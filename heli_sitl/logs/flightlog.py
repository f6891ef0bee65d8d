"""Flight log v1: the CSV that replay, identification and gap diagnosis read and the simulator writes.

Format (docs/replay_missions.md, "Flight log v1"):

* one header row of column names, then one row per sample, comma separated;
* ``t_s``: time in seconds, strictly increasing (need not be uniform);
* inputs: ``delta_o_rad, delta_phi_m, delta_theta_m, delta_psi_rad`` (all four) and/or ``rc1_us .. rc16_us``
  (any subset, read through an RC map), optionally ``throttle`` (0..1, governor rotor);
* measured outputs, any subset of ``x_m y_m z_m`` (NED), ``phi_rad theta_rad psi_rad``,
  ``p_rad_s q_rad_s r_rad_s``, ``vx_m_s vy_m_s vz_m_s``;
* any other column is kept in ``FlightLog.extra`` and otherwise ignored;
* lines starting with ``#`` and blank lines are skipped; an empty output/extra cell reads as NaN (a sensor that
  did not sample that row); an input cell must be a finite number, an output cell may not be infinite;
* inputs must be physical (``DELTA_LIMITS``): collective and tail pitch within +-30 deg (beyond it a blade is
  far past stall, where the model's lift, linear in pitch, means nothing; the packaged mixers span -2..10 deg),
  swashplate travel within +-0.05 m (the largest throw an RC map may set), throttle within 0..1. A value outside
  is an error naming the line, the column and the value: it is never clamped silently.

Timing: a row's outputs are measured at ``t_s``; its inputs are the command in force from ``t_s`` until the
next row (zero-order hold).

Sidecar ``<log>.json`` (``flight.csv`` -> ``flight.json``; ``flight.csv.json`` is also read):
``{"format": "heli-flight-log/1", "stand": "free|roll|pitch|yaw|heave", "params": "...", "rc_map": "..."}``.

Every error is a :class:`FlightLogError` naming the file and the line (1-based, as an editor shows it) or the
column. The writer writes to a temporary file and renames it, so a failed write leaves nothing half-written.
"""
from __future__ import annotations

import csv
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from heli_sitl.state import DELTA_COLS, OUTPUT_TO_STATE

FORMAT = "heli-flight-log/1"
TIME_COL = "t_s"
RC_COLS = tuple(f"rc{i}_us" for i in range(1, 17))
THROTTLE_COL = "throttle"
INPUT_COLS = DELTA_COLS + RC_COLS + (THROTTLE_COL,)
OUTPUT_COLS = tuple(OUTPUT_TO_STATE)
STANDS = ("free", "roll", "pitch", "yaw", "heave")
# column -> (low, high, what): the physical range of each command (module docstring says why)
DELTA_LIMITS = {
    "delta_o_rad": (-math.radians(30.0), math.radians(30.0), "rad (+-30 deg of collective blade pitch)"),
    "delta_phi_m": (-0.05, 0.05, "m (+-0.05 m of swashplate travel)"),
    "delta_theta_m": (-0.05, 0.05, "m (+-0.05 m of swashplate travel)"),
    "delta_psi_rad": (-math.radians(30.0), math.radians(30.0), "rad (+-30 deg of tail blade pitch)"),
    "throttle": (0.0, 1.0, "(0..1 of the nominal rotor speed)"),
}
DEFAULT_PARAMS = "params/ikarus_eco.toml"


class FlightLogError(ValueError):
    """A flight log that cannot be used; the message names the file and the line or column."""


@dataclass
class FlightLog:
    """A flight log in memory. Arrays are float64, one entry per row, aligned with ``t_s``."""

    t_s: np.ndarray
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    path: Path | None = None
    lines: np.ndarray | None = None     # (N,) 1-based line of each row in the file, when read from one

    def line_of(self, row: int) -> int | None:
        """The file line (1-based) of data row `row` (0-based), or None for a log built in memory."""
        return int(self.lines[row]) if self.lines is not None else None

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def has_delta(self) -> bool:
        return all(c in self.inputs for c in DELTA_COLS)

    @property
    def has_rc(self) -> bool:
        return any(c in self.inputs for c in RC_COLS)

    def delta(self) -> np.ndarray:
        """(N, 4) [delta_o rad, delta_phi m, delta_theta m, delta_psi rad]; error if the log has no delta columns."""
        missing = [c for c in DELTA_COLS if c not in self.inputs]
        if missing:
            raise FlightLogError(f"{self.path}: no column {missing[0]!r} (the log holds no delta inputs)")
        return np.column_stack([self.inputs[c] for c in DELTA_COLS])

    def rc_us(self, n_channels: int = 16) -> np.ndarray:
        """(N, n_channels) RC pulse widths in us; channels absent from the log are NaN."""
        out = np.full((len(self.t_s), n_channels), np.nan)
        for i in range(n_channels):
            col = RC_COLS[i]
            if col in self.inputs:
                out[:, i] = self.inputs[col]
        return out

    def meta_path(self, key: str) -> Path | None:
        """A path named in the sidecar (``params``, ``rc_map``): absolute as is; else relative to the log's folder
        if it exists there, else relative to the working directory, else a shipped params/ file. None when the key is absent or null."""
        value = self.meta.get(key)
        if not value:
            return None
        p = Path(value)
        if p.is_absolute():
            return p
        from heli_sitl.resources import find
        return find(p, *([Path(self.path).parent] if self.path is not None else []))


def load_log_params(log: FlightLog | None, override=None):
    """The airframe params a command uses for `log` (replay, identify, gap alike): `override` (--params), else the
    file the sidecar's "params" names (found as load_params finds any path: next to the log, the working
    directory, the shipped params/), else the default file. Returns (HeliParams, note): note says when nothing named the params (None otherwise).
    A file that cannot be used is a ParamsError naming it and who named it."""
    from heli_sitl.params import DEFAULT_PATH, ParamsError, load_params
    if override:
        return load_params(override), None
    ppath = log.meta_path("params") if log is not None else None
    if ppath is None:
        note = None
        if log is not None and log.path is not None:
            side = log.meta.get("_sidecar") or f"{sidecar_path(log.path)} (absent)"
            note = f"{log.path}: no params named (--params or key 'params' in {side}); using the default {DEFAULT_PATH}"
        return load_params(None), note
    try:
        return load_params(ppath), None
    except ParamsError as exc:
        raise ParamsError(f"{log.meta.get('_sidecar', 'the sidecar')}: key 'params' = {log.meta['params']!r}: "
                          f"{exc}") from None


def sidecar_path(path: str | Path) -> Path:
    """The sidecar written next to a log: ``flight.csv`` -> ``flight.json``."""
    return Path(path).with_suffix(".json")


def _parse_number(text: str, src: str, line: int, col: str, allow_empty: bool) -> float:
    s = text.strip()
    if s == "":
        if allow_empty:
            return math.nan
        raise FlightLogError(f"{src}:{line}: empty value in column {col!r}")
    try:
        return float(s)
    except ValueError:
        raise FlightLogError(f"{src}:{line}: column {col!r}: non-numeric value {s!r}") from None


def _read_sidecar(path: Path) -> dict:
    for cand in (sidecar_path(path), Path(str(path) + ".json")):
        if cand.exists() and cand != path:
            try:
                meta = json.loads(cand.read_text())
            except json.JSONDecodeError as exc:
                raise FlightLogError(f"{cand}:{exc.lineno}: invalid JSON: {exc.msg}") from None
            if not isinstance(meta, dict):
                raise FlightLogError(f"{cand}: the sidecar must hold a JSON object")
            fmt = meta.get("format", FORMAT)
            if fmt != FORMAT:
                raise FlightLogError(f"{cand}: key 'format' is {fmt!r}, expected {FORMAT!r}")
            stand = meta.get("stand", "free")
            if stand not in STANDS:
                raise FlightLogError(f"{cand}: key 'stand' is {stand!r}, expected one of {', '.join(STANDS)}")
            for key in ("params", "rc_map"):
                if meta.get(key) is not None and not isinstance(meta[key], str):
                    raise FlightLogError(f"{cand}: key {key!r} must be a path string, got {meta[key]!r}")
            meta.setdefault("format", FORMAT)
            meta.setdefault("stand", "free")
            meta["_sidecar"] = str(cand)
            return meta
    return {"format": FORMAT, "stand": "free"}


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a flight log v1 CSV (and its sidecar if present). Raises FlightLogError naming file and line/column."""
    path = Path(path)
    src = str(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # a BOM (spreadsheet export) is dropped
    except OSError as exc:
        raise FlightLogError(f"{src}: cannot open: {exc.strerror}") from None
    with fh:
        reader = csv.reader(fh, strict=True)
        header = None
        header_line = 0
        rows: list[tuple[int, list[str]]] = []
        try:
            for fields in reader:
                line = reader.line_num
                if not fields or all(f.strip() == "" for f in fields) or fields[0].lstrip().startswith("#"):
                    continue
                if header is None:
                    header, header_line = [f.strip() for f in fields], line
                    continue
                rows.append((line, fields))
        except csv.Error as exc:
            raise FlightLogError(f"{src}:{reader.line_num}: corrupt CSV: {exc}") from None
        except UnicodeDecodeError as exc:
            raise FlightLogError(f"{src}: not a text file ({exc.reason} at byte {exc.start})") from None
    if header is None:
        raise FlightLogError(f"{src}: empty file (no header row)")
    seen = set()
    for name in header:
        if name == "":
            raise FlightLogError(f"{src}:{header_line}: empty column name in the header")
        if name in seen:
            raise FlightLogError(f"{src}:{header_line}: duplicate column {name!r}")
        seen.add(name)
    if TIME_COL not in seen:
        raise FlightLogError(f"{src}:{header_line}: missing time column {TIME_COL!r} (header: {', '.join(header)})")
    present_delta = [c for c in DELTA_COLS if c in seen]
    if present_delta and len(present_delta) < 4:
        missing = [c for c in DELTA_COLS if c not in seen]
        raise FlightLogError(f"{src}:{header_line}: missing column {missing[0]!r} (delta inputs need all four of "
                             f"{', '.join(DELTA_COLS)})")
    if not present_delta and not any(c in seen for c in RC_COLS):
        raise FlightLogError(f"{src}:{header_line}: no input columns: need {', '.join(DELTA_COLS)} or "
                             f"rc1_us..rc16_us")
    if not rows:
        raise FlightLogError(f"{src}: no data rows after the header (line {header_line})")
    ncol = len(header)
    is_input = [name == TIME_COL or name in INPUT_COLS for name in header]
    for line, fields in rows:
        if len(fields) != ncol:
            what = "truncated" if len(fields) < ncol else "corrupt"
            raise FlightLogError(f"{src}:{line}: {what} row: {len(fields)} fields, the header has {ncol}")
    try:  # fast path: numpy parses every cell; any problem -> the slow path finds and names it
        data = np.array([f for _, f in rows], dtype=float)
        fast_ok = bool(np.all(np.isfinite(data[:, is_input])))
    except ValueError:
        fast_ok = False
    if not fast_ok:
        data = np.empty((len(rows), ncol))
        for k, (line, fields) in enumerate(rows):
            for j, text in enumerate(fields):
                v = _parse_number(text, src, line, header[j], allow_empty=not is_input[j])
                if is_input[j] and not math.isfinite(v):
                    raise FlightLogError(f"{src}:{line}: column {header[j]!r}: value {text.strip()!r} is not finite")
                data[k, j] = v
    for j, name in enumerate(header):
        if name in OUTPUT_COLS or name in INPUT_COLS:
            bad_rows = np.nonzero(np.isinf(data[:, j]))[0]
            if bad_rows.size:
                line, fields = rows[int(bad_rows[0])]
                raise FlightLogError(f"{src}:{line}: column {name!r}: value {fields[j].strip()!r} is not finite "
                                     "(leave a cell empty for a sample that was not taken)")
        if name in DELTA_LIMITS:
            lo, hi, unit = DELTA_LIMITS[name]
            bad_rows = np.nonzero((data[:, j] < lo) | (data[:, j] > hi))[0]
            if bad_rows.size:
                line, fields = rows[int(bad_rows[0])]
                raise FlightLogError(f"{src}:{line}: column {name!r}: value {fields[j].strip()!r} is not physical "
                                     f"(allowed {lo:.4g}..{hi:.4g} {unit}; {bad_rows.size} row(s) outside)")
    it = header.index(TIME_COL)
    t = data[:, it].copy()
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if bad.size:
        k = int(bad[0]) + 1
        raise FlightLogError(f"{src}:{rows[k][0]}: non-monotonic time: t_s = {float(t[k])!r} after "
                             f"{float(t[k - 1])!r} (line {rows[k - 1][0]})")
    inputs, outputs, extra = {}, {}, {}
    for j, name in enumerate(header):
        if j == it:
            continue
        col = data[:, j].copy()
        if name in INPUT_COLS:
            inputs[name] = col
        elif name in OUTPUT_COLS:
            outputs[name] = col
        else:
            extra[name] = col
    return FlightLog(t_s=t, inputs=inputs, outputs=outputs, meta=_read_sidecar(path), extra=extra, path=path,
                     lines=np.array([ln for ln, _ in rows], dtype=np.int64))


def _column(name: str, values, n: int) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.shape != (n,):
        raise FlightLogError(f"column {name!r}: shape {a.shape}, expected ({n},) like t_s")
    return a


def _atomic_write_text(path: Path, text) -> None:
    """Write `text` (a str, or an iterable of str pieces written one by one) to a temporary file, then rename."""
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            for piece in ([text] if isinstance(text, str) else text):
                fh.write(piece)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _csv_pieces(names: list[str], cols: list[np.ndarray], rows_per_piece: int = 1024):
    """The CSV text in pieces of a few thousand rows, so a long log is never held as text all at once."""
    yield ",".join(names) + "\n"
    row_fmt = ",".join(["%.17g"] * len(names))
    n = len(cols[0])
    for k in range(0, n, rows_per_piece):
        block = np.column_stack([c[k:k + rows_per_piece] for c in cols])
        lines = [row_fmt % tuple(row) for row in block.tolist()]
        if np.isnan(block).any():   # a missing sample is an empty cell
            lines = [",".join("" if c == "nan" else c for c in ln.split(",")) if "nan" in ln else ln for ln in lines]
        yield "\n".join(lines) + "\n"


def write_flight_log(path: str | Path, t_s, inputs: dict, outputs: dict | None = None, meta: dict | None = None,
                     extra: dict | None = None) -> Path:
    """Write a flight log v1 CSV and its sidecar ``<log>.json``; returns the CSV path.

    t_s: (N,) strictly increasing seconds. inputs: column name -> (N,) array, names from INPUT_COLS (all four
    delta columns, and/or rc columns). outputs: names from OUTPUT_COLS. extra: any other names. meta: sidecar
    keys (``stand``, ``params``, ``rc_map``, anything else JSON-serialisable). Values are written with 17
    significant digits, so a read gives back the same float64 bit for bit.
    """
    path = Path(path)
    outputs = outputs or {}
    extra = extra or {}
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise FlightLogError(f"{path}: t_s must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise FlightLogError(f"{path}: t_s holds a non-finite value")
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if bad.size:
        k = int(bad[0]) + 1
        raise FlightLogError(f"{path}: non-monotonic time at row {k}: {float(t[k])!r} after {float(t[k - 1])!r}")
    n = t.size
    for name in inputs:
        if name not in INPUT_COLS:
            raise FlightLogError(f"{path}: {name!r} is not an input column (expected one of {', '.join(INPUT_COLS)})")
    for name in outputs:
        if name not in OUTPUT_COLS:
            raise FlightLogError(f"{path}: {name!r} is not an output column (expected one of "
                                 f"{', '.join(OUTPUT_COLS)}); put other columns in extra")
    for name in extra:
        if name == TIME_COL or name in INPUT_COLS or name in OUTPUT_COLS or not name or "," in name:
            raise FlightLogError(f"{path}: extra column name {name!r} is reserved or invalid")
    present = [c for c in DELTA_COLS if c in inputs]
    if present and len(present) < 4:
        missing = [c for c in DELTA_COLS if c not in inputs]
        raise FlightLogError(f"{path}: missing input column {missing[0]!r}")
    if not present and not any(c in inputs for c in RC_COLS):
        raise FlightLogError(f"{path}: no inputs: need the four delta columns or rc columns")
    names = [TIME_COL]
    cols = [t]
    for group in ([c for c in INPUT_COLS if c in inputs], [c for c in OUTPUT_COLS if c in outputs]):
        for c in group:
            names.append(c)
            cols.append(_column(c, inputs[c] if c in inputs else outputs[c], n))
    for c in extra:
        names.append(c)
        cols.append(_column(c, extra[c], n))
    for c, a in zip(names, cols):
        if c in INPUT_COLS and not np.all(np.isfinite(a)):
            raise FlightLogError(f"{path}: input column {c!r} holds a non-finite value")
    for c, a in zip(names, cols):
        if c in OUTPUT_COLS and np.isinf(a).any():
            raise FlightLogError(f"{path}: output column {c!r} holds an infinite value (row "
                                 f"{int(np.nonzero(np.isinf(a))[0][0])})")
        if c in DELTA_LIMITS:
            lo, hi, unit = DELTA_LIMITS[c]
            out = np.nonzero((a < lo) | (a > hi))[0]
            if out.size:
                raise FlightLogError(f"{path}: input column {c!r}: value {float(a[out[0]])!r} at row {int(out[0])} "
                                     f"is not physical (allowed {lo:.4g}..{hi:.4g} {unit})")
    side = {"format": FORMAT, "stand": "free", "params": DEFAULT_PARAMS, "rc_map": None}
    if meta:
        side.update({k: v for k, v in meta.items() if not k.startswith("_")})
    side["format"] = FORMAT
    if side["stand"] not in STANDS:
        raise FlightLogError(f"{path}: meta 'stand' is {side['stand']!r}, expected one of {', '.join(STANDS)}")
    try:
        side_text = json.dumps(side, indent=2, sort_keys=True) + "\n"
    except TypeError as exc:
        raise FlightLogError(f"{path}: meta is not JSON-serialisable: {exc}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write_text(path, _csv_pieces(names, cols))
    _atomic_write_text(sidecar_path(path), side_text)
    return path
