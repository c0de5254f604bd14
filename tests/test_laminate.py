"""Tests of aerodamage.kernels.laminate against closed-form classical laminate theory results."""

from __future__ import annotations

import time

import numpy as np
import pytest

from aerodamage.kernels.laminate import (
    Layup,
    abd,
    ply_stresses,
    q_matrix,
    qbar,
    reduced_bending_stiffness,
)
from aerodamage.kernels.materials import AS4_3502, isotropic

IN = 0.0254
T_PLY = 0.00544 * IN  # paper's ply thickness [m]


def _q_as4() -> tuple[float, float, float, float]:
    m = AS4_3502
    nu21 = m.nu12 * m.E2 / m.E1
    den = 1 - m.nu12 * nu21
    return m.E1 / den, m.E2 / den, m.nu12 * m.E2 / den, m.G12


def test_layup_geometry() -> None:
    lay = Layup((0.0, 90.0, 90.0, 0.0), (T_PLY,) * 4)
    assert lay.n_ply == 4
    assert lay.thickness == pytest.approx(4 * T_PLY)
    np.testing.assert_allclose(lay.z, np.array([-2, -1, 0, 1, 2]) * T_PLY, atol=1e-18)
    np.testing.assert_allclose(lay.z_mid, np.array([-1.5, -0.5, 0.5, 1.5]) * T_PLY, atol=1e-18)
    assert lay.is_symmetric
    assert Layup.symmetric([0, 90], T_PLY) == lay


@pytest.mark.parametrize(
    "angles, t, field",
    [
        ((), (), "angles_deg"),
        ((0.0, np.nan), (1e-3, 1e-3), "angles_deg"),
        ((0.0, 90.0), (1e-3, 0.0), "ply_thickness"),
        ((0.0, 90.0), (1e-3, np.inf), "ply_thickness"),
        ((0.0, 90.0), (1e-3, 1e-3, 1e-3), "ply_thickness"),
    ],
)
def test_layup_validation(angles: tuple, t: tuple, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        Layup(angles, t)


def test_isotropic_single_layer() -> None:
    E, nu, h = 70e9, 0.33, 2e-3
    A, B, D = abd(isotropic("Al", E, nu, 2700.0), Layup((0.0,), (h,)))
    D11 = E * h**3 / (12 * (1 - nu**2))
    A11 = E * h / (1 - nu**2)
    np.testing.assert_allclose(
        D, D11 * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]]), rtol=1e-12, atol=1e-9
    )
    np.testing.assert_allclose(
        A, A11 * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]]), rtol=1e-12, atol=1e-3
    )
    np.testing.assert_allclose(B, 0.0, atol=1e-6)


def test_isotropic_rotated_layer_invariant() -> None:
    E, nu, h = 70e9, 0.33, 2e-3
    mat = isotropic("Al", E, nu, 2700.0)
    D0 = abd(mat, Layup((0.0,), (h,)))[2]
    D37 = abd(mat, Layup((37.0,), (h,)))[2]
    np.testing.assert_allclose(D37, D0, rtol=1e-12, atol=1e-9 * D0[0, 0])


def test_symmetric_laminate_has_zero_b() -> None:
    lay = Layup((0.0, 90.0, 90.0, 0.0), (T_PLY,) * 4)
    A, B, D = abd(AS4_3502, lay)
    assert np.max(np.abs(B)) < 1e-10 * A[0, 0] * T_PLY
    np.testing.assert_allclose(reduced_bending_stiffness(A, B, D), D, rtol=1e-14)
    # symmetric damage keeps B = 0
    _, Bd, _ = abd(AS4_3502, lay, np.array([0.3, 0.1, 0.1, 0.3]))
    assert np.max(np.abs(Bd)) < 1e-10 * A[0, 0] * T_PLY


def test_cross_ply_0_90_closed_form() -> None:
    """[0/90], ply thickness t, 0 deg ply at the bottom (z in [-t, 0]), 90 deg on top.

    B11 = Q11 (0 - t^2)/2 + Q22 (t^2 - 0)/2 = -(Q11 - Q22) t^2 / 2 = -(Q11 - Q22) h^2 / 8
    (h = 2t, Jones Sec. 4.3.2) and B22 = -B11.
    """
    t = T_PLY
    Q11, Q22, Q12, Q66 = _q_as4()
    A, B, D = abd(AS4_3502, Layup((0.0, 90.0), (t, t)))
    b = (Q11 - Q22) * t**2 / 2
    assert B[0, 0] == pytest.approx(-b, rel=1e-12)
    assert B[1, 1] == pytest.approx(b, rel=1e-12)
    assert abs(B[0, 1]) < 1e-9 * b and abs(B[2, 2]) < 1e-9 * b
    assert A[0, 0] == pytest.approx((Q11 + Q22) * t, rel=1e-12)
    assert A[1, 1] == pytest.approx((Q11 + Q22) * t, rel=1e-12)
    assert A[0, 1] == pytest.approx(2 * Q12 * t, rel=1e-12)
    assert D[0, 0] == pytest.approx((Q11 + Q22) * (2 * t) ** 3 / 24, rel=1e-12)
    # D* = D - B A^-1 B; for a cross-ply the (x, y) block decouples from the shear terms
    Dstar = reduced_bending_stiffness(A, B, D)
    A2 = A[:2, :2]
    B2 = B[:2, :2]
    np.testing.assert_allclose(Dstar[:2, :2], D[:2, :2] - B2 @ np.linalg.inv(A2) @ B2, rtol=1e-12)
    assert Dstar[0, 0] < D[0, 0]


def test_cross_ply_0_90_s_d_closed_form() -> None:
    """[0/90]s, z = -2t..2t: D11 = Q11 * 2 (8 - 1) t^3 / 3 + Q22 * 2 t^3 / 3, etc."""
    t = T_PLY
    Q11, Q22, Q12, Q66 = _q_as4()
    _, _, D = abd(AS4_3502, Layup.symmetric([0, 90], t))
    outer = ((2 * t) ** 3 - t**3) * 2 / 3  # two outer plies
    inner = (t**3) * 2 / 3
    assert D[0, 0] == pytest.approx(Q11 * outer + Q22 * inner, rel=1e-12)
    assert D[1, 1] == pytest.approx(Q22 * outer + Q11 * inner, rel=1e-12)
    assert D[0, 1] == pytest.approx(Q12 * (2 * t) ** 3 * 2 / 3, rel=1e-12)
    assert D[2, 2] == pytest.approx(Q66 * (2 * t) ** 3 * 2 / 3, rel=1e-12)


@pytest.mark.parametrize("deg", [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0, -30.0, 123.0])
def test_tsai_pagano_invariants(deg: float) -> None:
    Q11, Q22, Q12, Q66 = _q_as4()
    U1 = (3 * Q11 + 3 * Q22 + 2 * Q12 + 4 * Q66) / 8
    U2 = (Q11 - Q22) / 2
    U3 = (Q11 + Q22 - 2 * Q12 - 4 * Q66) / 8
    U4 = (Q11 + Q22 + 6 * Q12 - 4 * Q66) / 8
    U5 = (Q11 + Q22 - 2 * Q12 + 4 * Q66) / 8
    th = np.deg2rad(deg)
    c2, c4, s2, s4 = np.cos(2 * th), np.cos(4 * th), np.sin(2 * th), np.sin(4 * th)
    expected = np.array(
        [
            [U1 + U2 * c2 + U3 * c4, U4 - U3 * c4, U2 / 2 * s2 + U3 * s4],
            [U4 - U3 * c4, U1 - U2 * c2 + U3 * c4, U2 / 2 * s2 - U3 * s4],
            [U2 / 2 * s2 + U3 * s4, U2 / 2 * s2 - U3 * s4, U5 - U3 * c4],
        ]
    )
    Qb = qbar(q_matrix(*(getattr(AS4_3502, k) for k in ("E1", "E2", "nu12", "G12"))), th)
    np.testing.assert_allclose(Qb, expected, rtol=1e-12, atol=1e-10 * Q11)


def test_qbar_90_swaps_11_22_and_vectorised() -> None:
    Q = q_matrix(AS4_3502.E1, AS4_3502.E2, AS4_3502.nu12, AS4_3502.G12)
    th = np.deg2rad([0.0, 20.0, 45.0])
    Qb = qbar(Q, th)
    Qb90 = qbar(Q, th + np.pi / 2)
    assert Qb.shape == (3, 3, 3)
    np.testing.assert_allclose(Qb90[:, 0, 0], Qb[:, 1, 1], rtol=1e-12)
    np.testing.assert_allclose(Qb90[:, 1, 1], Qb[:, 0, 0], rtol=1e-12)
    np.testing.assert_allclose(Qb90[:, 0, 1], Qb[:, 0, 1], rtol=1e-12)
    np.testing.assert_allclose(Qb90[:, 2, 2], Qb[:, 2, 2], rtol=1e-12)


def test_q_matrix_broadcasts() -> None:
    Q = q_matrix(np.array([1e11, 2e11]), 1e10, 0.3, 5e9)
    assert Q.shape == (2, 3, 3)
    assert Q[1, 0, 0] == pytest.approx(2e11 / (1 - 0.3 * 0.3 * 1e10 / 2e11))


def test_quasi_isotropic_a_is_isotropic() -> None:
    lay = Layup.symmetric([0, 45, -45, 90], T_PLY)
    A, B, D = abd(AS4_3502, lay)
    Q11, Q22, Q12, Q66 = _q_as4()
    h = lay.thickness
    U1 = (3 * Q11 + 3 * Q22 + 2 * Q12 + 4 * Q66) / 8
    U4 = (Q11 + Q22 + 6 * Q12 - 4 * Q66) / 8
    assert A[0, 0] == pytest.approx(A[1, 1], rel=1e-12)
    assert A[0, 0] == pytest.approx(U1 * h, rel=1e-12)
    assert A[0, 1] == pytest.approx(U4 * h, rel=1e-12)
    assert abs(A[0, 2]) < 1e-12 * A[0, 0] and abs(A[1, 2]) < 1e-12 * A[0, 0]
    assert A[2, 2] == pytest.approx((A[0, 0] - A[0, 1]) / 2, rel=1e-12)
    assert np.max(np.abs(B)) < 1e-10 * A[0, 0] * h


def test_damage_reduces_d22_of_cross_ply() -> None:
    lay = Layup.symmetric([0, 90], T_PLY)
    D0 = abd(AS4_3502, lay, 0.0)[2]
    D4 = abd(AS4_3502, lay, 0.4)[2]
    # closed form with the Table 1 values at xi = 0.4 (E1 19.63, E2 0.96 Mpsi, nu12 0.22)
    assert D4[1, 1] < D0[1, 1] and D4[0, 0] < D0[0, 0]
    psi = 6894.757293168361
    E1, E2, nu = 19.63e6 * psi, 0.96e6 * psi, 0.22
    den = 1 - nu * nu * E2 / E1
    t = T_PLY
    outer, inner = ((2 * t) ** 3 - t**3) * 2 / 3, t**3 * 2 / 3
    D11 = E1 / den * outer + E2 / den * inner
    assert D4[0, 0] == pytest.approx(D11, rel=5e-3)  # Table 1 rounding


def test_abd_vectorised_over_elements() -> None:
    rng = np.random.default_rng(0)
    lay = Layup.symmetric([0, 90], T_PLY)
    xi = rng.uniform(0.0, 0.4, size=(400, 4))
    abd(AS4_3502, lay, xi)
    t0 = time.perf_counter()
    A, B, D = abd(AS4_3502, lay, xi)
    elapsed = time.perf_counter() - t0
    assert A.shape == B.shape == D.shape == (400, 3, 3)
    for e in (0, 123, 399):
        Ae, Be, De = abd(AS4_3502, lay, xi[e])
        np.testing.assert_allclose(D[e], De, rtol=1e-13)
        np.testing.assert_allclose(B[e], Be, rtol=1e-13, atol=1e-12)
    Ds = reduced_bending_stiffness(A, B, D)
    assert Ds.shape == (400, 3, 3)
    assert elapsed < 0.05


def test_ply_stress_0_deg_uniaxial_curvature() -> None:
    """Single 0 deg ply, kappa = (kx, 0, 0): sigma1 = Q11 z kx, sigma2 = Q12 z kx, tau12 = 0."""
    t, kx = 1e-3, 0.5
    Q11, Q22, Q12, Q66 = _q_as4()
    lay = Layup((0.0,), (t,))
    s = ply_stresses(AS4_3502, lay, 0.0, np.array([kx, 0.0, 0.0]), where="top")
    assert s.shape == (1, 3)
    np.testing.assert_allclose(s[0], [Q11 * t / 2 * kx, Q12 * t / 2 * kx, 0.0], atol=1e-6)
    sb = ply_stresses(AS4_3502, lay, 0.0, np.array([kx, 0.0, 0.0]), where="bottom")
    np.testing.assert_allclose(sb[0], -s[0], atol=1e-6)
    sm = ply_stresses(AS4_3502, lay, 0.0, np.array([kx, 0.0, 0.0]), where="mid")
    np.testing.assert_allclose(sm[0], 0.0, atol=1e-6)


def test_ply_stress_90_deg_transverse() -> None:
    """Single 90 deg ply, kappa = (kx, 0, 0): sigma2 = Q22 z kx, sigma1 = Q12 z kx."""
    t, kx = 1e-3, 0.5
    Q11, Q22, Q12, Q66 = _q_as4()
    s = ply_stresses(AS4_3502, Layup((90.0,), (t,)), 0.0, [kx, 0.0, 0.0], where="top")
    np.testing.assert_allclose(s[0], [Q12 * t / 2 * kx, Q22 * t / 2 * kx, 0.0], atol=1e-5)


def test_ply_stress_45_deg_twist_engineering_shear() -> None:
    """45 deg ply, kappa = (0, 0, kxy): eps1 = z kxy / 2, eps2 = -z kxy / 2, gamma12 = 0."""
    t, kxy = 1e-3, 0.4
    Q11, Q22, Q12, Q66 = _q_as4()
    z = t / 2
    s = ply_stresses(AS4_3502, Layup((45.0,), (t,)), 0.0, [0.0, 0.0, kxy], where="top")
    e1, e2 = z * kxy / 2, -z * kxy / 2
    np.testing.assert_allclose(
        s[0], [Q11 * e1 + Q12 * e2, Q12 * e1 + Q22 * e2, 0.0], rtol=1e-12, atol=1e-5
    )


def test_ply_stress_cross_ply_symmetric_max_and_damage() -> None:
    """[0/90]s with damaged inner 90 deg plies: they carry sigma2 = Q22^d z kx."""
    t, kx = T_PLY, 1.0
    lay = Layup.symmetric([0, 90], t)
    xi = np.array([0.0, 0.4, 0.4, 0.0])
    s = ply_stresses(AS4_3502, lay, xi, [kx, 0.0, 0.0], where="max")
    assert s.shape == (4, 3)
    psi = 6894.757293168361
    E1, E2, nu = 19.63e6 * psi, 0.96e6 * psi, 0.22  # Table 1, xi = 0.4
    Q22d = E2 / (1 - nu * nu * E2 / E1)
    # ply 2 (index 2, 90 deg, z in [0, t]): farther surface z = t
    assert s[2, 1] == pytest.approx(Q22d * t * kx, rel=5e-3)
    assert s[1, 1] == pytest.approx(-Q22d * t * kx, rel=5e-3)
    Q11, *_ = _q_as4()
    assert s[3, 0] == pytest.approx(Q11 * 2 * t * kx, rel=1e-12)


def test_ply_stress_unsymmetric_uses_n_zero_midplane_strain() -> None:
    t, kx = T_PLY, 1.0
    lay = Layup((0.0, 90.0), (t, t))
    kappa = np.array([kx, 0.0, 0.0])
    A, B, _ = abd(AS4_3502, lay)
    eps0 = -np.linalg.solve(A, B @ kappa)
    s_auto = ply_stresses(AS4_3502, lay, 0.0, kappa, where="mid")
    s_given = ply_stresses(AS4_3502, lay, 0.0, kappa, eps0=eps0, where="mid")
    np.testing.assert_allclose(s_auto, s_given, rtol=1e-12)
    # resultant N = sum_k t * Qbar_k eps_xy(mid) = 0  (linear strain => mid-ply exact)
    Q11, Q22, Q12, _ = _q_as4()
    Nx = t * (s_auto[0, 0] + s_auto[1, 1])  # 0 ply: sigma_x = sigma1; 90 ply: sigma_x = sigma2
    assert abs(Nx) < 1e-9 * Q11 * t * t * kx


def test_ply_stresses_batched() -> None:
    lay = Layup.symmetric([0, 90], T_PLY)
    rng = np.random.default_rng(1)
    xi = rng.uniform(0, 0.3, (50, 4))
    kappa = rng.normal(size=(50, 3))
    s = ply_stresses(AS4_3502, lay, xi, kappa, where="top")
    assert s.shape == (50, 4, 3)
    ref = ply_stresses(AS4_3502, lay, xi[7], kappa[7])
    np.testing.assert_allclose(s[7], ref, rtol=1e-12, atol=1e-9 * np.abs(ref).max())
    with pytest.raises(ValueError, match="where"):
        ply_stresses(AS4_3502, lay, xi, kappa, where="side")  # type: ignore[arg-type]
