"""The reduced-order aeroelastic plant of a case: fixed modal basis, damaged stiffness,
stress and output operators.

Everything the time-domain evolution needs, precomputed once per case so that a damage
update and a time step are small dense linear algebra (no FE assembly, no Python loops
over elements or plies):

* a Ritz basis Φ (n_dof, n): the lowest in-vacuo modes of the plate at a reference damage
  state ``xi_basis``, mass normalised (Φᵀ M̄ Φ = I). A damaged K̄_S(ξ) is projected on it;
  the paper notes that "differences in the mode shapes due to damage are not remarkable",
  but they are large enough to move λ̄_FL by percents, so the evolution re-bases
  (:func:`rebase`, :func:`current_plant`) on the current damage state whenever ξ has moved
  by more than ``REBASE_DXI`` (``tests/test_evolution.py`` checks the result against fresh
  bases).
* the projection tensor G[e, c] = Φ_eᵀ k_c Φ_e (n_elem, n_c, n, n) of the element stiffness
  for a unit bending-stiffness component c, so that
  K_r(ξ) = Φᵀ K̄_S(ξ) Φ = Σ_e Σ_c D̄_c(ξ_e) G[e, c] is one tensor contraction (Eq. 20 -> 3).
* K_Ar = Φᵀ K̄_A Φ and the modal load of a unit uniform pressure, Φᵀ ∫Nᵀ dĀ · a⁴/D_R [m/Pa].
* curvature operators Ψ (n_elem, n_gp, 3, n) [1/m per m of modal amplitude] at the 2x2
  Gauss points, and the damaged stress operators built from them (``stress_operators``).

Modal coordinates η have units of metres (the w dofs of the nondimensional model are
displacements in metres, see ``assembly.py``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..case.loader import Case
from ..kernels import beam, dynamics, modal, plate
from ..kernels.laminate import ply_stresses, stress_transform
from .assembly import (
    Model,
    bending_stiffness,
    build_model,
    damping_per_lambda,
    structural_stiffness,
)

FloatArray = NDArray[np.float64]

#: (row, column) of the independent bending-stiffness components D11, D22, D66, D12, D16, D26
_PLATE_COMPONENTS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@dataclass(frozen=True, eq=False)
class Plant:
    """Reduced operators of one case (immutable; shared by simulator copies and states).

    Attributes (n = number of modes, n_sig = n_elem · n_gp · n_ply):
    model : the assembled ``model.Model``.
    basis : the undamaged in-vacuo ``modal.ModalBasis`` on the free dofs.
    phi_full : (n_dof, n) the basis on all dofs (zeros on constrained dofs).
    G : (n_elem, n_c, n, n) stiffness projection tensor (n_c = 6 plate, 1 panel).
    KAr : (n, n) reduced K̄_A.
    load : (n,) modal load of a unit uniform pressure [m/Pa].
    psi : (n_elem, n_gp, 3, n) Jones curvatures at the Gauss points per unit η [1/m²].
    tip_te, tip_le : (n,) deflection at the trailing- and leading-edge tip corners per unit η.
    mid_psi : (3, n) curvature at the plate mid-point; mid_elem : its element.
    gauss_xy : (n_elem, n_gp, 2) nondimensional Gauss-point coordinates (x/a, y/a).
    ke : (n_c, n_e_dof, n_e_dof) element stiffness per unit bending-stiffness component.
    xi_basis : (n_elem, n_ply) the damage state whose modes form the basis.
    """

    model: Model
    basis: modal.ModalBasis
    phi_full: FloatArray
    G: FloatArray
    KAr: FloatArray
    load: FloatArray
    psi: FloatArray
    tip_te: FloatArray
    tip_le: FloatArray
    mid_psi: FloatArray
    mid_elem: int
    gauss_xy: FloatArray
    ke: FloatArray
    xi_basis: FloatArray

    @property
    def n(self) -> int:
        return int(self.basis.n_modes)

    @property
    def case(self) -> Case:
        return self.model.case

    @property
    def n_gp(self) -> int:
        return int(self.psi.shape[1])

    @functools.cached_property
    def damping_per_lambda(self) -> float:
        """ḡ²/λ̄ of the case (Eq. 6; computed once: every operating system needs it)."""
        return damping_per_lambda(self.model.case)


def _unit_element_stiffness(model: Model) -> FloatArray:
    """Element stiffness matrices for unit bending-stiffness components, (n_c, n_e_dof, n_e_dof).

    All elements of the structured mesh have the same size, so one single-element mesh of
    that size gives them (through the public FE assembly, in element-dof order).
    """
    mesh = model.mesh
    if isinstance(mesh, plate.PlateMesh):
        one = plate.rectangular_mesh(mesh.hx, mesh.hy, 1, 1)
        order = one.dof_map[0]
        mats = []
        for r, c in _PLATE_COMPONENTS:
            d = np.zeros((3, 3))
            d[r, c] = d[c, r] = 1.0
            k = plate.stiffness(one, d).toarray()
            mats.append(k[np.ix_(order, order)])
        return np.stack(mats)
    one_beam = beam.beam_mesh(mesh.h, 1)
    order = one_beam.dof_map[0]
    k = beam.stiffness(one_beam, 1.0).toarray()
    return np.asarray(k[np.ix_(order, order)][None])


def build_plant(case: Case, n_modes: int | None = None,
                xi: FloatArray | None = None) -> Plant:
    """Precompute the reduced operators of ``case`` on the modal basis of the damage state
    ``xi`` (undamaged by default)."""
    model = build_model(case)
    n = min(case.mesh.n_modes if n_modes is None else int(n_modes), model.free.size)
    xi_b = np.zeros((model.n_elem, model.n_ply)) if xi is None else np.asarray(xi, float)
    return _on_basis(model, _unit_element_stiffness(model), xi_b, n)


#: the modal basis is re-computed when any ξ has moved this much from the basis' state
REBASE_DXI = 0.02


def rebase(plant: Plant, xi: FloatArray) -> Plant:
    """The same plant on the modal basis of the damage state ξ.

    Damage changes the mode shapes enough to matter for flutter (λ̄_FL on the fixed
    undamaged basis drifts from the answer on the damaged plate's own modes in proportion to
    ξ), so the evolution re-bases whenever the damage has changed by more than
    ``REBASE_DXI`` (:func:`current_plant`).
    """
    return _on_basis(plant.model, plant.ke, np.asarray(xi, float), plant.n)


def current_plant(plant: Plant, xi: FloatArray) -> Plant:
    """``plant`` itself, or re-based on ξ when the damage has moved more than REBASE_DXI
    from the state of its basis (:func:`rebase`)."""
    if float(np.max(np.abs(xi - plant.xi_basis))) > REBASE_DXI:
        return rebase(plant, xi)
    return plant


def transfer(old: Plant, new: Plant) -> FloatArray:
    """T (n_new, n_old) with η_new = T η_old: M̄-orthogonal projection of a response on the
    old basis onto the new one (exact where the old response lies in the new span)."""
    return new.basis.Phi.T @ (new.model.M @ old.basis.Phi)


def _on_basis(model: Model, ke: FloatArray, xi_b: FloatArray, n: int) -> Plant:
    case = model.case
    basis = modal.modal_basis(structural_stiffness(model, xi_b), model.M, n)
    fe = model.fe
    mesh = model.mesh
    phi_full = plate.expand_vector(mesh, model.free, basis.Phi)
    phi_e = phi_full[mesh.dof_map]  # (n_elem, n_e_dof, n)
    # G[e, c] = Φ_eᵀ k_c Φ_e as batched matrix products (einsum's own path choice is much
    # slower here for some basis sizes)
    G = np.swapaxes(phi_e, 1, 2)[:, None] @ (ke[None] @ phi_e[:, None])
    KAr = basis.Phi.T @ (model.KA @ basis.Phi)
    a = case.geometry.chord
    f_unit = fe.load(mesh, 1.0)[model.free] * a**4 / model.D_R
    load = basis.Phi.T @ f_unit
    psi = fe.curvatures(mesh, phi_full) / a**2  # (n_elem, n_gp, 3, n)
    gauss_xy = fe.point_coordinates(mesh, "gauss")
    if isinstance(mesh, plate.PlateMesh):
        tip_te, tip_le, mid_elem, mid_psi = _plate_points(mesh, phi_full, case.geometry.aspect)
    else:
        tip_te, tip_le, mid_elem, mid_psi = _beam_points(mesh, phi_full)
    mid_psi = mid_psi / a**2
    xi_b = xi_b.copy()
    for arr in (phi_full, G, KAr, load, psi, tip_te, tip_le, mid_psi, gauss_xy, xi_b):
        arr.setflags(write=False)
    return Plant(model=model, basis=basis, phi_full=phi_full, G=G, KAr=KAr, load=load,
                 psi=psi, tip_te=tip_te, tip_le=tip_le, mid_psi=mid_psi,
                 mid_elem=int(mid_elem), gauss_xy=gauss_xy, ke=ke, xi_basis=xi_b)


def _plate_points(mesh: plate.PlateMesh, phi_full: FloatArray, aspect: float
                  ) -> tuple[FloatArray, FloatArray, int, FloatArray]:
    """Deflection per unit η at the trailing- and leading-edge tip corners (x̄ = 1, 0 at
    ȳ = b/a), and the element and FE curvature per unit η at the plate mid-point."""
    tip_te = np.asarray(plate.deflection_at(mesh, phi_full, 1.0, aspect))
    tip_le = np.asarray(plate.deflection_at(mesh, phi_full, 0.0, aspect))
    xm, ym = 0.5, 0.5 * aspect
    i = min(int(xm / mesh.hx), mesh.nx - 1)
    j = min(int(ym / mesh.hy), mesh.ny - 1)
    mid_elem = j * mesh.nx + i
    loc = np.array([[2 * (xm - i * mesh.hx) / mesh.hx - 1,
                     2 * (ym - j * mesh.hy) / mesh.hy - 1]])
    mid_psi = np.asarray(plate.curvatures(mesh, phi_full, loc)[mid_elem, 0])
    return tip_te, tip_le, int(mid_elem), mid_psi


def _beam_points(mesh: beam.BeamMesh, phi_full: FloatArray
                 ) -> tuple[FloatArray, FloatArray, int, FloatArray]:
    """As :func:`_plate_points` for the 2-D panel: both "tips" are the end x̄ = 1."""
    tip_te = np.asarray(beam.deflection_at(mesh, phi_full, 1.0))
    tip_le = tip_te.copy()
    mid_elem = min(int(0.5 / mesh.h), mesh.n_elem - 1)
    loc = np.array([2 * (0.5 - mid_elem * mesh.h) / mesh.h - 1])
    mid_psi = np.asarray(beam.curvatures(mesh, phi_full, loc)[mid_elem, 0])
    return tip_te, tip_le, int(mid_elem), mid_psi


def stiffness_components(plant: Plant, xi: FloatArray) -> FloatArray:
    """D̄_c(ξ) per element, (n_elem, n_c): the damaged bending stiffness (Eqs. 15-20) / D_R."""
    dbar = bending_stiffness(plant.model, xi)
    if plant.model.is_plate:
        return np.stack([dbar[:, r, c] for r, c in _PLATE_COMPONENTS], axis=1)
    return dbar[:, 0, 0][:, None]


def reduced_stiffness(plant: Plant, xi: FloatArray) -> FloatArray:
    """K_r(ξ) = Φᵀ K̄_S(ξ) Φ, (n, n), for a damage field ξ (n_elem, n_ply)."""
    k = np.einsum("ec,ecmn->mn", stiffness_components(plant, xi), plant.G, optimize=True)
    return 0.5 * (k + k.T)


def reduced_system(plant: Plant, xi: FloatArray) -> modal.ReducedSystem:
    """The Eq. 7 system of the damage state ξ on the plant's fixed basis (M_r = I)."""
    n = plant.n
    return modal.ReducedSystem(reduced_stiffness(plant, xi), plant.KAr, np.eye(n))


def grows(disc: dynamics.Discretisation | NDArray[np.inexact[Any]]) -> bool:
    """Whether a discretised operating system (or one with the eigenvalues ``disc`` of its A)
    has a growing root (Re s > 0 beyond round-off; an undamped system at q = 0 is neutrally
    stable, not failed)."""
    s = disc.s if isinstance(disc, dynamics.Discretisation) else np.asarray(disc)
    return bool(np.max(s.real) > 1e-9 * max(float(np.max(np.abs(s))), 1.0))


def operating_system(plant: Plant, kr: FloatArray, lam: float) -> dynamics.ModalSystem:
    """η'' + ḡ η' + (K_r + λ̄ K_Ar) η = f in t̄ = ω0 t (Eq. 3 on the modal basis), for the
    reduced structural stiffness K_r = ``reduced_stiffness(plant, ξ)`` (n, n) and ḡ of
    Eq. 6 at λ̄ = ``lam``."""
    g = math.sqrt(max(lam, 0.0) * plant.damping_per_lambda)
    K = kr + lam * plant.KAr
    if not (math.isfinite(g) and np.isfinite(K).all()):
        return dynamics.ModalSystem(K, g * np.eye(plant.n))  # the checks name the bad value
    # built from the plant's checked matrices: no per-step re-validation or copies
    return dynamics.ModalSystem.of_checked(K, g * np.eye(plant.n))


@dataclass(frozen=True)
class StressOperators:
    """Linear maps from modal amplitudes η [m] to stresses [Pa] for one damage state.

    sigma2 : (n_elem, n_gp, n_ply, n) transverse ply stress σ2 (material axes) at the ply
        surface farther from the mid-plane, at each Gauss point.
    ply_xy : (n_elem, n_gp, n_ply, 3, n) ply stresses in plate axes (σx, σy, τxy) at the same
        points (Figs. 7: spanwise stress σy of each lamina).
    mid_sigma_y : (n,) spanwise stress σy at the plate mid-point, outer (top) ply surface.
    """

    sigma2: FloatArray
    ply_xy: FloatArray
    mid_sigma_y: FloatArray


def stress_operators(plant: Plant, xi: FloatArray) -> StressOperators:
    """Stress operators of the damaged laminate (Eqs. 14-20 with the ply's damaged Q)."""
    case = plant.case
    unit = np.eye(3)[None]  # (1, 3 basis curvatures, 3)
    s12 = ply_stresses(case.material, case.layup, xi[:, None, :], unit, where="max")
    # s12: (n_elem, 3 basis, n_ply, 3 comp) material-axis stress per unit curvature
    t_inv = stress_transform(-case.layup.theta)  # (n_ply, 3, 3) = T⁻¹ (material -> plate)
    sxy = np.einsum("kij,ebkj->ebki", t_inv, s12)
    sigma2 = np.einsum("ebk,egbm->egkm", s12[..., 1], plant.psi, optimize=True)
    ply_xy = np.einsum("ebki,egbm->egkim", sxy, plant.psi, optimize=True)
    # mid-point, outer ply at its outer surface (top ply, z = h/2)
    top = s12.shape[2] - 1
    e = plant.mid_elem
    s_top = ply_stresses(case.material, case.layup, xi[e], np.eye(3), where="top")[:, top]
    sxy_top = s_top @ t_inv[top].T  # (3 basis, 3 comp) in plate axes
    mid_sigma_y = sxy_top[:, 1] @ plant.mid_psi
    return StressOperators(sigma2=sigma2, ply_xy=ply_xy, mid_sigma_y=mid_sigma_y)


__all__ = [
    "REBASE_DXI",
    "Plant",
    "StressOperators",
    "build_plant",
    "current_plant",
    "grows",
    "operating_system",
    "rebase",
    "reduced_stiffness",
    "reduced_system",
    "stiffness_components",
    "stress_operators",
    "transfer",
]
