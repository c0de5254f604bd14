"""Failure modes of the damaged laminate below and at the flutter boundary (issue 11).

Strganac & Kim let the plate fail when "stresses grow in the presence of damage" (Fig. 5)
and find "a lower bound of dynamic pressure ... at which the presence of damage will not lead
to failure since significant stresses are not present" (Fig. 6). Flutter alone cannot give
that below the lowest flutter boundary a damage trajectory reaches, so three modes are
checked, in the fixed order of :data:`FAILURE_MODES`:

``"flutter"``
    The operating λ̄ reaches the flutter boundary λ̄_FL of the current damage state
    (Eqs. 8-13, ``kernels/flutter.py``). Always checked: beyond it the response grows without
    bound, so there is nothing left to follow.

``"saturation"`` -- the characteristic damage state (CDS)
    Reifsnider & Talug (1980) and Reifsnider (1986, "The critical element model") call the
    saturated pattern of matrix cracks in the off-axis plies the *characteristic damage
    state*: a laminate property, independent of the load history, after which matrix
    cracking stops and the damage modes that end the life take over (crack coupling,
    delamination at the crack tips, fibre breaks in the adjacent plies -- Reifsnider,
    Henneke, Stinchcomb & Duke 1983, "Damage mechanics and NDE of composite laminates").
    The growth law (``kernels/damage.py``) approaches the CDS ``xi_sat`` exponentially, so
    "saturated" needs a stated closeness: a ply of an element is **saturated** when
    ``xi >= saturation_fraction * xi_sat`` (default 0.9: with the linear ξ–α map of
    ``damage.py``, ξ ∝ crack density, so the crack density is within 10 % of the CDS).
    The laminate fails when the saturated part of any ply's planform area reaches
    ``saturation_extent`` (default 5 %): the CDS has formed over a region large enough for
    the final damage modes to start from it (the critical element of Reifsnider's model is a
    region of the laminate, not a point).

``"ply_strength"`` -- Hashin (1980) with residual strengths
    The plane-stress Hashin criteria (Z. Hashin, "Failure criteria for unidirectional fiber
    composites", J. Appl. Mech. 47:329-334, 1980), evaluated at the ply surface farther from
    the mid-plane (where ``model/plant.py`` recovers the stresses) at every Gauss point and
    every stress sample of the response::

        fibre tension      (σ1 >= 0)  (σ1/X_T)² + (τ12/S)²
        fibre compression  (σ1 < 0)   (σ1/X_C)²
        matrix tension     (σ2 >= 0)  (σ2/Y_T)² + (τ12/S)²
        matrix compression (σ2 < 0)   (σ2/(2 S_T))² + ((Y_C/(2 S_T))² − 1) σ2/Y_C + (τ12/S)²

    with the transverse shear strength S_T = Y_C/2 (Hashin's own plane-stress reduction,
    when S_T is not measured), which leaves (σ2/Y_C)² + (τ12/S)² for matrix compression. The
    ply fails where an index reaches 1. Matrix cracks lower the strengths that the matrix
    carries in proportion to the stiffness they lower: the residual strength follows the
    residual stiffness (Hahn & Kim 1976, "Proof testing of composite materials",
    J. Compos. Mater. 10:156; Reifsnider & Stinchcomb 1986, "A critical-element model of the
    residual strength and life of fatigue-loaded composite coupons", ASTM STP 907), so
    ``Y_T(ξ) = Y_T E2(ξ)/E2`` and ``S(ξ) = S G12(ξ)/G12`` with the damaged moduli of
    Eqs. 16-19 (``kernels/materials.py``). Cracks parallel to the fibres close under
    transverse compression and break no fibres, so Y_C, X_T and X_C are not reduced.
    Published strengths of the presets are in ``materials.STRENGTHS``.

The fatigue threshold -- an endurance limit of matrix cracking below which a cycle adds no
damage -- is part of the growth law (``DamageLaw.endurance``, ``kernels/damage.py``), so the
evolution and the time-domain simulator both honour it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_array, check_number, fail
from .materials import Lamina, PlyStrengths, damaged_properties, xi_limit

__all__ = [
    "DEFAULT_SATURATION_EXTENT",
    "DEFAULT_SATURATION_FRACTION",
    "FAILURE_MODES",
    "MATERIAL_MODES",
    "FailureCriteria",
    "hashin_indices",
    "hashin_bound_of_extremes",
    "hashin_upper_bound",
    "material_failure",
    "mode_code",
    "ply_strength_index",
    "residual_strength_lines",
    "residual_strengths",
    "saturated_extent",
    "saturation_reached",
]

#: The failure modes, in a fixed order (the sweep's columns; the FMU's ``failure_mode``
#: output is 1 + the index in this tuple, 0 while nothing has failed).
FAILURE_MODES: tuple[str, ...] = ("flutter", "saturation", "ply_strength")
#: The material modes (all but flutter), in the same order.
MATERIAL_MODES: tuple[str, ...] = FAILURE_MODES[1:]
#: Default closeness to the CDS at which a ply of an element counts as saturated.
DEFAULT_SATURATION_FRACTION: float = 0.9
#: Default critical saturated fraction of a ply's planform area.
DEFAULT_SATURATION_EXTENT: float = 0.05

FloatArray = NDArray[np.float64]


def mode_code(mode: str | None) -> int:
    """The integer code of a failure mode: 0 for None (no failure), else 1 + its index in
    :data:`FAILURE_MODES` (flutter 1, saturation 2, ply_strength 3)."""
    if mode is None:
        return 0
    if mode not in FAILURE_MODES:
        fail("failure_mode", "None or one of " + ", ".join(repr(m) for m in FAILURE_MODES),
             mode)
    return 1 + FAILURE_MODES.index(mode)


@dataclass(frozen=True)
class FailureCriteria:
    """Which material modes are checked, and their limits (the case's ``[failure]``).

    saturation : check the characteristic damage state.
    saturation_fraction : (0, 1]: a ply of an element is saturated at ξ >= this · ξ_sat.
    saturation_extent : (0, 1]: the CDS mode is reached when this fraction of any ply's
        planform area is saturated.
    ply_strength : check the Hashin criteria with residual strengths.
    strengths : the ply's static strengths (required when ``ply_strength``; the case
        keeps them only then).
    Flutter is always checked (module docstring).
    """

    saturation: bool = True
    saturation_fraction: float = DEFAULT_SATURATION_FRACTION
    saturation_extent: float = DEFAULT_SATURATION_EXTENT
    ply_strength: bool = False
    strengths: PlyStrengths | None = None

    def __post_init__(self) -> None:
        for name in ("saturation", "ply_strength"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                fail(f"failure.{name}", "true or false", getattr(self, name))
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in ("saturation_fraction", "saturation_extent"):
            v = check_number(f"failure.{name}", getattr(self, name), 0.0, 1.0, lo_open=True)
            object.__setattr__(self, name, v)
        if self.ply_strength and self.strengths is None:
            fail("failure.strengths", "the ply strengths X_T, X_C, Y_T, Y_C, S (required for "
                 "failure.ply_strength = true)", None)


def saturated_extent(xi: ArrayLike, xi_sat: float, fraction: float,
                     weights: ArrayLike | None = None, *, checked: bool = True) -> FloatArray:
    """(n_ply,) the saturated fraction of each ply's planform area: the weight of the
    elements whose ξ >= fraction · xi_sat, over the total weight.

    xi : (n_elem, n_ply) damage; weights : (n_elem,) element areas (None: equal, as on the
    uniform rectangular meshes of ``kernels/plate.py`` and ``kernels/beam.py``).
    ``checked=False`` (equal weights only) skips the checks of arguments the caller built
    and checked itself (the Simulator's damage update)."""
    if not checked and weights is None:
        hit = np.asarray(xi) >= fraction * xi_sat
        return np.asarray(np.add.reduce(hit, axis=0, dtype=np.float64) / hit.shape[0])
    x = check_array("xi", xi)
    if x.ndim != 2:
        fail("xi", "an array of shape (n_elem, n_ply)", x)
    sat = check_number("xi_sat", xi_sat, 0.0, lo_open=True)
    f = check_number("fraction", fraction, 0.0, 1.0, lo_open=True)
    w = np.ones(x.shape[0]) if weights is None else check_array("weights", weights)
    if w.shape != (x.shape[0],) or np.any(w < 0.0) or not w.sum() > 0.0:
        fail("weights", f"{x.shape[0]} element weights >= 0 with a positive sum", w)
    return np.asarray(w @ (x >= f * sat) / w.sum(), dtype=np.float64)


def saturation_reached(criteria: FailureCriteria, xi: ArrayLike, xi_sat: float,
                       weights: ArrayLike | None = None) -> bool:
    """Whether the CDS mode is reached: some ply's saturated extent >= saturation_extent
    (False when the mode is off)."""
    if not criteria.saturation:
        return False
    ext = saturated_extent(xi, xi_sat, criteria.saturation_fraction, weights)
    return bool(ext.max() >= criteria.saturation_extent)


def residual_strengths(strengths: PlyStrengths, lamina: Lamina,
                       xi: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(Y_T(ξ), S(ξ)) [Pa], each of the shape of ``xi``: the transverse tensile and the
    shear strength scaled by the residual transverse and shear modulus (Hahn & Kim 1976;
    module docstring)."""
    p = damaged_properties(lamina, xi)
    y_t = strengths.Y_T * np.asarray(p.E2) / lamina.E2
    s = strengths.S * np.asarray(p.G12) / lamina.G12
    return np.asarray(y_t, dtype=np.float64), np.asarray(s, dtype=np.float64)


@lru_cache(maxsize=64)
def residual_strength_lines(strengths: PlyStrengths,
                            lamina: Lamina) -> tuple[float, float, float, float]:
    """(Y_T(0), dY_T/dξ, S(0), dS/dξ) [Pa]: the residual strengths of
    :func:`residual_strengths` are linear in ξ (they scale with E2(ξ) and G12(ξ), which are
    linear in the adopted reading of Eqs. 16-19), so over any range of ξ they are least at
    one of its ends. From two evaluations (ξ = 0 and half the lamina's ξ limit); cached."""
    xi1 = 0.5 * min(xi_limit(lamina), 1.0)
    y_t, s = residual_strengths(strengths, lamina, np.array([0.0, xi1]))
    return (float(y_t[0]), float(y_t[1] - y_t[0]) / xi1, float(s[0]),
            float(s[1] - s[0]) / xi1)


def hashin_bound_of_extremes(strengths: PlyStrengths, y_t: float, s: float, sigma1: float,
                             sigma2: float, tau12: float) -> float:
    """:func:`hashin_upper_bound` (scalar arithmetic) for stresses anywhere within ±sigma1,
    ±sigma2, ±tau12 [Pa] (each >= 0) against the residual strengths y_t, s [Pa]: every
    term of each criterion at its largest value, tension and compression."""
    shear = (tau12 / s) ** 2
    fibre = max((sigma1 / strengths.X_T) ** 2 + shear, (sigma1 / strengths.X_C) ** 2)
    matrix = max((sigma2 / y_t) ** 2, (sigma2 / strengths.Y_C) ** 2) + shear
    return max(fibre, matrix)


def hashin_indices(sigma: ArrayLike, X_T: ArrayLike, X_C: ArrayLike, Y_T: ArrayLike,
                   Y_C: ArrayLike, S: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Hashin's (1980) plane-stress failure indices (fibre, matrix), each of shape (...):
    the left-hand sides of the criteria of the module docstring (failure at >= 1).

    sigma : (..., 3) ply stresses (σ1, σ2, τ12) in material axes [Pa]; the strengths [Pa],
    > 0, broadcast against sigma[..., 0] (e.g. residual Y_T(ξ) and S(ξ) per ply)."""
    s = np.asarray(sigma, dtype=np.float64)
    if s.ndim < 1 or s.shape[-1] != 3:
        fail("sigma", "an array of shape (..., 3): sigma1, sigma2, tau12 in material axes",
             s)
    s1, s2, t12 = s[..., 0], s[..., 1], s[..., 2]
    xt, xc, yt, yc, ss = (np.asarray(v, dtype=np.float64) for v in (X_T, X_C, Y_T, Y_C, S))
    shear = (t12 / ss) ** 2
    fibre = np.where(s1 >= 0.0, (s1 / xt) ** 2 + shear, (s1 / xc) ** 2)
    matrix = np.where(s2 >= 0.0, (s2 / yt) ** 2, (s2 / yc) ** 2) + shear
    return np.asarray(fibre, dtype=np.float64), np.asarray(matrix, dtype=np.float64)


def ply_strength_index(strengths: PlyStrengths, lamina: Lamina, sigma: ArrayLike,
                       xi: ArrayLike) -> FloatArray:
    """The larger Hashin index (fibre or matrix) of damaged plies, shape (...).

    sigma : (..., 3) material-axis stresses [Pa]; xi : the damage of the ply each stress
    belongs to, broadcasting against sigma[..., 0] (e.g. sigma (n_t, n_elem, n_gp, n_ply, 3)
    with xi[None, :, None, :])."""
    y_t, s = residual_strengths(strengths, lamina, xi)
    fibre, matrix = hashin_indices(sigma, strengths.X_T, strengths.X_C, y_t, strengths.Y_C,
                                   s)
    return np.maximum(fibre, matrix)


def hashin_upper_bound(strengths: PlyStrengths, lamina: Lamina, smax: ArrayLike,
                       smin: ArrayLike, xi: ArrayLike) -> float:
    """An upper bound of the largest Hashin index over a stress history, from the extreme
    values of each component alone: smax, smin (..., 3) the largest and smallest (σ1, σ2,
    τ12) over the history at each point [Pa], xi the damage of each point's ply
    (broadcasting against smax[..., 0]). Each term of each criterion takes its largest value
    over the history, so the bound is >= the index at every sample (equal for a history with
    one sample)."""
    hi = np.asarray(smax, dtype=np.float64)
    lo = np.asarray(smin, dtype=np.float64)
    y_t, s = residual_strengths(strengths, lamina, xi)
    shear = (np.maximum(np.abs(hi[..., 2]), np.abs(lo[..., 2])) / s) ** 2
    fibre = np.maximum((np.maximum(hi[..., 0], 0.0) / strengths.X_T) ** 2 + shear,
                       (np.minimum(lo[..., 0], 0.0) / strengths.X_C) ** 2)
    matrix = np.maximum((np.maximum(hi[..., 1], 0.0) / y_t) ** 2,
                        (np.minimum(lo[..., 1], 0.0) / strengths.Y_C) ** 2) + shear
    return float(np.maximum(fibre, matrix).max())


def material_failure(criteria: FailureCriteria, xi: ArrayLike, xi_sat: float,
                     strength_index: float | None) -> tuple[str, ...]:
    """The material modes reached (in :data:`MATERIAL_MODES` order): the CDS by ``xi``
    (n_elem, n_ply), ply strength when ``strength_index`` (the largest Hashin index over
    the response, None: not evaluated) is >= 1. Modes that are off are never reached."""
    reached = []
    if saturation_reached(criteria, xi, xi_sat):
        reached.append("saturation")
    if criteria.ply_strength and strength_index is not None and strength_index >= 1.0:
        reached.append("ply_strength")
    return tuple(reached)
