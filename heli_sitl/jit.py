"""numba compilation for the package: every compiled module takes ``njit`` from here.

Why: numba's on-disk cache (``cache=True``) decides whether a cached function is current from the source of
the one file that defines it. A function that inlines or calls compiled functions of other files (the
integrator in integrate.py runs the whole model of model.py and dynamics/*.py), or freezes their module
constants (the state and parameter indices of state.py and params.py), would go on running the old physics
after an edit of those files, silently.

What: importing this module adds cache locators to numba that stamp a cached function of a registered package
(heli_sitl by default) with a hash of its file *and of every module of the package it imports, transitively*.
Any edit of those sources is a cache miss; the new compile overwrites the old index, so nothing piles up. The
locators are numba's own (``NUMBA_CACHE_DIR`` if the user set it, else ``__pycache__`` beside the source, else
the user-wide cache) with only the stamp changed; functions outside a registered package keep numba's rules.
Nothing in the process environment is changed. The locator is chosen when a function is decorated, which is
why the decorator comes from this module: importing it registers the locators first.

tests/test_jit_cache.py edits a copy of a small package and checks the miss (and that numba alone serves the
stale function).
"""
from __future__ import annotations

import hashlib
import re
from functools import lru_cache
from pathlib import Path

from numba import njit
from numba.core import caching

__all__ = ["njit", "register", "source_stamp"]

_ROOTS: dict[Path, str] = {}        # package folder -> its import name


def _package_of(py_file: str | Path) -> tuple[Path, str] | None:
    f = Path(py_file).resolve()
    for root, name in _ROOTS.items():
        if f.is_relative_to(root):
            return root, name
    return None


def _module_file(root: Path, name: str, module: str) -> Path | None:
    """The file of ``module`` (dotted, absolute) when it lies in the package ``name`` at ``root``."""
    parts = module.split(".")
    if parts[0] != name:
        return None
    base = root.joinpath(*parts[1:])
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


_FROM = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([^\n#]*)", re.M)


@lru_cache(maxsize=None)
def _imported_files(root: Path, name: str, f: Path) -> frozenset[Path]:
    """Files of the package that ``f`` imports (``from .x import y``, ``from pkg.x import y``, ``import pkg.x``,
    at any indentation), with the ``__init__.py`` of each package on the way; ``from pkg import sub`` names the
    submodule's file too. A scan of the text, not a parse (a parse of the whole closure costs ~0.5 s at every
    start): an import-like line in a docstring only adds a file to the stamp, which is safe."""
    rel = f.relative_to(root).with_suffix("").parts
    pkg_parts = [name, *rel[:-1]]
    text = f.read_text(encoding="utf-8", errors="replace")
    mods: list[str] = []
    for dots, module, names in _FROM.findall(text):
        if dots:
            up = pkg_parts[:len(pkg_parts) - (len(dots) - 1)]
            base = ".".join(up + ([module] if module else []))
        else:
            base = module
        mods.append(base)
        mods += [f"{base}.{n.split()[0]}" for n in names.strip("()").replace("\n", " ").split(",") if n.strip()]
    for names in _IMPORT.findall(text):
        mods += [n.split()[0] for n in names.split(",") if n.strip()]
    out: set[Path] = set()
    for m in mods:
        parts = m.split(".")
        for k in range(1, len(parts) + 1):     # the packages it passes through run their __init__.py
            for r, n in _ROOTS.items():        # in any registered package (one may call another's kernels)
                g = _module_file(r, n, ".".join(parts[:k]))
                if g is not None:
                    out.add(g.resolve())
    return frozenset(out)


def closure(py_file: str | Path) -> frozenset[Path]:
    """``py_file`` and the files of registered packages it imports, transitively (what its stamp covers)."""
    seen: set[Path] = set()
    todo = [Path(py_file).resolve()]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        where = _package_of(f)
        if where is not None:
            todo.extend(_imported_files(where[0], where[1], f) - seen)
    return frozenset(seen)


@lru_cache(maxsize=None)
def source_stamp(py_file: str | Path) -> str:
    """sha256 of ``py_file`` and of the registered packages' modules it imports, transitively (names and bytes)."""
    where = _package_of(py_file)
    start = Path(py_file).resolve()
    if where is None:
        return hashlib.sha256(start.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for f in sorted(closure(start)):
        r, n = _package_of(f)
        h.update((n + "/" + str(f.relative_to(r))).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


class _ClosureStamped:
    """Mixin: serve only functions of a registered package; stamp them with :func:`source_stamp`."""

    @classmethod
    def from_function(cls, py_func, py_file):
        if _package_of(py_file) is None:
            return None
        return super().from_function(py_func, py_file)

    def get_source_stamp(self):
        return source_stamp(self._py_file)


def _numba(name: str):
    """A numba caching class by its public name (recent numba) or its older private one (``_CacheImpl``)."""
    return getattr(caching, name, None) or getattr(caching, "_" + name)


class UserProvidedLocator(_ClosureStamped, _numba("UserProvidedCacheLocator")):
    """NUMBA_CACHE_DIR, when the user set it."""


class InTreeLocator(_ClosureStamped, _numba("InTreeCacheLocator")):
    """``__pycache__`` beside the source file (when writable)."""


class UserWideLocator(_ClosureStamped, _numba("UserWideCacheLocator")):
    """The user-wide cache folder (read-only installs)."""


_LOCATORS = [UserProvidedLocator, InTreeLocator, UserWideLocator]


def register(root: str | Path, name: str) -> None:
    """Stamp cached functions of the package ``name`` in folder ``root`` by their import closure (idempotent)."""
    _ROOTS[Path(root).resolve()] = name
    source_stamp.cache_clear()
    _imported_files.cache_clear()
    classes = _numba("CacheImpl")._locator_classes
    for cls in reversed(_LOCATORS):
        if cls not in classes:
            classes.insert(0, cls)


register(Path(__file__).parent, __name__.split(".")[0])
