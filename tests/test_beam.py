"""Tests of the Hermite beam elements of the 2-D panel model (aerodamage.kernels.beam).

Closed forms (Euler-Bernoulli beam, e.g. Blevins, "Formulas for Natural Frequency and Mode
Shape", 1979, Table 8-1; Meirovitch, "Elements of Vibration Analysis"): omega = (beta_n L)^2
sqrt(EI / (rho A L^4)) with beta_n L = n pi (simply supported), 4.73004, 7.85320, 10.9956
(clamped-clamped: cos(bL) cosh(bL) = 1), 1.87510, 4.69409, 7.85476 (clamped-free:
cos(bL) cosh(bL) = -1). Cantilever under uniform load q: w(x) = q x^2 (6 L^2 - 4 L x + x^2) /
(24 EI), tip q L^4 / (8 EI); Hermite cubic elements reproduce the nodal values exactly.

Panel flutter (piston theory, lambda = 2 q a^3 / (beta D), kappa = omega^2 rho h a^4 / D): the
simply supported 2-D panel coalesces at lambda_cr = 343.36 (Hedgepeth 1957; Dowell,
"Aeroelasticity of Plates and Shells", 1975: ~343); a panel clamped upstream and free
downstream at 135.34 and a clamped-simply supported panel at 479.56 (converged by the project
with independent methods; provenance and cross-checks in docs/verification.md).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse.linalg as spla
from scipy.optimize import brentq

from aerodamage.kernels import beam

rng = np.random.default_rng(2024)
SS = {"x0": "simply_supported", "x1": "simply_supported"}
CC = {"x0": "clamped", "x1": "clamped"}
CF = {"x0": "clamped"}


def frequencies(mesh, ends, k: int, D11=1.0, m=1.0) -> np.ndarray:
    free = beam.free_dofs(mesh, ends)
    K = beam.reduce_matrix(beam.stiffness(mesh, D11), free).toarray()
    M = beam.reduce_matrix(beam.mass(mesh, m), free).toarray()
    return np.sqrt(sla.eigh(K, M, eigvals_only=True, subset_by_index=[0, k - 1]))


def cubic_dofs(mesh, c: np.ndarray) -> np.ndarray:
    """Exact nodal dofs of w = c0 + c1 x + c2 x^2 + c3 x^3."""
    x = mesh.nodes
    W = np.zeros((mesh.n_node, 2))
    W[:, 0] = np.polynomial.polynomial.polyval(x, c)
    W[:, 1] = np.polynomial.polynomial.polyval(x, np.polynomial.polynomial.polyder(c))
    return W.ravel()


def test_mesh_and_validation():
    m = beam.beam_mesh(2.0, 4)
    assert (m.n_node, m.n_dof, m.h) == (5, 10, 0.5)
    np.testing.assert_array_equal(m.dof_map[1], [2, 3, 4, 5])
    np.testing.assert_allclose(beam.element_centroids(m), [0.25, 0.75, 1.25, 1.75])
    assert beam.point_coordinates(m).shape == (4, 2)
    assert m == beam.BeamMesh(2, 4)
    for args, name in (((0.0, 3), "length"), ((np.nan, 3), "length"), ((1.0, 0), "n_elem")):
        with pytest.raises(ValueError, match=name):
            beam.beam_mesh(*args)
    with pytest.raises(ValueError, match="n_elem"):
        beam.beam_mesh(1.0, 2.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("ends", "beta_l"),
    [
        (SS, np.pi * np.arange(1, 4)),
        (CC, np.array([4.73004074, 7.85320462, 10.99560784])),
        (CF, np.array([1.87510407, 4.69409113, 7.85475744])),
    ],
)
def test_euler_bernoulli_frequencies(ends, beta_l):
    exact = beta_l**2
    err = [
        np.abs(frequencies(beam.beam_mesh(1.0, n), ends, 3) / exact - 1).max() for n in (5, 10, 20)
    ]
    assert err[2] < 1e-4  # 20 elements: within 0.01 %
    assert err[0] > err[1] > err[2]  # convergence (O(h^4) for Hermite cubics)
    # dimensional scaling: omega = (beta L)^2 sqrt(EI / (m L^4))
    EI, mass_per_length, L = 7.0, 3.0, 2.5
    om = frequencies(beam.beam_mesh(L, 20), ends, 3, D11=EI, m=mass_per_length)
    om_bar = frequencies(beam.beam_mesh(1.0, 20), ends, 3)
    np.testing.assert_allclose(om, om_bar * np.sqrt(EI / (mass_per_length * L**4)), rtol=1e-7)


def test_cantilever_static_uniform_load_exact():
    EI, q, L = 3.0, 2.0, 1.7
    mesh = beam.beam_mesh(L, 6)
    free = beam.free_dofs(mesh, CF)
    K = beam.reduce_matrix(beam.stiffness(mesh, EI), free).tocsc()
    W = beam.expand_vector(mesh, free, spla.spsolve(K, beam.load(mesh, q)[free]))
    x = mesh.nodes
    np.testing.assert_allclose(
        beam.nodal_deflection(mesh, W),
        q * x**2 * (6 * L**2 - 4 * L * x + x**2) / (24 * EI),
        rtol=1e-12,
        atol=1e-15,
    )
    np.testing.assert_allclose(W[-2], q * L**4 / (8 * EI), rtol=1e-12)
    np.testing.assert_allclose(W[-1], q * L**3 / (6 * EI), rtol=1e-12)
    # per-element stiffness and load arrays give the same answer as scalars
    K2 = beam.stiffness(mesh, np.full(6, EI))
    assert abs(K2 - beam.stiffness(mesh, EI)).max() == 0.0
    np.testing.assert_allclose(beam.load(mesh, np.full(6, q)), beam.load(mesh, q))


def test_matrices_symmetry_totals_and_rigid_modes():
    mesh = beam.beam_mesh(2.0, 5)
    K, M = beam.stiffness(mesh, rng.uniform(1, 2, 5)), beam.mass(mesh, 1.5)
    assert abs(K - K.T).max() == 0.0 and abs(M - M.T).max() == 0.0
    one = cubic_dofs(mesh, np.array([1.0]))
    np.testing.assert_allclose(one @ (M @ one), 1.5 * 2.0)
    for c in ([1.0], [0.0, 1.0]):
        np.testing.assert_allclose(K @ cubic_dofs(mesh, np.array(c)), 0.0, atol=1e-12)
    np.testing.assert_allclose(beam.load(mesh, 0.7)[0::2].sum(), 0.7 * 2.0)
    with pytest.raises(ValueError, match="D11"):
        beam.stiffness(mesh, np.ones(4))
    with pytest.raises(ValueError, match="m"):
        beam.mass(mesh, -1.0)


def test_advection_integration_by_parts():
    mesh = beam.beam_mesh(1.3, 7)
    KA = beam.advection(mesh)
    # K_A + K_A^T = e_L e_L^T - e_0 e_0^T (w dofs of the end nodes)
    expected = np.zeros((mesh.n_dof, mesh.n_dof))
    expected[-2, -2], expected[0, 0] = 1.0, -1.0
    np.testing.assert_allclose((KA + KA.T).toarray(), expected, atol=1e-14)
    # W^T K_A W = int w w' dx = [w^2]/2 for any FE field, and int w v' dx for cubics
    W = rng.normal(size=mesh.n_dof)
    np.testing.assert_allclose(W @ (KA @ W), 0.5 * (W[-2] ** 2 - W[0] ** 2), rtol=1e-12)
    cw, cv = rng.normal(size=4), rng.normal(size=4)
    prod = np.polynomial.polynomial.polymul(cw, np.polynomial.polynomial.polyder(cv))
    exact = np.polynomial.polynomial.polyval(1.3, np.polynomial.polynomial.polyint(prod))
    np.testing.assert_allclose(cubic_dofs(mesh, cw) @ (KA @ cubic_dofs(mesh, cv)), exact)


def _coalescence_lambda(ends, n_elem: int = 20) -> float:
    mesh = beam.beam_mesh(1.0, n_elem)
    free = beam.free_dofs(mesh, ends)
    K = beam.reduce_matrix(beam.stiffness(mesh, 1.0), free).toarray()
    A = beam.reduce_matrix(beam.advection(mesh), free).toarray()
    M = beam.reduce_matrix(beam.mass(mesh, 1.0), free).toarray()

    def gap(lam: float) -> float:
        """Discriminant-like measure: > 0 while the two lowest kappa are real and distinct."""
        ev = sla.eigvals(K + lam * A, M)
        ev = ev[np.argsort(ev.real)][:2]
        if np.any(np.abs(ev.imag) > 1e-6 * np.abs(ev)):
            return -float(np.abs(ev.imag).max())
        return float(ev[1].real - ev[0].real)

    return brentq(gap, 1.0, 1000.0, xtol=1e-6)


@pytest.mark.parametrize(
    ("ends", "lam_ref"),
    [
        (SS, 343.36),
        ({"x0": "clamped"}, 135.34),
        ({"x0": "clamped", "x1": "simply_supported"}, 479.56),
        ({"x0": "simply_supported", "x1": "clamped"}, 479.56),
    ],
)
def test_panel_flutter_coalescence(ends, lam_ref):
    """Coalescence of the two lowest modes of [K + lambda K_A - kappa M] w = 0 (paper Eq. 7).

    The clamped-upstream cantilever depends on the sign of K_A (flow from x = 0 to x = L); the
    clamped-simply supported panel flutters at the same lambda whichever edge faces the flow."""
    assert abs(_coalescence_lambda(ends) / lam_ref - 1) < 5e-4


def test_free_dofs_and_validation():
    mesh = beam.beam_mesh(1.0, 3)
    np.testing.assert_array_equal(beam.free_dofs(mesh, SS), [1, 2, 3, 4, 5, 7])
    np.testing.assert_array_equal(beam.free_dofs(mesh, CF), [2, 3, 4, 5, 6, 7])
    np.testing.assert_array_equal(beam.free_dofs(mesh, {"x1": "free"}), np.arange(8))
    with pytest.raises(ValueError, match=r"^ends: keys among 'x0', 'x1', got 'y0'$"):
        beam.free_dofs(mesh, {"y0": "clamped"})
    with pytest.raises(ValueError, match=r"^ends\.x1: one of 'clamped'.*, got 'hinged'$"):
        beam.free_dofs(mesh, {"x1": "hinged"})
    u = rng.normal(size=6)
    full = beam.expand_vector(mesh, beam.free_dofs(mesh, SS), u)
    assert full.shape == (8,) and full[0] == 0.0 and full[6] == 0.0


def test_curvatures_and_interpolation_of_cubic():
    mesh = beam.beam_mesh(2.0, 4)
    c = rng.normal(size=4)
    W = cubic_dofs(mesh, c)
    kap = beam.curvatures(mesh, W)
    assert kap.shape == (4, 2, 3)
    x = beam.point_coordinates(mesh)
    np.testing.assert_allclose(kap[..., 0], -(2 * c[2] + 6 * c[3] * x), atol=1e-12)
    assert np.all(kap[..., 1:] == 0.0)
    block = beam.curvatures(mesh, np.column_stack([W, 3 * W]), points=[-1.0, 0.3, 1.0])
    assert block.shape == (4, 3, 3, 2)
    np.testing.assert_allclose(block[..., 1], 3 * block[..., 0])
    xs = rng.uniform(0, 2.0, size=(3, 4))
    np.testing.assert_allclose(
        beam.deflection_at(mesh, W, xs), np.polynomial.polynomial.polyval(xs, c), atol=1e-12
    )
    np.testing.assert_allclose(beam.deflection_at(mesh, W, 2.0), W[-2])
    with pytest.raises(ValueError):
        beam.deflection_at(mesh, W, 2.5)
    with pytest.raises(ValueError, match="points"):
        beam.curvatures(mesh, W, points="corners")
