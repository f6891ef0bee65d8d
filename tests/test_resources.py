"""Shipped data through importlib.resources (heli_sitl/resources.py), and imports without side effects on the
process environment. .ci/wheel_check runs the installed wheel itself."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from heli_sitl.params import DEFAULT_PATH, load_params
from heli_sitl.resources import data_path, find

REPO = Path(__file__).resolve().parent.parent


def test_the_package_sees_the_top_level_folders():
    """heli_sitl/data/ shows the repository's params/ and missions/ (the source of truth), file for file."""
    for folder in ("params", "missions"):
        top = sorted(p.relative_to(REPO / folder) for p in (REPO / folder).rglob("*") if p.is_file())
        shipped = sorted(p.relative_to(data_path(folder)) for p in data_path(folder).rglob("*") if p.is_file())
        assert top and top == shipped
    assert DEFAULT_PATH.read_bytes() == (REPO / "params" / "ikarus_eco.toml").read_bytes()


def test_find_prefers_the_given_folders_then_the_working_directory_then_the_shipped_copy(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert find("params/ikarus_eco.toml") == data_path("params/ikarus_eco.toml")
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "ikarus_eco.toml").write_text("x")
    assert find("params/ikarus_eco.toml") == tmp_path / "params" / "ikarus_eco.toml"
    other = tmp_path / "other"
    (other / "params").mkdir(parents=True)
    (other / "params" / "ikarus_eco.toml").write_text("y")
    assert find("params/ikarus_eco.toml", other) == other / "params" / "ikarus_eco.toml"
    # outside params/ and missions/ nothing is shipped; a missing file comes back as given
    assert find("nothing/here.toml") == Path("nothing/here.toml")
    assert find(tmp_path / "abs.toml") == tmp_path / "abs.toml"


def test_load_params_from_another_folder_finds_the_shipped_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_params("params/ikarus_eco.toml") == load_params()


def test_importing_every_module_leaves_the_environment_alone():
    code = """import os, pkgutil, importlib
before = dict(os.environ)
import heli_sitl, autopilot_bridge
for pkg in (heli_sitl, autopilot_bridge):
    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
        importlib.import_module(m.name)
after = dict(os.environ)
print(sorted(set(before.items()) ^ set(after.items())))
"""
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "NUMBA_CACHE_DIR")}
    env["PYTHONPATH"] = str(REPO)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300,
                         check=True)
    assert out.stdout.strip() == "[]"
