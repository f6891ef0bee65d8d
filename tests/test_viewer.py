"""The real Rerun viewer, headless (software Vulkan), on recordings written by heli_sitl.recording.

Each view of the blueprint must load without an error report and draw its data: pixel statistics of the
view's own screenshot (its series in their known colours span the plot; the helicopter's body and rotor are
on screen in 3D). A control recording with the same blueprint but none of the data must fail the same
statistics. Screenshots are kept under the test's tmp_path and copied to out/screenshots/ for people.
"""
from __future__ import annotations

import glob
import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from PIL import Image

from heli_sitl.commands import view as view_cmd
from heli_sitl.commands.view import HeadlessViewer, ViewerError, find_viewer
from heli_sitl.model import SimOptions
from heli_sitl.params import load_params
from heli_sitl.recording import CORE_VIEWS, HIDDEN, SERIES, VIEW_3D, Recorder, default_blueprint, extra_color
from heli_sitl.sim import Simulator, hover_trim

REPO = Path(__file__).resolve().parent.parent
SHOTS = REPO / "out" / "screenshots"
EXTRAS = ("rc/ch1_us", "actuators/0", "sensors/baro_alt_m", "link/rx_bad")


def _need_viewer():
    # a developer machine without the driver skips with the fix; CI (which installs it) must run these tests
    skip = pytest.fail if os.environ.get("CI") else pytest.skip
    if find_viewer() is None:
        skip("no `rerun` viewer binary (it ships with the rerun-sdk wheel)")
    if os.name == "posix" and not glob.glob("/usr/share/vulkan/icd.d/*.json"):
        skip("no Vulkan driver: apt-get install mesa-vulkan-drivers (.ci/run does)")


def rgb(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def colour_mask(img: np.ndarray, colour, tol: int = 24) -> np.ndarray:
    return np.all(np.abs(img - np.asarray(colour)) <= tol, axis=-1)


def column_coverage(mask: np.ndarray) -> float:
    """Fraction of image columns holding at least one pixel of the mask (a drawn series spans the plot;
    a legend swatch does not)."""
    return float(np.mean(mask.any(axis=0)))


def body_pixels(img: np.ndarray) -> int:
    """Pixels of the shaded body box: blue dominant (lighting changes brightness, not hue)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((b > 110) & (b - r > 60) & (b > g)))


def rotor_pixels(img: np.ndarray) -> int:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 180) & (g > 130) & (b < 90)))


def view_colours(name: str) -> list[tuple[int, int, int]]:
    """The series colours a time-series view of the default blueprint should show."""
    if name in CORE_VIEWS:
        out = []
        for pattern in CORE_VIEWS[name]:
            prefix = pattern.strip("/").removesuffix("/**")
            for path, (_, colours) in SERIES.items():
                if (path == prefix or path.startswith(prefix + "/")) and path not in HIDDEN:
                    out += list(colours)
        return out
    return [extra_color(e) for e in EXTRAS if e.startswith(name + "/")]


@pytest.fixture(scope="module")
def flight_rrd(tmp_path_factory):
    """Hover trim, then roll and pitch sines on the cyclic (1 mm at 1 Hz, 0.7 mm at 0.7 Hz) and a tail step,
    3 s, averaged flybar; RC, actuator, sensor and link channels alongside."""
    p = load_params()
    opt = SimOptions(flybar="averaged")
    trim = hover_trim(p, opt)
    sim = Simulator(p, opt)
    sim.reset(trim.state)
    n = 750
    tt = np.arange(n) * sim.dt
    delta = np.tile(trim.delta, (n, 1))
    delta[:, 1] += 0.001 * np.sin(2 * np.pi * 1.0 * tt)
    delta[:, 2] += 0.0007 * np.sin(2 * np.pi * 0.7 * tt)
    delta[450:550, 3] += 0.02
    traj = sim.run(delta)
    t = traj.t[1:]
    extra = {
        "rc/ch1_us": 1500.0 + 1e5 * (delta[:, 2] - trim.delta[2]),
        "actuators/0": np.sin(2 * np.pi * t),
        "sensors/baro_alt_m": -traj.x[1:, 2],
        "link/rx_bad": np.floor(t * 2.0),
    }
    path = tmp_path_factory.mktemp("viewer") / "doublets.rrd"
    with Recorder(path, params=p) as rec:
        rec.log_block(t, traj.x[1:], traj.y[1:], delta, extra=extra)
    return path


@pytest.fixture(scope="module")
def control_rrd(tmp_path_factory):
    """The same blueprint, but nothing it shows: a single unrelated series."""
    path = tmp_path_factory.mktemp("viewer") / "control.rrd"
    st = rr.RecordingStream("heli_sitl", recording_id="control")
    st.set_log_time_enabled(False)
    st.save(str(path), default_blueprint=default_blueprint(EXTRAS))
    t = np.arange(100) * 0.03
    st.send_columns("unrelated/series", indexes=[rr.TimeColumn("sim_time", duration=t)],
                    columns=rr.Scalars.columns(scalars=np.sin(t)))
    st.disconnect()
    return path


def _keep(files: dict[str, bytes], tmp_path: Path, sub: str) -> None:
    shutil.rmtree(SHOTS / sub, ignore_errors=True)   # only this run's pictures
    for d in (tmp_path / sub, SHOTS / sub):
        d.mkdir(parents=True, exist_ok=True)
        for name, png in files.items():
            (d / name).write_bytes(png)


def _stats(shots):
    """view name -> (class, max column coverage of its colours or body/rotor pixels, the image)."""
    out = {}
    for s in shots:
        img = rgb(s.png)
        if s.view_class == "3D":
            out[s.name] = (s.view_class, (body_pixels(img), rotor_pixels(img)), img)
        else:
            cov = {c: column_coverage(colour_mask(img, c)) for c in view_colours(s.name)}
            out[s.name] = (s.view_class, cov, img)
    return out


@pytest.mark.viewer
def test_every_view_loads_and_draws_its_data(flight_rrd, control_rrd, tmp_path):
    _need_viewer()
    with HeadlessViewer(window_size=(1600, 900), timeout_s=60) as hv:
        state = hv.open(flight_rrd)
        timelines = {tl.name: tl for r in state.recordings for tl in r.timelines}
        assert set(timelines) == {"sim_time"}                     # no wall-clock log_time
        assert (timelines["sim_time"].start, timelines["sim_time"].end) == (4_000_000, 3_000_000_000)  # 750 x 4 ms
        hv.set_time_end()
        shots = hv.views()
        _keep({f"{s.name}.png": s.png for s in shots} | {"window.png": hv.screenshot(None)}, tmp_path, "flight")
        names = {s.name: s.view_class for s in shots}
        assert names == {VIEW_3D: "3D", **{v: "TimeSeries" for v in CORE_VIEWS},
                         **{e.split("/")[0]: "TimeSeries" for e in EXTRAS}}
        errors = [(s.name, r.summary) for s in shots for r in s.reports if r.severity == "error"]
        assert errors == []
        stats = _stats(shots)
        # the beta_max series in its own colour spans the flybar plot
        assert stats["flybar"][1][SERIES["flybar/beta_max"][1][0]] > 0.2   # 0.37 seen; the legend hides a third
        for name, (cls, val, _) in stats.items():
            if cls == "3D":
                body, rotor = val
                assert body > 400 and rotor > 150, (name, val)
            else:
                assert max(val.values()) > 0.25, (name, val)

    # the control: same blueprint, none of the data; the same statistics must fail. A fresh viewer: one that
    # already shows a heli_sitl recording keeps that app's active blueprint.
    with HeadlessViewer(window_size=(1600, 900), timeout_s=60) as hv:
        hv.open(control_rrd)
        hv.set_time_end()
        cshots = hv.views(names={"flybar", VIEW_3D, "rc", "attitude"})
        _keep({f"{s.name}.png": s.png for s in cshots}, tmp_path, "control")
        cstats = _stats(cshots)
        assert cstats["flybar"][1][SERIES["flybar/beta_max"][1][0]] < 0.05
        body, rotor = cstats[VIEW_3D][1]
        assert body < 50 and rotor < 50
        for name, (cls, val, _) in cstats.items():
            if cls != "3D":
                assert max(val.values()) < 0.2, (name, val)


@pytest.fixture(scope="module")
def mission_rrd(tmp_path_factory):
    """A mission's recording, as a user makes it: `heli-sitl run missions/takeoff_hover_land.toml --rrd ...`."""
    from heli_sitl.cli import main as cli_main
    path = tmp_path_factory.mktemp("mission") / "takeoff_hover_land.rrd"
    assert cli_main(["run", str(REPO / "missions" / "takeoff_hover_land.toml"), "--rrd", str(path)]) == 0
    return path


@pytest.mark.viewer
def test_view_command_renders_a_mission(mission_rrd, tmp_path):
    """`heli-sitl view FILE --screenshot out.png --views DIR` on a mission: the window and every view drawn."""
    _need_viewer()
    out = tmp_path / "mission.png"
    views = tmp_path / "views"
    parser = __import__("argparse").ArgumentParser()
    view_cmd.add_arguments(parser)
    rc = view_cmd.main(parser.parse_args([str(mission_rrd), "--screenshot", str(out), "--views", str(views),
                                          "--window-size", "1600x900"]))
    assert rc == 0
    img = rgb(out.read_bytes())
    assert img.shape == (900, 1600, 3)
    assert np.sum(colour_mask(img, SERIES["flybar/beta_max"][1][0])) > 100
    assert body_pixels(img) > 300
    files = sorted(views.glob("*.png"))
    _keep({f.name: f.read_bytes() for f in files} | {"window.png": out.read_bytes()}, tmp_path, "mission")
    names = {f.stem for f in files}
    assert names == {VIEW_3D, *CORE_VIEWS}          # no extra channels in a mission recording
    for f in files:
        name = f.stem
        im = rgb(f.read_bytes())
        if name == VIEW_3D:
            assert body_pixels(im) > 400 and rotor_pixels(im) > 150
        else:
            cov = {c: column_coverage(colour_mask(im, c)) for c in view_colours(name)}
            assert max(cov.values()) > 0.25, (name, cov)


def test_view_command_without_display_or_viewer(tmp_path, monkeypatch, capsys, flight_rrd):
    parser = __import__("argparse").ArgumentParser()
    view_cmd.add_arguments(parser)
    assert view_cmd.main(parser.parse_args([str(tmp_path / "nope.rrd")])) == 2
    assert "no such file" in capsys.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if find_viewer() is not None:
        assert view_cmd.main(parser.parse_args([str(flight_rrd)])) == 1
        assert "--screenshot out.png" in capsys.readouterr().err
    monkeypatch.setattr(view_cmd, "find_viewer", lambda: None)   # a machine without the viewer
    assert view_cmd.main(parser.parse_args([str(flight_rrd)])) == 1
    assert "pip install 'rerun-sdk==0.41.*'" in capsys.readouterr().err
    with pytest.raises(ViewerError, match="No Rerun viewer found"):
        HeadlessViewer()
    assert view_cmd.main(parser.parse_args([str(flight_rrd), "--screenshot", str(tmp_path / "x.png")])) == 1
    assert not (tmp_path / "x.png").exists()
    with pytest.raises(ViewerError, match="--window-size"):
        view_cmd._window_size("big")
