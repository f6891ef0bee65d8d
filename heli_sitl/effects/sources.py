"""Effects around a :class:`heli_sitl.runner.CommandSource`: the streaming face. A source is asked once per
frame, so the effects' sample period is the frame period (``steps_per_frame * dt`` of ``runner.fly``).

* :class:`ServoEffects`: what the model sees is the source's command after the servo effects (delay, lag,
  second-order servo, slew limit, offset), in order.
* :class:`SensedState`: the source sees the state after the sensor effects (latency, bias), as a controller
  reading real sensors would; the model itself is not touched.

Both give, frame for frame, what the array functions of :mod:`heli_sitl.effects.arrays` give on the same
sequence (tests/test_effects.py).
"""
from __future__ import annotations

import numpy as np

from heli_sitl.effects.core import Chain, Delay, Effect, Offset
from heli_sitl.effects.arrays import state_columns


class _Wrapper:
    def __init__(self, source, effects: Effect | list[Effect]):
        self.source = source
        self.effects = effects if isinstance(effects, Effect) else Chain(effects)
        self.effects.reset()


class ServoEffects(_Wrapper):
    """command(k, t, x) = effects(source.command(k, t, x)), the effects advancing one sample per frame."""

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        return self.effects.push(self.source.command(k, t_s, x))


class SensedState(_Wrapper):
    """command(k, t, x) = source.command(k, t, effects(x)): the source flies on the sensed state."""

    def command(self, k: int, t_s: float, x: np.ndarray) -> np.ndarray:
        return self.source.command(k, t_s, self.effects.push(x))


# the rigid-body fields a sensor reports (the others are rotor states no sensor on the vehicle measures)
SENSED_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")


def state_latency(latency_s: float, frame_s: float, fields=SENSED_FIELDS) -> Delay:
    """A sensor latency on the state's sensed fields, for a :class:`SensedState` asked every ``frame_s``."""
    from heli_sitl.effects.arrays import _samples
    return Delay(_samples(latency_s, frame_s, "a sensor latency"), state_columns(fields))


def state_bias(bias: dict[str, float]) -> Offset:
    """A constant sensor bias per state field ({"phi": 0.02, "p": 0.01}), for a :class:`SensedState`."""
    fields = tuple(bias)
    return Offset([bias[f] for f in fields], state_columns(fields))
