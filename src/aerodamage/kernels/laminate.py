"""Classical laminate theory with ply-level damage (Jones; Strganac & Kim Eqs. 14, 15, 20).

Conventions (docs/CONVENTIONS.md): SI units; ply angle theta from the plate x axis to the fibre
(1) direction; plies listed bottom (z = -h/2) to top (z = +h/2); Voigt vectors
(x, y, xy) with engineering shear strain gamma_xy; curvature kappa = (-w,xx, -w,yy, -2 w,xy);
strain at height z: eps = eps0 + z kappa.

    {N; M} = [[A, B], [B, D]] {eps0; kappa}                                   (Eq. 14)
    (A, B, D) = sum_k Qbar_k (z_k+1 - z_k, (z_k+1^2 - z_k^2)/2, (z_k+1^3 - z_k^3)/3)  (Eq. 20)

with Qbar_k the transformed damaged reduced stiffness of ply k (Eq. 15 with the damaged
constants of ``materials.damaged_properties``). A [N/m], B [N], D [N m].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_array, check_choice, fail
from .materials import Lamina, damaged_properties

__all__ = [
    "Layup",
    "q_matrix",
    "qbar",
    "stress_transform",
    "abd",
    "reduced_bending_stiffness",
    "ply_stresses",
]

Where = Literal["top", "mid", "bottom", "max"]


@dataclass(frozen=True)
class Layup:
    """Stacking sequence, bottom ply first.

    Attributes:
        angles_deg: ply angles [deg], tuple of n_ply finite floats.
        ply_thickness: ply thicknesses [m], tuple of n_ply positive finite floats; a single
            number (or a 1-tuple) is broadcast to all plies.

    Raises InvalidValueError (a ValueError) naming the field (``angles_deg``,
    ``ply_thickness``) for values that are not numbers, non-finite angles, thicknesses
    <= 0 or a thickness count that does not match the ply count.
    """

    angles_deg: tuple[float, ...]
    ply_thickness: tuple[float, ...]

    def __post_init__(self) -> None:
        try:
            angles = tuple(float(a) for a in np.atleast_1d(np.asarray(self.angles_deg)))
        except (TypeError, ValueError):
            fail("angles_deg", "a sequence of ply angles in degrees", self.angles_deg)
        if len(angles) == 0:
            fail("angles_deg", "at least one ply angle", self.angles_deg)
        check_array("angles_deg", angles)
        try:
            t = tuple(float(v) for v in np.atleast_1d(np.asarray(self.ply_thickness)))
        except (TypeError, ValueError):
            fail("ply_thickness", "a number or a sequence of numbers [m]", self.ply_thickness)
        if len(t) == 1 and len(angles) > 1:
            t = t * len(angles)
        if len(t) != len(angles):
            fail("ply_thickness", f"one thickness per ply ({len(angles)} plies) or a single "
                 "value", t)
        check_array("ply_thickness", t, lo=0.0, lo_open=True)
        object.__setattr__(self, "angles_deg", angles)
        object.__setattr__(self, "ply_thickness", t)

    @classmethod
    def symmetric(cls, half_angles_deg: ArrayLike, ply_thickness: float) -> Layup:
        """Symmetric layup [half]_s: the given plies (bottom up) then their mirror image."""
        half = [float(a) for a in np.atleast_1d(np.asarray(half_angles_deg))]
        return cls(tuple(half + half[::-1]), (float(ply_thickness),))

    @property
    def n_ply(self) -> int:
        """Number of plies."""
        return len(self.angles_deg)

    @property
    def thickness(self) -> float:
        """Total thickness h [m]."""
        return float(sum(self.ply_thickness))

    @property
    def theta(self) -> NDArray[np.float64]:
        """Ply angles [rad], shape (n_ply,)."""
        return np.deg2rad(np.asarray(self.angles_deg, dtype=float))

    @property
    def z(self) -> NDArray[np.float64]:
        """Ply interface coordinates [m], shape (n_ply + 1,), from -h/2 (bottom) to +h/2."""
        t = np.asarray(self.ply_thickness, dtype=float)
        return np.concatenate(([0.0], np.cumsum(t))) - 0.5 * t.sum()

    @property
    def z_mid(self) -> NDArray[np.float64]:
        """Ply mid-surface coordinates [m], shape (n_ply,)."""
        z = self.z
        return 0.5 * (z[1:] + z[:-1])

    @property
    def is_symmetric(self) -> bool:
        """True if angles and thicknesses are mirror-symmetric about the mid-plane."""
        return (
            self.angles_deg == self.angles_deg[::-1]
            and self.ply_thickness == self.ply_thickness[::-1]
        )


def q_matrix(E1: ArrayLike, E2: ArrayLike, nu12: ArrayLike, G12: ArrayLike) -> NDArray[np.float64]:
    """Reduced (plane-stress) stiffness in material axes, paper Eq. (15) / Jones Eq. 2.61.

    Q11 = E1/(1 - nu12 nu21), Q22 = E2/(1 - nu12 nu21), Q12 = nu12 E2/(1 - nu12 nu21),
    Q66 = G12, nu21 = nu12 E2 / E1.

    Args: broadcastable arrays of shape (...) [Pa, Pa, -, Pa].
    Returns: Q of shape (..., 3, 3) [Pa], Voigt order (1, 2, 12), engineering shear strain.
    """
    E1, E2, nu12, G12 = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (E1, E2, nu12, G12))
    )
    nu21 = nu12 * E2 / E1
    den = 1.0 - nu12 * nu21
    Q = np.zeros(E1.shape + (3, 3))
    Q[..., 0, 0] = E1 / den
    Q[..., 1, 1] = E2 / den
    Q[..., 0, 1] = Q[..., 1, 0] = nu12 * E2 / den
    Q[..., 2, 2] = G12
    return Q


def stress_transform(theta_rad: ArrayLike) -> NDArray[np.float64]:
    """Stress transformation T(theta), Jones Eq. 2.76: {s1, s2, t12} = T {sx, sy, txy}.

    T = [[c^2, s^2, 2sc], [s^2, c^2, -2sc], [-sc, sc, c^2 - s^2]], shape (..., 3, 3) for
    theta of shape (...). The same T maps tensor strains (eps_x, eps_y, gamma_xy/2); for
    engineering strains use R T R^-1 = T^-T (Reuter matrix R = diag(1, 1, 2)).
    """
    th = np.asarray(theta_rad, dtype=float)
    c, s = np.cos(th), np.sin(th)
    T = np.empty(th.shape + (3, 3))
    T[..., 0, 0] = c * c
    T[..., 0, 1] = s * s
    T[..., 0, 2] = 2.0 * s * c
    T[..., 1, 0] = s * s
    T[..., 1, 1] = c * c
    T[..., 1, 2] = -2.0 * s * c
    T[..., 2, 0] = -s * c
    T[..., 2, 1] = s * c
    T[..., 2, 2] = c * c - s * s
    return T


def qbar(Q: ArrayLike, theta_rad: ArrayLike) -> NDArray[np.float64]:
    """Transformed reduced stiffness, Jones Eq. 2.84: Qbar = T^-1 Q R T R^-1 = T^-1 Q T^-T.

    Args:
        Q: (..., 3, 3) stiffness in material axes [Pa].
        theta_rad: ply angle(s) [rad], shape broadcastable with Q.shape[:-2].
    Returns: Qbar of shape (..., 3, 3) [Pa] in plate axes (x, y, xy), engineering shear.
    """
    Q = np.asarray(Q, dtype=float)
    Tinv = stress_transform(-np.asarray(theta_rad, dtype=float))  # T(theta)^-1 = T(-theta)
    # Qbar_il = sum_jk Tinv_ij Tinv_lk Q_jk, applied as a (9 x 9) operator (fast matmul)
    op = np.einsum("...ij,...lk->...iljk", Tinv, Tinv).reshape(Tinv.shape[:-2] + (9, 9))
    out = op @ Q.reshape(Q.shape[:-2] + (9, 1))
    return out.reshape(out.shape[:-2] + (3, 3))


def _xi_plies(layup: Layup, xi: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(xi, dtype=float)
    if arr.ndim == 0:
        arr = np.broadcast_to(arr, (layup.n_ply,))
    if arr.shape[-1] != layup.n_ply:
        fail("xi", f"a scalar or an array of shape (..., {layup.n_ply}) (one value per ply)",
             arr)
    return arr


def _ply_q(lamina: Lamina, layup: Layup, xi: ArrayLike) -> tuple[NDArray, NDArray]:
    """Damaged material-axis Q and plate-axis Qbar per ply, each (..., n_ply, 3, 3)."""
    p = damaged_properties(lamina, _xi_plies(layup, xi))
    Q = q_matrix(p.E1, p.E2, p.nu12, p.G12)
    return Q, qbar(Q, layup.theta)


def abd(
    lamina: Lamina, layup: Layup, xi: ArrayLike = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Damaged laminate stiffness matrices A, B, D (paper Eqs. 14, 20).

    Args:
        lamina: ply material (all plies).
        layup: stacking sequence.
        xi: per-ply damage, scalar, (n_ply,) or (..., n_ply) (e.g. (n_elem, n_ply)).
    Returns:
        (A, B, D) each of shape (..., 3, 3): A [N/m], B [N], D [N m].
    """
    _, Qb = _ply_q(lamina, layup, xi)
    z = layup.z
    w = np.stack((np.diff(z), np.diff(z**2) / 2.0, np.diff(z**3) / 3.0))  # (3, n_ply)
    A, B, D = np.tensordot(w, Qb, axes=([1], [-3]))
    return A, B, D


def reduced_bending_stiffness(A: ArrayLike, B: ArrayLike, D: ArrayLike) -> NDArray[np.float64]:
    """Bending stiffness with zero in-plane resultants: D* = D - B A^-1 B.

    From N = A eps0 + B kappa = 0 -> eps0 = -A^-1 B kappa, M = (D - B A^-1 B) kappa.
    Equals D when B = 0 (mid-plane-symmetric laminates, including symmetric damage
    distributions). Shapes (..., 3, 3) broadcastable; returns (..., 3, 3) [N m].
    """
    A, B, D = (np.asarray(v, dtype=float) for v in (A, B, D))
    A, B, D = np.broadcast_arrays(A, B, D)
    return D - np.einsum("...ij,...jk->...ik", B, np.linalg.solve(A, B))


def ply_stresses(
    lamina: Lamina,
    layup: Layup,
    xi: ArrayLike,
    kappa: ArrayLike,
    eps0: ArrayLike | None = None,
    where: Where = "top",
) -> NDArray[np.float64]:
    """Ply stresses in material axes, (sigma1, sigma2, tau12) [Pa], shape (..., n_ply, 3).

    Strain in plate axes at height z of ply k: eps_xy = eps0 + z kappa (Jones Eq. 4.13), with
    z the ply's top / mid / bottom surface (``where``; "max" = the surface farther from the
    mid-plane, top on a tie). Material-axis engineering strain eps_12 = R T R^-1 eps_xy
    (Jones Eq. 2.76 with the Reuter matrix), stress sigma_12 = Q^d eps_12 with the damaged
    Q (paper Eq. 15) of each ply.

    Args:
        lamina, layup: material and stacking sequence.
        xi: per-ply damage, scalar, (n_ply,) or (..., n_ply).
        kappa: curvature (kx, ky, kxy) = (-w,xx, -w,yy, -2 w,xy) [1/m], shape (..., 3).
        eps0: mid-plane strain (ex, ey, gxy), shape (..., 3). None -> N = 0 strain
            eps0 = -A^-1 B kappa (zero for symmetric laminates).
        where: "top", "mid", "bottom" or "max".
    """
    check_choice("where", where, ("top", "mid", "bottom", "max"))
    kappa = np.asarray(kappa, dtype=float)
    if kappa.shape[-1:] != (3,):
        fail("kappa", "an array of shape (..., 3)", kappa)
    Q, Qb = _ply_q(lamina, layup, xi)
    if eps0 is None:
        z = layup.z
        Ad = np.tensordot(np.diff(z), Qb, axes=([0], [-3]))
        Bd = np.tensordot(np.diff(z**2) / 2.0, Qb, axes=([0], [-3]))
        Bk = np.einsum("...ij,...j->...i", Bd, kappa)
        Ad, Bk = np.broadcast_arrays(Ad, Bk[..., None])
        eps0 = -np.linalg.solve(Ad, Bk)[..., 0]
    else:
        eps0 = np.asarray(eps0, dtype=float)
        if eps0.shape[-1:] != (3,):
            fail("eps0", "an array of shape (..., 3)", eps0)
    z = layup.z
    zb, zt = z[:-1], z[1:]
    zs = {
        "top": zt,
        "bottom": zb,
        "mid": 0.5 * (zb + zt),
        "max": np.where(np.abs(zt) >= np.abs(zb), zt, zb),
    }[where]
    eps_xy = eps0[..., None, :] + zs[:, None] * kappa[..., None, :]  # (..., n_ply, 3)
    Tinv = stress_transform(-layup.theta)  # T^-1; R T R^-1 = T^-T
    eps_12 = np.einsum("kji,...kj->...ki", Tinv, eps_xy)
    return np.einsum("...kij,...kj->...ki", Q, eps_12)
