"""Exact time integration of the reduced (modal) aeroelastic equations of motion (paper Eq. 3).

Equation of motion
------------------
The linear aeroelastic equations of the plate are (paper Eq. 3)::

    (1/ω0²) M̄ Ẅ + (ḡ/ω0) C̄_A Ẇ + (K̄_S + λ̄ K̄_A) W = G_A                              (3)

With the nondimensional time ``t̄ = ω0 t`` (``' = d/dt̄``) this becomes
``M̄ W'' + ḡ C̄_A W' + (K̄_S + λ̄ K̄_A) W = G_A(t̄)``.  The caller projects it on a
mass-normalised in-vacuo modal basis Φ (``Φᵀ M̄ Φ = I``, ``W = Φ η``), giving the small dense
reduced system handled by this module::

    η'' + C η' + K η = f(t̄),     K = Φᵀ (K̄_S + λ̄ K̄_A) Φ,  C = ḡ Φᵀ C̄_A Φ,  f = Φᵀ G_A

for n modes (typically 10-80).  ``K`` is *not* symmetric when λ̄ ≠ 0 (the piston-theory
stiffness K̄_A is circulatory), and the system may be unstable (beyond flutter, λ̄ > λ̄_FL).
η, f and K, C are nondimensional: η has the units of W (the plate dofs on the nondimensional
planform, see ``docs/CONVENTIONS.md``), f has the units of K̄_S W.

First-order form: the state is ``x = [η; η']`` (shape ``(2n,)``) and ::

    x' = A x + B f,     A = [[0, I], [-K, -C]],   B = [[0], [I]].

The eigenvalues ``s`` of A are ``Ω/ω0`` of the paper's assumed solution ``e^{Ωτ}``-type
(``W ∝ e^{Ω t} = e^{s t̄}``).  For a plate of uniform mass (C̄_A = M̄, so ``C = ḡ I``) they
satisfy ``s² + ḡ s + κ = 0`` with κ the eigenvalues of ``K`` -- the paper's Eqs. (7)-(8).

Time scales
-----------
``t̄ = ω0 t`` is used throughout this module (``dt`` is a step in t̄).  The paper (p. 2 and
"Results") quotes its nondimensional time as ``τ = t a / U∞``, which is dimensionally a typo
for ``τ = t U∞ / a`` (the flow-transit time scale).  Hence ``τ = t̄ / (ω0 a / U∞)``; see
:func:`tau_from_tbar` and :func:`tbar_from_tau`.

Discretisation (exact)
----------------------
Between two damage updates the system is linear and time invariant, so it is discretised
*exactly* for a step ``dt`` and an input hold (:func:`discretise`)::

    x_{k+1} = Ad x_k + Bd0 f_k + Bd1 f_{k+1},       Ad = e^{A dt}

* ``hold="zoh"``: f piecewise constant (``f(t̄) = f_k`` on ``[t̄_k, t̄_{k+1})``),
  ``Bd0 = ∫_0^dt e^{A s} ds B``, ``Bd1 = 0``.
* ``hold="foh"`` (default, "triangle hold"): f linearly interpolated between the samples,
  ``Bd1 = Γ2 = ∫_0^dt e^{A(dt-s)} B (s/dt) ds`` and ``Bd0 = Γ1 - Γ2`` with
  ``Γ1 = ∫_0^dt e^{A s} ds B``.  This hold is exact for a piecewise-linear input; it uses the
  input at the *end* of the step (non-causal within a step), which is fine for prescribed
  (sampled) gust histories.

Both use the augmented matrix exponential of Van Loan (1978) evaluated with
:func:`scipy.linalg.expm`::

    ZOH: expm([[A dt, B dt], [0, 0]])                         = [[Ad, Γ1], [0, I]]
    FOH: expm([[A dt, B dt, 0], [0, 0, I], [0, 0, 0]])        = [[Ad, Γ1, Γ2], [0, I, I], [0, 0, I]]

There is no stability limit on ``dt`` and no numerical damping: a free undamped mode is
reproduced as ``cos(ω t̄)`` to round-off for any ``dt``, an unstable mode grows at exactly its
eigenvalue's rate.  The only error for a smooth input is the hold error: for a harmonic input of
frequency Ω the FOH passes the fundamental with gain ``sinc²(Ω dt / 2) ≈ 1 - (Ω dt)²/12`` and
zero phase (second order in dt); the ZOH with gain ``sinc(Ω dt/2)`` and a phase lag of
``Ω dt / 2`` (first order).  See :func:`hold_gain`.

Fast recursion (:func:`simulate`)
---------------------------------
No Python loop over time steps.  ``A = V diag(s) V⁻¹`` is diagonalised once per
discretisation (so ``Ad = V diag(e^{s dt}) V⁻¹``); in the coordinates ``z = V⁻¹ x`` the
recursion decouples into scalar first-order linear recurrences
``z_{k+1} = d z_k + c_k`` (``d = e^{s dt}``), each evaluated over all time steps at once by
:func:`scipy.signal.lfilter` (a C loop; the Python loop is over the ≤ n modal pairs, not over
time).  A real A has conjugate eigenpairs with conjugate eigenvectors, so only one member of
each pair is filtered and ``x = V_r z_r + 2 Re(V_c z_c)``.

Numerical caveats:

* Balancing.  In the state ``[η; η']`` the velocities are ~ω times the displacements, so the
  unit-norm eigenvectors of A look ill-conditioned (cond ~ ω_max/ω_min) and its Schur form is
  strongly non-normal.  A is therefore first balanced by an exact power-of-two diagonal
  similarity ``S⁻¹ A S`` (:func:`scipy.linalg.matrix_balance`, no rounding), and
  ``V = S Ṽ``; ``cond_V`` is the condition number of the unit-column Ṽ (for well separated
  plate modes far smaller than that of the unbalanced eigenvectors).
* Round-off of the modal transformation grows with ``cond(Ṽ)``:
  ``|x - x_exact| ≲ cond(Ṽ) · ε · max|x|``.  Near a coalescence of eigenvalues (at the
  flutter / divergence boundary, critical damping, rigid-body modes) A is (nearly) defective
  and cond(Ṽ) blows up.  When
  ``cond(Ṽ) > cond_max`` (default 1e4, i.e. a round-off of at most ~1e-11) :func:`simulate`
  falls back automatically to a complex *Schur* form of the balanced ``S⁻¹ Ad S = Q T Qᴴ``
  (Q unitary, T upper triangular): the triangular recursion is solved row by row from the
  last, each row again being one ``lfilter`` call whose input contains the already computed
  later rows.  This handles defective A (no eigenvector basis) but costs O(n² n_t) instead of
  O(n n_t) work; its accuracy degrades only if the balanced T is
  itself strongly non-normal.  ``method="loop"`` gives the plain step-by-step reference.
* The multipliers are ``d = e^{s dt}`` from the eigenvalues of A, not the eigenvalues of the
  computed Ad, so the diagonal recursion and the plain loop differ by round-off that grows
  linearly with the number of steps (``tests/test_dynamics.py`` compares every path with
  the plain loop).
* Unstable systems: the recursion is exact and grows as ``e^{growth_rate · t̄}``; it overflows
  to inf only after ``t̄ ≈ 700 / growth_rate``.

Held and harmonic inputs (:func:`held_harmonic_operator`)
---------------------------------------------------------
For a modal force ``f(t̄) = b (u + c(t̄))`` -- a load shape b (n,) times a held value u and a
harmonic ``c(t̄) = a sin(ω t̄ + φ)`` -- the response is exact at any step, with no hold error
for the harmonic part and no singularity at resonance: c is the first component of the
exo-state ``w = [c, s]``, ``w' = ω [[0, -1], [1, 0]] w`` (so ``s = -a cos(ω t̄ + φ)``), and
the augmented system ``[x; u; w]`` is linear and time invariant. Its step map (Van Loan)
``E = expm(dt [[A, B b, B b, 0], [0, 0, 0, 0], [0, 0, 0, -ω], [0, 0, ω, 0]])`` propagates
``x_k`` from ``[x_0; u; c_0; s_0]`` by the top rows of ``E^k``, computed for k = 1..N by
repeated doubling (one GEMM per doubling): the response at N sub-steps is then one matrix
product, chunk after chunk, with memory independent of the length of the run. This equals
``x_k = Ad^k (x_0 - x_p(t̄_0)) + x_p(t̄_k) + Σ_{j<k} Ad^j Bd0 b u`` with the periodic
particular solution ``x_p(t̄) = Im(X e^{iω t̄})``, ``X = (iω I - A)⁻¹ B b a`` where that
exists (:func:`harmonic_steady_state`), without forming X.

Step maps between knots in a parameter (:func:`held_harmonic_step_knot`)
------------------------------------------------------------------------
When A depends smoothly on a parameter p (for a q∞ that changes every step: p = √λ̄, in which
A is a polynomial -- λ̄ = p² in the aerodynamic stiffness, ḡ ∝ p in the damping -- while ḡ ∝
√λ̄ has no bounded derivatives at λ̄ = 0 and its fourth derivative dominates the error of
knots in λ̄), the one-step map E(p) of :func:`held_harmonic_step` is interpolated between knots
instead of a new matrix exponential per value: at a knot the exponential and its Fréchet
derivative in the direction ∂A/∂p (:func:`scipy.linalg.expm_frechet`) give E and dE/dp;
between two knots a, b :func:`hermite_operator` is the cubic Hermite interpolant Ẽ, whose
error is (p-a)²(p-b)² E⁗(ζ)/24: largest at the midpoint. The caller propagates Ẽ sub-step by
sub-step (:func:`power_orbit`), so the error of k sub-steps grows like k times that of one
(interpolating the k-step operator instead would grow like k⁴: its fourth derivative carries
(k dt)⁴), and measures it at the midpoint against the exact k-step operator (the a-posteriori
estimate; on the default case 4.5e-11 of max|Φ| for 16 sub-steps and knots 0.25 apart in
√λ̄, i.e. 2.1 apart in λ̄ at λ̄ = 18, against ~7e-9 for the 16-step operator interpolated in
λ̄ with the same spacing).

Bad arguments raise :class:`aerodamage.checks.InvalidValueError` (a ValueError) naming the
argument: ``dt: a number > 0, got 0``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike, NDArray

from ..checks import check_array, check_choice, check_number, fail

__all__ = [
    "Discretisation",
    "ModalSystem",
    "UnstableSystemError",
    "certainly_decays",
    "discretise",
    "eigenvalues",
    "eigenvalues_uniform_damping",
    "growth_rate",
    "harmonic_steady_state",
    "held_harmonic_operator",
    "held_harmonic_step",
    "held_harmonic_step_knot",
    "hermite_coefficients",
    "hermite_operator",
    "hermite_weights",
    "hold_gain",
    "is_stable",
    "modal_energy",
    "power_orbit",
    "simulate",
    "step",
    "step_powers",
    "tau_from_tbar",
    "tbar_from_tau",
]

Hold = Literal["zoh", "foh"]
Method = Literal["auto", "diag", "schur", "loop"]

#: Default upper bound on cond(V) for the diagonal fast path of :func:`simulate`.
COND_MAX_DEFAULT = 1.0e4


_HOLDS = ("zoh", "foh")
_METHODS = ("auto", "diag", "schur", "loop")


class UnstableSystemError(ValueError):
    """The system has no decaying transient (max Re eig(A) ≥ 0), so no harmonic steady state."""


# ----------------------------------------------------------------------------------------------
# validation helpers
# ----------------------------------------------------------------------------------------------


def _real_array(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """A finite real array (a new float64 copy), else InvalidValueError naming ``name``."""
    arr = np.asarray(value)
    if np.iscomplexobj(arr):
        fail(name, "an array of real (not complex) numbers", arr)
    return np.array(check_array(name, arr), dtype=float)


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int | None, ...]) -> None:
    ok = arr.ndim == len(shape) and all(
        s is None or s == a for s, a in zip(shape, arr.shape, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("n_t+1" if s is None else str(s) for s in shape) + ")"
        fail(name, f"an array of shape {want}", arr)


# ----------------------------------------------------------------------------------------------
# the modal system
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ModalSystem:
    """Reduced (modal) equations of motion ``η'' + C η' + K η = f(t̄)`` (paper Eq. 3).

    Parameters
    ----------
    K : (n, n) array
        Modal stiffness ``Φᵀ (K̄_S + λ̄ K̄_A) Φ`` (nondimensional, generally non-symmetric).
    C : (n, n) array
        Modal damping ``ḡ Φᵀ C̄_A Φ`` (nondimensional).

    Both are copied to read-only float arrays.  The state is ``x = [η; η']`` of shape (2n,).
    """

    K: NDArray[np.float64]
    C: NDArray[np.float64]

    def __post_init__(self) -> None:
        K = _real_array("K", self.K)
        C = _real_array("C", self.C)
        if K.ndim != 2 or K.shape[0] != K.shape[1] or K.shape[0] == 0:
            fail("K", "a non-empty square 2-D array", K)
        if C.shape != K.shape:
            fail("C", f"an array of the shape of K {K.shape}", C)
        K.setflags(write=False)
        C.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "C", C)

    @classmethod
    def of_checked(cls, K: NDArray[np.float64], C: NDArray[np.float64]) -> ModalSystem:
        """A system of arrays the caller has already checked (float64, finite, both
        (n, n)), without the checks or copies of the constructor: the per-step systems of
        a time loop. The arrays are made read-only and must not be modified after."""
        self = object.__new__(cls)
        K.setflags(write=False)
        C.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "C", C)
        return self

    @property
    def n(self) -> int:
        """Number of modes n."""
        return int(self.K.shape[0])

    @property
    def A(self) -> NDArray[np.float64]:
        """First-order system matrix ``[[0, I], [-K, -C]]``, shape (2n, 2n)."""
        n = self.n
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self.K
        A[n:, n:] = -self.C
        return A

    @property
    def B(self) -> NDArray[np.float64]:
        """Input matrix ``[0; I]``, shape (2n, n)."""
        n = self.n
        B = np.zeros((2 * n, n))
        B[n:, :] = np.eye(n)
        return B


def eigenvalues(system: ModalSystem) -> NDArray[np.inexact[Any]]:
    """Eigenvalues ``s = Ω/ω0`` of A (shape (2n,), units 1/t̄), sorted by decreasing real part.

    Complex; float64 when every eigenvalue is real (as :func:`numpy.linalg.eigvals` returns).
    """
    s = np.linalg.eigvals(system.A)
    return s[np.argsort(-s.real, kind="stable")]


def eigenvalues_uniform_damping(K: ArrayLike, g: float) -> NDArray[np.complex128]:
    """Eigenvalues ``s`` (2n,) of A = [[0, I], [-K, -g I]] from those of K (n, n): with a
    uniform damping C = g I (the plate of uniform mass, Eqs. 7-8) every eigenvalue κ of K
    gives the two roots of s² + g s + κ = 0, s = -g/2 ± √(g²/4 - κ). One eigensolution of
    size n instead of 2n (about 4x cheaper); the same spectrum as :func:`eigenvalues` up to
    round-off (unsorted)."""
    k = np.asarray(K, dtype=np.float64)
    wr, wi, _, _, info = sla.lapack.dgeev(k, compute_vl=0, compute_vr=0)  # no wrapper cost
    kappa = wr + 1j * wi if info == 0 else np.linalg.eigvals(k).astype(np.complex128)
    root = np.sqrt(0.25 * g * g - kappa)
    return np.concatenate([-0.5 * g + root, -0.5 * g - root])


def certainly_decays(power: ArrayLike, max_squarings: int = 16) -> bool:
    """True if ``power`` = e^{A t̄} (square; any t̄ > 0) proves that every free motion of
    ``x' = A x`` decays (all Re s < 0), without an eigensolution.

    The spectral radius is at most any norm of any power: ρ(e^{A t̄}) <= ||e^{A t̄ 2^k}||^(1/2^k).
    ``power`` is squared up to ``max_squarings`` times; as soon as a Frobenius norm is below
    1/2 (a margin far beyond the round-off of the products) ρ < 1, i.e. max Re s < 0: True.
    False means "not proven" (a growing, marginal or slowly decaying system, or a transient
    growth of a non-normal A beyond the horizon t̄ 2^max_squarings): decide with
    :func:`eigenvalues`. Cost: a few GEMMs of the size of A (the certificate of a decaying
    system is reached once t̄ 2^k is a few decay times).
    """
    p = np.array(power, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(max_squarings + 1):
            flat = p.ravel()
            norm2 = float(flat @ flat)
            if not norm2 < 1e200:  # growing (or NaN): not proven
                return False
            if norm2 < 0.25:
                return True
            p = p @ p
    return False


def growth_rate(system: ModalSystem) -> float:
    """Largest real part of the eigenvalues of A, ``max Re s`` (units 1/t̄).

    Negative: all free motions decay (rate ``-growth_rate``); positive: beyond flutter or
    divergence, the dominant free motion grows like ``e^{growth_rate · t̄}``.  In physical time
    the rate is ``ω0 · growth_rate`` [1/s].
    """
    return float(np.max(np.linalg.eigvals(system.A).real))


def is_stable(system: ModalSystem, rtol: float = 1.0e-10) -> bool:
    """True if ``max Re eig(A) < -rtol · max(1, max |eig(A)|)`` (asymptotically stable).

    The small relative margin classifies an undamped (marginal) system, whose eigenvalues
    come out with ±round-off real parts, as *not* stable.
    """
    s = np.linalg.eigvals(system.A)
    return bool(np.max(s.real) < -rtol * max(1.0, float(np.max(np.abs(s)))))


def harmonic_steady_state(
    system: ModalSystem,
    f_hat: ArrayLike,
    omega: float | ArrayLike,
    *,
    check_stability: bool = True,
) -> NDArray[np.complex128]:
    """Complex steady-state modal amplitude under harmonic forcing.

    For ``f(t̄) = Re(f_hat e^{iω t̄})`` the steady state is ``η(t̄) = Re(η̂ e^{iω t̄})`` with ::

        η̂ = (K - ω² I + iω C)⁻¹ f_hat.

    Parameters
    ----------
    f_hat : (n,) complex array, modal force amplitude (units of f).
    omega : scalar or (m,) array, forcing frequency in units of 1/t̄ (``ω_phys / ω0``).
    check_stability : raise :class:`UnstableSystemError` if the system is not asymptotically
        stable (:func:`is_stable`), since then the transients never die out and there is no
        steady state.  Set False to get the formal frequency response anyway.

    Returns
    -------
    η̂ : (n,) complex for scalar ``omega``, (m, n) for an array of frequencies.
    """
    n = system.n
    try:
        fh = np.array(f_hat, dtype=complex)
    except (TypeError, ValueError):
        fail("f_hat", "an array of numbers", f_hat)
    if not np.all(np.isfinite(fh)):
        fail("f_hat", "an array of finite numbers", fh)
    _check_shape("f_hat", fh, (n,))
    om = _real_array("omega", omega)
    if om.ndim > 1:
        fail("omega", "a scalar or a 1-D array", om)
    if check_stability and not is_stable(system):
        raise UnstableSystemError(
            "harmonic_steady_state: the system is not asymptotically stable "
            f"(max Re eig(A) = {growth_rate(system):.6g} >= 0, e.g. beyond flutter or "
            "undamped); there is no harmonic steady state"
        )
    scalar = om.ndim == 0
    om1 = np.atleast_1d(om)
    eye = np.eye(n)
    Z = (
        system.K[None, :, :]
        - (om1**2)[:, None, None] * eye[None, :, :]
        + 1j * om1[:, None, None] * system.C[None, :, :]
    )
    eta = np.linalg.solve(Z, np.broadcast_to(fh, (om1.size, n))[..., None])[..., 0]
    return eta[0] if scalar else eta


def modal_energy(system: ModalSystem, x: ArrayLike) -> NDArray[np.float64]:
    """Mechanical energy ``E = ½ η'ᵀη' + ½ ηᵀ K_sym η`` per sample, ``K_sym = (K + Kᵀ)/2``.

    ``x`` has shape (..., 2n); returns shape (...).  For a symmetric K (λ̄ = 0) the energy
    balance is ``dE/dt̄ = η'ᵀ f - η'ᵀ C η'``.  For a non-symmetric K only the symmetric part
    stores energy; the skew (circulatory) part adds the non-conservative power
    ``-η'ᵀ K_skew η``.
    """
    n = system.n
    xa = _real_array("x", x)
    if xa.ndim < 1 or xa.shape[-1] != 2 * n:
        fail("x", f"an array of shape (..., {2 * n})", xa)
    eta, deta = xa[..., :n], xa[..., n:]
    Ks = 0.5 * (system.K + system.K.T)
    return 0.5 * np.einsum("...i,...i->...", deta, deta) + 0.5 * np.einsum(
        "...i,ij,...j->...", eta, Ks, eta
    )


def hold_gain(omega: float | ArrayLike, dt: float, hold: Hold = "foh") -> NDArray[np.complex128]:
    """Complex gain of the input hold at frequency ω (1/t̄) for samples of ``e^{iω t̄}``.

    Sampling a harmonic input and reconstructing it with the hold passes the fundamental with
    the factor returned here: FOH ``sinc²(ω dt/2)``, ZOH ``sinc(ω dt/2) e^{-iω dt/2}``
    (``sinc(x) = sin x / x``).  The exact discrete response at the sample points to a sampled
    harmonic is ``hold_gain · η̂`` (plus aliased components, negligible for a well-resolved
    input).  Useful to separate the hold error from everything else in tests.
    """
    dtv = check_number("dt", dt, 0.0, lo_open=True)
    check_choice("hold", hold, _HOLDS)
    x = 0.5 * np.asarray(omega, dtype=float) * dtv
    sinc = np.sinc(x / np.pi)
    if hold == "foh":
        return (sinc**2).astype(complex)
    return sinc * np.exp(-1j * x)


# ----------------------------------------------------------------------------------------------
# time scales
# ----------------------------------------------------------------------------------------------


def tau_from_tbar(
    tbar: float | ArrayLike, omega0: float, a: float, U: float
) -> float | NDArray[np.float64]:
    """Convert ``t̄ = ω0 t`` to the paper's flow time ``τ = t U∞ / a = t̄ / (ω0 a / U∞)``.

    ``omega0`` [rad/s] (Eq. 4), ``a`` chord [m], ``U`` free-stream speed [m/s].
    """
    w0 = check_number("omega0", omega0, 0.0, lo_open=True, unit="rad/s")
    av = check_number("a", a, 0.0, lo_open=True, unit="m")
    Uv = check_number("U", U, 0.0, lo_open=True, unit="m/s")
    return _scale_time("tbar", tbar, Uv / (w0 * av))


def tbar_from_tau(
    tau: float | ArrayLike, omega0: float, a: float, U: float
) -> float | NDArray[np.float64]:
    """Inverse of :func:`tau_from_tbar`: ``t̄ = τ ω0 a / U∞``."""
    w0 = check_number("omega0", omega0, 0.0, lo_open=True, unit="rad/s")
    av = check_number("a", a, 0.0, lo_open=True, unit="m")
    Uv = check_number("U", U, 0.0, lo_open=True, unit="m/s")
    return _scale_time("tau", tau, w0 * av / Uv)


def _scale_time(name: str, t: float | ArrayLike, factor: float) -> float | NDArray[np.float64]:
    arr = np.asarray(t)
    if np.iscomplexobj(arr) or not np.issubdtype(arr.dtype, np.number):
        fail(name, "a real number or array", t)
    out = arr.astype(float) * factor
    return float(out) if out.ndim == 0 else out


# ----------------------------------------------------------------------------------------------
# discretisation
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Discretisation:
    """Exact discretisation ``x_{k+1} = Ad x_k + Bd0 f_k + Bd1 f_{k+1}`` of a :class:`ModalSystem`.

    Built by :func:`discretise`.  Shapes: ``Ad`` (2n, 2n), ``Bd0``, ``Bd1`` (2n, n) (``Bd1 = 0``
    for ZOH).  ``dt`` is the step in t̄ units.  Also holds the eigen-decomposition of A used by
    the fast path of :func:`simulate`: eigenvalues ``s`` (2n,) of A, eigenvectors ``V``
    (2n, 2n) and ``Vinv = V⁻¹`` (``None`` if numerically singular).  ``V = S Ṽ`` where
    ``S = diag(scale)`` is an exact power-of-two balancing of A (``scipy.linalg.matrix_balance``)
    and Ṽ has unit columns; ``cond_V`` is the 2-norm condition number of Ṽ (``inf`` if
    singular), which is what governs the round-off of the diagonal recursion.
    """

    system: ModalSystem
    dt: float
    hold: Hold
    Ad: NDArray[np.float64] = field(repr=False)
    Bd0: NDArray[np.float64] = field(repr=False)
    Bd1: NDArray[np.float64] = field(repr=False)
    s: NDArray[np.complex128] = field(repr=False)
    V: NDArray[np.complex128] = field(repr=False)
    Vinv: NDArray[np.complex128] | None = field(repr=False)
    scale: NDArray[np.float64] = field(repr=False)
    cond_V: float = math.inf
    cond_max: float = COND_MAX_DEFAULT

    @property
    def n(self) -> int:
        """Number of modes n."""
        return self.system.n

    @property
    def diagonalisable(self) -> bool:
        """True if the diagonal fast path is used by ``simulate(method="auto")``."""
        return self.Vinv is not None and self.cond_V <= self.cond_max

    @cached_property
    def _schur(self) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
        """Complex Schur form ``S⁻¹ Ad S = Q T Qᴴ`` of the (exactly) balanced Ad."""
        sc = self.scale
        T, Q = sla.schur((self.Ad * sc[None, :]) / sc[:, None], output="complex")
        return T, Q

    @cached_property
    def _diag_parts(self) -> tuple:
        """One eigenvalue per conjugate pair, and the projections in real arithmetic.

        Returns ``d`` (p,) complex multipliers ``e^{s dt}``, ``Vr, Vi`` (2n, p) real and
        imaginary parts of the selected eigenvector columns (weight 2 for a pair), ``Wx0``
        (p, 2n) complex rows of V⁻¹ and ``Wu`` (2p or 4p, n) real: the stacked real/imaginary
        parts of ``V⁻¹ Bd0`` (and ``V⁻¹ Bd1`` for the FOH).
        """
        if self.Vinv is None:
            raise RuntimeError("A is numerically defective; no diagonal form available")
        s = self.s
        real = s.imag == 0.0
        upper = s.imag > 0.0
        # LAPACK returns exactly conjugate pairs for a real matrix; verify the pairing so the
        # real-arithmetic shortcut x = V_r z_r + 2 Re(V_c z_c) is valid.
        if int(np.count_nonzero(upper)) != int(np.count_nonzero(s.imag < 0.0)):
            raise RuntimeError("eigenvalues of the real matrix A are not in conjugate pairs")
        idx = np.concatenate([np.flatnonzero(real), np.flatnonzero(upper)])
        weight = np.concatenate([np.ones(int(real.sum())), 2.0 * np.ones(int(upper.sum()))])
        d = np.exp(s[idx] * self.dt)
        Vsel = self.V[:, idx] * weight[None, :]
        Wx0 = np.ascontiguousarray(self.Vinv[idx, :])
        blocks = [Wx0 @ self.Bd0]
        if self.hold == "foh":
            blocks.append(Wx0 @ self.Bd1)
        Wu = np.concatenate([part for b in blocks for part in (b.real, b.imag)], axis=0)
        return (
            d,
            np.ascontiguousarray(Vsel.real),
            np.ascontiguousarray(Vsel.imag),
            Wx0,
            np.ascontiguousarray(Wu),
        )


def discretise(
    system: ModalSystem,
    dt: float,
    hold: Hold = "foh",
    *,
    cond_max: float = COND_MAX_DEFAULT,
    eigenvectors: bool = True,
) -> Discretisation:
    """Exact discretisation of ``x' = A x + B f`` for the step ``dt`` (t̄ units) and input hold.

    ``eigenvectors=False`` skips the eigenvector decomposition used by the fast path of
    :func:`simulate` (which then uses its Schur path) and computes only the eigenvalues
    ``s`` — for callers that step with ``Ad``/``Bd`` themselves.

    ``hold="foh"`` (default): linear interpolation of f between samples (exact for piecewise-
    linear f, second-order accurate for smooth f).  ``hold="zoh"``: f constant over each step
    (exact for piecewise-constant f, first order for smooth f: half-step delay).  Matrices from
    the Van Loan augmented exponential (see module docstring).  ``cond_max`` bounds cond(Ṽ)
    for the diagonal fast path of :func:`simulate`.  Re-discretise whenever K or C changes.
    """
    if not isinstance(system, ModalSystem):
        fail("system", "a ModalSystem", type(system).__name__)
    dtv = check_number("dt", dt, 0.0, lo_open=True)
    check_choice("hold", hold, _HOLDS)
    cmax = check_number("cond_max", cond_max, 0.0, lo_open=True)
    n = system.n
    m = 2 * n
    A = system.A
    if hold == "zoh":
        M = np.zeros((m + n, m + n))
        M[:m, :m] = A * dtv
        M[n:m, m:] = np.eye(n) * dtv  # B dt
        with np.errstate(over="ignore", invalid="ignore"):
            E = sla.expm(M)
        Ad = E[:m, :m]
        Bd0 = E[:m, m:]
        Bd1 = np.zeros((m, n))
    else:
        M = np.zeros((m + 2 * n, m + 2 * n))
        M[:m, :m] = A * dtv
        M[n:m, m : m + n] = np.eye(n) * dtv  # B dt
        M[m : m + n, m + n :] = np.eye(n)
        with np.errstate(over="ignore", invalid="ignore"):
            E = sla.expm(M)
        Ad = E[:m, :m]
        G1 = E[:m, m : m + n]
        G2 = E[:m, m + n :]
        Bd0 = G1 - G2
        Bd1 = G2
    if not (np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd0)) and np.all(np.isfinite(Bd1))):
        fail("dt", "a step small enough for e^(A dt) not to overflow (growth rate "
             f"{growth_rate(system):.3g})", dtv)
    Ad = np.ascontiguousarray(Ad)
    Bd0 = np.ascontiguousarray(Bd0)
    Bd1 = np.ascontiguousarray(Bd1)
    # Exact (power-of-two) diagonal balancing S: in the modal state [η; η'] the velocity
    # entries are ~ω larger than the displacements, which makes the unit-norm eigenvectors of A
    # look ill-conditioned (cond ~ ω_max/ω_min) and the Schur form strongly non-normal.
    # Working with S⁻¹ A S removes this artificial scaling without rounding.
    _, (scale, _) = sla.matrix_balance(A, permute=False, separate=True)
    scale = np.asarray(scale, dtype=float)
    if not eigenvectors:
        s = np.linalg.eigvals((A * scale[None, :]) / scale[:, None]).astype(complex)
        V = np.zeros((m, 0), dtype=complex)
        for arr in (Ad, Bd0, Bd1, s, V, scale):
            arr.setflags(write=False)
        return Discretisation(system=system, dt=dtv, hold=hold,
                              Ad=Ad, Bd0=Bd0, Bd1=Bd1, s=s, V=V, Vinv=None, scale=scale,
                              cond_V=math.inf, cond_max=cmax)
    s, Vt = np.linalg.eig((A * scale[None, :]) / scale[:, None])
    s = s.astype(complex)
    Vt = Vt.astype(complex)
    cond_V = float(np.linalg.cond(Vt))
    V = Vt * scale[:, None]
    Vinv: NDArray[np.complex128] | None
    if math.isfinite(cond_V) and cond_V < 1.0 / np.finfo(float).eps:
        Vinv = np.linalg.inv(Vt) / scale[None, :]
    else:
        cond_V, Vinv = math.inf, None
    for arr in (Ad, Bd0, Bd1, s, V, scale) + ((Vinv,) if Vinv is not None else ()):
        arr.setflags(write=False)
    return Discretisation(
        system=system,
        dt=dtv,
        hold=hold,
        Ad=Ad,
        Bd0=Bd0,
        Bd1=Bd1,
        s=s,
        V=V,
        Vinv=Vinv,
        scale=scale,
        cond_V=cond_V,
        cond_max=cmax,
    )


# ----------------------------------------------------------------------------------------------
# time stepping
# ----------------------------------------------------------------------------------------------


def step(
    disc: Discretisation, x: ArrayLike, u0: ArrayLike, u1: ArrayLike | None = None
) -> NDArray[np.float64]:
    """One exact step: ``x_{k+1} = Ad x_k + Bd0 u0 + Bd1 u1``.

    ``x`` (2n,) state at t̄_k; ``u0`` (n,) modal force at t̄_k; ``u1`` (n,) modal force at
    t̄_k + dt (used by the FOH only; ``None`` means "hold u0", i.e. constant over the step).
    In an FMU doing one communication step at a time the input at the end of the step is
    usually not known yet: either discretise with ``hold="zoh"`` or pass an extrapolation
    (e.g. from the input derivative).  Returns the state (2n,) at t̄_k + dt.
    """
    n = disc.n
    xa = _real_array("x", x)
    _check_shape("x", xa, (2 * n,))
    a0 = _real_array("u0", u0)
    _check_shape("u0", a0, (n,))
    if u1 is None:
        a1 = a0
    else:
        a1 = _real_array("u1", u1)
        _check_shape("u1", a1, (n,))
    return disc.Ad @ xa + disc.Bd0 @ a0 + disc.Bd1 @ a1


def simulate(
    disc: Discretisation, x0: ArrayLike, u: ArrayLike, *, method: Method = "auto"
) -> NDArray[np.float64]:
    """Response to sampled modal forces, all steps at once (no Python loop over time).

    Parameters
    ----------
    disc : :class:`Discretisation` (step dt in t̄ units, input hold).
    x0 : (2n,) initial state ``[η; η']`` at t̄ = 0.
    u : (n_t+1, n) modal force samples ``f(t̄_k)``, ``t̄_k = k dt`` (n_t ≥ 0).
    method : ``"auto"`` (diagonal recursion if ``disc.diagonalisable``, else Schur),
        ``"diag"``, ``"schur"`` or ``"loop"`` (plain reference loop, slow).

    Returns
    -------
    x : (n_t+1, 2n) states, ``x[0] = x0``; η = ``x[:, :n]``, η' = ``x[:, n:]``.

    To continue after a damage update, re-discretise the new system and pass ``x[-1]`` and the
    remaining input samples (starting with the sample at the switching time).
    """
    if not isinstance(disc, Discretisation):
        fail("disc", "a Discretisation", type(disc).__name__)
    n = disc.n
    x0a = _real_array("x0", x0)
    _check_shape("x0", x0a, (2 * n,))
    ua = _real_array("u", u)
    _check_shape("u", ua, (None, n))
    if ua.shape[0] < 1:
        fail("u", f"at least one sample (an array of shape (n_t+1, {n}), n_t >= 0)", ua)
    check_choice("method", method, _METHODS)
    if method == "auto":
        method = "diag" if disc.diagonalisable else "schur"
    if method == "diag" and disc.Vinv is None:
        fail("method", "'auto', 'schur' or 'loop' (A is numerically defective: no diagonal "
             "form)", method)
    nt = ua.shape[0] - 1
    if nt == 0:
        return x0a[None, :].copy()
    with np.errstate(over="ignore", invalid="ignore"):
        if method == "diag":
            x = _simulate_diag(disc, x0a, ua)
        elif method == "schur":
            x = _simulate_schur(disc, x0a, ua)
        else:
            x = _simulate_loop(disc, x0a, ua)
    x[0] = x0a
    return x


def _forcing(disc: Discretisation, u: np.ndarray) -> np.ndarray:
    """g_k = Bd0 u_k + Bd1 u_{k+1}, shape (2n, n_t)."""
    g = disc.Bd0 @ u[:-1].T
    if disc.hold == "foh":
        g += disc.Bd1 @ u[1:].T
    return g


def _simulate_loop(disc: Discretisation, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    nt = u.shape[0] - 1
    g = _forcing(disc, u).T
    x = np.empty((nt + 1, 2 * disc.n))
    x[0] = x0
    Ad = disc.Ad
    for k in range(nt):
        x[k + 1] = Ad @ x[k] + g[k]
    return x


def _lfilter() -> Callable[..., np.ndarray]:
    """``scipy.signal.lfilter``, imported on first use (importing scipy.signal is slow, and
    the FMU's stepping never needs it)."""
    from scipy.signal import lfilter

    return lfilter


def _simulate_diag(disc: Discretisation, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    d, Vr, Vi, Wx0, Wu = disc._diag_parts
    p = d.size
    nt = u.shape[0] - 1
    P = Wu @ u.T  # one real GEMM: rows [Re W0; Im W0; (Re W1; Im W1)] u_k, shape (2p|4p, n_t+1)
    # w[:, 0] = z0, w[:, k+1] = c_k = V⁻¹(Bd0 u_k + Bd1 u_{k+1})  (modal forcing of step k)
    w = np.empty((p, nt + 1), dtype=complex)
    w[:, 0] = Wx0 @ x0
    if disc.hold == "foh":
        w.real[:, 1:] = P[:p, :-1] + P[2 * p : 3 * p, 1:]
        w.imag[:, 1:] = P[p : 2 * p, :-1] + P[3 * p :, 1:]
    else:
        w.real[:, 1:] = P[:p, :-1]
        w.imag[:, 1:] = P[p:, :-1]
    one = np.ones(1)
    for j in range(p):  # loop over (pairs of) modes, not time: z_{k+1} = d z_k + c_k
        w[j] = _lfilter()(one, np.array([1.0, -d[j]]), w[j])
    x = Vr @ w.real
    x -= Vi @ w.imag
    return np.ascontiguousarray(x.T)


def _simulate_schur(disc: Discretisation, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    T, Q = disc._schur
    sc = disc.scale
    m = T.shape[0]
    nt = u.shape[0] - 1
    QH = Q.conj().T
    c = QH @ (_forcing(disc, u) / sc[:, None])  # (m, n_t), balanced coordinates
    z = np.empty((m, nt + 1), dtype=complex)
    z0 = QH @ (x0 / sc)
    w = np.empty(nt + 1, dtype=complex)
    one = np.ones(1)
    for i in range(m - 1, -1, -1):  # back substitution over the triangular rows
        w[0] = z0[i]
        w[1:] = c[i]
        if i + 1 < m:
            w[1:] += T[i, i + 1 :] @ z[i + 1 :, :-1]
        z[i] = _lfilter()(one, np.array([1.0, -T[i, i]]), w)
    x = (Q @ z).real
    x *= sc[:, None]
    return np.ascontiguousarray(x.T)


# ----------------------------------------------------------------------------------------------
# held + harmonic input, many steps at once
# ----------------------------------------------------------------------------------------------


def _held_arguments(system: ModalSystem, dt: float, b: ArrayLike,
                    omega: float) -> tuple[float, float, NDArray[np.float64]]:
    """The checked (dt, omega, b) of the held-harmonic operators (InvalidValueError naming a
    bad one)."""
    if not isinstance(system, ModalSystem):
        fail("system", "a ModalSystem", type(system).__name__)
    dtv = check_number("dt", dt, 0.0, lo_open=True)
    om = check_number("omega", omega, 0.0)
    bv = _real_array("b", b)
    _check_shape("b", bv, (system.n,))
    return dtv, om, bv


def _check_steps(n_steps: int) -> int:
    if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 1:
        fail("n_steps", "an integer >= 1", n_steps)
    return int(n_steps)


def held_harmonic_operator(
    system: ModalSystem, dt: float, b: ArrayLike, omega: float, n_steps: int
) -> NDArray[np.float64]:
    """Exact response operators of ``x' = A x + B b (u + c(t̄))`` over ``n_steps`` steps.

    ``b`` (n,) is the load shape, ``u`` a held value and ``c(t̄)`` a harmonic input of angular
    frequency ``omega`` (1/t̄, >= 0), the first component of the exo-state ``w = [c, s]``
    with ``c' = -omega s``, ``s' = omega c`` (see the module docstring): for
    ``c(t̄) = a sin(omega t̄)`` pass ``c_0 = a sin(omega t̄_0)``, ``s_0 = -a cos(omega t̄_0)``.

    Returns ``Φ`` of shape (n_steps, 2n, 2n + 3): the state after k steps of ``dt`` (t̄
    units) is ``x_k = Φ[k - 1] @ [x_0; u; c_0; s_0]`` (exact, any dt; ``Φ[k-1][:, :2n]`` is
    ``Ad^k``): the top rows of the powers (:func:`step_powers`) of :func:`held_harmonic_step`.
    Cost: one matrix exponential of size 2n + 3 and about log2(n_steps) GEMMs.
    """
    dtv, om, bv = _held_arguments(system, dt, b, omega)
    ns = _check_steps(n_steps)
    with np.errstate(over="ignore", invalid="ignore"):
        powers = step_powers(sla.expm(_augmented_matrix(system, bv, om) * dtv), ns)
    if not np.all(np.isfinite(powers[-1])):
        fail("dt", "a step small enough for e^(A dt n_steps) not to overflow (growth rate "
             f"{growth_rate(system):.3g})", dtv)
    return np.ascontiguousarray(powers[:, : 2 * system.n, :])


def held_harmonic_step(system: ModalSystem, dt: float, b: ArrayLike,
                       omega: float) -> NDArray[np.float64]:
    """The (2n + 3, 2n + 3) step map E = expm(dt M) of the augmented state [x; u; c; s] of
    :func:`held_harmonic_operator` (its first row block is that operator for one step; the
    last three rows carry u and rotate (c, s) by omega dt)."""
    dtv, om, bv = _held_arguments(system, dt, b, omega)
    return np.asarray(sla.expm(_augmented_matrix(system, bv, om) * dtv))


def held_harmonic_step_knot(
    system: ModalSystem, d_a: ArrayLike, dt: float, b: ArrayLike, omega: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`held_harmonic_step` E (2n + 3, 2n + 3) and its derivative dE/dp (same shape)
    with respect to a parameter p of which ``d_a`` (2n, 2n) = ∂A/∂p (the load b and the
    harmonic do not depend on p, so the last three rows of dE/dp are zero): the knot data
    of :func:`hermite_operator`. One :func:`scipy.linalg.expm_frechet` (about three matrix
    exponentials of size 2n + 3). An overflow (a step far too long for a growing system)
    raises InvalidValueError naming dt."""
    dtv, om, bv = _held_arguments(system, dt, b, omega)
    m = 2 * system.n
    da = _real_array("d_a", d_a)
    _check_shape("d_a", da, (m, m))
    M = _augmented_matrix(system, bv, om)
    dM = np.zeros_like(M)
    dM[:m, :m] = da
    with np.errstate(over="ignore", invalid="ignore"):
        E, dE = sla.expm_frechet(M * dtv, dM * dtv)
    if not (np.all(np.isfinite(E)) and np.all(np.isfinite(dE))):
        fail("dt", "a step small enough for e^(A dt) not to overflow (growth rate "
             f"{growth_rate(system):.3g})", dtv)
    return np.asarray(E), np.asarray(dE)


def step_powers(E: NDArray[np.float64], n_steps: int) -> NDArray[np.float64]:
    """(n_steps, m, m) powers E^1 .. E^n_steps of a square E (m, m), by doubling:
    E^(i+k) = E^i E^k for the k powers known, one GEMM of the stacked (k m, m) block per
    doubling (about log2(n_steps) GEMMs). No check of E (the callers' own); an overflow
    gives inf or NaN entries."""
    m = E.shape[0]
    ns = _check_steps(n_steps)
    powers = np.empty((ns, m, m))
    powers[0] = E
    k = 1
    while k < ns:  # doubling: powers[i] = E^(i+1); E^(i+1) E^k = E^(i+1+k)
        j = min(k, ns - k)
        powers[k : k + j] = (powers[:j].reshape(j * m, m) @ powers[k - 1]).reshape(j, m, m)
        k += j
    return powers


def power_orbit(E: NDArray[np.float64], z: NDArray[np.float64],
                n_steps: int) -> NDArray[np.float64]:
    """(n_steps, m) orbit E z, E² z, .., E^n_steps z of z (m,) under a square E (m, m), by
    doubling: the orbit's first j vectors times (E^j)ᵀ are the next j, and E^j is squared
    (about log2(n_steps) products of each kind; no loop over the steps). The same vectors as
    ``step_powers(E, n) @ z`` up to round-off (the products are grouped differently)."""
    ns = _check_steps(n_steps)
    out = np.empty((ns, E.shape[0]))
    out[0] = E @ z
    p = E  # E^k
    k = 1
    while k < ns:
        j = min(k, ns - k)
        out[k : k + j] = out[:j] @ p.T  # E^(i+1+k) z = E^k (E^(i+1) z)
        k += j
        if k < ns:
            p = p @ p
    return out


def _augmented_matrix(system: ModalSystem, b: NDArray[np.float64],
                      omega: float) -> NDArray[np.float64]:
    """The (2n + 3)² generator of the state [x; u; c; s]: ẋ = A x + [0; b] (u + c), u held,
    (c, s) the harmonic cos/sin pair of frequency ``omega``
    (:func:`held_harmonic_operator`)."""
    n = system.n
    m = 2 * n
    M = np.zeros((m + 3, m + 3))
    M[:m, :m] = system.A
    M[n:m, m] = b
    M[n:m, m + 1] = b
    M[m + 1, m + 2] = -omega
    M[m + 2, m + 1] = omega
    return M


def hermite_operator(stack: ArrayLike, u: float, width: float) -> NDArray[np.float64]:
    """Cubic Hermite interpolant between two knots a < b = a + ``width`` at
    p = a + u·width (u in [0, 1]) of operators given at the knots with their derivatives.

    ``stack`` (4, ...): Φ(a), dΦ/dp(a), Φ(b), dΦ/dp(b). Returns an array of the trailing
    shape: h00 Φ(a) + h10 w Φ'(a) + h01 Φ(b) + h11 w Φ'(b) (one GEMV over the stack). Exact
    at the knots; the error is (p-a)²(p-b)² Φ⁗(ζ)/24 (see the module docstring)."""
    st = np.asarray(stack, dtype=np.float64)
    coef = hermite_coefficients(u, width)
    return np.asarray((coef @ st.reshape(4, -1)).reshape(st.shape[1:]))


def hermite_coefficients(u: float, width: float) -> NDArray[np.float64]:
    """(4,) weights of Φ(a), dΦ/dp(a), Φ(b), dΦ/dp(b) in the cubic Hermite interpolant at
    p = a + u·width (:func:`hermite_operator`): h00, width·h10, h01, width·h11."""
    return np.array(hermite_weights(u, width))


def hermite_weights(u: float, width: float) -> tuple[float, float, float, float]:
    """The weights of :func:`hermite_coefficients` as Python floats (no array: for a
    caller that writes them into its own work array once per time step)."""
    uu = float(u)
    u2, u3 = uu * uu, uu * uu * uu
    w = float(width)
    return (2.0 * u3 - 3.0 * u2 + 1.0, (u3 - 2.0 * u2 + uu) * w,
            -2.0 * u3 + 3.0 * u2, (u3 - u2) * w)
