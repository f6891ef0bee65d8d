"""Effects that stand between a command and the model, or between the model and what is measured: servo
delay, first-order servo lag, second-order servo, slew limit, input offset (per command group: collective,
cyclic, tail), sensor latency and sensor bias.

Two faces, the same numbers:

* array functions (:mod:`heli_sitl.effects.arrays`): a command array sampled every ``dt`` -> the delayed or
  filtered array; a measurement array -> the latent or biased array (the gap engine, the benchmark generator);
* streaming: each effect is an object whose ``push`` takes one sample (:mod:`heli_sitl.effects.core`), and
  :mod:`heli_sitl.effects.sources` wraps a :class:`heli_sitl.runner.CommandSource` with them (servo effects
  on what it commands, sensor effects on the state it sees), for ``runner.fly`` and the live loop.

:mod:`heli_sitl.effects.spec` reads an effect from a short text (``delay@cyclic=0.04``) for the command line.
"""
from heli_sitl.effects.arrays import biased, delayed, lagged, latent, offset, rate_limited, servo2
from heli_sitl.effects.core import Chain, Delay, Effect, LinearFilter, Offset, RateLimit
from heli_sitl.effects.sources import SensedState, ServoEffects
from heli_sitl.effects.spec import EffectKind, EffectSpec, parse_effect

__all__ = ["Chain", "Delay", "Effect", "EffectKind", "EffectSpec", "LinearFilter", "Offset", "RateLimit",
           "SensedState", "ServoEffects", "biased", "delayed", "lagged", "latent", "offset", "parse_effect",
           "rate_limited", "servo2"]
