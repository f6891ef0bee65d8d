"""Withheld-effect benchmark data: effects written apart from the candidate library (effects.py), flown on stands
and in free flight under the built-in pilot, with sensor noise, into flight-log v1 files (fly.py)."""
from heli_sitl.testing.generator.effects import EFFECT_CLASSES, make_effect
from heli_sitl.testing.generator.fly import GeneratedLog, default_stand, generate

__all__ = ["EFFECT_CLASSES", "GeneratedLog", "default_stand", "generate", "make_effect"]
