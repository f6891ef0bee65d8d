"""The paper's Butterworth prefilters per axis (Kim & Tilbury 2004, sections 4.1-4.3).

| axis  | input filter        | output filter       |
|-------|---------------------|---------------------|
| roll  | none                | 1st order, 1.5 Hz   |
| pitch | none                | 1st order, 1.0 Hz   |
| yaw   | none                | 5th order, 5 Hz     |
| heave | 3rd order, 5 Hz     | 1st order, 10 Hz    |

Filtering only the output (or filtering input and output differently) changes the transfer function seen
by the least squares: the identified model then contains the filter ratio. `Prefilter.matched()` gives the
same filter on both signals, which leaves the input-output transfer function unchanged (the flybar-aware
pipeline uses it). Filters are causal (lfilter) and start in steady state at the first sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, lfilter, lfilter_zi

from .convert import TF


@dataclass(frozen=True)
class Butter:
    order: int
    cutoff_hz: float

    def coefficients(self, fs_hz: float):
        if not 0 < self.cutoff_hz < fs_hz / 2:
            raise ValueError(f"Butterworth cutoff {self.cutoff_hz} Hz must be in (0, {fs_hz / 2}) Hz at "
                             f"fs = {fs_hz} Hz")
        return butter(self.order, self.cutoff_hz, btype="low", fs=fs_hz)

    def apply(self, x: np.ndarray, fs_hz: float) -> np.ndarray:
        b, a = self.coefficients(fs_hz)
        zi = lfilter_zi(b, a) * x[0]
        return lfilter(b, a, x, zi=zi)[0]

    def tf(self, fs_hz: float) -> TF:
        b, a = self.coefficients(fs_hz)
        return TF(b, a, 1.0 / fs_hz)

    def __str__(self) -> str:
        return f"Butterworth order {self.order}, {self.cutoff_hz:g} Hz"


@dataclass(frozen=True)
class Prefilter:
    input: Butter | None
    output: Butter | None

    def apply(self, u: np.ndarray, y: np.ndarray, fs_hz: float):
        uf = self.input.apply(u, fs_hz) if self.input else u
        yf = self.output.apply(y, fs_hz) if self.output else y
        return uf, yf

    def matched(self) -> "Prefilter":
        """The output filter (else the input one) on both signals: the input-output TF is unchanged."""
        f = self.output or self.input
        return Prefilter(f, f)

    def describe(self) -> str:
        return f"input: {self.input or 'none'}; output: {self.output or 'none'}"


PAPER_PREFILTERS = {
    "roll": Prefilter(None, Butter(1, 1.5)),
    "pitch": Prefilter(None, Butter(1, 1.0)),
    "yaw": Prefilter(None, Butter(5, 5.0)),
    "heave": Prefilter(Butter(3, 5.0), Butter(1, 10.0)),
}
