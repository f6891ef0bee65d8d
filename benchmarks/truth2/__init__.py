"""The gap benchmark's second truth source: the paper's model written apart from heli_sitl, with
other modelling choices, effect forms, pilots and excitation. `generate(effects, stand, seed, noise=...)`.

One import name: imported as a top-level `truth2` (benchmarks/ on sys.path) it hands back `benchmarks.truth2`,
so its compiled kernels exist once and numba's on-disk cache serves both names (two module objects of one file
compiled the kernels twice, and the cache was switched off for it)."""
if __name__ != "benchmarks.truth2":
    import importlib as _il
    import sys as _sys
    from pathlib import Path as _Path

    _root = str(_Path(__file__).resolve().parents[2])
    if _root not in _sys.path:
        _sys.path.insert(0, _root)
    for _sub in ("", ".model", ".fly"):
        _sys.modules[__name__ + _sub] = _il.import_module("benchmarks.truth2" + _sub)
    from benchmarks.truth2 import EFFECT_CLASS, EFFECT_STANDS, generate  # noqa: E402,F401
else:
    from .fly import EFFECT_CLASS, EFFECT_STANDS, generate

__all__ = ["EFFECT_CLASS", "EFFECT_STANDS", "generate"]
