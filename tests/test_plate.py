"""Tests of the Bogner-Fox-Schmit Kirchhoff plate element (aerodamage.kernels.plate).

References for the closed forms and published values used here:

* Navier solution, simply supported rectangular plate (exact): Timoshenko & Woinowsky-Krieger,
  "Theory of Plates and Shells", 2nd ed., 1959, Sec. 30; Leissa, "Vibration of Plates",
  NASA SP-160, 1969, Ch. 4:  omega_mn = pi^2 [(m/a)^2 + (n/b)^2] sqrt(D / (rho h)).
* Specially orthotropic simply supported plate (exact): Whitney, "Structural Analysis of
  Laminated Anisotropic Plates", 1987; Jones, "Mechanics of Composite Materials", 2nd ed.,
  Ch. 5 (vibration of specially orthotropic plates):
  omega_mn^2 rho h = pi^4 [D11 (m/a)^4 + 2 (D12 + 2 D66) (m/a)^2 (n/b)^2 + D22 (n/b)^4].
* Cantilever square plate, nu = 0.3: omega a^2 sqrt(rho h / D) = 3.492, 8.525, 21.43, 27.33,
  31.11, Barton (1951), J. Appl. Mech. 18, 129-134, as tabulated by Leissa (1969), NASA SP-160,
  Table 4.46/4.47 (also the Code_Aster SDLS01 benchmark). These are few-term Ritz values,
  somewhat above the converged thin-plate values (docs/verification.md), so the comparison
  tolerance is 1 %.
* Fully clamped square plate: omega a^2 sqrt(rho h / D) = 35.985 (Leissa 1969, Table 4.23).
* Uniformly loaded simply supported plate, Navier double series (Timoshenko & Woinowsky-Krieger
  Sec. 30): w = 16 p / (pi^6 D) sum_{m,n odd} sin(m pi x/a) sin(n pi y/b) /
  (m n [(m/a)^2 + (n/b)^2]^2); centre of a square: 0.00406 p a^4 / D.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse.linalg as spla
from numpy.polynomial import polynomial as npoly

from aerodamage.kernels import plate

NU = 0.3
ALL_SS = dict.fromkeys(plate.PLATE_EDGES, "simply_supported")
ALL_CLAMPED = dict.fromkeys(plate.PLATE_EDGES, "clamped")


def isotropic_D(d: float = 1.0, nu: float = NU) -> np.ndarray:
    return d * np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])


def lowest_frequencies(mesh, D, edges, k: int, m: float = 1.0) -> np.ndarray:
    free = plate.free_dofs(mesh, edges)
    K = plate.reduce_matrix(plate.stiffness(mesh, D), free).toarray()
    M = plate.reduce_matrix(plate.mass(mesh, m), free).toarray()
    ev = sla.eigh(K, M, eigvals_only=True, subset_by_index=[0, k - 1])
    return np.sqrt(ev)


def interpolate(mesh, coef: np.ndarray) -> np.ndarray:
    """Exact BFS nodal dofs of w = sum_ij coef[i, j] x^i y^j (bicubic or lower)."""
    x, y = mesh.nodes[:, 0], mesh.nodes[:, 1]
    cx = npoly.polyder(coef, axis=0)
    cy = npoly.polyder(coef, axis=1)
    cxy = npoly.polyder(cx, axis=1)
    W = np.zeros((mesh.n_node, 4))
    for k, c in enumerate((coef, cx, cy, cxy)):
        W[:, k] = npoly.polyval2d(x, y, c)
    return W.ravel()


def edge_integral(f, a: float, b: float, n_seg: int, n_gauss: int = 6) -> float:
    """int_a^b f(s) ds, Gauss rule per segment (exact for piecewise polynomials)."""
    g, wg = np.polynomial.legendre.leggauss(n_gauss)
    edges = np.linspace(a, b, n_seg + 1)
    h = edges[1] - edges[0]
    s = (edges[:-1, None] + 0.5 * (1 + g[None, :]) * h).ravel()
    return float(np.sum(f(s) * np.tile(wg, n_seg)) * 0.5 * h)


rng = np.random.default_rng(12345)


# --------------------------------------------------------------------------------------
# mesh and shape functions
# --------------------------------------------------------------------------------------
def test_mesh_numbering_and_shapes():
    m = plate.rectangular_mesh(2.0, 1.0, 3, 2)
    assert (m.n_node, m.n_elem, m.n_dof) == (12, 6, 48)
    assert m.nodes.shape == (12, 2) and m.connectivity.shape == (6, 4)
    assert m.dof_map.shape == (6, 16)
    # node (i, j) = j * (nx + 1) + i, row-major in x
    np.testing.assert_allclose(m.nodes[5], [2.0 / 3.0, 0.5])
    # element e = j * nx + i; e = 4 is i = 1, j = 1; nodes counter-clockwise from lower left
    np.testing.assert_array_equal(m.connectivity[4], [5, 6, 10, 9])
    np.testing.assert_array_equal(m.dof_map[4, :4], [20, 21, 22, 23])
    np.testing.assert_allclose(plate.element_centroids(m)[4], [1.0, 0.75])
    assert m == plate.rectangular_mesh(2, 1, 3, 2) and hash(m) == hash(plate.PlateMesh(2, 1, 3, 2))
    with pytest.raises(ValueError):
        m.nodes[0, 0] = 1.0


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((0.0, 1.0, 2, 2), "lx"),
        ((1.0, -1.0, 2, 2), "ly"),
        ((np.nan, 1.0, 2, 2), "lx"),
        ((1.0, np.inf, 2, 2), "ly"),
        (("a", 1.0, 2, 2), "lx"),
        ((1.0, 1.0, 0, 2), "nx"),
        ((1.0, 1.0, 2.5, 2), "nx"),
        ((1.0, 1.0, 2, True), "ny"),
        ((1.0, 1.0, 2, None), "ny"),
    ],
)
def test_mesh_validation(args, name):
    with pytest.raises(ValueError, match=name):
        plate.rectangular_mesh(*args)


def test_shape_functions_kronecker_and_partition_of_unity():
    m = plate.rectangular_mesh(1.0, 1.0, 1, 1)  # element = [0, 1]^2
    corners = plate.local_points("nodes")
    shp = plate.shape_functions(m, corners[:, 0], corners[:, 1])
    # interpolation property: N_(4n+k) and its k-th derivative at node n' equal delta_nn'
    for k, arr in enumerate((shp.N, shp.Nx, shp.Ny, shp.Nxy)):
        np.testing.assert_allclose(arr[:, k::4], np.eye(4), atol=1e-14)
    pts = rng.uniform(-1, 1, size=(20, 2))
    shp = plate.shape_functions(m, pts[:, 0], pts[:, 1])
    np.testing.assert_allclose(shp.N[:, 0::4].sum(axis=1), 1.0)  # w dofs: partition of unity
    np.testing.assert_allclose(shp.Nxx[:, 0::4].sum(axis=1), 0.0, atol=1e-12)
    assert shp.curvature_matrix().shape == (20, 3, 16)


# --------------------------------------------------------------------------------------
# exactness on polynomial fields (assembly, curvature recovery, interpolation)
# --------------------------------------------------------------------------------------
def test_curvature_recovery_of_exact_bicubic_field():
    mesh = plate.rectangular_mesh(1.0, 0.7, 4, 3)
    coef = np.zeros((4, 4))
    coef[2, 2] = 1.0  # x^2 y^2
    coef[3, 0], coef[0, 3], coef[1, 2], coef[3, 1] = 0.5, -0.3, 0.7, 1.1  # + cubic terms
    W = interpolate(mesh, coef)
    kap = plate.curvatures(mesh, W)
    assert kap.shape == (mesh.n_elem, 4, 3)
    xy = plate.point_coordinates(mesh)
    x, y = xy[..., 0], xy[..., 1]
    wxx = npoly.polyval2d(x, y, npoly.polyder(coef, 2, axis=0))
    wyy = npoly.polyval2d(x, y, npoly.polyder(coef, 2, axis=1))
    wxy = npoly.polyval2d(x, y, npoly.polyder(npoly.polyder(coef, axis=0), axis=1))
    np.testing.assert_allclose(kap, np.stack([-wxx, -wyy, -2 * wxy], axis=-1), atol=1e-12)
    # explicit local points and blocks of vectors
    pts = rng.uniform(-1, 1, size=(5, 2))
    block = plate.curvatures(mesh, np.column_stack([W, 2 * W]), points=pts)
    assert block.shape == (mesh.n_elem, 5, 3, 2)
    np.testing.assert_allclose(block[..., 1], 2 * plate.curvatures(mesh, W, points=pts))
    assert plate.curvatures(mesh, W, points="centroid").shape == (mesh.n_elem, 1, 3)
    assert plate.curvatures(mesh, W, points=3).shape == (mesh.n_elem, 9, 3)


def test_deflection_at_interpolates_polynomial():
    mesh = plate.rectangular_mesh(1.0, 2.0, 3, 5)
    coef = rng.normal(size=(4, 4))
    W = interpolate(mesh, coef)
    x = rng.uniform(0, 1.0, size=(7, 3))
    y = rng.uniform(0, 2.0, size=(7, 3))
    np.testing.assert_allclose(
        plate.deflection_at(mesh, W, x, y), npoly.polyval2d(x, y, coef), atol=1e-12
    )
    # boundaries, corners and broadcasting
    np.testing.assert_allclose(
        plate.deflection_at(mesh, W, [0.0, 1.0], 2.0),
        npoly.polyval2d(np.array([0.0, 1.0]), np.array([2.0, 2.0]), coef),
    )
    wb = plate.deflection_at(mesh, np.column_stack([W, -W]), 0.3, 0.4)
    assert wb.shape == (2,)
    np.testing.assert_allclose(wb, np.array([1.0, -1.0]) * npoly.polyval2d(0.3, 0.4, coef))
    np.testing.assert_allclose(plate.nodal_deflection(mesh, W)[2, 3], W[4 * (2 * 4 + 3)])
    with pytest.raises(ValueError):
        plate.deflection_at(mesh, W, 1.5, 0.5)
    with pytest.raises(ValueError):
        plate.deflection_at(mesh, W[:-1], 0.5, 0.5)


def _random_spd_D(n: int) -> np.ndarray:
    a = rng.normal(size=(n, 3, 3))
    return a @ a.transpose(0, 2, 1) + 0.5 * np.eye(3)


def test_stiffness_energy_with_full_anisotropic_elementwise_D():
    """W^T K W = sum_e int_e kappa^T D_e kappa dA for a bicubic field (exact), D16, D26 != 0."""
    mesh = plate.rectangular_mesh(1.0, 1.3, 3, 4)
    D = _random_spd_D(mesh.n_elem)
    assert np.all(np.abs(D[:, 0, 2]) > 0)
    coef = rng.normal(size=(4, 4))
    W = interpolate(mesh, coef)
    K = plate.stiffness(mesh, D)
    xy = plate.point_coordinates(mesh, 4)
    _, wg = plate.gauss_points_2d(4)
    x, y = xy[..., 0], xy[..., 1]
    kap = -np.stack(
        [
            npoly.polyval2d(x, y, npoly.polyder(coef, 2, axis=0)),
            npoly.polyval2d(x, y, npoly.polyder(coef, 2, axis=1)),
            2 * npoly.polyval2d(x, y, npoly.polyder(npoly.polyder(coef, axis=0), axis=1)),
        ],
        axis=-1,
    )
    energy = np.einsum("p,epi,eij,epj->", wg * mesh.hx * mesh.hy / 4, kap, D, kap)
    np.testing.assert_allclose(W @ (K @ W), energy, rtol=1e-12)
    # symmetric, positive semi-definite with exactly three rigid modes w = 1, x, y
    np.testing.assert_allclose((K - K.T).toarray(), 0.0, atol=1e-12 * abs(K).max())
    for c in ([[1.0]], [[0.0], [1.0]], [[0.0, 1.0]]):
        np.testing.assert_allclose(K @ interpolate(mesh, np.array(c)), 0.0, atol=1e-10)
    ev = np.linalg.eigvalsh(K.toarray())
    assert np.sum(ev < 1e-9 * ev.max()) == 3


def test_stiffness_input_validation():
    mesh = plate.rectangular_mesh(1.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match="shape"):
        plate.stiffness(mesh, np.eye(2))
    with pytest.raises(ValueError, match="symmetric"):
        plate.stiffness(mesh, np.triu(np.ones((3, 3))))
    with pytest.raises(ValueError, match="finite"):
        plate.stiffness(mesh, np.full((4, 3, 3), np.nan))
    with pytest.raises(ValueError, match="m"):
        plate.mass(mesh, np.ones(3))
    # (3, 3) broadcasts to every element
    K1 = plate.stiffness(mesh, isotropic_D())
    K2 = plate.stiffness(mesh, np.broadcast_to(isotropic_D(), (4, 3, 3)))
    assert abs(K1 - K2).max() == 0.0


def test_mass_and_load_totals():
    mesh = plate.rectangular_mesh(1.5, 0.8, 5, 3)
    area = 1.5 * 0.8
    m_e = rng.uniform(0.5, 2.0, size=mesh.n_elem)
    M = plate.mass(mesh, m_e)
    one = interpolate(mesh, np.array([[1.0]]))
    np.testing.assert_allclose(one @ (M @ one), m_e.sum() * area / mesh.n_elem)
    assert abs(M - M.T).max() == 0.0
    f = plate.load(mesh, 2.5)
    assert f.shape == (mesh.n_dof,)
    np.testing.assert_allclose(f[0::4].sum(), 2.5 * area)
    p_e = rng.normal(size=mesh.n_elem)
    np.testing.assert_allclose(plate.load(mesh, p_e)[0::4].sum(), p_e.sum() * area / mesh.n_elem)
    # virtual work of a uniform pressure on a polynomial field is exact
    coef = rng.normal(size=(4, 4))
    exact = sum(
        coef[i, j] * 1.5 ** (i + 1) / (i + 1) * 0.8 ** (j + 1) / (j + 1)
        for i in range(4)
        for j in range(4)
    )
    np.testing.assert_allclose(f @ interpolate(mesh, coef), 2.5 * exact)


# --------------------------------------------------------------------------------------
# advection (piston theory) operator
# --------------------------------------------------------------------------------------
def _boundary_mass(mesh, phi: float) -> np.ndarray:
    """int_boundary N^T N (u . n) ds for u = (cos phi, sin phi), built edge element by edge
    element from the shape functions (the integration-by-parts term of K_A + K_A^T)."""
    g, wg = np.polynomial.legendre.leggauss(4)
    out = np.zeros((mesh.n_dof, mesh.n_dof))
    sides = [  # (elements on the side, xi, eta, sign * flow component, length per element)
        (np.arange(mesh.ny) * mesh.nx + mesh.nx - 1, np.ones(4), g, np.cos(phi), mesh.hy),
        (np.arange(mesh.ny) * mesh.nx, -np.ones(4), g, -np.cos(phi), mesh.hy),
        (mesh.nx * (mesh.ny - 1) + np.arange(mesh.nx), g, np.ones(4), np.sin(phi), mesh.hx),
        (np.arange(mesh.nx), g, -np.ones(4), -np.sin(phi), mesh.hx),
    ]
    for elems, xi, eta, un, h in sides:
        n = plate.shape_functions(mesh, xi, eta).N
        me = un * 0.5 * h * np.einsum("g,ga,gb->ab", wg, n, n)
        for e in elems:
            idx = mesh.dof_map[e]
            out[np.ix_(idx, idx)] += me
    return out


@pytest.mark.parametrize("phi", [0.0, 0.4, np.pi / 2, 2.5])
def test_advection_integration_by_parts(phi):
    mesh = plate.rectangular_mesh(1.0, 1.5, 4, 3)
    KA = plate.advection(mesh, phi)
    c, s = np.cos(phi), np.sin(phi)
    # K_A + K_A^T is exactly the boundary mass term
    np.testing.assert_allclose(
        (KA + KA.T).toarray(), _boundary_mass(mesh, phi), atol=1e-13 * abs(KA).max()
    )
    np.testing.assert_allclose(
        KA.toarray(),
        c * plate.advection(mesh).toarray() + s * plate.advection(mesh, np.pi / 2).toarray(),
        atol=1e-14,
    )
    # W^T K_A W = 1/2 int (u . grad)(w^2) dA = 1/2 [boundary terms] for a random polynomial
    # field interpolated exactly, and for an arbitrary FE field (random dof vector)
    for W in (interpolate(mesh, rng.normal(size=(4, 4))), rng.normal(size=mesh.n_dof)):

        def w2(x, y, W=W):
            return plate.deflection_at(mesh, W, x, y) ** 2

        bx = edge_integral(lambda t, w2=w2: w2(1.0, t) - w2(0.0, t), 0.0, 1.5, mesh.ny)
        by = edge_integral(lambda t, w2=w2: w2(t, 1.5) - w2(t, 0.0), 0.0, 1.0, mesh.nx)
        np.testing.assert_allclose(W @ (KA @ W), 0.5 * (c * bx + s * by), rtol=1e-11, atol=1e-12)


def test_advection_bilinear_form_on_polynomials():
    """W^T K_A V = int w v,x dA for bicubic fields (8 x 8 Gauss on the whole plate is exact)."""
    mesh = plate.rectangular_mesh(1.0, 2.0, 3, 4)
    cw, cv = rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
    g, wg = np.polynomial.legendre.leggauss(8)
    x, y = np.meshgrid(0.5 * (1 + g), 1.0 + g, indexing="ij")
    wgt = np.outer(wg, wg) * 0.5 * 1.0
    exact = np.sum(
        wgt * npoly.polyval2d(x, y, cw) * npoly.polyval2d(x, y, npoly.polyder(cv, axis=0))
    )
    KA = plate.advection(mesh)
    np.testing.assert_allclose(interpolate(mesh, cw) @ (KA @ interpolate(mesh, cv)), exact)


# --------------------------------------------------------------------------------------
# boundary conditions
# --------------------------------------------------------------------------------------
def test_free_dofs_constraints():
    mesh = plate.rectangular_mesh(1.0, 1.0, 2, 2)
    n = mesh.n_node

    def fixed(edges):
        mask = np.ones(mesh.n_dof, dtype=bool)
        mask[plate.free_dofs(mesh, edges)] = False
        return mask.reshape(n, 4)

    # x = 0 simply supported: nodes 0, 3, 6 lose w and w,y only
    f = fixed({"x0": "simply_supported"})
    np.testing.assert_array_equal(np.flatnonzero(f.any(axis=1)), [0, 3, 6])
    np.testing.assert_array_equal(f[3], [True, False, True, False])
    # y = 0 simply supported: w and w,x
    np.testing.assert_array_equal(fixed({"y0": "simply_supported"})[1], [True, True, False, False])
    # clamped edge: all four; y1 is nodes 6, 7, 8
    f = fixed({"y1": "clamped"})
    np.testing.assert_array_equal(np.flatnonzero(f.any(axis=1)), [6, 7, 8])
    assert f[6:].all()
    # SS corner: union (w, w,x, w,y fixed, w,xy free)
    np.testing.assert_array_equal(fixed(ALL_SS)[8], [True, True, True, False])
    np.testing.assert_array_equal(fixed({"x1": "free"}), np.zeros((n, 4), bool))
    free = plate.free_dofs(mesh, ALL_SS)
    assert free.dtype.kind == "i" and np.all(np.diff(free) > 0)


def test_free_dofs_validation():
    mesh = plate.rectangular_mesh(1.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match=r"^edges: keys among 'x0'.*'y1', got 'x2'$"):
        plate.free_dofs(mesh, {"x2": "clamped"})
    with pytest.raises(ValueError,
                       match=r"^edges\.y0: one of 'clamped', 'simply_supported'.*, got 'pinned'$"):
        plate.free_dofs(mesh, {"y0": "pinned"})
    with pytest.raises(ValueError):
        plate.free_dofs(mesh, ["y0"])  # type: ignore[arg-type]


def test_reduce_and_expand_roundtrip():
    mesh = plate.rectangular_mesh(1.0, 1.0, 3, 3)
    free = plate.free_dofs(mesh, {"y0": "clamped"})
    K = plate.stiffness(mesh, isotropic_D())
    Kr = plate.reduce_matrix(K, free)
    assert Kr.shape == (free.size, free.size)
    np.testing.assert_allclose(Kr.toarray(), K.toarray()[np.ix_(free, free)])
    np.testing.assert_allclose(plate.reduce_matrix(K.toarray(), free), Kr.toarray())
    u = rng.normal(size=(free.size, 2))
    full = plate.expand_vector(mesh, free, u)
    assert full.shape == (mesh.n_dof, 2)
    np.testing.assert_array_equal(full[free], u)
    assert np.count_nonzero(full[np.setdiff1d(np.arange(mesh.n_dof), free)]) == 0
    np.testing.assert_array_equal(plate.reduce_matrix(full[:, 0], free), u[:, 0])
    assert plate.expand_vector(mesh, free, u[:, 0] * 1j).dtype.kind == "c"
    with pytest.raises(ValueError):
        plate.expand_vector(mesh, free, u[:-1])


# --------------------------------------------------------------------------------------
# published / closed-form frequencies and deflections
# --------------------------------------------------------------------------------------
def _navier(a: float, b: float, k: int) -> np.ndarray:
    mn = np.array([(m, n) for m in range(1, 10) for n in range(1, 10)], dtype=float)
    return np.sort(np.pi**2 * ((mn[:, 0] / a) ** 2 + (mn[:, 1] / b) ** 2))[:k]


@pytest.mark.parametrize("b", [1.0, 2.0])
def test_simply_supported_isotropic_navier(b):
    exact = _navier(1.0, b, 6)
    errors = []
    for n in (4, 8, 12):
        mesh = plate.rectangular_mesh(1.0, b, n, int(n * b))
        om = lowest_frequencies(mesh, isotropic_D(), ALL_SS, 6)
        errors.append(np.abs(om / exact - 1.0).max())
        assert np.all(om >= exact * (1 - 1e-10))  # conforming element: upper bounds
    assert errors[-1] < 1e-3  # 12 x 12 per unit length: within 0.1 %
    assert errors[0] > errors[1] > errors[2]  # convergence with mesh refinement


def test_simply_supported_specially_orthotropic():
    d11, d22, d12, d66 = 10.0, 1.0, 0.4, 0.6
    D = np.array([[d11, d12, 0.0], [d12, d22, 0.0], [0.0, 0.0, d66]])
    a, b = 1.0, 1.5
    mn = np.array([(m, n) for m in range(1, 9) for n in range(1, 9)], dtype=float)
    p, q = mn[:, 0] / a, mn[:, 1] / b
    exact = np.sort(
        np.pi**2 * np.sqrt(d11 * p**4 + 2 * (d12 + 2 * d66) * p**2 * q**2 + d22 * q**4)
    )[:6]
    om = lowest_frequencies(plate.rectangular_mesh(a, b, 12, 18), D, ALL_SS, 6, m=1.0)
    np.testing.assert_allclose(om, exact, rtol=1e-3)
    # mass per area scales frequencies by 1/sqrt(m)
    om4 = lowest_frequencies(plate.rectangular_mesh(a, b, 6, 6), D, ALL_SS, 3, m=4.0)
    om1 = lowest_frequencies(plate.rectangular_mesh(a, b, 6, 6), D, ALL_SS, 3, m=1.0)
    np.testing.assert_allclose(om4, om1 / 2, rtol=1e-10)


def test_cantilever_square_plate_leissa():
    """Clamped at the root y = 0, other edges free; Barton (1951) via Leissa (1969)."""
    barton = np.array([3.492, 8.525, 21.43, 27.33, 31.11])
    results = [
        lowest_frequencies(
            plate.rectangular_mesh(1.0, 1.0, n, n), isotropic_D(), {"y0": "clamped"}, 5
        )
        for n in (4, 8, 16)
    ]
    np.testing.assert_allclose(results[1], barton, rtol=1e-2)
    np.testing.assert_allclose(results[2], barton, rtol=1e-2)
    # monotone convergence from above with shrinking increments
    d1, d2 = results[0] - results[1], results[1] - results[2]
    assert np.all(d1 > 0) and np.all(d2 > 0) and np.all(d2 < 0.5 * d1)
    # same plate clamped on the leading edge x = 0 (square: identical spectrum)
    om_x0 = lowest_frequencies(
        plate.rectangular_mesh(1.0, 1.0, 8, 8), isotropic_D(), {"x0": "clamped"}, 5
    )
    np.testing.assert_allclose(om_x0, results[1], rtol=1e-8)


def test_clamped_square_plate_fundamental():
    om = [
        lowest_frequencies(plate.rectangular_mesh(1.0, 1.0, n, n), isotropic_D(), ALL_CLAMPED, 1)[0]
        for n in (4, 8)
    ]
    assert abs(om[1] / 35.985 - 1) < 1e-3
    assert abs(om[1] - 35.985) < abs(om[0] - 35.985)


def test_uniform_load_simply_supported_navier_series():
    a, b, p = 1.0, 1.5, 3.0
    mesh = plate.rectangular_mesh(a, b, 10, 15)
    free = plate.free_dofs(mesh, ALL_SS)
    K = plate.reduce_matrix(plate.stiffness(mesh, isotropic_D(2.0)), free)
    W = plate.expand_vector(mesh, free, spla.spsolve(K.tocsc(), plate.load(mesh, p)[free]))
    odd = np.arange(1, 80, 2, dtype=float)
    m, n = np.meshgrid(odd, odd, indexing="ij")
    x0, y0 = 0.5 * a, 0.5 * b
    series = np.sum(
        np.sin(m * np.pi * x0 / a)
        * np.sin(n * np.pi * y0 / b)
        / (m * n * ((m / a) ** 2 + (n / b) ** 2) ** 2)
    )
    w_exact = 16 * p / (np.pi**6 * 2.0) * series
    np.testing.assert_allclose(plate.deflection_at(mesh, W, x0, y0), w_exact, rtol=1e-4)
    # square plate, Timoshenko & Woinowsky-Krieger Table 8: 0.00406 p a^4 / D
    sq = plate.rectangular_mesh(1.0, 1.0, 8, 8)
    fs = plate.free_dofs(sq, ALL_SS)
    Ks = plate.reduce_matrix(plate.stiffness(sq, isotropic_D()), fs).tocsc()
    Ws = plate.expand_vector(sq, fs, spla.spsolve(Ks, plate.load(sq, 1.0)[fs]))
    assert abs(plate.deflection_at(sq, Ws, 0.5, 0.5) / 0.00406 - 1) < 1e-3
