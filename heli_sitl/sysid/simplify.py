"""The paper's simplifications of the d2c result (Kim & Tilbury 2004, sections 4.1-4.3), each reported with
what it changes:

1. the near-zero pole is moved to the origin (roll, pitch, yaw: eq. 32 and section 4.2 have an integrator);
2. the small numerator terms are dropped (only the constant term is kept: eq. 32 has no zeros).

For each step the note gives the values before and after and two measures of the change: the largest change
of |H(jw)| over 0.1-5 Hz (dB, the band the stand data excites) and the rms difference of the two models'
responses to the session's own input (zero initial state), relative to the rms of the first.
"""
from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from .convert import TF, c2d

BAND_HZ = (0.1, 5.0)


def _change(h0: TF, h1: TF, u: np.ndarray | None, fs_hz: float) -> str:
    w = 2 * np.pi * np.geomspace(*BAND_HZ, 200)
    m0, m1 = np.abs(h0.freqresp(w)), np.abs(h1.freqresp(w))
    db = float(np.max(np.abs(20 * np.log10(m1 / m0))))
    txt = f"max |H| change over {BAND_HZ[0]}-{BAND_HZ[1]} Hz: {db:.2f} dB"
    if u is not None:
        d0, d1 = c2d(h0, 1 / fs_hz), c2d(h1, 1 / fs_hz)
        y0 = lfilter(d0.num_padded(), d0.den, u)
        y1 = lfilter(d1.num_padded(), d1.den, u)
        rel = float(np.sqrt(np.mean((y1 - y0) ** 2)) / max(np.sqrt(np.mean(y0 ** 2)), 1e-300))
        txt += f"; response to the session input changes by {100 * rel:.1f}% rms"
    return txt


def simplify_paper(hc: TF, axis: str, u: np.ndarray | None = None, fs_hz: float = 50.0):
    """Returns (simplified TF, notes)."""
    notes = []
    h = hc
    if axis in ("roll", "pitch", "yaw"):
        poles = h.poles
        i = int(np.argmin(np.abs(poles)))
        slow = poles[i]
        rest = np.delete(poles, i)
        ratio = abs(slow) / max(np.abs(rest).min(), 1e-300)
        h1 = TF(h.num, np.real(np.poly(np.concatenate([[0.0], rest]))))
        notes.append(f"pole at s = {slow.real:.4g}{'' if abs(slow.imag) < 1e-12 else f'{slow.imag:+.4g}j'} moved "
                     f"to the origin (|slow|/|other| = {ratio:.3g}); " + _change(h, h1, u, fs_hz))
        if abs(slow.imag) > 1e-9 * max(1.0, abs(slow)):
            notes.append("warning: the near-zero pole is complex: the second-order structure does not fit")
        h = h1
    if h.num.size > 1:
        dropped = h.num[:-1]
        zeros = h.zeros
        h1 = TF([h.num[-1]], h.den)
        notes.append("numerator terms " + ", ".join(f"{c:.4g}" for c in dropped) + " dropped (zeros at "
                     + ", ".join(f"{z:.4g}" for z in zeros) + "); " + _change(h, h1, u, fs_hz))
        h = h1
    return h, notes
