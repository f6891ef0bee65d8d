"""User files and run sizes: one place for the checks every command makes before it trusts its input.

* :func:`read_text` / :func:`read_toml`: a file that cannot be read, is not UTF-8 text (binary garbage) or is
  not TOML raises the caller's error class with a message that starts with the file name;
* :func:`check_memory`: a run that would allocate more than the machine has available raises the caller's
  error class before anything is allocated, saying how much it needs and what to change;
* :func:`positive_seconds` / :func:`finite_seconds`: ``argparse`` types for durations (a finite number > 0)
  and times (a finite number): NaN, inf, and for durations 0 and negative values, are usage errors (exit 2).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import tomllib
from pathlib import Path


def read_text(path, what: str, error: type[Exception] = ValueError) -> str:
    """The file as text; `what` names it in messages ("mission", "params file")."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise error(f"{path}:{line}: not a text file: the {what} must be UTF-8 text, byte {exc.start} is "
                    f"0x{raw[exc.start]:02x}") from None


def read_toml(path, what: str, error: type[Exception] = ValueError) -> tuple[str, dict]:
    """(text, data) of a TOML file; errors name the file (and the line for a syntax error)."""
    text = read_text(path, what, error)
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        found = re.search(r"at line (\d+)", str(exc))
        line = getattr(exc, "lineno", None) or (int(found.group(1)) if found else None)
        where = f"{path}:{line}" if line else f"{path}"
        raise error(f"{where}: not valid TOML ({exc})") from None


def available_memory_bytes() -> int:
    """Memory a new allocation can get now: MemAvailable on Linux, else the physical memory."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 1 << 62     # unknown: do not refuse


def _size(n: float) -> str:
    for unit, f in (("TiB", 2.0 ** 40), ("GiB", 2.0 ** 30), ("MiB", 2.0 ** 20)):
        if n >= f:
            return f"{n / f:.3g} {unit}"
    return f"{n / 1024:.3g} KiB"


def check_memory(nbytes: float, what: str, hint: str, error: type[Exception] = ValueError,
                 available: int | None = None) -> None:
    """Refuse a run needing more than the available memory. `what` says what is being sized, `hint` what the
    user can change; nbytes may be a float (a huge duration overflows no integer here)."""
    avail = available_memory_bytes() if available is None else int(available)
    if not math.isfinite(nbytes) or nbytes > avail:
        raise error(f"{what} would need {_size(nbytes) if math.isfinite(nbytes) else 'unbounded'} of memory, "
                    f"more than the {_size(avail)} available; {hint}")


def finite_seconds(text: str) -> float:
    """argparse type: a finite number (a time)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds, got {text!r}")
    return v


def non_negative_rate(text: str) -> float:
    """argparse type: a finite rate >= 0 in Hz (0: off)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a rate in Hz, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite rate >= 0 Hz, got {text!r}")
    return v


def positive_seconds(text: str) -> float:
    """argparse type: a finite number > 0 (a duration or a length)."""
    v = finite_seconds(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return v
