"""The gap benchmark's second truth source (issue 12): the paper's model written apart from heli_sitl, with
other modelling choices, effect forms, pilots and excitation. `generate(effects, stand, seed, noise=...)`."""
from .fly import EFFECT_CLASS, EFFECT_STANDS, generate

__all__ = ["EFFECT_CLASS", "EFFECT_STANDS", "generate"]
