"""Periodic gust descriptions for the service-life evolution (``evolution.evolve``).

Plain data, no physics: the load a gust value produces is computed by ``evolution``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..checks import check_array, check_choice, check_integer, check_number, fail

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

    Raises InvalidValueError (a ValueError) naming the field as in the case file
    (``gust.omega: a number > 0 rad/s, got 0``).
    """

    kind: Literal["downwash", "pressure"] = "downwash"
    amplitude: float = 0.004
    omega: float = 120.0
    samples_per_period: int = 64
    history: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        check_choice("gust.kind", self.kind, ("downwash", "pressure"))
        check_number("gust.amplitude", self.amplitude, 0.0)
        check_number("gust.omega", self.omega, 0.0, lo_open=True, unit="rad/s")
        if self.history is None:
            check_integer("gust.samples_per_period", self.samples_per_period, 8, 100_000)
        else:
            h = check_array("gust.history", self.history, ndim=1)
            if h.size < 8:
                fail("gust.history", ">= 8 samples of one period", h)

    @property
    def period(self) -> float:
        """Gust period 2π/omega [s]."""
        return 2.0 * math.pi / self.omega

    def samples(self) -> FloatArray:
        """Gust values at t_k = k T/N, k = 0..N (N + 1 samples, the last equal to the first)."""
        if self.history is not None:
            h = np.asarray(self.history, dtype=float)
        else:
            n = self.samples_per_period
            h = self.amplitude * np.sin(2.0 * math.pi * np.arange(n) / n)
        return np.append(h, h[0])


