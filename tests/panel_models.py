"""Small aeroelastic test models with closed-form properties, shared by the flutter and modal
tests (tests/test_flutter.py, tests/test_modal.py).

Exact-mode Galerkin models of the 2-D simply supported panel (beam-plate) on
x ∈ [0, 1] with D̄ = 1 and unit mass per length, in the nondimensional form of Eq. 7:
w = Σ q_i sin(iπx),

    K_ij  = ∫ φ_i'' φ_j'' dx = (iπ)⁴/2 δ_ij,      M_ij = ∫ φ_i φ_j dx = δ_ij / 2,
    KA_ij = ∫ φ_i φ_j' dx = ∫₀¹ sin(iπx) jπ cos(jπx) dx = 2ij/(i² - j²) if i + j is odd, else 0

(from sin A cos B = [sin(A+B) + sin(A-B)]/2 and ∫₀¹ sin(nπx) dx = (1 - (-1)ⁿ)/(nπ)).

Two-mode closed forms: det[K + λKA - κM] = 0 ⇔ (π⁴ - κ)(16π⁴ - κ) + (8λ/3)² = 0, so
κ = 17π⁴/2 ± sqrt((15π⁴/2)² - (8λ/3)²): coalescence at λ_cr = 45π⁴/16 ≈ 273.96 with
κ_cr = 17π⁴/2 ≈ 828.0.  (The two-mode Galerkin value is thus 274, not 343; the published
converged value λ_cr = 343.36 -- Dowell, "Aeroelasticity of Plates and Shells", 1975; Hedgepeth
1957 -- needs about six modes.)  Beyond coalescence κ_R = 17π⁴/2 and κ_I² = (8λ/3)² - (15π⁴/2)²,
so Eq. 13, λ μ/M = κ_I²/κ_R, is a quadratic in λ with the positive root
λ_FL = [m κ_R + sqrt(m² κ_R² + 4 c d²)] / (2c), m = μ/M, c = 64/9, d = 15π⁴/2.

Also: the same panel in banded non-modal coordinates, the exact-mode simply supported plate,
and an independent cubic Hermite beam finite-element model.
"""

import math

import numpy as np
import scipy.sparse as sp

PI4 = math.pi**4
LAM_CR_PUBLISHED = 343.36  # 2-D simply supported panel, converged (Dowell 1975)


def ss_panel(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact-mode Galerkin (K, KA, M) of the simply supported 2-D panel with n modes."""
    i = np.arange(1, n + 1)
    K = np.diag((i * np.pi) ** 4 / 2)
    M = np.eye(n) / 2
    ii, jj = np.meshgrid(i, i, indexing="ij")
    odd = (ii + jj) % 2 == 1
    KA = np.zeros((n, n))
    KA[odd] = 2.0 * ii[odd] * jj[odd] / (ii[odd] ** 2 - jj[odd] ** 2)
    return K, KA, M


def transformed_panel(n: int, sparse: bool = False):
    """The same model in non-modal coordinates q = T x (T banded): same eigenvalues."""
    K, KA, M = ss_panel(n)
    T = sp.eye(n, format="csr") + 0.3 * sp.eye(n, k=1, format="csr") - 0.2 * sp.eye(n, k=2)
    mats = [T.T @ sp.csr_matrix(A) @ T for A in (K, KA, M)]
    if sparse:
        return tuple(sp.csr_matrix(A) for A in mats)
    return tuple(A.toarray() for A in mats)


def ss_plate(mx: int, ny: int, b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Exact-mode Galerkin of the simply supported a x b plate (a = 1 along the flow), modes
    sin(mπx) sin(nπy/b): K = π⁴(m² + (n/b)²)² b/4, M = b/4, KA couples equal n only."""
    idx = [(m, n) for n in range(1, ny + 1) for m in range(1, mx + 1)]
    N = len(idx)
    K, KA, M = np.zeros((N, N)), np.zeros((N, N)), np.eye(N) * b / 4
    for r, (m, n) in enumerate(idx):
        K[r, r] = PI4 * (m**2 + (n / b) ** 2) ** 2 * b / 4
        for c, (p, q) in enumerate(idx):
            if q == n and (m + p) % 2 == 1:
                KA[r, c] = b / 2 * 2 * m * p / (m**2 - p**2)
    return K, KA, M, idx


def hermite_beam(ne: int, ei: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cubic Hermite beam FE on [0, 1] (dofs w, w' per node): K = ∫ EI N''ᵀN'', M = ∫NᵀN,
    KA = ∫Nᵀ N' (flow along +x), EI = ``ei`` per element (default 1).  A small independent
    full-order model with a full M."""
    h = 1.0 / ne
    ei = np.ones(ne) if ei is None else ei
    k = np.array(
        [[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
         [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]
    ) / h**3  # fmt: skip
    m = h / 420 * np.array(
        [[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
         [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]]
    )  # fmt: skip
    ka = np.array(
        [[-0.5, h / 10, 0.5, -h / 10], [-h / 10, 0, h / 10, -h * h / 60],
         [-0.5, -h / 10, 0.5, h / 10], [h / 10, h * h / 60, -h / 10, 0]]
    )  # fmt: skip
    n = 2 * (ne + 1)
    K, M, KA = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for e in range(ne):
        d = slice(2 * e, 2 * e + 4)
        K[d, d] += ei[e] * k
        M[d, d] += m
        KA[d, d] += ka
    return K, KA, M
