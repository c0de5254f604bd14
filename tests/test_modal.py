"""Tests of aerodamage.kernels.modal: in-vacuo modal bases (dense, sparse, carried over to a
nearby stiffness), modal reduction and the reduced system's standard form. Test models:
``tests/panel_models.py``."""

import numpy as np
import pytest
import scipy.sparse as sp
from panel_models import LAM_CR_PUBLISHED, hermite_beam, transformed_panel

from aerodamage.checks import InvalidValueError
from aerodamage.kernels import flutter as fl
from aerodamage.kernels import modal


def test_modal_basis_recovers_analytic_modes():
    K, KA, M = transformed_panel(20)
    basis = modal.modal_basis(K, M, 8)
    np.testing.assert_allclose(basis.kappa0, (np.arange(1, 9) * np.pi) ** 4, rtol=1e-9)
    np.testing.assert_allclose(basis.Phi.T @ M @ basis.Phi, np.eye(8), atol=1e-10)
    np.testing.assert_allclose(basis.omega_bar, (np.arange(1, 9) * np.pi) ** 2, rtol=1e-9)


def test_modal_reduction_converges_to_full_order():
    K, KA, M = transformed_panel(30)
    full = fl.critical_lambda(modal.full_system(K, KA, M), rtol=1e-6)
    assert full.lam_cr == pytest.approx(LAM_CR_PUBLISHED, rel=5e-4)
    basis = modal.modal_basis(K, M, 30)
    errors = []
    for n in (2, 4, 8, 16, 30):
        sub = modal.ModalBasis(kappa0=basis.kappa0[:n], Phi=basis.Phi[:, :n])
        red = modal.reduce(sub, K, KA, M)
        errors.append(abs(fl.critical_lambda(red, rtol=1e-6).lam_cr - full.lam_cr) / full.lam_cr)
    assert all(e1 < e0 for e0, e1 in zip(errors, errors[1:], strict=False))
    assert errors[0] > 0.1  # 2 modes: 274 vs 343
    assert errors[-1] < 2e-6
    # flutter with damping converges too
    f_full = fl.flutter_lambda(modal.full_system(K, KA, M), 0.1).lam_fl
    f_red = fl.flutter_lambda(modal.reduce(basis, K, KA, M), 0.1).lam_fl
    assert f_red == pytest.approx(f_full, rel=1e-7)


def test_sparse_shift_invert_basis_matches_dense():
    Ks, KAs, Ms = transformed_panel(60, sparse=True)
    dense = modal.modal_basis(Ks.toarray(), Ms.toarray(), 12)
    sparse = modal.modal_basis(Ks, Ms, 12, dense_max=0)
    np.testing.assert_allclose(sparse.kappa0, dense.kappa0, rtol=1e-9)
    np.testing.assert_allclose(sparse.Phi.T @ (Ms @ sparse.Phi), np.eye(12), atol=1e-9)
    np.testing.assert_allclose(np.abs(sparse.Phi.T @ (Ms @ dense.Phi)), np.eye(12), atol=1e-6)
    red = modal.reduce(sparse, Ks, KAs, Ms)
    assert red.n == 12 and red.basis is sparse
    np.testing.assert_allclose(red.Mr, np.eye(12))
    np.testing.assert_allclose(np.diag(red.Kr), dense.kappa0, rtol=1e-9)
    res = fl.critical_lambda(red)
    assert res.lam_cr == pytest.approx(LAM_CR_PUBLISHED, rel=5e-4)


def test_refine_basis_carries_a_basis_to_a_nearby_stiffness():
    """A beam clamped upstream whose element stiffness drops by up to 20 % at random (like
    damage): one subspace iteration from the 16 undamaged modes gives the damaged beam's low
    modes and λ_FL almost exactly, where the undamaged modes themselves are off by 1e-3."""
    ne = 60
    K, KA, M = hermite_beam(ne)
    free = np.arange(2, K.shape[0])
    K, KA, M = (A[np.ix_(free, free)] for A in (K, KA, M))
    ei = 1.0 - 0.2 * np.random.default_rng(4).uniform(size=ne)
    K2 = hermite_beam(ne, ei)[0][np.ix_(free, free)]
    old = modal.modal_basis(K, M, 16)
    exact = modal.modal_basis(K2, M, 16)
    new = modal.refine_basis(old, sp.csr_matrix(K2), M)
    assert new.n_modes == 16 and new.n_dof == free.size
    np.testing.assert_allclose(new.Phi.T @ M @ new.Phi, np.eye(16), atol=1e-10)
    np.testing.assert_allclose(new.Phi.T @ K2 @ new.Phi, np.diag(new.kappa0),
                               atol=1e-9 * new.kappa0.max())
    ritz_old = np.linalg.eigvalsh(modal.reduce(old, K2, KA, M).Kr)[:5]
    err_old = np.abs(ritz_old / exact.kappa0[:5] - 1).max()
    err_new = np.abs(new.kappa0[:5] / exact.kappa0[:5] - 1).max()
    assert err_new < 1e-3 * err_old

    def lam_fl(basis: modal.ModalBasis) -> float:
        return fl.flutter_lambda(modal.reduce(basis, K2, KA, M), 0.1).lam_fl

    assert abs(lam_fl(old) / lam_fl(exact) - 1) > 1e-3
    assert lam_fl(new) == pytest.approx(lam_fl(exact), rel=1e-6)


def test_reduce_with_a_foreign_basis_uses_the_given_stiffness():
    """Basis of K, stiffness 0.8 K: 0.8K + λKA = 0.8 (K + (λ/0.8) KA); λ_cr, κ_cr scale by 0.8."""
    K, KA, M = transformed_panel(16)
    basis = modal.modal_basis(K, M, 16)
    ref = fl.critical_lambda(modal.reduce(basis, K, KA, M), rtol=1e-7)
    soft = fl.critical_lambda(modal.reduce(basis, 0.8 * K, KA, M), rtol=1e-7)
    assert soft.lam_cr == pytest.approx(0.8 * ref.lam_cr, rel=1e-6)
    assert soft.kappa_cr == pytest.approx(0.8 * ref.kappa_cr, rel=1e-6)


def test_standard_form_of_a_full_mass_matrix():
    """With M = L Lᵀ the standard form Ks + λ KAs has the eigenvalues of (K + λ KA, M)."""
    K, KA, M = transformed_panel(6)
    sys = modal.full_system(K, KA, M)
    lam = 150.0
    want = np.sort_complex(np.linalg.eigvals(np.linalg.solve(M, K + lam * KA)))
    got = np.sort_complex(np.linalg.eigvals(sys.Ks + lam * sys.KAs))
    np.testing.assert_allclose(got, want, rtol=1e-9)
    np.testing.assert_allclose(sys.kappa0, np.sort(np.linalg.eigvalsh(sys.Ks)), rtol=1e-12)
    assert sys.damping_is_mass and np.array_equal(sys.Cs, np.eye(6))
    for A in (sys.Kr, sys.KAr, sys.Mr, sys.Cr, sys.Ks, sys.KAs, sys.Cs, sys.Vs):
        assert not A.flags.writeable


def test_invalid_inputs_raise():
    with pytest.raises(InvalidValueError, match=r"^Mr: a symmetric positive definite matrix"):
        modal.full_system(np.eye(2), np.zeros((2, 2)), np.diag([1.0, -1.0]))
    with pytest.raises(InvalidValueError, match=r"^n_modes: an integer in \[1, 3\] .*, got 4$"):
        modal.modal_basis(np.eye(3), np.eye(3), 4)
    with pytest.raises(InvalidValueError, match=r"^M: a symmetric positive definite matrix"):
        modal.modal_basis(np.eye(3), -np.eye(3), 2)
    with pytest.raises(InvalidValueError,
                       match=r"^KAr: a square matrix of shape \(2, 2\), got an array of shape "
                             r"\(3, 3\)$"):
        modal.full_system(np.eye(2), np.zeros((3, 3)), np.eye(2))
    with pytest.raises(InvalidValueError, match=r"^Kr: a symmetric matrix, got "):
        modal.full_system(np.array([[1.0, 2.0], [0.0, 1.0]]), np.zeros((2, 2)), np.eye(2))
    with pytest.raises(InvalidValueError, match=r"^Mr: a matrix of finite numbers, got "):
        modal.full_system(np.eye(2), np.zeros((2, 2)), np.diag([1.0, np.nan]))
    with pytest.raises(InvalidValueError,
                       match=r"^K: a square matrix of shape \(3, 3\), got an array of shape "
                             r"\(4, 4\)$"):
        modal.refine_basis(modal.modal_basis(np.eye(3), np.eye(3), 2), np.eye(4), np.eye(4))
    with pytest.raises(InvalidValueError,
                       match=r"^K: a square matrix, got an array of shape \(2, 3\)$"):
        modal.modal_basis(sp.csr_array(np.ones((2, 3))), np.eye(2), 1)
    with pytest.raises(InvalidValueError, match=r"^kappa0: an array of 2 numbers, got "):
        modal.ReducedSystem(np.eye(2), np.zeros((2, 2)), np.eye(2), kappa0=[1.0, 2.0, 3.0])
