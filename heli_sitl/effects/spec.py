"""An effect from a short text, for the command line (``serve --effect``): ``KIND[@WHERE]=VALUE[,VALUE]``.

| kind      | values                    | where (optional)                  | effect                              |
|-----------|---------------------------|-----------------------------------|-------------------------------------|
| `delay`   | seconds                   | command groups, `+`-joined        | servo transport delay               |
| `lag`     | tau, s                    | command groups                    | first-order servo                   |
| `servo2`  | wn rad/s, zeta            | command groups                    | second-order servo                  |
| `slew`    | rate per second           | command groups                    | servo slew limit                    |
| `offset`  | value (rad or m)          | command groups                    | constant added to the command       |
| `latency` | seconds                   | state fields, `+`-joined          | sensor latency (default: rigid body)|
| `bias`    | value                     | state fields (required)           | constant added to the sensed fields |

Command groups: `collective`, `cyclic`, `tail` (default: all). ``EffectSpec.build(frame_s)`` makes the
streaming effect for a source asked every ``frame_s``; ``EffectSpec.side`` says where it goes.

>>> spec = parse_effect("delay@cyclic=0.04")
>>> spec.kind, spec.where, spec.values, spec.side
(<EffectKind.DELAY: 'delay'>, ('cyclic',), (0.04,), 'command')
>>> parse_effect("lag=-1")
Traceback (most recent call last):
...
ValueError: effect 'lag=-1': a servo lag's time constant must be > 0 s, got -1.0
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Literal

from heli_sitl.effects import arrays
from heli_sitl.effects.core import Effect
from heli_sitl.effects.sources import SENSED_FIELDS, state_bias, state_latency


class EffectKind(str, enum.Enum):
    DELAY = "delay"
    LAG = "lag"
    SERVO2 = "servo2"
    SLEW = "slew"
    OFFSET = "offset"
    LATENCY = "latency"
    BIAS = "bias"


N_VALUES = {EffectKind.DELAY: 1, EffectKind.LAG: 1, EffectKind.SERVO2: 2, EffectKind.SLEW: 1,
            EffectKind.OFFSET: 1, EffectKind.LATENCY: 1, EffectKind.BIAS: 1}
SENSOR_KINDS = (EffectKind.LATENCY, EffectKind.BIAS)


@dataclass(frozen=True)
class EffectSpec:
    kind: EffectKind
    where: tuple[str, ...] | None       # command groups, or state fields for the sensor kinds; None: the default
    values: tuple[float, ...]

    @property
    def side(self) -> Literal["command", "sensor"]:
        return "sensor" if self.kind in SENSOR_KINDS else "command"

    def build(self, frame_s: float) -> Effect:
        k, w, v = self.kind, self.where, self.values
        if k is EffectKind.DELAY:
            return arrays.servo_delay(v[0], frame_s, w)
        if k is EffectKind.LAG:
            return arrays.servo_lag(v[0], frame_s, w)
        if k is EffectKind.SERVO2:
            return arrays.servo_second_order(v[0], v[1], frame_s, w)
        if k is EffectKind.SLEW:
            from heli_sitl.effects.core import RateLimit
            return RateLimit(v[0], frame_s, arrays.command_columns(w))
        if k is EffectKind.OFFSET:
            from heli_sitl.effects.core import Offset
            return Offset(v[0], arrays.command_columns(w))
        if k is EffectKind.LATENCY:
            return state_latency(v[0], frame_s, w or SENSED_FIELDS)
        return state_bias({f: v[0] for f in w})


def parse_effect(text: str) -> EffectSpec:
    """Read one effect (the table above); a bad text raises ValueError with a one-line reason."""
    def bad(why):
        return ValueError(f"effect {text!r}: {why}")

    head, eq, vals = text.partition("=")
    if not eq:
        raise bad("expected KIND[@WHERE]=VALUE")
    name, _, where = head.strip().partition("@")
    try:
        kind = EffectKind(name.strip())
    except ValueError:
        raise bad(f"unknown kind {name.strip()!r} (known: {', '.join(k.value for k in EffectKind)})") from None
    try:
        values = tuple(float(s) for s in vals.split(","))
    except ValueError:
        raise bad(f"values must be numbers, got {vals!r}") from None
    if len(values) != N_VALUES[kind] or not all(math.isfinite(x) for x in values):
        raise bad(f"{kind.value} takes {N_VALUES[kind]} finite value(s), got {vals!r}")
    places = tuple(s.strip() for s in where.split("+")) if where.strip() else None
    if kind is EffectKind.BIAS and places is None:
        raise bad("bias needs the state fields it acts on (bias@phi+theta=0.02)")
    spec = EffectSpec(kind, places, values)
    try:
        spec.build(1.0)               # every check of the effect itself, with a nominal frame
    except ValueError as e:
        raise bad(str(e)) from None
    return spec
