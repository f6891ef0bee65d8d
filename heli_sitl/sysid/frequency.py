"""Frequency-domain view of a stand session: the empirical frequency response and coherence from the same
input/output data (Welch cross-spectra), to overlay the fitted models' Bode plots on.

H1 estimate: H(f) = S_uy(f) / S_uu(f); coherence gamma^2 = |S_uy|^2 / (S_uu S_yy). Measurement noise on y
that the pilot does not see (he watches the helicopter, not the Polhemus) leaves H1 unbiased; the
coherence drops where the output is below the noise. An integrating stand has a large low-frequency
drift: the signals are trim-removed (eq. 29) and detrended per segment.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import csd, welch

from .arx import SysidDataError


@dataclass(frozen=True)
class FrequencyResponse:
    f_hz: np.ndarray
    h: np.ndarray            # complex, output per input
    coherence: np.ndarray

    @property
    def mag_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.h))

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.h)))


def estimate_frf(u: np.ndarray, y: np.ndarray, fs_hz: float = 50.0, segment_s: float = 10.0) -> FrequencyResponse:
    """Welch H1 estimate with Hann windows of segment_s seconds, 50% overlap, linear detrend per segment."""
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    nper = int(segment_s * fs_hz)
    if u.size < 2 * nper:
        raise SysidDataError(f"frequency response: need at least {2 * nper} samples ({2 * segment_s:g} s), got {u.size}")
    kw = dict(fs=fs_hz, nperseg=nper, detrend="linear")
    f, suu = welch(u, **kw)
    _, syy = welch(y, **kw)
    _, suy = csd(u, y, **kw)
    ok = f > 0
    f, suu, syy, suy = f[ok], suu[ok], syy[ok], suy[ok]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = suy / suu
        coh = np.abs(suy) ** 2 / (suu * syy)
    return FrequencyResponse(f, h, np.nan_to_num(coh))
