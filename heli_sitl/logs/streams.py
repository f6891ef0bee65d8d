"""What every log reader hands to replay: time-stamped input streams, apart from their meaning (pyulog style).

Stream kinds (``InputStream.kind``):

| kind                | values                                     | from                                              |
|---------------------|--------------------------------------------|---------------------------------------------------|
| ``rc_us``           | RC pulse widths, us (NaN: channel absent)  | RC_CHANNELS, RCIN, input_rc, CSV rc*_us            |
| ``rc_override_us``  | override pulse widths, us (NaN: no change) | RC_CHANNELS_OVERRIDE                               |
| ``actuator_norm``   | actuator outputs, -1..1 (motors 0..1)      | HIL_ACTUATOR_CONTROLS, actuator_outputs (normalised)|
| ``servo_us``        | servo pulse widths, us                     | SERVO_OUTPUT_RAW, RCOU                              |
| ``px4_pwm_us``      | PX4 output pulse widths, us                | actuator_outputs (PWM, a real vehicle's ULog)       |
| ``delta``           | (delta_o, delta_phi, delta_theta, delta_psi) | CSV delta columns                                 |

Times are seconds from the log's own origin; replay shifts them so the first input row is t = 0.
``armed`` (N,) bool, where the log says per row (HIL_ACTUATOR_CONTROLS mode & MAV_MODE_FLAG_SAFETY_ARMED); None
elsewhere.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class StreamKind(enum.StrEnum):
    """What a stream's values are (the table above); equal to its name as text."""
    RC_US = "rc_us"
    RC_OVERRIDE_US = "rc_override_us"
    ACTUATOR_NORM = "actuator_norm"
    SERVO_US = "servo_us"
    PX4_PWM_US = "px4_pwm_us"
    DELTA = "delta"


KINDS = tuple(StreamKind)


class LogFormatError(ValueError):
    """A log that cannot be used; the message names the file and the byte offset, line or message."""


@dataclass
class InputStream:
    kind: StreamKind           # or its text ("rc_us"), turned into the member
    t_s: np.ndarray            # (N,) strictly increasing after :meth:`cleaned`
    values: np.ndarray         # (N, k)
    source: str = ""           # e.g. "RC_CHANNELS", "RCIN"
    rejected: int = 0          # rows dropped (corrupt, out of order, duplicate time)
    notes: list[str] = field(default_factory=list)
    armed: np.ndarray | None = None   # (N,) bool where the log records it per row

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"InputStream: unknown kind {self.kind!r}")
        self.kind = StreamKind(self.kind)
        self.t_s = np.asarray(self.t_s, dtype=float).reshape(-1)
        self.values = np.asarray(self.values, dtype=float).reshape(len(self.t_s), -1)
        if self.armed is not None:
            self.armed = np.asarray(self.armed, dtype=bool).reshape(len(self.t_s))

    def __len__(self) -> int:
        return len(self.t_s)

    def cleaned(self) -> "InputStream":
        """Drop rows whose time goes backwards (counted in ``rejected``). Of rows sharing a time stamp the LAST
        is kept: it is the command that was in force (a live link applies the newest message)."""
        if len(self.t_s) == 0:
            return self
        keep = np.ones(len(self.t_s), dtype=bool)
        last_i = 0
        for i in range(1, len(self.t_s)):
            if self.t_s[i] > self.t_s[last_i]:
                last_i = i
            elif self.t_s[i] == self.t_s[last_i]:
                keep[last_i] = False
                last_i = i
            else:
                keep[i] = False
        dropped = int((~keep).sum())
        out = InputStream(self.kind, self.t_s[keep], self.values[keep], self.source, self.rejected + dropped,
                          list(self.notes), None if self.armed is None else self.armed[keep])
        if dropped:
            out.notes.append(f"{dropped} row(s) with non-increasing time dropped")
        return out
