"""Aeroelastic eigenanalysis of the nondimensional plate equations (paper Eqs. 3 and 7-13).

Equations and sign conventions
------------------------------
The nondimensional equations of motion (Eq. 3), written with the physical time t, are::

    (1/ω0²) M Ẅ + (ḡ/ω0) C Ẇ + (K + λ K_A) W = G

with K = K̄_S (symmetric), K_A = K̄_A = ∫ Nᵀ ∂N/∂x̄ dĀ (flow along +x̄, not symmetric),
M = M̄ (unit mass per area, SPD) and C = C̄_A = ∫ Nᵀ N dĀ (= M for uniform mass).  λ = λ̄ and
ḡ are defined in :mod:`aerodamage.aero` (Eqs. 5-6).  With W = w e^{s t} and s̄ = s/ω0::

    (s̄² M + ḡ s̄ C + K + λ K_A) w = 0.                                           (*)

For C = M this is Eq. 7, (K + λ K_A) w = κ M w, with κ = -s̄² - ḡ s̄ (Eq. 8); each κ gives the
two roots s̄ = (-ḡ ± sqrt(ḡ² - 4κ))/2.  A root is neutral (s̄ = iω̄, ω̄ = ω/ω0 > 0) when
κ = ω̄² - i ḡ ω̄ (Eq. 9), i.e. κ_R = ω̄² (Eq. 10) and |κ_I| = ḡ ω̄, so ω = ω0 |κ_I| / ḡ (the
printed Eq. 11 "ω = ω0 ḡ κ_I" is a misprint) and ḡ = |κ_I| / sqrt(κ_R) (Eq. 12).  Reported
complex κ follow Eq. 9: Im κ <= 0 for the root with ω̄ > 0 (the conjugate κ belongs to the
conjugate root).

Stability: for a given κ the larger root has Re s̄ > 0 exactly when the *flutter margin*

    m(κ; ḡ) = κ_I² - ḡ² κ_R

is positive (this covers κ_R <= 0 too: a real κ < 0 is static divergence, s̄ > 0 real).  Proof:
max Re s̄ = (-ḡ + Re sqrt(z))/2 with z = ḡ² - 4κ, and Re sqrt(z) > ḡ ⇔ |z| > ḡ² + 4κ_R, which
holds when ḡ² + 4κ_R < 0 and otherwise, squared, ⇔ 16 κ_I² > 16 ḡ² κ_R.  With
ḡ² = λ μ/M (Eq. 6 for M ≫ 1; the exact Eq. 6 value ḡ²/λ is :func:`aerodamage.aero.damping_factor`)
the flutter boundary m = 0 reads λ μ/M = κ_I(λ)² / κ_R(λ): Eq. 13 is an implicit equation in λ,
solved here by bracketing and root finding.  Below the first coalescence (and divergence) all
low κ are real and positive, so m < 0 and λ_FL >= λ_CR; λ_FL → λ_CR as μ/M → 0.

Definitions used in this module
-------------------------------
* λ_CR (:func:`critical_lambda`): the smallest λ at which a low eigenvalue of Eq. 7 becomes
  complex, |Im κ| > 1e-6 |κ| (coalescence of two real κ), or a real κ crosses zero
  (divergence).  "Low" = |κ| at most the ``n_low``-th in-vacuo eigenvalue (all modes when the
  system has at most ``n_low`` of them); poorly resolved high modes are ignored
  (docs in FLUTTER_NOTES).
* λ_FL (:func:`flutter_lambda`): the smallest λ at which a low mode has Re s̄ = 0 with ḡ > 0.
* Flow direction: K_A as defined is for flow along +x̄ (leading edge at x̄ = 0); for the
  opposite flow direction pass -K_A.

Limitations of the searches (documented, tested where possible): λ is scanned upward in steps
of at most ``max_growth`` λ, shortened by predictions of the next event, so an instability
window narrower than a step that is not foreshadowed by approaching eigenvalues can be missed;
the relative test |Im κ| > 1e-6 |κ| detects a coalescence δλ ≈ (1e-6 κ)² / (d κ_I²/dλ) late
(negligible for physical modes, visible only for nearly degenerate, strongly coupled pairs).

Systems
-------
All analyses take a :class:`ReducedSystem` (small, dense): either the projection of a large FE
model on a mass-normalised in-vacuo modal basis (:func:`modal_basis` then :func:`reduce`), or
the full-order model itself (:func:`full_system`, for small models and convergence checks).
Internally the problem is transformed once to standard form with the Cholesky factor of the
mass matrix, M = L Lᵀ: A(λ) = L⁻¹ (K + λ K_A) L⁻ᵀ, so each λ costs one small nonsymmetric
``scipy.linalg.eigvals``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike
from scipy.optimize import brentq, linear_sum_assignment

from . import aero

__all__ = [
    "CriticalResult",
    "FlutterResult",
    "ModalBasis",
    "NoInstabilityError",
    "PhysicalFlutterPoint",
    "ReducedSystem",
    "critical_lambda",
    "eigenvalues",
    "flutter_lambda",
    "flutter_quadratic",
    "full_system",
    "modal_basis",
    "reduce",
    "root_locus",
    "to_physical",
]

Matrix = np.ndarray | sp.spmatrix | sp.sparray

#: default relative test for a complex eigenvalue, |Im κ| > IMAG_TOL |κ| (see FLUTTER_NOTES)
IMAG_TOL = 1e-6
#: default number of in-vacuo modes that bound the "low" part of the spectrum
N_LOW = 10
#: default upper end of the λ searches
LAM_MAX = 1e5


class NoInstabilityError(RuntimeError):
    """No coalescence, divergence or flutter was found for λ up to ``lam_max``."""

    def __init__(self, message: str, lam_max: float) -> None:
        super().__init__(message)
        self.lam_max = lam_max


# ----------------------------------------------------------------------------------------------
# systems
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ModalBasis:
    """In-vacuo modes of (K, M): K Φ = M Φ diag(kappa0), Φᵀ M Φ = I.

    Attributes: ``kappa0`` (n_modes,) ascending in-vacuo eigenvalues κ = (ω/ω0)²;
    ``Phi`` (n_dof, n_modes) mass-normalised mode shapes (sign: largest entry positive).
    """

    kappa0: np.ndarray
    Phi: np.ndarray

    @property
    def n_modes(self) -> int:
        return int(self.kappa0.shape[0])

    @property
    def n_dof(self) -> int:
        return int(self.Phi.shape[0])

    @property
    def omega_bar(self) -> np.ndarray:
        """In-vacuo frequencies ω/ω0 = sqrt(kappa0)."""
        return np.sqrt(np.maximum(self.kappa0, 0.0))


def _check_square(name: str, A: Matrix, n: int | None = None) -> int:
    shape = getattr(A, "shape", None)
    if shape is None or len(shape) != 2 or shape[0] != shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {shape}")
    if n is not None and shape[0] != n:
        raise ValueError(f"{name} has shape {shape}, expected ({n}, {n})")
    return int(shape[0])


def _dense(A: Matrix) -> np.ndarray:
    if sp.issparse(A):
        return np.asarray(A.toarray(), dtype=float)
    return np.array(A, dtype=float)


def _project(A: Matrix, Phi: np.ndarray) -> np.ndarray:
    """Φᵀ A Φ for dense or sparse A."""
    return Phi.T @ np.asarray(A @ Phi)


def modal_basis(
    K: Matrix,
    M: Matrix,
    n_modes: int,
    *,
    dense_max: int = 600,
    sigma: float = 0.0,
) -> ModalBasis:
    """Lowest ``n_modes`` in-vacuo modes of K φ = κ M φ (K symmetric, M SPD).

    Dense ``scipy.linalg.eigh`` (subset) when the model has at most ``dense_max`` dofs or is
    dense; sparse shift-invert ``eigsh`` about ``sigma`` (K must be nonsingular for the default
    0) otherwise.  Shapes: K, M (n_dof, n_dof) → kappa0 (n_modes,), Phi (n_dof, n_modes).
    """
    n = _check_square("K", K)
    _check_square("M", M, n)
    n_modes = int(n_modes)
    if not 1 <= n_modes <= n:
        raise ValueError(f"n_modes = {n_modes} is out of range: 1 <= n_modes <= n_dof = {n}")
    use_sparse = sp.issparse(K) and n > dense_max and n_modes < n - 1
    if use_sparse:
        v0 = np.random.default_rng(12345).standard_normal(n)
        w, V = spla.eigsh(
            sp.csc_matrix(K), k=n_modes, M=sp.csc_matrix(M), sigma=sigma, which="LM", v0=v0
        )
    else:
        Kd, Md = _dense(K), _dense(M)
        Kd = 0.5 * (Kd + Kd.T)
        Md = 0.5 * (Md + Md.T)
        # Standard form with M = L Lᵀ and the MRRR driver: LAPACK's generalised subset
        # driver (gvx, scipy's default here) is ~100x slower on these matrices.
        try:
            L = sla.cholesky(Md, lower=True)
        except np.linalg.LinAlgError as exc:
            raise ValueError("M must be symmetric positive definite") from exc
        A = sla.solve_triangular(L, sla.solve_triangular(L, Kd, lower=True).T, lower=True)
        w, Y = sla.eigh(0.5 * (A + A.T), subset_by_index=[0, n_modes - 1], driver="evr")
        V = sla.solve_triangular(L.T, Y, lower=False)
    order = np.argsort(w)
    w, V = np.asarray(w[order], dtype=float), np.asarray(V[:, order], dtype=float)
    # mass-normalise (eigsh does not guarantee it) and fix the sign
    mass = np.einsum("ij,ij->j", V, np.asarray(M @ V))
    V = V / np.sqrt(mass)
    idx = np.argmax(np.abs(V), axis=0)
    V = V * np.sign(V[idx, np.arange(V.shape[1])])
    w.setflags(write=False)
    V.setflags(write=False)
    return ModalBasis(kappa0=w, Phi=V)


@dataclass(frozen=True, eq=False)
class ReducedSystem:
    """Small dense aeroelastic system (K + λ K_A) w = κ M w with damping matrix C.

    Attributes (all (n, n) float arrays): ``Kr`` stiffness (symmetric), ``KAr`` aerodynamic
    stiffness, ``Mr`` mass (SPD), ``Cr`` aerodynamic damping (``None`` on input → Mr);
    ``kappa0`` (n,) ascending in-vacuo eigenvalues of (Kr, Mr) (computed when not given);
    ``basis`` the :class:`ModalBasis` it was projected on (``None`` for a full-order system).
    ``damping_is_mass`` tells whether Cr = Mr (the κ-approach of Eq. 7 is then exact).
    """

    Kr: np.ndarray
    KAr: np.ndarray
    Mr: np.ndarray
    Cr: np.ndarray | None = None
    kappa0: np.ndarray | None = None
    basis: ModalBasis | None = None
    damping_is_mass: bool = field(init=False)
    _Ks: np.ndarray = field(init=False, repr=False)
    _KAs: np.ndarray = field(init=False, repr=False)
    _Cs: np.ndarray = field(init=False, repr=False)
    _V: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        n = _check_square("Kr", self.Kr)
        Kr = _dense(self.Kr)
        KAr = _dense(self.KAr)
        Mr = _dense(self.Mr)
        _check_square("KAr", KAr, n)
        _check_square("Mr", Mr, n)
        for name, A in (("Kr", Kr), ("KAr", KAr), ("Mr", Mr)):
            if not np.all(np.isfinite(A)):
                raise ValueError(f"{name} contains non-finite entries")
        scale_k = max(float(np.max(np.abs(Kr))), 1e-300)
        scale_m = max(float(np.max(np.abs(Mr))), 1e-300)
        if np.max(np.abs(Kr - Kr.T)) > 1e-8 * scale_k:
            raise ValueError("Kr must be symmetric")
        if np.max(np.abs(Mr - Mr.T)) > 1e-8 * scale_m:
            raise ValueError("Mr must be symmetric positive definite (it is not symmetric)")
        Kr = 0.5 * (Kr + Kr.T)
        Mr = 0.5 * (Mr + Mr.T)
        if self.Cr is None:
            Cr = Mr.copy()
            is_mass = True
        else:
            Cr = _dense(self.Cr)
            _check_square("Cr", Cr, n)
            is_mass = bool(np.max(np.abs(Cr - Mr)) <= 1e-12 * scale_m)
            if is_mass:
                Cr = Mr.copy()
        # standard form with M = L Lᵀ
        eye = np.eye(n)
        if np.max(np.abs(Mr - eye)) <= 1e-12:
            Ks, KAs, Cs = Kr.copy(), KAr.copy(), Cr.copy()
        else:
            try:
                L = sla.cholesky(Mr, lower=True)
            except np.linalg.LinAlgError as exc:
                raise ValueError("Mr must be symmetric positive definite") from exc
            Linv = sla.solve_triangular(L, eye, lower=True)
            Ks = Linv @ Kr @ Linv.T
            KAs = Linv @ KAr @ Linv.T
            Cs = eye.copy() if is_mass else Linv @ Cr @ Linv.T
        Ks = 0.5 * (Ks + Ks.T)
        w, V = sla.eigh(Ks)
        if self.kappa0 is None:
            kappa0 = w
        else:
            kappa0 = np.sort(np.asarray(self.kappa0, dtype=float).ravel())
            if kappa0.shape != (n,):
                raise ValueError(f"kappa0 must have shape ({n},), got {kappa0.shape}")
        for name, A in (
            ("Kr", Kr),
            ("KAr", KAr),
            ("Mr", Mr),
            ("Cr", Cr),
            ("kappa0", kappa0),
            ("_Ks", Ks),
            ("_KAs", KAs),
            ("_Cs", Cs),
            ("_V", V),
        ):
            A = np.asfortranarray(A) if A.ndim == 2 else A
            A.setflags(write=False)
            set_(self, name, A)
        set_(self, "damping_is_mass", is_mass)

    @property
    def n(self) -> int:
        """Number of (reduced) degrees of freedom."""
        return int(self.Kr.shape[0])

    def with_damping(self, Cr: ArrayLike) -> ReducedSystem:
        """Same system with another aerodynamic damping matrix (reduced coordinates)."""
        return ReducedSystem(self.Kr, self.KAr, self.Mr, np.asarray(Cr), None, self.basis)


def reduce(
    basis: ModalBasis,
    K: Matrix,
    KA: Matrix,
    M: Matrix,
    C: Matrix | None = None,
) -> ReducedSystem:
    """Project (K, K_A, M, C) on ``basis``: Kr = ΦᵀKΦ, KAr = ΦᵀK_AΦ, Mr = ΦᵀMΦ, Cr = ΦᵀCΦ.

    With the basis of the same K and M, Kr = diag(kappa0) and Mr = I (to solver accuracy; Mr is
    snapped to I when within 1e-10).  The basis may also come from another stiffness (e.g. the
    undamaged plate), then Kr is full.  ``C=None`` means C = M.  Full matrices (n_dof, n_dof),
    dense or sparse; result (n_modes, n_modes).
    """
    n = basis.n_dof
    for name, A in (("K", K), ("KA", KA), ("M", M)):
        _check_square(name, A, n)
    Phi = np.asarray(basis.Phi)
    Kr = _project(K, Phi)
    Mr = _project(M, Phi)
    Mr = 0.5 * (Mr + Mr.T)
    if np.max(np.abs(Mr - np.eye(basis.n_modes))) <= 1e-10:
        Mr = np.eye(basis.n_modes)
    Cr = None
    if C is not None:
        _check_square("C", C, n)
        Cr = _project(C, Phi)
    return ReducedSystem(Kr=Kr, KAr=_project(KA, Phi), Mr=Mr, Cr=Cr, basis=basis)


def full_system(K: Matrix, KA: Matrix, M: Matrix, C: Matrix | None = None) -> ReducedSystem:
    """Full-order (unreduced) system, densified: for small models and convergence checks."""
    return ReducedSystem(Kr=_dense(K), KAr=_dense(KA), Mr=_dense(M), Cr=None if C is None else C)


# ----------------------------------------------------------------------------------------------
# eigenvalues and root locus
# ----------------------------------------------------------------------------------------------


def _check_lam(lam: float, name: str = "lam") -> float:
    lam = float(lam)
    if not math.isfinite(lam):
        raise ValueError(f"{name} = {lam} is out of range: it must be finite")
    return lam


def _sort_kappa(k: np.ndarray) -> np.ndarray:
    return k[np.lexsort((k.imag, k.real))]


def _eigvals_std(sys: ReducedSystem, lam: float) -> np.ndarray:
    A = sys._Ks + lam * sys._KAs
    return sla.eigvals(A, overwrite_a=True, check_finite=False)


def eigenvalues(sys: ReducedSystem, lam: float) -> np.ndarray:
    """All complex eigenvalues κ of (Kr + λ KAr) v = κ Mr v (Eq. 7), sorted by real part.

    Returns shape (n,); conjugate pairs are ordered by imaginary part (negative first).
    """
    return _sort_kappa(_eigvals_std(sys, _check_lam(lam)))


def root_locus(sys: ReducedSystem, lambdas: ArrayLike) -> np.ndarray:
    """Eigenvalues κ of Eq. 7 along ``lambdas`` with mode tracking, shape (n_lam, n).

    Column j is one branch: at ``lambdas[0]`` the columns are sorted by real part, and from one
    λ to the next eigenvalues are matched by a linear assignment (Hungarian algorithm) whose
    cost combines the eigenvector overlap 1 - |v_iᴴ M v_j| (mass-normalised vectors, computed
    in standard form) with the distance to the linearly extrapolated eigenvalue.  Branches
    can therefore cross (modes that do not interact) and keep their identity through a
    coalescence (after which the pair is complex conjugate).  Use small steps near coalescence.
    """
    lams = np.asarray(lambdas, dtype=float).ravel()
    if lams.size == 0:
        raise ValueError("lambdas must contain at least one value")
    if not np.all(np.isfinite(lams)):
        raise ValueError("lambdas must be finite")
    n = sys.n
    out = np.empty((lams.size, n), dtype=complex)

    def eig(lam: float) -> tuple[np.ndarray, np.ndarray]:
        k, V = sla.eig(sys._Ks + lam * sys._KAs, check_finite=False)
        V = V / np.linalg.norm(V, axis=0)
        return k, V

    k, V = eig(lams[0])
    order = np.lexsort((k.imag, k.real))
    k_prev, V_prev = k[order], V[:, order]
    out[0] = k_prev
    k_prev2: np.ndarray | None = None
    for t in range(1, lams.size):
        k, V = eig(lams[t])
        if k_prev2 is None:
            pred = k_prev
            scale = 1e-2 * np.abs(k_prev)
        else:
            d_prev = lams[t - 1] - lams[t - 2]
            ratio = (lams[t] - lams[t - 1]) / d_prev if d_prev != 0 else 0.0
            step = k_prev - k_prev2
            pred = k_prev + ratio * step
            scale = np.abs(ratio * step)
        scale = np.maximum(scale, 1e-9 * np.maximum(np.abs(k_prev), 1e-300))
        overlap = np.abs(V_prev.conj().T @ V)
        dist = np.abs(pred[:, None] - k[None, :]) / scale[:, None]
        cost = (1.0 - overlap) + 0.1 * np.minimum(dist, 1e6)
        rows, cols = linear_sum_assignment(cost)
        perm = np.empty(n, dtype=int)
        perm[rows] = cols
        k_prev2 = k_prev
        k_prev, V_prev = k[perm], V[:, perm]
        out[t] = k_prev
    return out


# ----------------------------------------------------------------------------------------------
# search machinery
# ----------------------------------------------------------------------------------------------


def _low_threshold(sys: ReducedSystem, n_low: int) -> float:
    n_low = int(n_low)
    if n_low < 1:
        raise ValueError(f"n_low = {n_low} is out of range: n_low >= 1")
    if sys.n <= n_low:
        return math.inf
    return float(sys.kappa0[n_low - 1])


def _check_positive_definite(sys: ReducedSystem) -> None:
    if not sys.kappa0[0] > 0:
        raise ValueError(
            f"K is not positive definite on the free dofs (lowest in-vacuo kappa = "
            f"{sys.kappa0[0]:g}); apply the boundary conditions first"
        )


def _lambda_scale(sys: ReducedSystem, n_low: int) -> float:
    """Rough λ of the first instability from 2x2 modal estimates (only to size the first step).

    For each pair of low in-vacuo modes with coupling a_ij a_ji < 0, the 2x2 coalescence
    λ = |κ_i - κ_j| / (2 sqrt(-a_ij a_ji)); for a mode with a_ii < 0, the first-order
    divergence λ = κ_i / (-a_ii).
    """
    m = min(sys.n, max(int(n_low), 2))
    V = sys._V[:, :m]
    A = V.T @ sys._KAs @ V
    k = sys.kappa0[:m]
    est = math.inf
    for i in range(m):
        if A[i, i] < 0:
            est = min(est, k[i] / -A[i, i])
        for j in range(i + 1, m):
            c = A[i, j] * A[j, i]
            if c < 0:
                est = min(est, abs(k[j] - k[i]) / (2.0 * math.sqrt(-c)))
    if not math.isfinite(est) or est <= 0:
        amax = float(np.max(np.abs(A)))
        est = k[0] / amax if amax > 0 else math.inf
    return est


class _Search:
    """Eigenvalues of Eq. 7 restricted to the low spectrum, cached per λ, with event tests."""

    def __init__(self, sys: ReducedSystem, n_low: int, imag_tol: float) -> None:
        _check_positive_definite(sys)
        if not imag_tol > 0:
            raise ValueError(f"imag_tol = {imag_tol} is out of range: imag_tol > 0")
        self.sys = sys
        self.n_low = int(n_low)
        self.thr = _low_threshold(sys, n_low)
        self.imag_tol = float(imag_tol)
        self.cache: dict[float, np.ndarray] = {}
        self.n_eval = 0

    def kappa(self, lam: float) -> np.ndarray:
        """Low eigenvalues at λ, sorted by (real, imag)."""
        k = self.cache.get(lam)
        if k is None:
            k = _eigvals_std(self.sys, lam)
            self.n_eval += 1
            k = _sort_kappa(k[np.abs(k) <= self.thr])
            self.cache[lam] = k
        return k

    def split(self, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """(complex low eigenvalues, real parts of the real low eigenvalues, ascending)."""
        k = self.kappa(lam)
        cplx = np.abs(k.imag) > self.imag_tol * np.abs(k)
        return k[cplx], np.sort(k[~cplx].real)

    def event(self, lam: float) -> bool:
        cplx, real = self.split(lam)
        return cplx.size > 0 or bool(real.size and real[0] < 0)

    def event_functions(self, lam: float) -> np.ndarray:
        """Smooth functions that vanish at the next event: κ_min and squared adjacent gaps."""
        _, real = self.split(lam)
        return np.concatenate([real[:1], np.diff(real) ** 2])


def _predict_zero(xs: list[float], fs: list[np.ndarray]) -> float:
    """Earliest predicted zero beyond xs[-1] of the (positive) event functions.

    Per function: smallest root beyond xs[-1] of the quadratic through the last three points,
    else the secant zero of the last two when the function decreases.  Returns inf if none.
    """
    x1, x0 = xs[-1], xs[-2]
    m = min(fs[-1].size, fs[-2].size)
    if len(xs) >= 3:
        m = min(m, fs[-3].size)
    f1, f0 = fs[-1][:m], fs[-2][:m]
    if m == 0:
        return math.inf
    with np.errstate(all="ignore"):
        c1 = (f1 - f0) / (x1 - x0)
        t_sec = np.where((c1 < 0) & (f1 > 0), -f1 / c1, np.inf)
        t_quad = np.full(m, np.inf)
        if len(xs) >= 3:
            xm, fm = xs[-3], fs[-3][:m]
            c2 = (c1 - (f0 - fm) / (x0 - xm)) / (x1 - xm)
            A, B, C = c2, c1 + c2 * (x1 - x0), f1  # f(x1 + t) = A t² + B t + C
            sq = np.sqrt(np.where(B * B - 4 * A * C >= 0, B * B - 4 * A * C, np.nan))
            q = -0.5 * (B + np.copysign(sq, B))
            for t in (q / A, C / q):
                ok = np.isfinite(t) & (t > 0)
                t_quad = np.where(ok & (t < t_quad), t, t_quad)
        t = np.where(np.isfinite(t_quad), t_quad, t_sec)
    best = float(np.min(t))
    return x1 + best if math.isfinite(best) else math.inf


def _first_event_bracket(
    s: _Search, lam_max: float, lam_start: float | None, max_growth: float
) -> tuple[float, float]:
    """(lo, hi): no event at lo, an event (coalescence or divergence) at hi."""
    if s.event(0.0):
        raise ValueError("the system is already unstable at lam = 0 (check K)")
    lam_est = _lambda_scale(s.sys, s.n_low)
    h0 = min(0.5 * lam_est, 0.1 * lam_max) if math.isfinite(lam_est) else 0.01 * lam_max
    xs: list[float] = [0.0]
    fs: list[np.ndarray] = [s.event_functions(0.0)]
    lo = 0.0
    if lam_start is not None:
        lam_start = _check_lam(lam_start, "lam_start")
        if not 0.0 < lam_start < lam_max:
            raise ValueError(
                f"lam_start = {lam_start:g} is out of range: 0 < lam_start < lam_max = {lam_max:g}"
            )
        if s.event(lam_start):
            return 0.0, float(lam_start)
        lo = float(lam_start)
        xs.append(lo)
        fs.append(s.event_functions(lo))
        h0 = 0.05 * lo
    h = h0
    while True:
        lam = min(lo + h, lam_max)
        if s.event(lam):
            return float(lo), float(lam)
        if lam >= lam_max:
            raise NoInstabilityError(
                f"no coalescence or divergence of the low modes for lam <= lam_max = {lam_max:g}",
                lam_max,
            )
        xs.append(lam)
        fs.append(s.event_functions(lam))
        lo = lam
        h_max = max(max_growth * lam, h0)
        pred = _predict_zero(xs, fs)
        if math.isfinite(pred):
            h = min(h_max, max(1.02 * (pred - lam) + 1e-7 * lam, 1e-6 * lam))
        else:
            h = h_max


def _bisect_event(s: _Search, lo: float, hi: float, rtol: float) -> tuple[float, float]:
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if s.event(mid):
            hi = mid
        else:
            lo = mid
    return lo, hi


# ----------------------------------------------------------------------------------------------
# λ_CR
# ----------------------------------------------------------------------------------------------


def _branch_ids(sys: ReducedSystem, lams: list[float], values: np.ndarray) -> tuple[int, ...]:
    """In-vacuo mode indices of the eigenvalues ``values`` at lams[-1], by tracking the root
    locus through the points visited by the scan (:func:`root_locus`)."""
    last = root_locus(sys, lams)[-1]
    ids: list[int] = []
    for v in values:
        d = np.abs(last - v)
        d[ids] = np.inf
        ids.append(int(np.argmin(d)))
    return tuple(sorted(ids))


@dataclass(frozen=True)
class CriticalResult:
    """First instability of Eq. 7 (undamped, ḡ = 0).

    ``lam_cr`` midpoint of the final ``bracket`` (relative width <= rtol); ``kappa_cr`` real part
    of the coalescing pair (0 for divergence); ``modes`` the in-vacuo modes involved (0-based
    indices in ascending in-vacuo κ, identified by tracking the root locus through the scan
    points: two for a coalescence, one for divergence); ``kind``; ``n_eval`` number of
    eigenvalue evaluations (excluding the tracking).
    """

    lam_cr: float
    kappa_cr: float
    modes: tuple[int, ...]
    kind: Literal["coalescence", "divergence"]
    bracket: tuple[float, float]
    n_eval: int

    @property
    def omega_bar(self) -> float:
        """ω/ω0 = sqrt(κ_R) at coalescence (Eq. 10); 0 for divergence."""
        return math.sqrt(max(self.kappa_cr, 0.0))


def critical_lambda(
    sys: ReducedSystem,
    lam_max: float = LAM_MAX,
    rtol: float = 1e-4,
    n_low: int = N_LOW,
    *,
    imag_tol: float = IMAG_TOL,
    lam_start: float | None = None,
    max_growth: float = 0.5,
) -> CriticalResult:
    """λ_CR: first coalescence (|Im κ| > imag_tol |κ|) or divergence of the low modes of Eq. 7.

    λ is stepped upward from 0 (first step from 2x2 modal estimates, then steps limited to
    ``max_growth`` λ and shortened to land just past the predicted zero of the smooth event
    functions: the lowest real κ and the squared gaps between adjacent real κ, extrapolated by
    secant and quadratic fits).  The first step with an event gives a bracket, which is bisected
    on the event test to ``rtol`` relative.  ``lam_start`` (optional) is a λ believed to be below
    the event (e.g. the previous damage state's answer) where the scan starts if it is.

    Raises :class:`NoInstabilityError` when nothing happens up to ``lam_max``.
    """
    lam_max = _check_lam(lam_max, "lam_max")
    if lam_max <= 0:
        raise ValueError(f"lam_max = {lam_max} is out of range: lam_max > 0")
    if not 0 < rtol < 1:
        raise ValueError(f"rtol = {rtol} is out of range: 0 < rtol < 1")
    s = _Search(sys, n_low, imag_tol)
    lo, hi = _first_event_bracket(s, lam_max, lam_start, max_growth)
    lo, hi = _bisect_event(s, lo, hi, rtol)
    cplx, _ = s.split(hi)
    _, real_lo = s.split(lo)
    if cplx.size:
        j = int(np.argmax(np.abs(cplx.imag) / np.abs(cplx)))
        kappa_cr = float(cplx[j].real)
        if real_lo.size >= 2:
            mids = 0.5 * (real_lo[1:] + real_lo[:-1])
            i = int(np.argmin(np.abs(mids - kappa_cr)))
            modes = _branch_ids(sys, sorted(x for x in s.cache if x <= lo), real_lo[i : i + 2])
        else:
            modes = ()
        kind: Literal["coalescence", "divergence"] = "coalescence"
    else:
        kappa_cr, kind = 0.0, "divergence"
        modes = _branch_ids(sys, sorted(x for x in s.cache if x <= lo), real_lo[:1])
    return CriticalResult(
        lam_cr=float(0.5 * (lo + hi)),
        kappa_cr=kappa_cr,
        modes=modes,
        kind=kind,
        bracket=(float(lo), float(hi)),
        n_eval=s.n_eval,
    )


# ----------------------------------------------------------------------------------------------
# λ_FL
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlutterResult:
    """Flutter (or divergence) point with aerodynamic damping.

    ``lam_fl`` λ̄ at which the least-damped low root has Re s̄ = 0; ``kappa_fl`` its κ (Eq. 9
    convention, Im κ <= 0; for C ≠ M the value -s̄² - ḡ s̄); ``omega_bar`` ω/ω0 of the neutral
    root (sqrt(κ_R), 0 for divergence); ``g_bar`` ḡ at λ_FL; ``s_bar`` the neutral root
    (≈ i ω̄); ``mu_over_mach`` ḡ²/λ when given as a number; ``kind``; ``method`` "kappa"
    (Eq. 7/13) or "state-space" (quadratic eigenproblem); ``event_bracket`` bracket of the
    first undamped event (κ method only); ``n_eval`` eigenvalue evaluations.
    """

    lam_fl: float
    kappa_fl: complex
    omega_bar: float
    g_bar: float
    s_bar: complex
    mu_over_mach: float | None
    kind: Literal["flutter", "divergence"]
    method: Literal["kappa", "state-space"]
    event_bracket: tuple[float, float] | None
    n_eval: int


def _margins(k: np.ndarray, g2: float) -> np.ndarray:
    """Flutter margins κ_I² - ḡ² κ_R (> 0: unstable)."""
    return k.imag**2 - g2 * k.real


def _check_mu(mu_over_mach: float) -> float:
    mu = float(mu_over_mach)
    if not (math.isfinite(mu) and mu >= 0):
        raise ValueError(f"mu_over_mach = {mu_over_mach} is out of range: mu_over_mach >= 0")
    return mu


def flutter_lambda(
    sys: ReducedSystem,
    mu_over_mach: float,
    *,
    lam_max: float = LAM_MAX,
    rtol: float = 1e-8,
    n_low: int = N_LOW,
    imag_tol: float = IMAG_TOL,
    lam_start: float | None = None,
    max_growth: float = 0.5,
    method: Literal["auto", "kappa", "state-space"] = "auto",
) -> FlutterResult:
    """λ_FL: smallest λ where a low mode loses its damping, with ḡ² = λ · ``mu_over_mach``.

    ``mu_over_mach`` is μ/M (Eq. 6 for M ≫ 1, as in Eq. 13) or, for the exact Eq. 6, the value of
    :func:`aerodamage.aero.damping_factor`.  κ method (C = M): solve Eq. 7 and find the root of
    F(λ) = max over low κ of (κ_I² - ḡ² κ_R) -- zero exactly where max Re s̄ = 0 with
    s̄ = (-ḡ ± sqrt(ḡ² - 4κ))/2, i.e. the implicit Eq. 13 λ = (M/μ) κ_I²/κ_R.

    Search: F < 0 below the first undamped event, so λ_CR is bracketed first (as in
    :func:`critical_lambda`, without bisection); from there λ marches upward (steps <=
    ``max_growth`` λ) with secant predictions on the margin of the critical pair, continued
    analytically through the coalescence as -(Δκ/2)² - ḡ² κ_mean so that it is smooth; the
    final bracket (narrowed to 2 %) is solved by ``brentq`` on that smooth margin to ``rtol``
    (``brentq`` on F itself if that fails or if F is not negative just below the root).  A
    divergence (real κ through 0) before any flutter gives λ_FL = λ_div.  Each step is one
    ``eigvals`` of an (n, n) matrix, cached; typically 10-15 of them in all.
    ``lam_start`` as in :func:`critical_lambda`.  ``method="auto"`` uses
    :func:`flutter_quadratic` when C ≠ M.  μ/M = 0 returns λ_CR.

    Raises :class:`NoInstabilityError` when nothing is found up to ``lam_max``.
    """
    mu = _check_mu(mu_over_mach)
    if method not in ("auto", "kappa", "state-space"):
        raise ValueError(f"method = {method!r} is not one of 'auto', 'kappa', 'state-space'")
    if method == "state-space" or (method == "auto" and not sys.damping_is_mass):
        return flutter_quadratic(sys, mu, lam_max=lam_max, rtol=rtol, n_low=n_low)
    if not sys.damping_is_mass:
        raise ValueError("method='kappa' needs C = M; use flutter_quadratic for C != M")
    lam_max = _check_lam(lam_max, "lam_max")
    if lam_max <= 0:
        raise ValueError(f"lam_max = {lam_max} is out of range: lam_max > 0")
    if not 0 < rtol < 1:
        raise ValueError(f"rtol = {rtol} is out of range: 0 < rtol < 1")

    if mu == 0.0:
        cr = critical_lambda(
            sys,
            lam_max,
            rtol,
            n_low,
            imag_tol=imag_tol,
            lam_start=lam_start,
            max_growth=max_growth,
        )
        kind0: Literal["flutter", "divergence"] = (
            "flutter" if cr.kind == "coalescence" else "divergence"
        )
        return FlutterResult(
            lam_fl=cr.lam_cr,
            kappa_fl=complex(cr.kappa_cr, 0.0),
            omega_bar=cr.omega_bar,
            g_bar=0.0,
            s_bar=complex(0.0, cr.omega_bar),
            mu_over_mach=0.0,
            kind=kind0,
            method="kappa",
            event_bracket=cr.bracket,
            n_eval=cr.n_eval,
        )

    s = _Search(sys, n_low, imag_tol)
    lo, hi = _first_event_bracket(s, lam_max, lam_start, max_growth)
    bracket = (float(lo), float(hi))
    while lo == 0.0:  # F(0) = 0: need a strictly stable lower end
        mid = 0.5 * hi
        if s.event(mid):
            hi = mid
        else:
            lo = mid

    def F(lam: float) -> float:
        """max over low κ of the flutter margin κ_I² - ḡ² κ_R (> 0: unstable)."""
        k = s.kappa(lam)
        if k.size == 0:
            return -mu * lam * s.thr
        return float(np.max(_margins(k, mu * lam)))

    def critical_term(lam: float) -> tuple[bool, float]:
        """(is complex, κ_R) of the eigenvalue with the largest margin at λ."""
        k = s.kappa(lam)
        j = int(np.argmax(_margins(k, mu * lam)))
        return bool(abs(k[j].imag) > imag_tol * abs(k[j])), float(k[j].real)

    def P(lam: float, target: float) -> float:
        """Smooth margin of the pair whose (mean) κ_R is nearest ``target``.

        Complex pair: κ_I² - ḡ² κ_R; real pair before it coalesces: -(Δκ/2)² - ḡ² mean, the
        analytic continuation through the coalescence (κ_I² ↔ -(Δκ/2)²).
        """
        cplx, real = s.split(lam)
        g2 = mu * lam
        best, dist = -g2 * target, math.inf
        if cplx.size:
            i = int(np.argmin(np.abs(cplx.real - target)))
            dist = abs(cplx[i].real - target)
            best = float(cplx[i].imag ** 2 - g2 * cplx[i].real)
        if real.size >= 2:
            means = 0.5 * (real[1:] + real[:-1])
            i = int(np.argmin(np.abs(means - target)))
            if abs(means[i] - target) < dist:
                best = float(-((0.5 * (real[i + 1] - real[i])) ** 2) - g2 * means[i])
        return best

    def neg_kappa_min(lam: float) -> float:
        """-(lowest real κ): crosses zero upward at divergence."""
        _, real = s.split(lam)
        return -float(real[0]) if real.size else 1.0

    a, b = lo, hi
    fb = F(b)
    while fb < 0:
        if b >= lam_max:
            raise NoInstabilityError(
                f"no flutter for lam <= lam_max = {lam_max:g} (mu_over_mach = {mu:g})", lam_max
            )
        is_c, target = critical_term(b)
        pred = math.inf
        if is_c:
            pa, pb = P(a, target), P(b, target)
            if pb > pa:
                pred = b - pb * (b - a) / (pb - pa)
        h_max = max_growth * b
        h = min(h_max, max(1.05 * (pred - b), 1e-4 * b)) if math.isfinite(pred) else h_max
        a, b = b, min(b + h, lam_max)
        fb = F(b)

    # F(a) < 0 <= F(b): solve on the smooth function of the term that crosses at b, then check
    # that nothing crossed earlier (else fall back to the max-margin function itself).
    xtol = 1e-14 * b
    rt = max(rtol, 1e-15)
    while b - a > 0.02 * b:  # narrow the bracket so that the pair is identified reliably
        mid = 0.5 * (a + b)
        if F(mid) >= 0:
            b = mid
        else:
            a = mid
    is_c, target = critical_term(b)

    def pair(lam: float) -> float:
        return P(lam, target)

    # flutter: the critical pair's smooth margin; divergence: the lowest real κ crosses zero
    g: Callable[[float], float] = pair if is_c else neg_kappa_min
    lam_fl = math.nan
    if g(a) < 0 <= g(b):
        try:
            lam_fl = float(brentq(g, a, b, xtol=xtol, rtol=rt, maxiter=40))
        except RuntimeError:
            lam_fl = math.nan
    if math.isnan(lam_fl) or F(lam_fl * (1 - 4 * rt) - 2 * xtol) >= 0:
        lam_fl = float(brentq(F, a, b, xtol=xtol, rtol=rt))
    k = s.kappa(lam_fl)
    g2 = mu * lam_fl
    j = int(np.argmax(_margins(k, g2)))
    kap = complex(k[j].real, -abs(k[j].imag))
    gb = math.sqrt(g2)
    root = complex((-gb + np.sqrt(complex(gb * gb - 4 * kap))) / 2)
    # divergence: the critical κ is real and (numerically) zero; a real κ_R > 0 at the root only
    # happens when λ_FL coincides with a coalescence (μ/M → 0), which is flutter.
    if abs(k[j].imag) <= imag_tol * abs(k[j]) and k[j].real <= 1e-3 * sys.kappa0[0]:
        kind: Literal["flutter", "divergence"] = "divergence"
        omega_bar = 0.0
    else:
        kind = "flutter"
        omega_bar = math.sqrt(max(kap.real, 0.0))
    return FlutterResult(
        lam_fl=lam_fl,
        kappa_fl=kap,
        omega_bar=omega_bar,
        g_bar=gb,
        s_bar=root,
        mu_over_mach=mu,
        kind=kind,
        method="kappa",
        event_bracket=bracket,
        n_eval=s.n_eval,
    )


def flutter_quadratic(
    sys: ReducedSystem,
    g_of_lambda: Callable[[float], float] | float,
    *,
    lam_max: float = LAM_MAX,
    rtol: float = 1e-6,
    n_low: int = N_LOW,
    rel_step: float = 0.02,
    lam_min: float | None = None,
) -> FlutterResult:
    """λ_FL from the quadratic eigenproblem (*) (s̄² M + ḡ s̄ C + K + λ K_A) w = 0 (any C).

    First-order form in the mass-normalised coordinates u = Lᵀ w:
    ``[[0, I], [-(Ks + λ KAs), -ḡ Cs]]`` with eigenvalues s̄ (2n of them).  ``g_of_lambda`` is
    ḡ(λ) as a callable, or a number μ/M meaning ḡ = sqrt(λ μ/M).  Low roots are those whose
    κ = -s̄² - ḡ s̄ (exact Eq. 8 for C = M) satisfies |κ| <= the ``n_low``-th in-vacuo eigenvalue.
    λ is scanned geometrically (factor 1 + ``rel_step``) from ``lam_min`` (default 1e-3 times a
    2x2 modal estimate of λ_CR) for the first λ with max Re s̄ >= 0, then ``brentq`` to ``rtol``.
    Independent of the κ method (no assumption λ_FL >= λ_CR), so it also covers
    damping-induced instabilities when C ≠ M.
    """
    if callable(g_of_lambda):
        g_fun = g_of_lambda
        mu: float | None = None
    else:
        mu = _check_mu(float(g_of_lambda))
        mu_ = mu

        def g_fun(lam: float) -> float:
            return math.sqrt(mu_ * lam)

    _check_positive_definite(sys)
    lam_max = _check_lam(lam_max, "lam_max")
    if lam_max <= 0:
        raise ValueError(f"lam_max = {lam_max} is out of range: lam_max > 0")
    if not 0 < rel_step < 1:
        raise ValueError(f"rel_step = {rel_step} is out of range: 0 < rel_step < 1")
    n = sys.n
    thr = _low_threshold(sys, n_low)
    eye, zero = np.eye(n), np.zeros((n, n))
    n_eval = 0
    scale = math.sqrt(sys.kappa0[min(n, max(int(n_low), 1)) - 1])
    tol = 1e-10 * scale

    def roots(lam: float) -> tuple[np.ndarray, float]:
        nonlocal n_eval
        gb = float(g_fun(lam))
        A = np.block([[zero, eye], [-(sys._Ks + lam * sys._KAs), -gb * sys._Cs]])
        sv = sla.eigvals(A, overwrite_a=True, check_finite=False)
        n_eval += 1
        kap = -(sv**2) - gb * sv
        return sv[np.abs(kap) <= thr], gb

    def G(lam: float) -> float:
        sv, _ = roots(lam)
        return float(np.max(sv.real)) - tol if sv.size else -tol

    if lam_min is None:
        est = _lambda_scale(sys, n_low)
        lam_min = 1e-3 * est if math.isfinite(est) else 1e-6 * lam_max
    lam = float(lam_min)
    if not 0 < lam < lam_max:
        raise ValueError(f"lam_min = {lam_min} is out of range: 0 < lam_min < lam_max")
    prev: float | None = None
    while True:
        if G(lam) >= 0:
            break
        if lam >= lam_max:
            raise NoInstabilityError(f"no flutter for lam <= lam_max = {lam_max:g}", lam_max)
        prev = lam
        lam = min(lam * (1.0 + rel_step), lam_max)
    if prev is None:
        raise ValueError(f"the system is already unstable at lam_min = {lam_min:g}")
    lam_fl = float(brentq(G, prev, lam, xtol=1e-14 * lam, rtol=max(rtol, 1e-15)))
    sv, gb = roots(lam_fl)
    sv = sv[sv.imag >= 0] if np.any(sv.imag >= 0) else sv
    root = complex(sv[np.argmax(sv.real)])
    kap = -(root**2) - gb * root
    real_root = abs(root.imag) <= 1e-6 * max(abs(root), 1e-300) or abs(root) <= 1e-6 * scale
    kind: Literal["flutter", "divergence"] = "divergence" if real_root else "flutter"
    return FlutterResult(
        lam_fl=lam_fl,
        kappa_fl=complex(kap.real, -abs(kap.imag)),
        omega_bar=0.0 if real_root else abs(root.imag),
        g_bar=gb,
        s_bar=root,
        mu_over_mach=mu,
        kind=kind,
        method="state-space",
        event_bracket=None,
        n_eval=n_eval,
    )


# ----------------------------------------------------------------------------------------------
# physical output
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhysicalFlutterPoint:
    """Flutter point in SI units: ``q`` [Pa], ``frequency`` [Hz], ``omega`` and ``omega0``
    [rad/s]."""

    q: float
    frequency: float
    omega: float
    omega0: float


def to_physical(
    lam: float,
    kappa_or_omega_bar: complex | float,
    mach: float,
    a: float,
    D_R: float,
    rho: float,
    h: float,
    *,
    is_kappa: bool | None = None,
) -> PhysicalFlutterPoint:
    """Dynamic pressure [Pa] and frequency [Hz] of a nondimensional flutter point.

    q = λ̄ β D_R / (2 a³) (:func:`aerodamage.aero.dynamic_pressure`); f = ω0 ω̄ / (2π) with
    ω0 = sqrt(D_R/(ρ h a⁴)).  ``kappa_or_omega_bar``: a complex value is taken as κ (ω̄ =
    sqrt(κ_R), Eq. 10), a real value as ω̄ -- override with ``is_kappa`` (True: real κ_R).
    """
    q = float(aero.dynamic_pressure(lam, mach, a, D_R))
    w0 = float(aero.omega0(D_R, rho, h, a))
    if is_kappa is None:
        is_kappa = isinstance(kappa_or_omega_bar, complex) or np.iscomplexobj(kappa_or_omega_bar)
    if is_kappa:
        kr = float(np.real(kappa_or_omega_bar))
        if kr < 0:
            raise ValueError(f"kappa = {kappa_or_omega_bar} is out of range: Re(kappa) >= 0")
        omega_bar = math.sqrt(kr)
    else:
        omega_bar = float(kappa_or_omega_bar)
        if not (math.isfinite(omega_bar) and omega_bar >= 0):
            raise ValueError(f"omega_bar = {omega_bar} is out of range: omega_bar >= 0")
    omega = w0 * omega_bar
    return PhysicalFlutterPoint(q=q, frequency=omega / (2 * math.pi), omega=omega, omega0=w0)
