"""Modal reduction of the aeroelastic equations (paper Eq. 7) to small dense systems.

A finite-element model (K, K_A, M, C), each (n_dof, n_dof) dense or sparse, is reduced on a
mass-normalised in-vacuo modal basis Φ (n_dof, n): K_r = ΦᵀKΦ, K_Ar = ΦᵀK_AΦ, M_r = ΦᵀMΦ = I
(:func:`modal_basis` then :func:`reduce`), or kept at full order (:func:`full_system`, for
small models and convergence checks).  The result, a :class:`ReducedSystem`, is what the
eigenanalyses of :mod:`.flutter` take.

The reduced system also carries its *standard form*: with M_r = L Lᵀ (Cholesky),
A(λ) = L⁻¹ (K_r + λ K_Ar) L⁻ᵀ = ``Ks + λ KAs``, so each λ of a search costs one small
nonsymmetric eigenvalue problem.

A basis of one damage state can be carried to a nearby one without a new eigensolution:
:func:`refine_basis` performs one step of subspace iteration with a Rayleigh-Ritz
projection (Bathe, *Finite Element Procedures*, 1996, Sec. 11.6).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

from ..checks import InvalidValueError, allowed_range, check_integer, fail

__all__ = [
    "Matrix",
    "ModalBasis",
    "ReducedSystem",
    "full_system",
    "modal_basis",
    "project",
    "reduce",
    "refine_basis",
]

#: a square matrix of the FE model, dense or sparse
Matrix: TypeAlias = "np.ndarray | sp.spmatrix | sp.sparray"


@dataclass(frozen=True, eq=False)
class ModalBasis:
    """In-vacuo modes of (K, M): K Φ = M Φ diag(kappa0), Φᵀ M Φ = I.

    Attributes: ``kappa0`` (n_modes,) ascending in-vacuo eigenvalues κ = (ω/ω0)²;
    ``Phi`` (n_dof, n_modes) mass-normalised mode shapes (sign: largest entry positive;
    a basis from :func:`refine_basis` holds Ritz approximations of the modes instead).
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


def _shown(A: object) -> object:
    """What a message shows of a matrix: a dense or sparse one as ``an array of shape
    (m, n)`` (a zero-stride stand-in of its shape, never its entries), anything else as is."""
    shape = getattr(A, "shape", None)
    if isinstance(A, np.ndarray) or not isinstance(shape, tuple):
        return A
    return np.broadcast_to(np.float64(0.0), shape)


def _check_square(key: str, A: Matrix, n: int | None = None) -> int:
    shape = getattr(A, "shape", None)
    if shape is None or len(shape) != 2 or shape[0] != shape[1]:
        fail(key, "a square matrix", _shown(A))
    if n is not None and shape[0] != n:
        fail(key, f"a square matrix of shape ({n}, {n})", _shown(A))
    return int(shape[0])


def _dense(A: Matrix | ArrayLike) -> np.ndarray:
    if sp.issparse(A):
        return np.asarray(sp.csr_array(A).toarray(), dtype=float)
    return np.array(A, dtype=float)


def project(A: Matrix, Phi: np.ndarray) -> np.ndarray:
    """Φᵀ A Φ for a dense or sparse A (n_dof, n_dof) and a basis Φ (n_dof, n): shape (n, n)."""
    return np.asarray(Phi.T @ np.asarray(A @ Phi))


def _sign_normalised(w: np.ndarray, V: np.ndarray, M: Matrix) -> ModalBasis:
    """Ascending, mass-normalised (Φᵀ M Φ = I), largest entry of each mode positive, frozen."""
    order = np.argsort(w)
    w, V = np.asarray(w[order], dtype=float), np.asarray(V[:, order], dtype=float)
    mass = np.einsum("ij,ij->j", V, np.asarray(M @ V))
    V = V / np.sqrt(mass)
    idx = np.argmax(np.abs(V), axis=0)
    V = V * np.sign(V[idx, np.arange(V.shape[1])])
    w.setflags(write=False)
    V.setflags(write=False)
    return ModalBasis(kappa0=w, Phi=V)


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
    n_modes = check_integer("n_modes", n_modes)
    if not 1 <= n_modes <= n:
        fail("n_modes", f"{allowed_range(1, n, what='an integer')} (at most the {n} dofs of K)",
             n_modes)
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
        # driver (gvx, scipy's default here) is far slower on these matrices.
        try:
            L = sla.cholesky(Md, lower=True)
        except np.linalg.LinAlgError as exc:
            raise InvalidValueError("M", "a symmetric positive definite matrix",
                                    _shown(M)) from exc
        A = sla.solve_triangular(L, sla.solve_triangular(L, Kd, lower=True).T, lower=True)
        w, Y = sla.eigh(0.5 * (A + A.T), subset_by_index=[0, n_modes - 1], driver="evr")
        V = sla.solve_triangular(L.T, Y, lower=False)
    return _sign_normalised(w, V, M)


def refine_basis(basis: ModalBasis, K: Matrix, M: Matrix) -> ModalBasis:
    """One step of subspace iteration from ``basis`` towards the lowest modes of (K, M).

    X = K⁻¹ M Φ (one sparse LU of K, K nonsingular), then the Rayleigh-Ritz problem of
    (XᵀKX, XᵀMX) gives the new basis X Y (Bathe 1996, Sec. 11.6).  Mode i of the result
    approaches the exact mode with the ratio κ_i / κ_(n+1) per step, so for the low modes of
    a basis much larger than the modes that matter one step carries the basis of one damage
    state to a nearby one almost as well as a new eigensolution, at the cost of one
    factorisation.  Shapes as in :func:`modal_basis`; same number of modes as ``basis``.
    """
    n = _check_square("K", K, basis.n_dof)
    _check_square("M", M, n)
    lu = spla.splu(sp.csc_matrix(K))
    X = lu.solve(np.asarray(M @ basis.Phi))
    Kx, Mx = project(K, X), project(M, X)
    w, Y = sla.eigh(0.5 * (Kx + Kx.T), 0.5 * (Mx + Mx.T))
    return _sign_normalised(w, X @ Y, M)


@dataclass(frozen=True, eq=False, init=False)
class ReducedSystem:
    """Small dense aeroelastic system (K + λ K_A) w = κ M w with damping matrix C.

    ``ReducedSystem(Kr, KAr, Mr, Cr=None, kappa0=None, basis=None)``; all matrices (n, n)
    float arrays, stored read-only:

    * ``Kr`` stiffness (symmetric), ``KAr`` aerodynamic stiffness, ``Mr`` mass (SPD),
      ``Cr`` aerodynamic damping (``None`` on input → Mr);
    * ``kappa0`` (n,) ascending in-vacuo eigenvalues of (Kr, Mr) (computed when not given);
    * ``basis`` the :class:`ModalBasis` it was projected on (``None`` for a full-order system);
    * ``damping_is_mass``: whether Cr = Mr (the κ-approach of Eq. 7 is then exact);
    * the standard form with Mr = L Lᵀ: ``Ks`` = L⁻¹ Kr L⁻ᵀ, ``KAs`` = L⁻¹ KAr L⁻ᵀ,
      ``Cs`` = L⁻¹ Cr L⁻ᵀ, and ``Vs`` the eigenvectors of Ks (in-vacuo modes in
      standard coordinates, columns in ascending order).
    """

    Kr: np.ndarray
    KAr: np.ndarray
    Mr: np.ndarray
    Cr: np.ndarray
    kappa0: np.ndarray
    basis: ModalBasis | None
    damping_is_mass: bool
    Ks: np.ndarray
    KAs: np.ndarray
    Cs: np.ndarray
    Vs: np.ndarray

    def __init__(
        self,
        Kr: ArrayLike,
        KAr: ArrayLike,
        Mr: ArrayLike,
        Cr: ArrayLike | None = None,
        kappa0: ArrayLike | None = None,
        basis: ModalBasis | None = None,
    ) -> None:
        set_ = object.__setattr__
        Kd, KAd, Md = _dense(Kr), _dense(KAr), _dense(Mr)
        n = _check_square("Kr", Kd)
        _check_square("KAr", KAd, n)
        _check_square("Mr", Md, n)
        for name, A in (("Kr", Kd), ("KAr", KAd), ("Mr", Md)):
            if not np.all(np.isfinite(A)):
                fail(name, "a matrix of finite numbers", A)
        scale_k = max(float(np.max(np.abs(Kd))), 1e-300)
        scale_m = max(float(np.max(np.abs(Md))), 1e-300)
        if np.max(np.abs(Kd - Kd.T)) > 1e-8 * scale_k:
            fail("Kr", "a symmetric matrix", Kd)
        if np.max(np.abs(Md - Md.T)) > 1e-8 * scale_m:
            fail("Mr", "a symmetric positive definite matrix", Md)
        Kd = 0.5 * (Kd + Kd.T)
        Md = 0.5 * (Md + Md.T)
        if Cr is None:
            Cd = Md.copy()
            is_mass = True
        else:
            Cd = _dense(Cr)
            _check_square("Cr", Cd, n)
            is_mass = bool(np.max(np.abs(Cd - Md)) <= 1e-12 * scale_m)
            if is_mass:
                Cd = Md.copy()
        Ks, KAs, Cs = _standard_form(Kd, KAd, Md, Cd, is_mass)
        Ks = 0.5 * (Ks + Ks.T)
        w, V = sla.eigh(Ks)
        if kappa0 is None:
            k0 = w
        else:
            k0 = np.sort(np.asarray(kappa0, dtype=float).ravel())
            if k0.shape != (n,):
                fail("kappa0", f"an array of {n} numbers", k0)
        for name, A in (("Kr", Kd), ("KAr", KAd), ("Mr", Md), ("Cr", Cd), ("kappa0", k0),
                        ("Ks", Ks), ("KAs", KAs), ("Cs", Cs), ("Vs", V)):
            A = np.asfortranarray(A) if A.ndim == 2 else A
            A.setflags(write=False)
            set_(self, name, A)
        set_(self, "basis", basis)
        set_(self, "damping_is_mass", is_mass)

    @property
    def n(self) -> int:
        """Number of (reduced) degrees of freedom."""
        return int(self.Kr.shape[0])

    def with_damping(self, Cr: ArrayLike) -> ReducedSystem:
        """Same system with another aerodynamic damping matrix (reduced coordinates)."""
        return ReducedSystem(self.Kr, self.KAr, self.Mr, np.asarray(Cr), None, self.basis)


def _standard_form(K: np.ndarray, KA: np.ndarray, M: np.ndarray, C: np.ndarray,
                   is_mass: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L⁻¹ K L⁻ᵀ, L⁻¹ K_A L⁻ᵀ, L⁻¹ C L⁻ᵀ) with M = L Lᵀ (copies when M = I)."""
    n = K.shape[0]
    eye = np.eye(n)
    if np.max(np.abs(M - eye)) <= 1e-12:
        return K.copy(), KA.copy(), C.copy()
    try:
        L = sla.cholesky(M, lower=True)
    except np.linalg.LinAlgError as exc:
        raise InvalidValueError("Mr", "a symmetric positive definite matrix", M) from exc
    Linv = sla.solve_triangular(L, eye, lower=True)
    Cs = eye.copy() if is_mass else Linv @ C @ Linv.T
    return Linv @ K @ Linv.T, Linv @ KA @ Linv.T, Cs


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
    Kr = project(K, Phi)
    Mr = project(M, Phi)
    Mr = 0.5 * (Mr + Mr.T)
    if np.max(np.abs(Mr - np.eye(basis.n_modes))) <= 1e-10:
        Mr = np.eye(basis.n_modes)
    Cr = None
    if C is not None:
        _check_square("C", C, n)
        Cr = project(C, Phi)
    return ReducedSystem(Kr, project(KA, Phi), Mr, Cr, None, basis)


def full_system(K: Matrix, KA: Matrix, M: Matrix, C: Matrix | None = None) -> ReducedSystem:
    """Full-order (unreduced) system, densified: for small models and convergence checks."""
    return ReducedSystem(_dense(K), _dense(KA), _dense(M), None if C is None else _dense(C))
