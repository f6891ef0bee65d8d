"""heli_sitl: the Kim & Tilbury (2004) flybar helicopter model as a MAVLink software-in-the-loop simulator."""
import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path


def _numba_cache_dir() -> None:
    """Point numba's on-disk cache at a folder named by a hash of every compiled source file.

    numba checks only the timestamp of the file that holds a cached function, not of the functions it inlines:
    after an edit of dynamics/*.py (or a git pull) the cached integrator in integrate.py would go on running
    the old physics, silently. A folder per source hash makes any change a cache miss. A user's own
    NUMBA_CACHE_DIR is left alone.
    """
    if "NUMBA_CACHE_DIR" in _os.environ:
        return
    root = _Path(__file__).resolve().parent
    h = _hashlib.sha1()
    for f in sorted([root / "model.py", root / "integrate.py", root / "state.py", root / "params.py",
                     root / "gap" / "engine.py", *(root / "dynamics").glob("*.py")]):
        try:
            h.update(f.name.encode() + f.read_bytes())
        except OSError:
            pass
    base = root / "__pycache__"
    try:
        base.mkdir(exist_ok=True)
        _os.environ["NUMBA_CACHE_DIR"] = str(base / f"numba-{h.hexdigest()[:12]}")
    except OSError:             # read-only install: numba falls back to its own rules
        pass


_numba_cache_dir()
