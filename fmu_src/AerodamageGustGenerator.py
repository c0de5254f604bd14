"""FMI 2.0 co-simulation slave: a gust generator for the DamagedCompositePlate FMU.

Outputs

* ``gust_velocity`` [m/s] -- vertical (upward, +z) gust velocity: a harmonic part
  ``velocity_amplitude * sin(2 pi velocity_frequency t + velocity_phase)`` plus Dryden
  turbulence;
* ``gust_pressure`` [Pa] -- a harmonic direct gust pressure
  ``pressure_amplitude * sin(2 pi pressure_frequency t + pressure_phase)`` (the paper's
  harmonic forcing G_A; zero amplitude switches it off).

Dryden turbulence (MIL-F-8785C / MIL-HDBK-1797, vertical component). The one-sided spectrum
in temporal frequency omega [rad/s] at airspeed U is

    Phi_w(omega) = sigma_w^2 (L_w / (pi U)) (1 + 3 (L_w omega / U)^2) / (1 + (L_w omega / U)^2)^2,

whose integral over omega in [0, inf) is sigma_w^2. It is realised by the shaping filter

    H_w(s) = sigma_w sqrt(T) (1 + sqrt(3) T s) / (1 + T s)^2,    T = L_w / U,

driven by unit-intensity white noise (E[n(t) n(t + tau)] = delta(tau)), so that
|H_w(j omega)|^2 = pi Phi_w(omega). The filter's two states are propagated by the exact
discretisation for the sub-step h (transition e^{A h}, noise covariance
P - e^{A h} P e^{A^T h}, P the stationary covariance), driven by pairs of standard normal
numbers from a PCG64 generator seeded with
``seed``; the initial state is drawn from the stationary distribution. The result is
deterministic for a given seed and sequence of communication steps, and every sub-step is
statistically exact whatever its length. Communication steps are split into
``round(dt / sample_time)`` equal sub-steps, propagated in chunks of at most :data:`CHUNK`
sub-steps by a vectorised sum (x_L = Phi^L x_0 + sum_j Phi^(L-1-j) G xi_j with the powers of
Phi cached per sub-step length), so that a long communication step costs no Python loop per
sub-step and memory independent of its length.

The outputs are the values at the end of each communication step; a plate FMU holds them
over its next step (zero-order hold, the FMI convention).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pythonfmu import DefaultExperiment

from fmi_support import GuardedSlave as Fmi2Slave
from fmi_support import ParameterError, check_range, split_step

_HARMONIC_V = ("velocity_amplitude", "velocity_frequency", "velocity_phase")
_HARMONIC_P = ("pressure_amplitude", "pressure_frequency", "pressure_phase")
_DRYDEN = ("sigma_w", "L_w", "U", "seed", "sample_time")
#: parameters that must be > their declared min (0); the others may equal it
_POSITIVE = ("L_w", "U")
#: smallest filter sub-step [s]: 100 kHz, far above the turbulence band (T = L_w / U ~ 1 s)
#: and the plate's modes, and a bound on the cost of a step (1e5 sub-steps per second)
SAMPLE_TIME_MIN = 1.0e-5
#: largest number of filter sub-steps propagated at once (memory ~ 50 bytes per sub-step)
CHUNK = 1024
#: most sub-step lengths whose discretisation and powers are kept (about 40 kB each)
_MAX_CACHED = 16


def filter_powers(Phi: np.ndarray, n: int) -> np.ndarray:
    """(n + 1, 2, 2) array of Phi^k, k = 0..n, by doubling (log2 n batched products)."""
    P = np.empty((n + 1,) + Phi.shape)
    P[0] = np.eye(Phi.shape[0])
    if n >= 1:
        P[1] = Phi
    m = 1
    while m < n:
        k = min(m, n - m)
        P[m + 1:m + 1 + k] = P[m] @ P[1:1 + k]
        m += k
    return P


def propagate(x: np.ndarray, P: np.ndarray, G: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The filter state after len(noise) sub-steps x_{k+1} = Phi x_k + G xi_k from ``x``.

    ``P`` holds Phi^k for k = 0..len(noise) (at least), ``noise`` the (L, 2) standard normal
    draws xi_0..xi_{L-1}: x_L = Phi^L x_0 + sum_j Phi^(L-1-j) G xi_j.
    """
    L = noise.shape[0]
    forced = np.einsum("jab,jb->a", P[L - 1::-1] if L > 1 else P[:1], noise @ G.T)
    return P[L] @ x + forced


def dryden_filter(sigma_w: float, L_w: float, U: float) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """State-space (A, B, C) of the Dryden vertical-gust shaping filter H_w(s).

    ``sigma_w`` [m/s] intensity, ``L_w`` [m] scale length, ``U`` [m/s] airspeed. The output
    ``C x`` is the gust velocity [m/s] for unit-intensity white noise entering through B.
    """
    T = L_w / U
    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[sigma_w * T**-1.5, sigma_w * math.sqrt(3.0) / math.sqrt(T)]])
    return A, B, C


def discretize(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of dx = A x dt + B dW (A stable) over a step h.

    Returns (Phi, G) with x_{k+1} = Phi x_k + G xi_k, xi_k ~ N(0, I): Phi = e^{A h} and
    G G^T = Q = int_0^h e^{A s} B B^T e^{A^T s} ds, computed as Q = P - Phi P Phi^T with P
    the stationary covariance (well conditioned for any h, unlike Van Loan's block
    exponential at h >> T).
    """
    from scipy.linalg import expm

    Phi = expm(A * h)
    P = stationary_covariance(A, B)
    Q = P - Phi @ P @ Phi.T
    Q = 0.5 * (Q + Q.T)
    w, V = np.linalg.eigh(Q)
    G = V * np.sqrt(np.clip(w, 0.0, None))
    return Phi, G


def stationary_covariance(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """P with A P + P A^T + B B^T = 0: the stationary state covariance of the filter."""
    from scipy.linalg import solve_continuous_lyapunov

    P = solve_continuous_lyapunov(A, -B @ B.T)
    return 0.5 * (P + P.T)


class AerodamageGustGenerator(Fmi2Slave):
    """Harmonic and Dryden gusts: outputs gust_velocity [m/s] and gust_pressure [Pa]."""

    description = ("Gust generator: harmonic vertical gust plus Dryden (MIL-F-8785C) "
                   "turbulence, and a harmonic gust pressure, for DamagedCompositePlate")
    version = "0.1.0"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.001)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        p = self.parameter
        p("velocity_amplitude", 0.0, unit="m/s", min=-1.0e3, max=1.0e3,
          description="amplitude of the harmonic vertical gust velocity (atmospheric gusts "
                      "are tens of m/s)")
        p("velocity_frequency", 10.0, unit="Hz", min=0.0,
          description="frequency of the harmonic vertical gust velocity")
        p("velocity_phase", 0.0, unit="rad", description="phase of the harmonic gust velocity")
        p("pressure_amplitude", 0.0, unit="Pa", min=-1.0e7, max=1.0e7,
          description="amplitude of the harmonic direct gust pressure (no gust load exceeds "
                      "1e7 Pa, the largest dynamic pressure of the plate)")
        p("pressure_frequency", 10.0, unit="Hz", min=0.0,
          description="frequency of the harmonic gust pressure")
        p("pressure_phase", 0.0, unit="rad", description="phase of the harmonic gust pressure")
        p("sigma_w", 1.0, unit="m/s", min=0.0, max=1.0e2,
          description="Dryden vertical turbulence intensity (0 switches it off; severe "
                      "turbulence is about 7 m/s, MIL-F-8785C)")
        p("L_w", 533.4, unit="m", min=0.0,
          description="Dryden vertical turbulence scale length (> 0; 533.4 m = 1750 ft, "
                      "MIL-F-8785C above 2000 ft)")
        p("U", 498.4886, unit="m/s", min=0.0,
          description="true airspeed (> 0) that converts the spatial spectrum to time (the "
                      "default is the flow speed of the plate's paper case at lambda_bar = 18)")
        p("seed", 1, min=0, max=2**31 - 1, description="seed of the white-noise generator")
        p("sample_time", 0.001, unit="s", min=SAMPLE_TIME_MIN,
          description="internal step of the turbulence filter (>= 1e-5 s, which bounds the "
                      "cost of a step: 1e5 sub-steps per second); communication steps are "
                      "split into round(dt / sample_time) sub-steps")
        o = self.output
        o("gust_velocity", 0.0, unit="m/s", description="vertical (upward) gust velocity",
          init_deps=_HARMONIC_V + _DRYDEN[:4])
        o("gust_pressure", 0.0, unit="Pa", description="direct gust pressure (upward load)",
          init_deps=_HARMONIC_P)
        self._model: dict[str, Any] | None = None
        self._filter: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._discrete: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._powers: dict[float, np.ndarray] = {}
        self._rng: np.random.Generator | None = None

    # ------------------------------------------------------------------ model
    def initialize(self) -> None:
        """Check the parameters, seed the generator and draw the initial filter state."""
        v = self.values
        for name in _HARMONIC_V + _HARMONIC_P + ("sigma_w", "L_w", "U", "sample_time"):
            info = self.var_info[name]
            check_range(name, v[name], info.min, info.max, lo_open=name in _POSITIVE,
                        unit=info.unit if info.unit not in (None, "1") else "")
        if not 0 <= v["seed"] <= 2**31 - 1:
            raise ParameterError(f"seed: an integer in [0, 2147483647], got {v['seed']}")
        self._filter = dryden_filter(v["sigma_w"], v["L_w"], v["U"])
        self._discrete = {}
        self._powers = {}
        self._rng = np.random.Generator(np.random.PCG64(v["seed"]))
        A, B, _ = self._filter
        P = stationary_covariance(A, B)
        w, V = np.linalg.eigh(P)
        x0 = (V * np.sqrt(np.clip(w, 0.0, None))) @ self._rng.standard_normal(2)
        self._model = {"x": x0}
        self._update_outputs(self.current_time)

    def _harmonic(self, prefix: str, t: float) -> float:
        v = self.values
        amp = v[f"{prefix}_amplitude"]
        if amp == 0.0:
            return 0.0
        return amp * math.sin(2.0 * math.pi * v[f"{prefix}_frequency"] * t + v[f"{prefix}_phase"])

    def _outputs_at(self, t: float, x: np.ndarray) -> tuple[float, float]:
        """(gust_velocity, gust_pressure) at time ``t`` for the filter state ``x``."""
        assert self._filter is not None
        turbulence = float((self._filter[2] @ x)[0])
        return self._harmonic("velocity", t) + turbulence, self._harmonic("pressure", t)

    def _update_outputs(self, t: float) -> None:
        assert self._model is not None
        wg, pg = self._outputs_at(t, self._model["x"])
        self.values["gust_velocity"], self.values["gust_pressure"] = wg, pg

    def _operators(self, h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(G, P) for sub-steps of length ``h``: the noise gain and Phi^k, k = 0..min(n,
        CHUNK) (cached per h, at most _MAX_CACHED lengths)."""
        assert self._filter is not None
        key = float(h)
        if key not in self._discrete:
            if len(self._discrete) >= _MAX_CACHED:
                self._discrete.clear()
                self._powers.clear()
            self._discrete[key] = discretize(self._filter[0], self._filter[1], h)
        Phi, G = self._discrete[key]
        need = min(n, CHUNK)
        P = self._powers.get(key)
        if P is None or P.shape[0] <= need:
            P = filter_powers(Phi, need)
            self._powers[key] = P
        return G, P

    def step(self, current_time: float, step_size: float) -> bool:
        """Propagate the turbulence filter over the step; outputs at the step's end. The
        filter state, the generator and the outputs change only once all is computed."""
        assert self._model is not None and self._filter is not None and self._rng is not None
        n, h = split_step(step_size, self.values["sample_time"])
        G, P = self._operators(h, n)
        rng_state = self._rng.bit_generator.state
        try:
            x = self._model["x"]
            for start in range(0, n, CHUNK):  # one pass per chunk of sub-steps
                x = propagate(x, P, G, self._rng.standard_normal((min(CHUNK, n - start), 2)))
            wg, pg = self._outputs_at(current_time + step_size, x)
        except BaseException:
            self._rng.bit_generator.state = rng_state
            raise
        self._model["x"] = x
        self.values["gust_velocity"], self.values["gust_pressure"] = wg, pg
        return True

    # ------------------------------------------------------------------ state
    def get_model_state(self) -> Any:
        """The filter state and the generator's bit-generator state."""
        if self._model is None or self._rng is None:
            return None
        return {"x": self._model["x"].copy(), "rng": self._rng.bit_generator.state}

    def set_model_state(self, state: Any) -> None:
        """Restore the filter state and the generator (rebuilding the filter if needed)."""
        if state is None:
            self._model = None
            self._rng = None
            return
        v = self.values
        self._filter = dryden_filter(v["sigma_w"], v["L_w"], v["U"])
        self._discrete = {}
        self._powers = {}
        self._rng = np.random.Generator(np.random.PCG64(v["seed"]))
        self._rng.bit_generator.state = state["rng"]
        self._model = {"x": np.array(state["x"], dtype=float)}
