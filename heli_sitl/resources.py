"""The files shipped with the package: airframe, mixer and RC-map parameters (``params/``) and the example
missions (``missions/``), found through :mod:`importlib.resources`, so an installed wheel finds them as well
as a source checkout does.

The top-level ``params/`` and ``missions/`` folders of the repository are the source of truth; the package
sees them as ``heli_sitl/data/params`` and ``heli_sitl/data/missions`` (symbolic links in the checkout, copies
in a built wheel: pyproject.toml lists them as package data). Code names a shipped file by its
repository-relative name:

>>> data_path("params/ikarus_eco.toml").name
'ikarus_eco.toml'
>>> find("params/rc/mode2.toml").read_bytes() == data_path("params/rc/mode2.toml").read_bytes()
True
"""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

SHIPPED = ("params", "missions")


def data_path(name: str | os.PathLike) -> Path:
    """The shipped file or folder ``name`` ("params/ikarus_eco.toml", "missions"), whether or not it exists."""
    root = resources.files("heli_sitl").joinpath("data")
    if not isinstance(root, Path):      # a zip import: the data files are not on the file system
        raise RuntimeError("heli_sitl must be installed as files (not zipped) to find its data files")
    return root.joinpath(Path(name))


def find(name: str | os.PathLike, *bases: str | os.PathLike) -> Path:
    """Where a user-given relative path is: absolute as is; else under each of ``bases`` in turn, then the
    working directory, then, for a name under params/ or missions/, the shipped copy. A path found nowhere is
    returned as given, so the caller's "cannot read" error names what the user wrote."""
    p = Path(name)
    if p.is_absolute():
        return p
    for base in (*bases, Path.cwd()):
        q = Path(base) / p
        if q.exists():
            return q
    if p.parts and p.parts[0] in SHIPPED:
        q = data_path(p)
        if q.exists():
            return q
    return p
