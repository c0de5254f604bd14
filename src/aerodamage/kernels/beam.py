"""Euler-Bernoulli beam elements for the 2-D panel ("semi-infinite plate", paper Fig. 2).

A plate that is infinitely wide in y, loaded uniformly in y, deforms in cylindrical bending:
w = w(x), and per unit width the plate equation (paper Eq. 1) reduces to the beam equation
D11* w'''' + m w_tt = p. For a laminate, D11* is D11 (no curvature in y allowed, the
plane-strain-like cylindrical-bending case) or 1 / (D^-1)_11 (free anticlastic curvature); the
caller chooses and passes the value per element.

Elements are 2-node Hermite cubics with dofs (w, w,x) per node; node n at x_n = n * h,
global dof = 2 * n + k (k = 0: w, k = 1: w,x); element e connects nodes (e, e + 1).

Matrices (``scipy.sparse.csr_matrix``, (n_dof, n_dof)):

* :func:`stiffness`  K_S = sum_e D11_e int N''^T N'' dx
* :func:`mass`       M   = sum_e m_e int N^T N dx
* :func:`advection`  K_A = int N^T N' dx  (piston theory, flow along +x; non-symmetric)
* :func:`load`       f   = sum_e p_e int N^T dx

Units are any consistent set: per unit width, D11 in N*m, m in kg/m^2, p in Pa, length in m;
or nondimensional (length 1, D11/D_R, m = 1), in which case the matrices are the paper's
K̄_S, M̄ and K̄_A of Eq. 3 and Eq. 7 for the 2-D panel. Hermite cubic elements reproduce the
exact nodal static deflections of an Euler-Bernoulli beam under uniform load.

The API mirrors :mod:`aerodamage.kernels.plate` (whose assembly and checks it reuses);
:func:`curvatures` returns plate-compatible (n_elem, n_pts, 3) arrays with
kappa_y = kappa_xy = 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..checks import check_array, check_number, fail
from .plate import (
    BC_TYPES,
    assemble,
    check_boundary_condition,
    check_count,
    check_dof_block,
    expand_vector,
    gauss_legendre,
    hermite_cubics,
    per_element,
    reduce_matrix,
    symmetrize,
)

__all__ = [
    "BC_TYPES",
    "BEAM_ENDS",
    "DOFS_PER_NODE",
    "BeamMesh",
    "BeamShape",
    "advection",
    "beam_mesh",
    "curvatures",
    "deflection_at",
    "element_centroids",
    "expand_vector",
    "free_dofs",
    "load",
    "local_points",
    "mass",
    "nodal_deflection",
    "point_coordinates",
    "reduce_matrix",
    "shape_functions",
    "stiffness",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Number of dofs per node, in the order (w, w,x).
DOFS_PER_NODE = 2
#: End keys for :func:`free_dofs`: x = 0 (leading edge) and x = length (trailing edge).
BEAM_ENDS = ("x0", "x1")


@dataclass(frozen=True)
class BeamMesh:
    """Uniform mesh of n_elem Hermite beam elements on [0, length].

    Derived read-only arrays (excluded from equality/hash): ``nodes`` (n_node,) coordinates,
    ``connectivity`` (n_elem, 2), ``dof_map`` (n_elem, 4) with dof = 2 * node + k,
    k = 0, 1 for (w, w,x).
    """

    length: float
    n_elem: int
    nodes: FloatArray = field(init=False, repr=False, compare=False)
    connectivity: IntArray = field(init=False, repr=False, compare=False)
    dof_map: IntArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        length = check_number("length", self.length, 0.0, lo_open=True)
        n_elem = check_count("n_elem", self.n_elem)
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "n_elem", n_elem)
        nodes = np.linspace(0.0, length, n_elem + 1)
        e = np.arange(n_elem, dtype=np.intp)
        conn = np.column_stack([e, e + 1])
        dof_map = (DOFS_PER_NODE * conn[:, :, None] + np.arange(DOFS_PER_NODE)).reshape(-1, 4)
        for name, arr in (("nodes", nodes), ("connectivity", conn), ("dof_map", dof_map)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def h(self) -> float:
        """Element length."""
        return self.length / self.n_elem

    @property
    def n_node(self) -> int:
        return self.n_elem + 1

    @property
    def n_dof(self) -> int:
        return DOFS_PER_NODE * self.n_node


def beam_mesh(length: float, n_elem: int) -> BeamMesh:
    """Build a :class:`BeamMesh`; InvalidValueError (a ValueError naming the parameter) unless
    length is positive finite and n_elem an integer >= 1."""
    return BeamMesh(length, n_elem)


@dataclass(frozen=True)
class BeamShape:
    """Hermite shape functions at n_pts local points: N, N' and N'' each (n_pts, 4)."""

    N: FloatArray
    Nx: FloatArray
    Nxx: FloatArray


def shape_functions(mesh: BeamMesh, xi: ArrayLike) -> BeamShape:
    """Hermite cubics and physical derivatives at local points xi in [-1, 1] (any shape,
    flattened), x = x_e + (1 + xi) h / 2. Columns follow the element dofs
    (w_0, w,x_0, w_1, w,x_1)."""
    n, nx, nxx = hermite_cubics(xi, mesh.h)
    return BeamShape(N=n, Nx=nx, Nxx=nxx)


def _quadrature(mesh: BeamMesh, n: int = 4) -> tuple[BeamShape, FloatArray]:
    x, w = gauss_legendre(n)
    return shape_functions(mesh, x), w * (0.5 * mesh.h)


def element_centroids(mesh: BeamMesh) -> FloatArray:
    """(n_elem,) element mid-point coordinates."""
    return mesh.nodes[:-1] + 0.5 * mesh.h


def local_points(points: str | int | ArrayLike = "gauss") -> FloatArray:
    """Resolve a recovery-point specification to local coordinates (n_pts,) in [-1, 1].

    ``"gauss"`` = 2 Gauss points; an int n = n Gauss points; ``"centroid"`` = 0;
    ``"nodes"`` = (-1, 1); or an explicit 1-D array of xi values.
    """
    if isinstance(points, str):
        if points == "gauss":
            return gauss_legendre(2)[0]
        if points == "centroid":
            return np.zeros(1)
        if points == "nodes":
            return np.array([-1.0, 1.0])
        fail("points", "'gauss', 'centroid', 'nodes', an int or an array of local xi values",
             points)
    if isinstance(points, int | np.integer) and not isinstance(points, bool):
        return gauss_legendre(int(points))[0]
    arr = np.atleast_1d(check_array("points", points))
    if arr.ndim != 1:
        fail("points", "a 1-D array of local xi values", arr)
    return arr


def point_coordinates(mesh: BeamMesh, points: str | int | ArrayLike = "gauss") -> FloatArray:
    """Physical x coordinates (n_elem, n_pts) of the local recovery points."""
    loc = local_points(points)
    return mesh.nodes[:-1, None] + 0.5 * (1.0 + loc[None, :]) * mesh.h


def stiffness(mesh: BeamMesh, D11: ArrayLike) -> sp.csr_matrix:
    """Bending stiffness K_S = sum_e D11_e int N''^T N'' dx (paper Eq. 1 in cylindrical
    bending; Eq. 3, 7).

    D11 : bending stiffness per unit width (N*m, or D/D_R), scalar or (n_elem,).
    Returns a symmetric csr_matrix (n_dof, n_dof) (two rigid modes when unconstrained).
    """
    d = per_element("D11", D11, mesh.n_elem, nonnegative=True)
    shp, wj = _quadrature(mesh)
    k0 = np.einsum("g,ga,gb->ab", wj, shp.Nxx, shp.Nxx)
    k0 = 0.5 * (k0 + k0.T)
    return symmetrize(assemble(mesh.dof_map, d[:, None, None] * k0, mesh.n_dof))


def mass(mesh: BeamMesh, m: ArrayLike = 1.0) -> sp.csr_matrix:
    """Consistent mass M = sum_e m_e int N^T N dx; m mass per unit length (per unit width of
    the panel: kg/m^2, or 1 nondimensionally), scalar or (n_elem,)."""
    me = per_element("m", m, mesh.n_elem, nonnegative=True)
    shp, wj = _quadrature(mesh)
    m0 = np.einsum("g,ga,gb->ab", wj, shp.N, shp.N)
    m0 = 0.5 * (m0 + m0.T)
    return symmetrize(assemble(mesh.dof_map, me[:, None, None] * m0, mesh.n_dof))


def advection(mesh: BeamMesh) -> sp.csr_matrix:
    """Piston-theory aerodynamic stiffness K_A = int N^T N' dx (flow along +x, from x = 0 to
    x = length; paper Eq. 2, 3, 7). Non-symmetric; K_A + K_A^T = e_L e_L^T - e_0 e_0^T on the
    end w dofs. For flow along -x use -K_A."""
    shp, wj = _quadrature(mesh)
    a0 = np.einsum("g,ga,gb->ab", wj, shp.N, shp.Nx)
    return assemble(mesh.dof_map, np.broadcast_to(a0, (mesh.n_elem, 4, 4)), mesh.n_dof)


def load(mesh: BeamMesh, p: ArrayLike) -> FloatArray:
    """Consistent load vector f = sum_e p_e int N^T dx, shape (n_dof,); p uniform load per
    element (per unit length), scalar or (n_elem,). The w entries sum to int p dx."""
    pe = per_element("p", p, mesh.n_elem, nonnegative=False)
    shp, wj = _quadrature(mesh)
    f0 = wj @ shp.N
    f = np.zeros(mesh.n_dof)
    np.add.at(f, mesh.dof_map.ravel(), (pe[:, None] * f0[None, :]).ravel())
    return f


def free_dofs(mesh: BeamMesh, ends: Mapping[str, str]) -> IntArray:
    """Sorted unconstrained dof indices.

    ends : mapping with keys ``"x0"`` (x = 0) and/or ``"x1"`` (x = length), values
    ``"clamped"`` (w = w,x = 0), ``"simply_supported"`` (w = 0) or ``"free"``. Missing keys
    mean "free".
    """
    if not isinstance(ends, Mapping):
        fail("ends", "a mapping such as {'x0': 'clamped'}", ends)
    fixed = np.zeros((mesh.n_node, DOFS_PER_NODE), dtype=bool)
    for key, value in ends.items():
        bc = check_boundary_condition("ends", key, value, BEAM_ENDS)
        node = 0 if key == "x0" else mesh.n_node - 1
        if bc == "clamped":
            fixed[node, :] = True
        elif bc == "simply_supported":
            fixed[node, 0] = True
    return np.flatnonzero(~fixed.ravel()).astype(np.intp)


def curvatures(
    mesh: BeamMesh, W: ArrayLike, points: str | int | ArrayLike = "gauss"
) -> NDArray[Any]:
    """Curvatures at local points of every element, plate-compatible.

    Returns (n_elem, n_pts, 3) with (kappa_x, kappa_y, kappa_xy) = (-w,xx, 0, 0), or
    (n_elem, n_pts, 3, k) for a block W (n_dof, k). Default: 2 Gauss points per element
    (coordinates from :func:`point_coordinates`).
    """
    w = check_dof_block(mesh, W)
    loc = local_points(points)
    nxx = shape_functions(mesh, loc).Nxx  # (p, 4)
    we = w[mesh.dof_map]
    kx = -np.einsum("pa,ea...->ep...", nxx, we)
    out = np.zeros((mesh.n_elem, loc.size, 3) + w.shape[1:], dtype=kx.dtype)
    out[:, :, 0] = kx
    return out


def deflection_at(mesh: BeamMesh, W: ArrayLike, x: ArrayLike) -> NDArray[Any]:
    """Interpolate w at physical points x (array inside [0, length]); returns x's shape, with
    a trailing axis k for a block W (n_dof, k)."""
    w = check_dof_block(mesh, W)
    xa = np.asarray(x, dtype=float)
    xf = xa.ravel()
    inside = (xf >= -1e-9 * mesh.length) & (xf <= mesh.length * (1 + 1e-9))  # False for NaN
    if not np.all(inside):
        fail("x", f"points inside [0, {mesh.length:g}]", float(xf[~inside][0]))
    e = np.clip(np.floor(xf / mesh.h).astype(np.intp), 0, mesh.n_elem - 1)
    xi = 2.0 * (xf - e * mesh.h) / mesh.h - 1.0
    n = hermite_cubics(xi, mesh.h)[0]
    we = w[mesh.dof_map[e]]
    return np.einsum("pa,pa...->p...", n, we).reshape(xa.shape + w.shape[1:])


def nodal_deflection(mesh: BeamMesh, W: ArrayLike) -> NDArray[Any]:
    """Nodal w values, shape (n_node,) (or (n_node, k) for a block)."""
    return check_dof_block(mesh, W)[0::DOFS_PER_NODE]
