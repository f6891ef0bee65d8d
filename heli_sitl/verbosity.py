"""Log records of the long-running parts (``serve``'s events as they happen) through the ``heli_sitl`` loggers,
and the command line's ``-v`` / ``-q``: INFO by default, ``-v`` DEBUG, ``-q`` WARNING, ``-qq`` ERROR.

The library only logs (``logging.getLogger("heli_sitl....")``); the command line installs the one handler, which
writes ``heli-sitl <command>: message`` lines to stderr (and first clears a status line when one is shown).
"""
from __future__ import annotations

import argparse
import logging
import sys

ROOT = "heli_sitl"


def add_verbosity(p: argparse.ArgumentParser, dest_prefix: str = "") -> None:
    """``-v`` / ``-q`` (counted) on a parser; ``dest_prefix`` keeps the top-level and a command's apart."""
    p.add_argument("-v", "--verbose", action="count", default=0, dest=dest_prefix + "verbose",
                   help="more log records (-v: debug)")
    p.add_argument("-q", "--quiet", action="count", default=0, dest=dest_prefix + "quiet",
                   help="fewer log records (-q: warnings only, -qq: errors only)")


def log_level(verbose: int = 0, quiet: int = 0) -> int:
    """INFO moved by one level per -q (up) and -v (down), within DEBUG..CRITICAL."""
    return min(max(logging.INFO + 10 * (int(quiet) - int(verbose)), logging.DEBUG), logging.CRITICAL)


class _StderrHandler(logging.StreamHandler):
    """Writes to the sys.stderr of the moment (a test may have replaced it since)."""

    def emit(self, record):
        self.stream = sys.stderr       # not setStream: it would flush the old one, which may be closed by now
        super().emit(record)


def setup_logging(level: int, prog: str = "heli-sitl", status_line: bool = False) -> logging.Handler:
    """The ``heli_sitl`` logger's one handler (replacing the one an earlier call installed): ``prog: message``
    on stderr at ``level`` and above; with a status line on the terminal, each record first clears it."""
    root = logging.getLogger(ROOT)
    for h in list(root.handlers):
        if getattr(h, "_heli_sitl", False):
            root.removeHandler(h)
    h = _StderrHandler(sys.stderr)
    h._heli_sitl = True
    h.setFormatter(logging.Formatter(("\r\x1b[K" if status_line else "") + prog + ": %(message)s"))
    root.addHandler(h)
    root.setLevel(level)
    root.propagate = False
    return h
