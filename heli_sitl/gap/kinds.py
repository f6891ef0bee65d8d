"""The gap diagnosis' vocabulary as types: the verdict, and the servo forms a hypothesis puts on the commands.

`Verdict` is a string enum: a member equals its string ("effect", "no effect", "unexplained"), so the JSON
summary and code that compares with the strings keep working while the producer moves to the enum.
Servo forms are frozen dataclasses (hashable: the engine memoises their discrete filters by them); `servo_spec`
also reads the older tagged tuples (("lag1", tau_s), ("lag2", wn, zeta), ("slew1", tau_s, cyclic rate,
collective/tail rate), each optionally ending with a 4-bool command mask) and names an unknown tag.
"""
from __future__ import annotations

import dataclasses
from enum import StrEnum


class Verdict(StrEnum):
    EFFECT = "effect"                 # at least one effect named
    NO_EFFECT = "no effect"           # the nominal model explains the log to within the noise
    UNEXPLAINED = "unexplained"       # above the noise, but no candidate pays


Mask = tuple[bool, bool, bool, bool] | None   # which commands (delta_o, phi, theta, psi) the servo acts on; None: all


@dataclasses.dataclass(frozen=True)
class Lag1:
    """First-order servo, time constant tau_s."""
    tau_s: float
    mask: Mask = None


@dataclasses.dataclass(frozen=True)
class Lag2:
    """Second-order servo, natural frequency wn_rad_s and damping zeta."""
    wn_rad_s: float
    zeta: float
    mask: Mask = None


@dataclasses.dataclass(frozen=True)
class Slew1:
    """First-order servo with a rate limit: cyclic (m/s) and collective/tail (rad/s)."""
    tau_s: float
    cyclic_rate: float
    coll_tail_rate: float
    mask: Mask = None


ServoSpec = Lag1 | Lag2 | Slew1
_TAGS = {"lag1": (Lag1, 1), "lag2": (Lag2, 2), "slew1": (Slew1, 3)}


def servo_spec(spec) -> ServoSpec:
    """A ServoSpec as it is, or one read from a tagged tuple (see the module docstring)."""
    if isinstance(spec, (Lag1, Lag2, Slew1)):
        return spec
    if not isinstance(spec, tuple) or not spec or spec[0] not in _TAGS:
        raise ValueError(f"servo spec {spec!r}: expected Lag1, Lag2, Slew1 or a tuple tagged "
                         f"{', '.join(_TAGS)}")
    cls, n = _TAGS[spec[0]]
    mask = None
    body = spec[1:]
    if body and isinstance(body[-1], tuple):
        mask, body = tuple(bool(v) for v in body[-1]), body[:-1]
    if len(body) != n:
        raise ValueError(f"servo spec {spec!r}: {spec[0]} takes {n} number(s)")
    return cls(*(float(v) for v in body), mask=mask)
