"""Shared helpers for the SITL bridge tests: build `serve` in-process on free ports, run a client in a thread."""
from __future__ import annotations

import argparse
import subprocess
import threading
import traceback

from autopilot_bridge import serve


def serve_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    serve.add_arguments(p)
    return p.parse_args(list(argv))


def build(*argv: str, clock=None, wall_clock=lambda: 1.7e9) -> serve.Served:
    """serve.build with the given CLI arguments (use port 0 URIs), a fixed wall clock for reproducibility."""
    return serve.build(serve_args(*argv), clock=clock, wall_clock=wall_clock)


class ClientThread(threading.Thread):
    """Runs fn() in a daemon thread and keeps its exception (re-raised by join_checked)."""

    def __init__(self, fn):
        super().__init__(daemon=True)
        self.fn = fn
        self.error: str | None = None
        self.result = None

    def run(self):
        try:
            self.result = self.fn()
        except BaseException:  # noqa: BLE001 - reported to the test
            self.error = traceback.format_exc()

    def join_checked(self, timeout: float = 10.0):
        self.join(timeout)
        assert not self.is_alive(), "client thread did not finish"
        assert self.error is None, self.error
        return self.result


def process_output(proc: subprocess.Popen, timeout: float = 10.0) -> str:
    """The rest of a child's stdout once it exits by itself within `timeout` s, or after it is killed."""
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


def reap(proc: subprocess.Popen) -> None:
    """Kill a child that is still running and collect it (a test's `finally`)."""
    if proc.poll() is None:
        proc.kill()
        proc.communicate()
