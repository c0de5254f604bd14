"""Periodic gust descriptions for the service-life evolution (``evolution.evolve``).

Plain data, no physics: the load a gust value produces is computed by ``evolution``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Gust:
    """A periodic gust for :func:`evolve`.

    kind : "downwash" (amplitude = w_g/U∞, nondimensional) or "pressure" (amplitude in Pa).
    amplitude : peak value of the harmonic gust (ignored when ``history`` is given).
    omega : angular frequency [rad/s] of the harmonic gust, or 2π/period of ``history``.
    samples_per_period : time samples per gust period (the response is exact at the
        samples for a linearly interpolated input; stresses are counted at the samples).
    history : optional one period of a sampled gust, values at equally spaced times
        t_k = k T / len(history), k = 0 .. len-1 (periodic extension).
    """

    kind: Literal["downwash", "pressure"] = "downwash"
    amplitude: float = 0.004
    omega: float = 120.0
    samples_per_period: int = 64
    history: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("downwash", "pressure"):
            raise ValueError(f"gust.kind = {self.kind!r}: must be 'downwash' or 'pressure'")
        if not (math.isfinite(self.amplitude) and self.amplitude >= 0):
            raise ValueError(f"gust.amplitude = {self.amplitude!r}: must be finite and >= 0")
        if not (math.isfinite(self.omega) and self.omega > 0):
            raise ValueError(f"gust.omega = {self.omega!r}: must be a frequency > 0 rad/s")
        if self.history is None and not 8 <= self.samples_per_period <= 100_000:
            raise ValueError(f"gust.samples_per_period = {self.samples_per_period}: must be "
                             "in [8, 100000]")
        if self.history is not None:
            h = np.asarray(self.history, dtype=float)
            if h.ndim != 1 or h.size < 8 or not np.all(np.isfinite(h)):
                raise ValueError("gust.history: need >= 8 finite samples of one period")

    @property
    def period(self) -> float:
        return 2.0 * math.pi / self.omega

    def samples(self) -> FloatArray:
        """Gust values at t_k = k T/N, k = 0..N (N + 1 samples, the last equal to the first)."""
        if self.history is not None:
            h = np.asarray(self.history, dtype=float)
        else:
            n = self.samples_per_period
            h = self.amplitude * np.sin(2.0 * math.pi * np.arange(n) / n)
        return np.append(h, h[0])


