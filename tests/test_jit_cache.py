"""The numba cache rule of heli_sitl/jit.py: a cached function is stale when any package source it imports
changes, not only its own file. A small package in a temporary folder is compiled in child processes (a
cache hit or miss is decided when a process loads the function), then the file of an inlined helper is edited."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import heli_sitl.integrate
import heli_sitl.jit as jit

REPO = Path(__file__).resolve().parent.parent

HELPER = '''from heli_sitl.jit import njit


@njit(cache=True, inline="always")
def gain():
    return {value}
'''
USER = '''from heli_sitl.jit import njit

from .helper import gain


@njit(cache=True)
def run(x):
    return gain() * x
'''
# register the package (with_locator) or leave it to numba's own locators, then report value, hits and misses
CHILD = '''import sys
sys.path[:0] = [{repo!r}, {tmp!r}]
import heli_sitl.jit
if {with_locator}:
    heli_sitl.jit.register({pkg!r}, "pkgx")
from pkgx.user import run
v = run(2.0)
print(v, run.stats.cache_hits.total(), run.stats.cache_misses.total())
'''


def _child(tmp: Path, with_locator: bool) -> tuple[float, int, int]:
    code = CHILD.format(repo=str(REPO), tmp=str(tmp), pkg=str(tmp / "pkgx"), with_locator=with_locator)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    v, hits, misses = out.stdout.split()
    return float(v), int(hits), int(misses)


def _package(tmp: Path, value: str) -> None:
    pkg = tmp / "pkgx"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text(HELPER.format(value=value))
    (pkg / "user.py").write_text(USER)


def test_edit_of_an_imported_source_is_a_cache_miss(tmp_path):
    _package(tmp_path, "1.0")
    assert _child(tmp_path, True) == (2.0, 0, 1)     # first compile
    assert _child(tmp_path, True) == (2.0, 1, 0)     # loaded from the cache
    _package(tmp_path, "3.0")                         # edit only the inlined helper's file
    assert _child(tmp_path, True) == (6.0, 0, 1)     # a miss: the new physics runs
    assert _child(tmp_path, True) == (6.0, 1, 0)     # and is cached again


def test_numba_alone_serves_the_stale_function(tmp_path):
    """Why the locator exists: numba's own stamp covers only user.py, so the edit of helper.py goes unseen."""
    _package(tmp_path, "1.0")
    assert _child(tmp_path, False) == (2.0, 0, 1)
    _package(tmp_path, "3.0")
    assert _child(tmp_path, False) == (2.0, 1, 0)


def test_the_package_uses_the_locator_and_stamps_the_model_sources():
    loc = heli_sitl.integrate.rk4_run._cache._impl.locator
    assert isinstance(loc, (jit.UserProvidedLocator, jit.InTreeLocator, jit.UserWideLocator))
    root = Path(heli_sitl.integrate.__file__).resolve().parent
    closure = {f.relative_to(root).as_posix() for f in jit._imported_files(root, "heli_sitl", root / "model.py")}
    assert {"params.py", "state.py", "dynamics/flybar.py", "dynamics/main_rotor.py"} <= closure


def test_every_cached_module_takes_njit_from_heli_sitl_jit():
    """The locator is chosen when a function is decorated: a module that imported numba's njit directly could
    be decorated before heli_sitl.jit registered it."""
    root = REPO / "heli_sitl"
    for f in root.rglob("*.py"):
        text = f.read_text()
        if "cache=True" in text and f.name != "jit.py":
            assert "from heli_sitl.jit import njit" in text, f
            assert "from numba import njit" not in text, f
