"""Progress while numba compiles: the first start of a fresh checkout compiles the model for 20-30 s (later
starts load it from numba's on-disk cache in well under a second), which would otherwise look like a hang.

``with compiling("the helicopter model"):`` around the first calls of the compiled functions says so on
stderr when they take longer than ``first_after_s``, then every ``every_s`` how long it has been, and at the
end how long it took; a warm cache prints nothing.
"""
from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager


@contextmanager
def compiling(what: str, out=None, first_after_s: float = 2.0, every_s: float = 5.0, clock=time.monotonic):
    out = out if out is not None else sys.stderr
    done = threading.Event()
    t0 = clock()
    said = []

    def say(text: str) -> None:
        out.write(f"heli-sitl: {text}\n")
        out.flush()

    def watch() -> None:
        if done.wait(first_after_s):
            return
        said.append(True)
        say(f"compiling {what} (numba; the first start of a fresh checkout takes 20-30 s, later starts load it "
            f"from the on-disk cache)")
        while not done.wait(every_s):
            say(f"  still compiling, {clock() - t0:.0f} s")

    th = threading.Thread(target=watch, name="compile-notice", daemon=True)
    th.start()
    try:
        yield
    finally:
        done.set()
        th.join()
        if said:
            say(f"compiled in {clock() - t0:.1f} s")
