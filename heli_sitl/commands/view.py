"""`heli-sitl view FILE.rrd`: open a recording in the Rerun viewer, or render it headless to a PNG.

    heli-sitl view run.rrd                          # the native viewer (the rerun-sdk wheel ships `rerun`)
    heli-sitl view run.rrd --screenshot out.png     # the real viewer, headless (software Vulkan is enough)
    heli-sitl view run.rrd --screenshot out.png --views shots/   # plus one PNG per view of the blueprint

The headless path starts `rerun --headless --bind 127.0.0.1` on a free port, drives it with
``rerun.experimental.ViewerClient``, waits until the file is loaded, puts the time cursor at the end (or
``--time``), and takes screenshots until two in a row are identical (axes settle after loading).
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

HOW_TO_GET = (
    "No Rerun viewer found. It ships with the Python package: `pip install 'rerun-sdk==0.41.*'` (gives the "
    "`rerun` command), or `cargo install rerun-cli --version 0.41.0 --locked`. Without a display, render a "
    "picture instead: `heli-sitl view FILE.rrd --screenshot out.png` (needs Vulkan; on Debian/Ubuntu "
    "`apt-get install mesa-vulkan-drivers` gives a software one).")
NO_VULKAN = ("the headless viewer found no graphics adapter; install a Vulkan driver (software: Debian/Ubuntu "
             "`apt-get install mesa-vulkan-drivers`)")


class ViewerError(RuntimeError):
    """The viewer could not be found, started, or did not load the file; the message says what to do."""


def find_viewer() -> str | None:
    """Path of the `rerun` executable: next to this Python (a venv), else on PATH; None if there is none."""
    here = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which("rerun")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class ViewShot:
    """One view of the blueprint as the viewer shows it: class, name, error/warning reports, PNG bytes."""
    view_id: str
    view_class: str
    name: str
    origin: str
    reports: list = field(default_factory=list)
    png: bytes = b""


class HeadlessViewer:
    """The real Rerun viewer without a window, bound to 127.0.0.1 on a free port; a context manager.

    executable: the `rerun` binary (default: find_viewer()); window_size (w, h) in logical points;
    timeout_s: how long to wait for start-up and loading.
    """

    def __init__(self, executable: str | None = None, window_size=(1600, 900), timeout_s: float = 30.0):
        self.executable = executable or find_viewer()
        if not self.executable:
            raise ViewerError(HOW_TO_GET)
        self.window_size = tuple(int(v) for v in window_size)
        self.timeout_s = float(timeout_s)
        self.port = _free_port()
        self.proc: subprocess.Popen | None = None
        self.client = None
        self._log = None

    def __enter__(self) -> "HeadlessViewer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        """Start the viewer and connect; a port taken in between is retried on another free port."""
        for attempt in range(3):
            try:
                self._start_once()
                return
            except ViewerError as exc:
                if "address" not in str(exc).lower() or attempt == 2:
                    raise
                self.port = _free_port()

    def _start_once(self) -> None:
        from rerun.experimental import ViewerClient
        import tempfile
        self._log = tempfile.TemporaryFile()
        env = dict(os.environ, RERUN_APP_ONLY="true")
        env.setdefault("XDG_RUNTIME_DIR", tempfile.gettempdir())
        w, h = self.window_size
        cmd = [self.executable, "--headless", "--bind", "127.0.0.1", "--port", str(self.port),
               "--hide-welcome-screen", "--window-size", f"{w}x{h}"]
        # its own process group: the viewer starts helper processes of its own, and stop() must end them all
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=env, start_new_session=(os.name == "posix"))
        deadline = time.monotonic() + self.timeout_s
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                msg = self._failure(f"the viewer exited with code {self.proc.returncode}")
                self.stop()
                raise ViewerError(msg)
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
                client.get_state()
                self.client = client
                return
            except Exception as exc:  # not listening yet
                last = exc
                time.sleep(0.1)
        self.stop()
        raise ViewerError(f"the headless viewer did not answer within {self.timeout_s:.0f} s ({last})")

    def _failure(self, what: str) -> str:
        text = ""
        if self._log is not None:
            self._log.seek(0)
            text = self._log.read().decode(errors="replace")
        hint = NO_VULKAN if ("adapter" in text.lower() or "vulkan" in text.lower()) else ""
        tail = "\n".join(text.strip().splitlines()[-5:])
        return f"{what}{'; ' + hint if hint else ''}\n{tail}"

    def _signal_group(self, sig) -> None:
        try:
            if os.name == "posix":
                os.killpg(self.proc.pid, sig)       # the group we created for our own child (start_new_session)
            else:
                self.proc.send_signal(sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self) -> None:
        self.client = None
        if self.proc is not None:
            import signal
            self._signal_group(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._signal_group(signal.SIGKILL)
                self.proc.wait(timeout=10)
            self._signal_group(signal.SIGKILL)      # anything of the group still alive after the leader left
            self.proc = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def open(self, path) -> "object":
        """Open a .rrd and wait until it is loaded; returns the viewer state. Recordings open before are closed;
        note that the viewer keeps an application's active blueprint across its recordings: to see a file's own
        default blueprint, open it in a fresh viewer."""
        path = Path(path).resolve()
        if self.client.get_state().recordings:
            self.client.close("all")   # one recording (and its blueprint) at a time
        self.client.open(str(path))
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                st = self.client.get_state()
            except (ConnectionError, TimeoutError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
                continue
            if not st.loading and st.recordings and any(r.timelines for r in st.recordings) and st.views:
                return st
            if time.monotonic() > deadline:
                raise ViewerError(f"{path}: the viewer did not finish loading within {self.timeout_s:.0f} s")
            if self.proc.poll() is not None:
                raise ViewerError(self._failure(f"{path}: the viewer exited while loading"))
            time.sleep(0.05)

    def set_time_end(self, timeline: str = "sim_time", t_s: float | None = None) -> float | None:
        """Put the cursor at t_s, or at the end of `timeline`; returns the time used (s) or None."""
        st = self.client.get_state()
        end = None
        for r in st.recordings:
            for tl in r.timelines:
                if tl.name == timeline and tl.end is not None:
                    end = tl.end * 1e-9
        t = end if t_s is None else float(t_s)
        if t is not None:
            self.client.set_time(timeline, duration=t, play_state="paused")
        return t

    def screenshot(self, view_id: str | None = None, settle: bool = True, tries: int = 12) -> bytes:
        """A PNG of one view (or the whole window); with settle, once two successive pictures are identical
        (at most `tries` pictures, then the last one)."""
        prev, taken, waits = None, 0, 0
        while True:
            try:
                png = self.client.take_screenshot(view_id)
            except (ConnectionError, TimeoutError) as exc:  # the view is not laid out yet, or a busy machine
                waits += 1
                if waits > 50:
                    raise ViewerError(f"no screenshot of view {view_id}: {exc}") from None
                time.sleep(0.1)
                continue
            taken += 1
            if not settle or png == prev or taken >= tries:
                return png
            prev = png

    def views(self, shots: bool = True, names=None) -> list[ViewShot]:
        """Every view of the current blueprint (or those named) with its reports and (if shots) a screenshot.

        The whole window is settled first (two identical pictures in a row), then each view is taken once."""
        out = []
        if shots:
            self.screenshot(None)
        for v in self.client.get_state().views:
            if names is not None and v.name not in names:
                continue
            out.append(ViewShot(v.view_id, v.view_class, v.name, v.origin, list(v.reports),
                                self.screenshot(v.view_id, settle=False) if shots else b""))
        # reports are filled in when a view is drawn: read them again after the screenshots
        if shots:
            again = {v.view_id: v for v in self.client.get_state().views}
            for s in out:
                if s.view_id in again:
                    s.reports = list(again[s.view_id].reports)
        return out


def check_rrd(path) -> int:
    """Read the whole file with rerun's own reader (rerun.chunk.RrdReader) before any viewer starts: an empty,
    truncated or foreign file is a ViewerError saying what is wrong (the viewer would only time out on it).
    A file without the footer (a run killed before it closed the file) is readable and passes. Returns the
    number of chunks."""
    import warnings
    from rerun.chunk import RrdReader
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise ViewerError(f"{path}: empty file (0 bytes), not a recording")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")     # "no footer/manifest": the legacy whole-file scan is what we want
            n = sum(1 for _ in RrdReader(str(path)).stream())
    except (RuntimeError, ValueError, OSError) as exc:
        what = str(exc).replace(f"Failed to read RRD file at {path}: ", "")
        raise ViewerError(f"{path}: not a readable .rrd recording ({size} bytes; rerun's reader: {what})") from None
    if n == 0:
        raise ViewerError(f"{path}: the recording holds no data ({size} bytes)")
    return n


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "view"


def add_arguments(parser) -> None:
    parser.add_argument("file", help="the .rrd recording")
    parser.add_argument("--screenshot", metavar="PNG", help="render headless with the real viewer to this PNG")
    parser.add_argument("--views", metavar="DIR", help="with --screenshot: also one PNG per view into DIR")
    parser.add_argument("--window-size", default="1600x900", metavar="WxH", help="viewer size (default 1600x900)")
    from heli_sitl.safeio import finite_seconds, positive_seconds
    parser.add_argument("--time", type=finite_seconds, default=None, metavar="S",
                        help="time cursor, s (default: the end)")
    parser.add_argument("--timeout", type=positive_seconds, default=60.0, metavar="S",
                        help="start/load timeout (default 60)")


def _window_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 64 or h < 64:
            raise ValueError
        return w, h
    except ValueError:
        raise ViewerError(f"--window-size: expected WxH such as 1600x900, got {text!r}") from None


def render(path, png_path, views_dir=None, window_size=(1600, 900), t_s=None, timeout_s=60.0,
           executable=None) -> list[ViewShot]:
    """Render a recording's blueprint headless to `png_path` (and each view to `views_dir`); returns the views."""
    path = Path(path)
    with HeadlessViewer(executable, window_size, timeout_s) as hv:
        hv.open(path)
        hv.set_time_end(t_s=t_s)
        shots = hv.views(shots=views_dir is not None)
        Path(png_path).write_bytes(hv.screenshot(None))
        if views_dir is not None:
            d = Path(views_dir)
            d.mkdir(parents=True, exist_ok=True)
            written = set()
            for s in shots:  # view names are unique in heli_sitl's blueprint; a repeat gets its id
                name = _safe(s.name)
                if name in written:
                    name = f"{name}_{s.view_id[:8]}"
                written.add(name)
                (d / f"{name}.png").write_bytes(s.png)
        if views_dir is None:
            shots = hv.views(shots=False)
    return shots


def main(args) -> int:
    path = Path(args.file)
    if not path.is_file():
        print(f"heli-sitl view: {path}: no such file", file=sys.stderr)
        return 2
    try:
        check_rrd(path)
    except ViewerError as exc:
        print(f"heli-sitl view: {exc}", file=sys.stderr)
        return 2
    try:
        if args.screenshot:
            shots = render(path, args.screenshot, args.views, _window_size(args.window_size), args.time,
                           args.timeout)
            bad = [(s.name, r) for s in shots for r in s.reports if getattr(r, "severity", "") == "error"]
            print(f"{args.screenshot}: {len(shots)} views" + (f", per view in {args.views}" if args.views else ""))
            for name, r in bad:
                print(f"view {name!r}: {r.severity}: {r.summary}", file=sys.stderr)
            return 1 if bad else 0
        exe = find_viewer()
        if not exe:
            print(HOW_TO_GET, file=sys.stderr)
            return 1
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print(f"heli-sitl view: no display here (DISPLAY and WAYLAND_DISPLAY unset). Copy {path} to a machine "
                  f"with one and run `rerun {path.name}`, or render it: "
                  f"`heli-sitl view {path} --screenshot out.png`", file=sys.stderr)
            return 1
        return subprocess.call([exe, str(path)])
    except ViewerError as exc:
        print(f"heli-sitl view: {exc}", file=sys.stderr)
        return 1
