"""Rectangular Kirchhoff plate finite elements (Bogner-Fox-Schmit conforming element).

The plate model is the thin (Kirchhoff) laminated plate of Strganac & Kim, paper Eq. 1,
written for a laminate with a general bending stiffness matrix D (Jones, "Mechanics of
Composite Materials", Ch. 4; paper Eq. 20, D = int Q̄ z^2 dz), strain energy
1/2 int kappa^T D kappa dA, moment-curvature relation::

    M = D kappa,   kappa = (kappa_x, kappa_y, kappa_xy) = (-w,xx, -w,yy, -2 w,xy)

(the curvature convention of ``docs/CONVENTIONS.md``). The element is the 16-dof
rectangle of Bogner, Fox & Schmit (1965), "The generation of interelement-compatible
stiffness and mass matrices by the use of interpolation formulas", Proc. Conf. Matrix
Methods in Structural Mechanics, AFFDL-TR-66-80: tensor products of 1-D Hermite cubics, with
the four nodal dofs (w, w,x, w,y, w,xy). It is C1-conforming on a structured rectangular
mesh, so the finite-element eigenvalues are upper bounds that converge from above.

Matrices (all returned as ``scipy.sparse.csr_matrix`` of shape (n_dof, n_dof)):

* :func:`stiffness`  K_S = sum_e int B^T D_e B dA,  B = [-N,xx; -N,yy; -2 N,xy]
* :func:`mass`       M   = sum_e m_e int N^T N dA
* :func:`advection`  K_A = int N^T (cos(phi) N,x + sin(phi) N,y) dA (non-symmetric)
* :func:`load`       f   = sum_e p_e int N^T dA

Units are whatever consistent set the caller uses. In SI, lengths in m, D in N*m, m in
kg/m^2, p in Pa. In the project's nondimensional form (``docs/CONVENTIONS.md``), the mesh is
the planform x/a in [0, 1], y/a in [0, b/a], D is replaced by D/D_R and m = 1. The matrices
are then the paper's K̄_S, M̄ (= C̄_A) and K̄_A of Eq. 3 and Eq. 7,
[K̄_S + λ̄ K̄_A - κ M̄] w̄ = 0.

Numbering: node (i, j) (column i along x, row j along y) is ``j * (nx + 1) + i``; element
e = ``j * nx + i``; global dof = ``4 * node + k`` with k = 0..3 for (w, w,x, w,y, w,xy).
Element-local nodes run counter-clockwise from the (x_min, y_min) corner.

This module deliberately knows nothing about laminates or damage: the caller computes the
per-element D (n_elem, 3, 3) and passes it in.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..checks import check_array, check_integer, check_number, fail

__all__ = [
    "BC_TYPES",
    "DOFS_PER_NODE",
    "PLATE_EDGES",
    "PlateMesh",
    "PlateShape",
    "advection",
    "assemble",
    "check_boundary_condition",
    "check_count",
    "check_dof_block",
    "curvatures",
    "deflection_at",
    "element_centroids",
    "expand_vector",
    "free_dofs",
    "gauss_legendre",
    "gauss_points_2d",
    "hermite_cubics",
    "load",
    "local_points",
    "mass",
    "nodal_deflection",
    "per_element",
    "point_coordinates",
    "rectangular_mesh",
    "reduce_matrix",
    "shape_functions",
    "stiffness",
    "symmetrize",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Number of dofs per node, in the order (w, w,x, w,y, w,xy).
DOFS_PER_NODE = 4
#: Allowed boundary-condition types for :func:`free_dofs`.
BC_TYPES = ("clamped", "simply_supported", "free")
#: Edge keys for :func:`free_dofs`: x = 0 (leading edge), x = lx (trailing edge),
#: y = 0 (e.g. the root of a cantilever), y = ly.
PLATE_EDGES = ("x0", "x1", "y0", "y1")

# Element-local node corners (ax, ay) in {0, 1}^2, counter-clockwise from (x_min, y_min).
_CORNERS = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.intp)
# For element dof a = 4 * local_node + k, the index of the 1-D Hermite function in x and in
# y (0: value at left end, 1: slope at left end, 2: value at right end, 3: slope at right
# end) whose tensor product gives N_a. k = 0: w, 1: w,x, 2: w,y, 3: w,xy.
_KX = np.array([0, 1, 0, 1], dtype=np.intp)
_KY = np.array([0, 0, 1, 1], dtype=np.intp)
_HX_INDEX = (2 * _CORNERS[:, 0, None] + _KX[None, :]).ravel()
_HY_INDEX = (2 * _CORNERS[:, 1, None] + _KY[None, :]).ravel()


# --------------------------------------------------------------------------------------
# validation shared with the beam elements (aerodamage.checks message style)
# --------------------------------------------------------------------------------------
def check_count(name: str, value: Any) -> int:
    """A count of elements or quadrature points: an int (not a float, not a bool) >= 1."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        fail(name, "an integer >= 1", value)
    return check_integer(name, value, 1)


def per_element(name: str, value: ArrayLike, n_elem: int, *, nonnegative: bool) -> FloatArray:
    """A scalar or an (n_elem,) array of finite values -> (n_elem,) float array.

    ``nonnegative`` also requires every entry >= 0. InvalidValueError naming ``name``.
    """
    arr = check_array(name, value, lo=0.0 if nonnegative else None)
    if arr.ndim == 0:
        arr = np.full(n_elem, float(arr))
    elif arr.shape != (n_elem,):
        fail(name, f"a scalar or an array of shape ({n_elem},)", arr)
    return arr


def check_boundary_condition(name: str, key: Any, value: Any,
                             allowed_keys: tuple[str, ...]) -> str:
    """Check one entry ``key: value`` of a boundary-condition mapping called ``name``.

    ``key`` must be one of ``allowed_keys`` and ``value`` one of :data:`BC_TYPES`;
    InvalidValueError ``edges: keys among 'x0', ..., got 'x2'`` or
    ``edges.y0: one of 'clamped', ..., got 'pinned'``. Returns the value.
    """
    if key not in allowed_keys:
        fail(name, f"keys among {', '.join(map(repr, allowed_keys))}", key)
    if value not in BC_TYPES:
        fail(f"{name}.{key}", f"one of {', '.join(map(repr, BC_TYPES))}", value)
    return str(value)


def check_dof_block(mesh: Any, W: ArrayLike) -> NDArray[Any]:
    """``W`` as an array of shape (n_dof,) or (n_dof, k) for ``mesh`` (any mesh with an
    ``n_dof``), else InvalidValueError naming ``W``. Real or complex; not copied."""
    w = np.asarray(W)
    if w.ndim not in (1, 2) or w.shape[0] != mesh.n_dof:
        fail("W", f"an array of shape ({mesh.n_dof},) or ({mesh.n_dof}, k)", w)
    return w


# --------------------------------------------------------------------------------------
# quadrature and shape functions
# --------------------------------------------------------------------------------------
def gauss_legendre(n: int) -> tuple[FloatArray, FloatArray]:
    """Gauss-Legendre points and weights on [-1, 1], each of shape (n,); n an integer >= 1."""
    n = check_count("n", n)
    x, w = np.polynomial.legendre.leggauss(n)
    return x.astype(float), w.astype(float)


def gauss_points_2d(n: int) -> tuple[FloatArray, FloatArray]:
    """n x n tensor Gauss rule on [-1, 1]^2.

    Returns local points (n*n, 2) as (xi, eta) and weights (n*n,). Points are ordered with xi
    varying fastest (point p = j_eta * n + i_xi), matching the element numbering.
    """
    x, w = gauss_legendre(n)
    xi, eta = np.meshgrid(x, x, indexing="xy")
    wx, wy = np.meshgrid(w, w, indexing="xy")
    return np.column_stack([xi.ravel(), eta.ravel()]), (wx * wy).ravel()


def hermite_cubics(xi: ArrayLike, h: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """1-D Hermite cubics on an element of length h, at local points xi in [-1, 1].

    x = x_left + (1 + xi) h / 2. The four functions are (value at left end, slope at left end,
    value at right end, slope at right end), so that w = H0 w_L + H1 w'_L + H2 w_R + H3 w'_R.

    Returns (H, dH/dx, d2H/dx2), each of shape (n_pts, 4), derivatives with respect to the
    physical coordinate x.
    """
    s = np.atleast_1d(np.asarray(xi, dtype=float)).ravel()
    g = 0.5 * h  # dx/dxi
    s2, s3 = s * s, s * s * s
    one = np.ones_like(s)
    h_val = 0.25 * np.column_stack(
        [2.0 - 3.0 * s + s3, g * (1.0 - s - s2 + s3), 2.0 + 3.0 * s - s3, g * (-1.0 - s + s2 + s3)]
    )
    d1 = 0.25 * np.column_stack(
        [
            -3.0 + 3.0 * s2,
            g * (-1.0 - 2.0 * s + 3.0 * s2),
            3.0 - 3.0 * s2,
            g * (-1.0 + 2.0 * s + 3.0 * s2),
        ]
    )
    d2 = 0.25 * np.column_stack(
        [6.0 * s, g * (-2.0 * one + 6.0 * s), -6.0 * s, g * (2.0 * one + 6.0 * s)]
    )
    return h_val, d1 / g, d2 / (g * g)


@dataclass(frozen=True)
class PlateShape:
    """BFS shape functions and derivatives at n_pts local points; every field is (n_pts, 16).

    Column a corresponds to element dof a = 4 * local_node + k, k = 0..3 for
    (w, w,x, w,y, w,xy); derivatives are with respect to the physical x, y.
    """

    N: FloatArray
    Nx: FloatArray
    Ny: FloatArray
    Nxx: FloatArray
    Nyy: FloatArray
    Nxy: FloatArray

    def curvature_matrix(self) -> FloatArray:
        """B = [-N,xx; -N,yy; -2 N,xy], shape (n_pts, 3, 16), so kappa = B @ w_e (Jones)."""
        return np.stack([-self.Nxx, -self.Nyy, -2.0 * self.Nxy], axis=1)


def shape_functions(mesh: PlateMesh, xi: ArrayLike, eta: ArrayLike) -> PlateShape:
    """Evaluate the 16 BFS shape functions (and derivatives) at local points.

    Parameters
    ----------
    mesh : PlateMesh
        Supplies the element size (hx, hy); all elements of the structured mesh are equal.
    xi, eta : array_like, broadcastable, values in [-1, 1]
        Local coordinates, x = x_e0 + (1 + xi) hx / 2, y = y_e0 + (1 + eta) hy / 2.

    Returns
    -------
    PlateShape with N, N,x, N,y, N,xx, N,yy, N,xy of shape (n_pts, 16), n_pts the number of
    broadcast points (flattened).
    """
    xi_b, eta_b = np.broadcast_arrays(np.asarray(xi, dtype=float), np.asarray(eta, dtype=float))
    hx0, hx1, hx2 = hermite_cubics(xi_b.ravel(), mesh.hx)
    hy0, hy1, hy2 = hermite_cubics(eta_b.ravel(), mesh.hy)
    ix, iy = _HX_INDEX, _HY_INDEX
    return PlateShape(
        N=hx0[:, ix] * hy0[:, iy],
        Nx=hx1[:, ix] * hy0[:, iy],
        Ny=hx0[:, ix] * hy1[:, iy],
        Nxx=hx2[:, ix] * hy0[:, iy],
        Nyy=hx0[:, ix] * hy2[:, iy],
        Nxy=hx1[:, ix] * hy1[:, iy],
    )


# --------------------------------------------------------------------------------------
# mesh
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlateMesh:
    """Structured mesh of nx x ny equal rectangular BFS elements on [0, lx] x [0, ly].

    Fields given: lx, ly (consistent length unit; the project uses the nondimensional
    planform 1 x b/a), nx, ny (number of elements along x and y). Derived (read-only arrays,
    excluded from equality/hash):

    * ``nodes``        (n_node, 2) node coordinates (x, y), node (i, j) = j * (nx + 1) + i
    * ``connectivity`` (n_elem, 4) element -> node, counter-clockwise from (x_min, y_min);
      element e = j * nx + i
    * ``dof_map``      (n_elem, 16) element -> global dof, dof = 4 * node + k,
      k = 0..3 for (w, w,x, w,y, w,xy)
    """

    lx: float
    ly: float
    nx: int
    ny: int
    nodes: FloatArray = field(init=False, repr=False, compare=False)
    connectivity: IntArray = field(init=False, repr=False, compare=False)
    dof_map: IntArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lx = check_number("lx", self.lx, 0.0, lo_open=True)
        ly = check_number("ly", self.ly, 0.0, lo_open=True)
        nx = check_count("nx", self.nx)
        ny = check_count("ny", self.ny)
        for name, value in (("lx", lx), ("ly", ly), ("nx", nx), ("ny", ny)):
            object.__setattr__(self, name, value)
        xs = np.linspace(0.0, lx, nx + 1)
        ys = np.linspace(0.0, ly, ny + 1)
        gx, gy = np.meshgrid(xs, ys, indexing="xy")
        nodes = np.column_stack([gx.ravel(), gy.ravel()])
        j, i = np.divmod(np.arange(nx * ny, dtype=np.intp), nx)
        n0 = j * (nx + 1) + i
        conn = np.column_stack([n0, n0 + 1, n0 + nx + 2, n0 + nx + 1]).astype(np.intp)
        dof_map = (DOFS_PER_NODE * conn[:, :, None] + np.arange(DOFS_PER_NODE)).reshape(-1, 16)
        for name, arr in (("nodes", nodes), ("connectivity", conn), ("dof_map", dof_map)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def hx(self) -> float:
        """Element length along x."""
        return self.lx / self.nx

    @property
    def hy(self) -> float:
        """Element length along y."""
        return self.ly / self.ny

    @property
    def n_node(self) -> int:
        return (self.nx + 1) * (self.ny + 1)

    @property
    def n_elem(self) -> int:
        return self.nx * self.ny

    @property
    def n_dof(self) -> int:
        return DOFS_PER_NODE * self.n_node

    @property
    def element_origin(self) -> FloatArray:
        """(n_elem, 2) coordinates of each element's (x_min, y_min) corner."""
        return self.nodes[self.connectivity[:, 0]]


def rectangular_mesh(lx: float, ly: float, nx: int, ny: int) -> PlateMesh:
    """Build a :class:`PlateMesh` of nx x ny elements on [0, lx] x [0, ly].

    Raises InvalidValueError (a ValueError naming the parameter) unless lx, ly are positive
    finite numbers and nx, ny are integers >= 1.
    """
    return PlateMesh(lx, ly, nx, ny)


def element_centroids(mesh: PlateMesh) -> FloatArray:
    """(n_elem, 2) element centroid coordinates (x, y)."""
    return mesh.element_origin + 0.5 * np.array([mesh.hx, mesh.hy])


def local_points(points: str | int | ArrayLike = "gauss") -> FloatArray:
    """Resolve a recovery-point specification to local coordinates (n_pts, 2) in [-1, 1]^2.

    ``"gauss"`` = 2 x 2 Gauss points; an int n = n x n Gauss points; ``"centroid"`` = (0, 0);
    ``"nodes"`` = the four corners in element-local node order; or an explicit array
    (n_pts, 2) of (xi, eta).
    """
    if isinstance(points, str):
        if points == "gauss":
            return gauss_points_2d(2)[0]
        if points == "centroid":
            return np.zeros((1, 2))
        if points == "nodes":
            return 2.0 * _CORNERS.astype(float) - 1.0
        fail("points", "'gauss', 'centroid', 'nodes', an int or an array of local (xi, eta) "
             "points", points)
    if isinstance(points, int | np.integer) and not isinstance(points, bool):
        return gauss_points_2d(int(points))[0]
    arr = check_array("points", points)
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        fail("points", "an array of shape (n_pts, 2)", arr)
    return arr


def point_coordinates(mesh: PlateMesh, points: str | int | ArrayLike = "gauss") -> FloatArray:
    """Physical coordinates (n_elem, n_pts, 2) of the local recovery points in each element."""
    loc = local_points(points)
    offset = 0.5 * (1.0 + loc) * np.array([mesh.hx, mesh.hy])
    return mesh.element_origin[:, None, :] + offset[None, :, :]


# --------------------------------------------------------------------------------------
# assembly
# --------------------------------------------------------------------------------------
def assemble(dof_map: IntArray, ke: FloatArray, n_dof: int) -> sp.csr_matrix:
    """COO assembly (duplicates summed) of element matrices ke (n_elem, nd, nd) into an
    (n_dof, n_dof) csr_matrix; ``dof_map`` (n_elem, nd) maps element to global dofs."""
    nd = dof_map.shape[1]
    rows = np.broadcast_to(dof_map[:, :, None], (dof_map.shape[0], nd, nd)).ravel()
    cols = np.broadcast_to(dof_map[:, None, :], (dof_map.shape[0], nd, nd)).ravel()
    mat = sp.coo_matrix((ke.ravel(), (rows, cols)), shape=(n_dof, n_dof)).tocsr()
    mat.sum_duplicates()
    return mat


def symmetrize(mat: sp.csr_matrix) -> sp.csr_matrix:
    """(mat + mat^T) / 2 as a csr_matrix (removes round-off asymmetry of an assembly)."""
    return ((mat + mat.T) * 0.5).tocsr()


def _quadrature(mesh: PlateMesh, n: int = 4) -> tuple[PlateShape, FloatArray]:
    """Shape functions at n x n Gauss points and weights times the Jacobian (hx hy / 4)."""
    pts, w = gauss_points_2d(n)
    return shape_functions(mesh, pts[:, 0], pts[:, 1]), w * (0.25 * mesh.hx * mesh.hy)


def _check_D(mesh: PlateMesh, D: ArrayLike) -> FloatArray:
    arr = check_array("D", D)
    if arr.shape == (3, 3):
        arr = np.broadcast_to(arr, (mesh.n_elem, 3, 3))
    elif arr.shape != (mesh.n_elem, 3, 3):
        fail("D", f"an array of shape (3, 3) or ({mesh.n_elem}, 3, 3)", arr)
    asym = np.abs(arr - arr.transpose(0, 2, 1)).max()
    tol = 1e-8 * max(np.abs(arr).max(), np.finfo(float).tiny)
    if asym > tol:
        fail("D", f"symmetric matrices (max |D - D^T| <= {tol:.3g})", float(asym))
    return 0.5 * (arr + arr.transpose(0, 2, 1))


def stiffness(mesh: PlateMesh, D: ArrayLike) -> sp.csr_matrix:
    """Bending stiffness matrix K_S = sum_e int_e B^T D_e B dA (paper Eq. 1, 3, 7).

    Parameters
    ----------
    mesh : PlateMesh
    D : array_like, shape (n_elem, 3, 3) or (3, 3) (same for all elements)
        Bending stiffness per element (paper Eq. 20, D = int Q̄ z^2 dz), the full anisotropic
        matrix including D16 and D26, acting on kappa = (-w,xx, -w,yy, -2 w,xy). Units N*m
        (SI) or nondimensional D/D_R. Must be symmetric.

    Returns
    -------
    scipy.sparse.csr_matrix (n_dof, n_dof), symmetric positive semi-definite (three rigid
    modes w = 1, x, y when unconstrained). 4 x 4 Gauss quadrature (exact for the element).
    """
    d = _check_D(mesh, D)
    shp, wj = _quadrature(mesh)
    b = shp.curvature_matrix()  # (g, 3, 16)
    # g_ij,ab = sum_g wJ_g B_g,ia B_g,jb : element integrals, identical for every element.
    g = np.einsum("g,gia,gjb->ijab", wj, b, b).reshape(9, 256)
    ke = (d.reshape(-1, 9) @ g).reshape(-1, 16, 16)
    ke = 0.5 * (ke + ke.transpose(0, 2, 1))
    return symmetrize(assemble(mesh.dof_map, ke, mesh.n_dof))


def mass(mesh: PlateMesh, m: ArrayLike = 1.0) -> sp.csr_matrix:
    """Consistent mass matrix M = sum_e m_e int_e N^T N dA (paper Eq. 3, 7: M̄, also C̄_A).

    m : mass per unit area (kg/m^2, or 1 in the nondimensional form), scalar or (n_elem,).
    Returns a symmetric positive definite csr_matrix (n_dof, n_dof).
    """
    me = per_element("m", m, mesh.n_elem, nonnegative=True)
    shp, wj = _quadrature(mesh)
    m0 = np.einsum("g,ga,gb->ab", wj, shp.N, shp.N)
    m0 = 0.5 * (m0 + m0.T)
    ke = me[:, None, None] * m0[None, :, :]
    return symmetrize(assemble(mesh.dof_map, ke, mesh.n_dof))


def advection(mesh: PlateMesh, flow_angle_rad: float = 0.0) -> sp.csr_matrix:
    """Piston-theory aerodynamic stiffness operator K_A (paper Eq. 2, 3, 7).

    K_A = int N^T (cos(phi) dN/dx + sin(phi) dN/dy) dA for flow at angle phi (radians,
    measured from +x towards +y) in the plate plane; phi = 0 is flow along +x, from the leading
    edge x = 0 to the trailing edge x = lx. Non-symmetric: K_A + K_A^T is the boundary term
    int_{outflow} N^T N n.u ds - int_{inflow} ..., by integration by parts. Units of length
    (the area integral of a gradient); with the nondimensional planform it is K̄_A.
    """
    phi = check_number("flow_angle_rad", flow_angle_rad)
    shp, wj = _quadrature(mesh)
    grad = np.cos(phi) * shp.Nx + np.sin(phi) * shp.Ny
    a0 = np.einsum("g,ga,gb->ab", wj, shp.N, grad)
    ke = np.broadcast_to(a0, (mesh.n_elem, 16, 16))
    return assemble(mesh.dof_map, ke, mesh.n_dof)


def load(mesh: PlateMesh, p: ArrayLike) -> FloatArray:
    """Consistent load vector f = sum_e p_e int_e N^T dA, shape (n_dof,).

    p : uniform pressure per element (Pa, or nondimensional), positive along +z; scalar or
    (n_elem,). The entries on the w dofs sum to int p dA.
    """
    pe = per_element("p", p, mesh.n_elem, nonnegative=False)
    shp, wj = _quadrature(mesh)
    f0 = wj @ shp.N  # (16,)
    f = np.zeros(mesh.n_dof)
    np.add.at(f, mesh.dof_map.ravel(), (pe[:, None] * f0[None, :]).ravel())
    return f


# --------------------------------------------------------------------------------------
# boundary conditions
# --------------------------------------------------------------------------------------
def free_dofs(mesh: PlateMesh, edges: Mapping[str, str]) -> IntArray:
    """Sorted array of unconstrained global dof indices.

    edges : mapping with keys among ``"x0"`` (x = 0, leading edge), ``"x1"`` (x = lx,
        trailing edge), ``"y0"`` (y = 0, e.g. a cantilever root), ``"y1"`` (y = ly), values
        ``"clamped"``, ``"simply_supported"`` or ``"free"``. Missing keys mean "free".

    Constraints (conforming BFS element): on an edge x = const, simply supported fixes w and
    the tangential slope w,y; clamped fixes w, w,x, w,y and w,xy (w,x = 0 along the edge
    implies w,xy = 0). On y = const, simply supported fixes w and w,x; clamped fixes all four.
    Corner nodes receive the union of the constraints of both edges.
    """
    if not isinstance(edges, Mapping):
        fail("edges", "a mapping such as {'y0': 'clamped'}", edges)
    fixed = np.zeros((mesh.n_node, DOFS_PER_NODE), dtype=bool)
    x, y = mesh.nodes[:, 0], mesh.nodes[:, 1]
    tol_x, tol_y = 1e-9 * mesh.hx, 1e-9 * mesh.hy
    for key, value in edges.items():
        bc = check_boundary_condition("edges", key, value, PLATE_EDGES)
        if bc == "free":
            continue
        if key[0] == "x":
            on_edge = np.abs(x - (0.0 if key == "x0" else mesh.lx)) < tol_x
            tangential = 2  # w,y
        else:
            on_edge = np.abs(y - (0.0 if key == "y0" else mesh.ly)) < tol_y
            tangential = 1  # w,x
        dofs = np.array([0, tangential] if bc == "simply_supported" else [0, 1, 2, 3],
                        dtype=np.intp)
        fixed[np.ix_(on_edge, dofs)] = True
    return np.flatnonzero(~fixed.ravel()).astype(np.intp)


def reduce_matrix(A: Any, free: ArrayLike) -> Any:
    """Restrict a matrix (sparse or dense) to the free dofs: A[free][:, free].

    A 1-D array (load vector) is restricted to A[free]. Sparse input returns csr_matrix.
    """
    idx = np.asarray(free, dtype=np.intp)
    if sp.issparse(A):
        return sp.csr_matrix(A.tocsr()[idx][:, idx])
    arr = np.asarray(A)
    if arr.ndim == 1:
        return arr[idx]
    return arr[np.ix_(idx, idx)]


def expand_vector(mesh: Any, free: ArrayLike, u_free: ArrayLike) -> FloatArray:
    """Scatter reduced vector(s) back to the full dof vector, zeros on constrained dofs.

    u_free : (n_free,) or (n_free, k) (e.g. a block of eigenvectors); returns (n_dof,) or
    (n_dof, k). Real or complex. ``mesh`` is any mesh with an ``n_dof`` attribute.
    """
    idx = np.asarray(free, dtype=np.intp)
    u = np.asarray(u_free)
    if u.ndim == 0 or u.shape[0] != idx.size:
        fail("u_free", f"an array with {idx.size} rows (one per free dof)", u)
    dtype = np.result_type(u.dtype, np.float64)
    full = np.zeros((mesh.n_dof,) + u.shape[1:], dtype=dtype)
    full[idx] = u
    return full


# --------------------------------------------------------------------------------------
# recovery
# --------------------------------------------------------------------------------------
def curvatures(
    mesh: PlateMesh, W: ArrayLike, points: str | int | ArrayLike = "gauss"
) -> NDArray[Any]:
    """Jones curvatures kappa = (-w,xx, -w,yy, -2 w,xy) at local points of every element.

    W : full dof vector (n_dof,) or a block (n_dof, k) of k vectors.
    points : see :func:`local_points` (default 2 x 2 Gauss points; physical coordinates from
        :func:`point_coordinates`).

    Returns (n_elem, n_pts, 3), or (n_elem, n_pts, 3, k) for a block. Units 1/length.
    Mid-plane strains of a symmetric laminate at height z are z * kappa.
    """
    w = check_dof_block(mesh, W)
    loc = local_points(points)
    shp = shape_functions(mesh, loc[:, 0], loc[:, 1])
    b = shp.curvature_matrix()  # (p, 3, 16)
    we = w[mesh.dof_map]  # (e, 16) or (e, 16, k)
    if w.ndim == 1:
        return np.einsum("pca,ea->epc", b, we)
    return np.einsum("pca,eak->epck", b, we)


def deflection_at(mesh: PlateMesh, W: ArrayLike, x: ArrayLike, y: ArrayLike) -> NDArray[Any]:
    """Interpolate w at physical points (x, y) (broadcastable arrays inside the plate).

    Returns an array of the broadcast shape of x and y, with a trailing axis k when W is a
    block (n_dof, k). Points on element boundaries use the element to the lower left
    (the field is C1, so the choice does not matter).
    """
    w = check_dof_block(mesh, W)
    xb, yb = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    shape = xb.shape
    xf, yf = xb.ravel(), yb.ravel()
    tol = 1e-9
    inside = ((xf >= -tol * mesh.lx) & (xf <= mesh.lx * (1 + tol))
              & (yf >= -tol * mesh.ly) & (yf <= mesh.ly * (1 + tol)))  # False for NaN
    if not np.all(inside):
        k = int(np.flatnonzero(~inside)[0])
        fail("(x, y)", f"points inside the plate [0, {mesh.lx:g}] x [0, {mesh.ly:g}]",
             (float(xf[k]), float(yf[k])))
    i = np.clip(np.floor(xf / mesh.hx).astype(np.intp), 0, mesh.nx - 1)
    j = np.clip(np.floor(yf / mesh.hy).astype(np.intp), 0, mesh.ny - 1)
    xi = 2.0 * (xf - i * mesh.hx) / mesh.hx - 1.0
    eta = 2.0 * (yf - j * mesh.hy) / mesh.hy - 1.0
    hx0 = hermite_cubics(xi, mesh.hx)[0]
    hy0 = hermite_cubics(eta, mesh.hy)[0]
    n = hx0[:, _HX_INDEX] * hy0[:, _HY_INDEX]  # (n_pts, 16)
    we = w[mesh.dof_map[j * mesh.nx + i]]  # (n_pts, 16[, k])
    if w.ndim == 1:
        return np.einsum("pa,pa->p", n, we).reshape(shape)
    return np.einsum("pa,pak->pk", n, we).reshape(shape + (w.shape[1],))


def nodal_deflection(mesh: PlateMesh, W: ArrayLike) -> NDArray[Any]:
    """Nodal w values on the grid, shape (ny + 1, nx + 1) (row j = y_j, column i = x_i).

    For a block (n_dof, k) the result is (ny + 1, nx + 1, k).
    """
    w = check_dof_block(mesh, W)
    return w[0::DOFS_PER_NODE].reshape((mesh.ny + 1, mesh.nx + 1) + w.shape[1:])
