"""Case -> the assembled nondimensional aeroelastic model of Eq. 3 / Eq. 7.

The finite-element matrices are built on the nondimensional planform (x̄ = x/a ∈ [0, 1],
ȳ = y/a ∈ [0, b/a]; see ``docs/CONVENTIONS.md``) with unit mass per area and
D̄ = D*/D_R, where D_R = E2 h³ is the paper's reference stiffness (Eqs. 4-5, E2 of the
*undamaged* lamina, h the laminate thickness) and D* = D - B A⁻¹ B the bending stiffness of
the laminate with in-plane resultants N = 0 (D* = D for the symmetric laminates of the
paper). The matrices are then the paper's

* K̄_S  structural stiffness, a function of the damage state ξ[element, ply] (Eqs. 15-20),
* K̄_A  piston-theory aerodynamic stiffness ∫ Nᵀ ∂N/∂x̄ dĀ (Eq. 2, flow along +x̄, or at the
  case's flow angle),
* M̄ = C̄_A  mass and aerodynamic damping ∫ Nᵀ N dĀ,

restricted to the unconstrained dofs, so that [K̄_S + λ̄ K̄_A - κ M̄] w̄ = 0 (Eq. 7) and
κ = (ω/ω0)² in vacuo, ω0 = sqrt(D_R/(ρ h a⁴)) (Eq. 4).

The displacement dofs of the nondimensional model are w [m] and its derivatives with
respect to x̄, ȳ: a slope dof w,x̄ = a·w,x, so physical curvatures are the FE curvatures
divided by a² (``plant.py`` does this for its stress operators).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..case.loader import Case
from ..checks import InvalidValueError, allowed_range, fail
from ..kernels import aero, beam, modal, plate
from ..kernels.laminate import abd, reduced_bending_stiffness
from ..kernels.materials import xi_limit

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Model:
    """The damage-independent part of the aeroelastic model of a case.

    Attributes
    ----------
    case : the validated case.
    mesh : ``plate.PlateMesh`` on [0, 1] x [0, b/a], or ``beam.BeamMesh`` on [0, 1].
    free : (n_free,) indices of the unconstrained dofs.
    KA, M : (n_free, n_free) sparse K̄_A and M̄ (= C̄_A).
    D_R : reference stiffness E2 h³ [N·m].
    rho_h : mass per area ρ h [kg/m²].
    omega0 : reference frequency sqrt(D_R/(ρ h a⁴)) [rad/s], Eq. 4.
    """

    case: Case
    mesh: plate.PlateMesh | beam.BeamMesh
    free: NDArray[np.intp]
    KA: sp.csr_matrix
    M: sp.csr_matrix
    D_R: float
    rho_h: float
    omega0: float

    @property
    def is_plate(self) -> bool:
        return isinstance(self.mesh, plate.PlateMesh)

    @property
    def n_elem(self) -> int:
        return int(self.mesh.n_elem)

    @property
    def n_ply(self) -> int:
        return self.case.layup.n_ply

    @property
    def fe(self) -> ModuleType:
        """The FE module (``plate`` or ``beam``) matching the mesh."""
        return plate if self.is_plate else beam


def build_model(case: Case) -> Model:
    """Assemble the damage-independent matrices of ``case`` (mesh, K̄_A, M̄, free dofs)."""
    mesh: plate.PlateMesh | beam.BeamMesh
    if case.geometry.model == "plate":
        mesh = plate_mesh = plate.rectangular_mesh(1.0, case.geometry.aspect, case.mesh.nx,
                                                   case.mesh.ny)
        free = plate.free_dofs(plate_mesh, case.edge_map)
        ka = plate.advection(plate_mesh, np.deg2rad(case.aero.flow_angle_deg))
        m = plate.mass(plate_mesh, 1.0)
    else:
        mesh = beam_mesh = beam.beam_mesh(1.0, case.mesh.nx)
        free = beam.free_dofs(beam_mesh, case.edge_map)
        ka = beam.advection(beam_mesh)
        m = beam.mass(beam_mesh, 1.0)
    return Model(case=case, mesh=mesh, free=free,
                 KA=plate.reduce_matrix(ka, free), M=plate.reduce_matrix(m, free),
                 D_R=case.reference_stiffness, rho_h=case.mass_per_area,
                 omega0=case.omega0)


def damage_field(model: Model, xi: ArrayLike | None = None) -> FloatArray:
    """The damage state as an (n_elem, n_ply) array.

    ``xi`` may be None (the case's uniform ξ), a scalar (uniform), an (n_ply,) array (per ply,
    uniform over the plate) or an (n_elem, n_ply) array. Values are checked against the
    lamina model's valid range [0, xi_limit) (InvalidValueError naming ``xi``).
    """
    shape = (model.n_elem, model.n_ply)
    if xi is None:
        xi = model.case.xi_uniform
    arr = np.asarray(xi, dtype=float)
    try:
        out = np.broadcast_to(arr, shape).copy()
    except ValueError:
        raise InvalidValueError("xi", f"a number, an array of shape ({model.n_ply},) (per ply) "
                                f"or {shape} (per element and ply)", arr) from None
    limit = xi_limit(model.case.material)
    if not np.all(np.isfinite(out)) or out.min() < 0.0 or out.max() >= limit:
        bad = out[~np.isfinite(out) | (out < 0) | (out >= limit)].flat[0]
        fail("xi", f"{allowed_range(0.0, limit, hi_open=True)} (below the xi limit of "
             f"{model.case.material.name})", float(bad))
    return out


def bending_stiffness(model: Model, xi: ArrayLike | None = None) -> FloatArray:
    """Nondimensional bending stiffness D̄ = D*/D_R per element, shape (n_elem, 3, 3).

    Eq. 20 with the damaged lamina of Eqs. 15-19 in each ply of each element.
    """
    a, b, d = abd(model.case.material, model.case.layup, damage_field(model, xi))
    return reduced_bending_stiffness(a, b, d) / model.D_R


def structural_stiffness(model: Model, xi: ArrayLike | None = None) -> sp.csr_matrix:
    """K̄_S(ξ) restricted to the free dofs (sparse, symmetric)."""
    d_bar = bending_stiffness(model, xi)
    mesh = model.mesh
    if isinstance(mesh, plate.PlateMesh):
        k = plate.stiffness(mesh, d_bar)
    else:
        k = beam.stiffness(mesh, d_bar[:, 0, 0])
    return plate.reduce_matrix(k, model.free)


# ------------------------------------------------------------------------ flutter analysis
def flutter_basis_size(model: Model) -> int:
    """Modes of the flutter analysis: the case's ``mesh.n_modes``, at most the free dofs."""
    return min(model.case.mesh.n_modes, int(model.free.size))


def modes(model: Model, xi: ArrayLike | None = None, n_modes: int | None = None
          ) -> modal.ModalBasis:
    """In-vacuo modal basis of K̄_S(ξ) (κ0 = (ω/ω0)², mass-normalised Φ on the free dofs);
    ``n_modes`` modes (at most the free dofs), by default :func:`flutter_basis_size`."""
    n = flutter_basis_size(model) if n_modes is None else min(n_modes, model.free.size)
    return modal.modal_basis(structural_stiffness(model, xi), model.M, n)


def reduced_system(model: Model, xi: ArrayLike | None = None,
                   basis: modal.ModalBasis | None = None) -> modal.ReducedSystem:
    """The reduced Eq. 7 system on a modal basis (the in-vacuo modes of ξ by default).

    Passing the basis of another damage state (e.g. the undamaged modes during an evolution)
    gives a Ritz projection of the damaged stiffness on that fixed basis.
    """
    k = structural_stiffness(model, xi)
    if basis is None:
        basis = modal.modal_basis(k, model.M, flutter_basis_size(model))
    return modal.reduce(basis, k, model.KA, model.M)


def damping_per_lambda(case: Case) -> float:
    """ḡ²/λ̄ of the case: μ/M (Eq. 13, "high-mach") or the full Eq. 6 factor ("exact")."""
    return float(aero.damping_factor(case.mass_ratio, case.aero.mach,
                                     approx=case.aero.damping_form == "high-mach"))
