"""The two building blocks every effect is made of, each with one streaming face (``push`` one sample) and one
array face (``apply`` a whole sampled sequence), the array face being the streaming one run over the rows, so
the two agree bit for bit.

* :class:`Delay`: a transport delay of ``s`` samples; an integer ``s`` shifts exactly, a fractional one
  interpolates linearly between the two neighbouring samples (the fractional-sample shift).
* :class:`LinearFilter`: a linear time-invariant filter ``num(s) / den(s)``, discretised for an input held
  over each sample (zero-order hold: exact for a command held over the sample, which is what the model's RK4
  step does), its output either the filter's value at the sample's start (``output="start"``) or its exact
  mean over the sample (``output="mean"``: what an RK4 step holding one value should see of a continuous
  servo).

Both act on the columns ``cols`` of a row and pass the others through unchanged; before the first sample they
are at rest at ``rest`` (default: the first sample), so a constant input passes unchanged.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Literal

import numpy as np
from scipy import signal
from scipy.linalg import expm

Output = Literal["start", "mean"]


class Effect:
    """A stateful per-sample transform of a row vector. ``push`` one row, ``apply`` (N, m) rows."""

    cols: tuple[int, ...] | None = None      # the columns acted on; None: all

    def reset(self, rest=None) -> None:
        """Forget the past: the next ``push`` starts at rest at ``rest`` (None: at its own input)."""
        self._rest = None if rest is None else np.array(rest, dtype=float)
        self._started = False

    def _start(self, u: np.ndarray) -> None:
        raise NotImplementedError

    def _step(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def push(self, u) -> np.ndarray:
        """The output for this sample (a new array; the input is not changed)."""
        u = np.array(u, dtype=float)
        sel = u if self.cols is None else u[list(self.cols)]
        if not getattr(self, "_started", False):
            rest = getattr(self, "_rest", None)
            self._start(sel if rest is None else (rest if self.cols is None or rest.shape == sel.shape
                                                  else rest[list(self.cols)]))
            self._started = True
        y = self._step(sel)
        if self.cols is None:
            return y
        u[list(self.cols)] = y
        return u

    def apply(self, u, rest=None) -> np.ndarray:
        """The whole sequence (N, m) from rest: ``reset(rest)`` then ``push`` row by row."""
        u = np.asarray(u, dtype=float)
        self.reset(rest)
        out = np.empty_like(u)
        for n in range(len(u)):
            out[n] = self.push(u[n])
        return out


class Delay(Effect):
    """out[n] = in[n - s] for a delay of ``s`` samples (s >= 0), linear between samples when s is fractional;
    samples before the first are the rest value.

    >>> Delay(2).apply(np.arange(5.0)[:, None]).ravel().tolist()
    [0.0, 0.0, 0.0, 1.0, 2.0]
    >>> Delay(0.5).apply(np.arange(4.0)[:, None], rest=[0.0]).ravel().tolist()
    [0.0, 0.5, 1.5, 2.5]
    """

    def __init__(self, samples: float, cols=None):
        samples = float(samples)
        if not math.isfinite(samples) or samples < 0.0:
            raise ValueError(f"a delay must be a finite number of samples >= 0, got {samples}")
        r = round(samples)
        if abs(samples - r) <= 1e-9 * max(1.0, samples):     # whole samples (up to the rounding of s / dt)
            samples = float(r)
        self.n = int(math.floor(samples))
        self.frac = samples - self.n
        self.cols = None if cols is None else tuple(cols)
        self.reset()

    def _start(self, u):
        self._buf = deque([u.copy()] * (self.n + 1), maxlen=self.n + 2)

    def _step(self, u):
        self._buf.append(u.copy())
        now = self._buf[-1 - self.n]
        if self.frac == 0.0:
            return now.copy()
        return (1.0 - self.frac) * now + self.frac * self._buf[-2 - self.n]


def _zoh_state_space(num, den, dt: float, output: Output):
    """(A, B, C, D) of num/den for a held input: x[n+1] = A x[n] + B u[n], y[n] = C x[n] + D u[n]."""
    A, B, C, D = signal.tf2ss(num, den)
    if A.shape[0] == 0:                                   # a pure gain
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(np.ravel(D)[0])
    if output == "start":
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), dt, method="zoh")
        return Ad, Bd.ravel(), Cd.ravel(), float(np.ravel(Dd)[0])
    if output != "mean":
        raise ValueError(f"output must be 'start' or 'mean', got {output!r}")
    # the system augmented with the integral of its output, exponentiated over one held sample
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n + 1] = A, B[:, 0]
    M[n, :n], M[n, n + 1] = C[0], D[0, 0]
    E = expm(M * dt)
    return E[:n, :n], E[:n, n + 1], E[n, :n] / dt, float(E[n, n + 1] / dt)


class LinearFilter(Effect):
    """The filter num(s)/den(s) (highest power first, proper, unit DC gain for a servo), sampled every ``dt``
    with the input held over each sample; at rest (steady state) at the rest value before the first sample.

    >>> f = LinearFilter([1.0], [0.1, 1.0], 0.01)          # first-order lag, tau = 0.1 s
    >>> y = f.apply(np.ones((3, 1)), rest=[0.0]).ravel()
    >>> [round(v, 12) for v in y] == [round(1 - math.exp(-n * 0.01 / 0.1), 12) for n in range(3)]
    True
    """

    def __init__(self, num, den, dt: float, cols=None, output: Output = "start"):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"the sample period must be > 0 s, got {dt}")
        self.A, self.B, self.C, self.D = _zoh_state_space(num, den, dt, output)
        self.dt, self.output = dt, output
        self.cols = None if cols is None else tuple(cols)
        self.reset()

    def _start(self, u):
        n = self.A.shape[0]
        xs = np.linalg.solve(np.eye(n) - self.A, self.B) if n else np.zeros(0)   # x = (I - A)^-1 B u at rest
        self._x = np.outer(xs, u)            # (n, m)

    def _step(self, u):
        x = self._x
        y = self.D * u
        for i in range(len(self.C)):
            y = y + self.C[i] * x[i]
        self._x = self.A @ x + np.outer(self.B, u)
        return y


class RateLimit(Effect):
    """Each column moves towards its input by at most ``rate * dt`` per sample (a servo's slew limit); ``rate``
    per acted-on column or one for all.

    >>> RateLimit(0.5, 1.0).apply(np.ones((3, 1)), rest=[0.0]).ravel().tolist()
    [0.5, 1.0, 1.0]
    """

    def __init__(self, rate, dt: float, cols=None):
        self.rate = np.asarray(rate, dtype=float)
        if not (np.all(np.isfinite(self.rate)) and np.all(self.rate > 0.0)):
            raise ValueError(f"a rate limit must be > 0, got {rate}")
        self.step_max = self.rate * dt
        self.cols = None if cols is None else tuple(cols)
        self.reset()

    def _start(self, u):
        self._last = u.copy()

    def _step(self, u):
        self._last = self._last + np.clip(u - self._last, -self.step_max, self.step_max)
        return self._last.copy()


class Offset(Effect):
    """A constant added to each acted-on column (an input offset or a sensor bias).

    >>> Offset([0.0, 0.5]).apply(np.zeros((2, 2))).tolist()
    [[0.0, 0.5], [0.0, 0.5]]
    """

    def __init__(self, value, cols=None):
        self.value = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(self.value)):
            raise ValueError(f"an offset must be finite, got {value}")
        self.cols = None if cols is None else tuple(cols)
        self.reset()

    def _start(self, u):
        pass

    def _step(self, u):
        return u + self.value


class Chain(Effect):
    """Effects applied in order, one after the other, on the same row."""

    def __init__(self, effects):
        self.effects = tuple(effects)

    def reset(self, rest=None):
        for e in self.effects:
            e.reset(rest)

    def push(self, u):
        u = np.array(u, dtype=float)
        for e in self.effects:
            u = e.push(u)
        return u
