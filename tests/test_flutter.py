"""Tests of aerodamage.kernels.flutter against closed forms and published panel-flutter values.

The test systems and their closed forms (two-mode coalescence at λ_cr = 45π⁴/16, the
quadratic λ_FL of Eq. 13, the published λ_cr = 343.36 of Dowell 1975 / Hedgepeth 1957) are
described in ``tests/panel_models.py``.
"""

import math

import numpy as np
import pytest
import scipy.linalg as sla
from panel_models import (
    LAM_CR_PUBLISHED,
    PI4,
    hermite_beam,
    ss_panel,
    ss_plate,
    transformed_panel,
)
from scipy.optimize import brentq

from aerodamage.checks import InvalidValueError
from aerodamage.kernels import aero, modal
from aerodamage.kernels import flutter as fl

LAM_CR_2MODE = 45 * PI4 / 16
KAPPA_CR_2MODE = 17 * PI4 / 2


def lam_fl_2mode(m: float) -> float:
    c, d, kr = 64.0 / 9.0, 15 * PI4 / 2, KAPPA_CR_2MODE
    return (m * kr + math.sqrt((m * kr) ** 2 + 4 * c * d * d)) / (2 * c)


@pytest.fixture(scope="module")
def panel12():
    return modal.full_system(*ss_panel(12))


# ------------------------------------------------------------------------------------------
# the test model itself
# ------------------------------------------------------------------------------------------


def test_ka_closed_form_matches_quadrature():
    x, w = np.polynomial.legendre.leggauss(80)
    x, w = 0.5 * (x + 1), 0.5 * w
    _, KA, _ = ss_panel(7)
    for i in range(1, 8):
        for j in range(1, 8):
            val = np.sum(w * np.sin(i * np.pi * x) * j * np.pi * np.cos(j * np.pi * x))
            assert KA[i - 1, j - 1] == pytest.approx(val, abs=1e-12)


# ------------------------------------------------------------------------------------------
# λ_CR
# ------------------------------------------------------------------------------------------


def test_two_mode_panel_closed_form():
    res = fl.critical_lambda(modal.full_system(*ss_panel(2)))
    assert res.kind == "coalescence"
    assert res.modes == (0, 1)
    assert res.lam_cr == pytest.approx(LAM_CR_2MODE, rel=1e-4)
    assert res.bracket[0] <= LAM_CR_2MODE * (1 + 1e-12) and res.bracket[1] >= LAM_CR_2MODE
    assert res.kappa_cr == pytest.approx(KAPPA_CR_2MODE, rel=1e-4)
    assert res.omega_bar == pytest.approx(math.sqrt(KAPPA_CR_2MODE), rel=1e-4)


@pytest.mark.parametrize("n", [12, 20])
def test_simply_supported_panel_converges_to_published_value(n):
    res = fl.critical_lambda(modal.full_system(*ss_panel(n)))
    assert res.kind == "coalescence"
    assert res.modes == (0, 1)
    assert res.lam_cr == pytest.approx(LAM_CR_PUBLISHED, rel=5e-3)
    assert res.lam_cr == pytest.approx(LAM_CR_PUBLISHED, rel=5e-4)
    assert (res.bracket[1] - res.bracket[0]) <= 1e-4 * res.bracket[1]


@pytest.mark.parametrize(("k1", "k2", "a"), [(1.0, 3.0, 1.0), (10.0, 30.0, 2.0), (5.0, 4.5, -0.3)])
def test_2x2_coalescence_closed_form(k1, k2, a):
    """κ = (k1+k2)/2 ± sqrt(((k1-k2)/2)² - λ²a²): λ_cr = |k1-k2|/(2|a|), κ_cr = (k1+k2)/2."""
    sys = modal.full_system(np.diag([k1, k2]), np.array([[0.0, a], [-a, 0.0]]), np.eye(2))
    res = fl.critical_lambda(sys, rtol=1e-4)
    exact = abs(k1 - k2) / (2 * abs(a))
    assert res.kind == "coalescence"
    assert abs(res.lam_cr - exact) <= 1e-4 * exact
    assert res.bracket[0] <= exact <= res.bracket[1] * (1 + 1e-12)
    assert res.kappa_cr == pytest.approx((k1 + k2) / 2, rel=1e-6)
    assert res.modes == (0, 1)


def test_2x2_divergence_closed_form():
    """K = diag(1, 4), KA = [[-1, 1/2], [1/2, 0]] (symmetric: real κ) → det(K + λKA) = 0 at
    4(1 - λ) - λ²/4 = 0, λ_div = 4√5 - 8."""
    sys = modal.full_system(np.diag([1.0, 4.0]), np.array([[-1.0, 0.5], [0.5, 0.0]]), np.eye(2))
    res = fl.critical_lambda(sys, rtol=1e-4)
    exact = 4 * math.sqrt(5) - 8
    assert res.kind == "divergence"
    assert res.modes == (0,)
    assert res.kappa_cr == 0.0
    assert abs(res.lam_cr - exact) <= 1e-4 * exact
    # λ_FL = λ_div whatever the damping
    for mu in (0.01, 0.1, 1.0):
        f = fl.flutter_lambda(sys, mu)
        assert f.kind == "divergence"
        assert f.lam_fl == pytest.approx(exact, rel=1e-7)
        assert f.omega_bar == 0.0
        q = fl.flutter_quadratic(sys, mu)
        assert q.kind == "divergence"
        assert q.lam_fl == pytest.approx(exact, rel=1e-6)


def test_divergence_found_before_a_later_coalescence():
    """Divergence of mode 1 at λ = 20 (diagonal term) before the panel coalescence (~343)."""
    K, KA, M = ss_panel(6)
    KA = KA.copy()
    KA[0, 0] = -K[0, 0] / 20.0  # mode 1: κ ≈ 2 (K11 + λ KA11) → 0 near λ = 20
    res = fl.critical_lambda(modal.full_system(K, KA, M))
    assert res.kind == "divergence"
    assert 10.0 < res.lam_cr < 30.0
    kap = fl.eigenvalues(modal.full_system(K, KA, M), res.lam_cr)
    assert np.min(np.abs(kap)) < 1e-3 * PI4


def test_no_instability_raises():
    sys = modal.full_system(np.diag([1.0, 4.0]), np.diag([1.0, 2.0]), np.eye(2))
    with pytest.raises(fl.NoInstabilityError, match="lam_max"):
        fl.critical_lambda(sys, lam_max=1e3)
    with pytest.raises(fl.NoInstabilityError):
        fl.flutter_lambda(sys, 0.1, lam_max=1e3)
    with pytest.raises(fl.NoInstabilityError):
        fl.flutter_quadratic(sys, 0.1, lam_max=1e3)


def test_low_mode_restriction_ignores_spurious_high_modes():
    """A near-degenerate, strongly coupled high pair coalesces at λ = 100 (spurious, like a
    poorly resolved FE mode); restricting to modes below the 4th in-vacuo κ ignores it."""
    K6, KA6, M6 = ss_panel(6)
    K = sla.block_diag(K6, np.diag([2.0e6, 2.002e6]))
    KA = sla.block_diag(KA6, np.array([[0.0, 10.0], [-10.0, 0.0]]))
    M = sla.block_diag(M6, np.eye(2))
    sys = modal.full_system(K, KA, M)
    physical = fl.critical_lambda(modal.full_system(K6, KA6, M6))
    restricted = fl.critical_lambda(sys, n_low=4)
    assert restricted.lam_cr == pytest.approx(physical.lam_cr, rel=1e-4)
    everything = fl.critical_lambda(sys, n_low=8)
    assert everything.lam_cr == pytest.approx(100.0, rel=1e-4)


def test_square_plate_and_mode_identification_in_wide_panels():
    """Square SSSS plate: λ_cr = 512.65, this exact-mode model converged in the number of modes
    (Dowell 1975 quotes ≈ 512; docs/verification.md).  In wide panels the coupled (1,1)-(2,1)
    pair is not adjacent in the in-vacuo spectrum (spanwise modes lie in between and cross it);
    the reported mode indices must still be those of (1,1) and (2,1)."""
    K, KA, M, _ = ss_plate(12, 3, 1.0)
    assert fl.critical_lambda(modal.full_system(K, KA, M)).lam_cr == pytest.approx(512.65, rel=1e-3)
    K, KA, M, idx = ss_plate(10, 4, 4.0)
    order = np.argsort(np.diag(K))
    res = fl.critical_lambda(modal.full_system(K, KA, M))
    assert res.kind == "coalescence"
    assert [idx[order[i]] for i in res.modes] == [(1, 1), (2, 1)]
    assert res.modes[1] > 1


def free_leading_edge_divergence() -> float:
    """Exact static divergence of the 2-D cantilever clamped at x = 1 (free leading edge).

    w'''' + λ w' = 0 with w''(0) = w'''(0) = 0 and w(1) = w'(1) = 0.  With u = w', u''' = -λ u
    and u'(0) = u''(0) = 0, so u ∝ exp(-tx) + 2 exp(tx/2) cos(√3 t x/2) with t = λ^(1/3); the
    first root of u(1) = 0 gives λ_div = t³ ≈ 6.3297.
    """
    t = brentq(
        lambda t: math.exp(-t) + 2 * math.exp(t / 2) * math.cos(math.sqrt(3) * t / 2), 1, 2.5
    )
    return t**3


@pytest.mark.parametrize(
    ("fixed", "kind", "reference"),
    [
        ("ss", "coalescence", LAM_CR_PUBLISHED),
        ("cc", "coalescence", 636.57),  # Dowell 1975
        # beam FE converged under refinement (docs/verification.md)
        ("clamped upstream", "coalescence", 135.34),
        ("clamped downstream", "divergence", None),  # closed form above
    ],
)
def test_beam_fe_boundary_conditions_and_flow_direction(fixed, kind, reference):
    K, KA, M = hermite_beam(30)
    n = K.shape[0]
    drop = {
        "ss": (0, n - 2),
        "cc": (0, 1, n - 2, n - 1),
        "clamped upstream": (0, 1),
        "clamped downstream": (n - 2, n - 1),
    }[fixed]
    free = [i for i in range(n) if i not in drop]
    Kf, KAf, Mf = (A[np.ix_(free, free)] for A in (K, KA, M))
    ref = reference if reference is not None else free_leading_edge_divergence()
    res = fl.critical_lambda(modal.full_system(Kf, KAf, Mf))
    assert res.kind == kind
    assert res.lam_cr == pytest.approx(ref, rel=5e-4)
    red = modal.reduce(modal.modal_basis(Kf, Mf, 16), Kf, KAf, Mf)
    assert fl.critical_lambda(red).lam_cr == pytest.approx(res.lam_cr, rel=2e-4)
    f = fl.flutter_lambda(red, 0.1)
    assert f.kind == ("flutter" if kind == "coalescence" else "divergence")
    if kind == "divergence":
        assert f.lam_fl == pytest.approx(ref, rel=1e-5)  # independent of the damping
    else:
        assert f.lam_fl > res.lam_cr


def test_lam_start_hint(panel12):
    ref = fl.critical_lambda(panel12, rtol=1e-6)
    for start in (100.0, 340.0, 500.0):  # below, just below, above the event
        res = fl.critical_lambda(panel12, rtol=1e-6, lam_start=start)
        assert res.lam_cr == pytest.approx(ref.lam_cr, rel=2e-6)
        f = fl.flutter_lambda(panel12, 0.1, lam_start=start)
        assert f.lam_fl == pytest.approx(fl.flutter_lambda(panel12, 0.1).lam_fl, rel=1e-7)
    with pytest.raises(InvalidValueError, match=r"^lam_start: a number in \(0, 100000\), got -1$"):
        fl.critical_lambda(panel12, lam_start=-1.0)


# ------------------------------------------------------------------------------------------
# eigenvalues and root locus
# ------------------------------------------------------------------------------------------


def test_eigenvalues_match_generalized_problem_and_are_sorted():
    K, KA, M = transformed_panel(8)
    sys = modal.full_system(K, KA, M)
    for lam in (0.0, 200.0, 400.0):
        kap = fl.eigenvalues(sys, lam)
        ref = sla.eigvals(K + lam * KA, M)
        assert np.all(np.diff(kap.real) >= -1e-9 * np.abs(kap.real).max())
        np.testing.assert_allclose(np.sort_complex(kap), np.sort_complex(ref), rtol=1e-8)
    np.testing.assert_allclose(fl.eigenvalues(sys, 0.0).real, (np.arange(1, 9) * np.pi) ** 4)


def test_root_locus_tracks_through_coalescence():
    sys = modal.full_system(*ss_panel(4))
    lams = np.linspace(0.0, 400.0, 201)
    loc = fl.root_locus(sys, lams)
    assert loc.shape == (201, 4)
    np.testing.assert_allclose(loc[0].real, (np.arange(1, 5) * np.pi) ** 4, rtol=1e-12)
    for t, lam in enumerate(lams):  # the branches are a permutation of the eigenvalues
        np.testing.assert_allclose(
            np.sort_complex(loc[t]), np.sort_complex(fl.eigenvalues(sys, lam)), rtol=1e-9
        )
    gap = (2 * np.pi) ** 4 - np.pi**4
    assert np.max(np.abs(np.diff(loc, axis=0))) < 0.1 * gap  # no jumps between branches
    lam_cr = fl.critical_lambda(sys).lam_cr
    before, after = lams < lam_cr * 0.999, lams > lam_cr * 1.001
    assert np.all(loc[before, 0].real < loc[before, 1].real)
    assert np.all(np.abs(loc[before, :2].imag) < 1e-8 * np.abs(loc[before, :2]))
    np.testing.assert_allclose(loc[after, 0], np.conj(loc[after, 1]), rtol=1e-8)
    assert np.all(np.abs(loc[after, 0].imag) > 0)
    assert np.all(np.diff(loc[before, 0].real) > 0)  # the lower branch rises to coalescence


def test_root_locus_keeps_identity_of_crossing_uncoupled_mode():
    """Mode 3 (κ = 1.5) is not coupled; the rising lower branch 1 + ... crosses it at λ = √3/2."""
    K = np.diag([1.0, 3.0, 1.5])
    KA = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    sys = modal.full_system(K, KA, np.eye(3))
    lams = np.linspace(0.0, 0.995, 200)
    loc = fl.root_locus(sys, lams)
    np.testing.assert_allclose(loc[:, 1], 1.5, atol=1e-12)  # column 1 = the uncoupled mode
    lower = 2.0 - np.sqrt(1.0 - lams**2)
    np.testing.assert_allclose(loc[:, 0].real, lower, rtol=1e-9)
    np.testing.assert_allclose(loc[:, 2].real, 4.0 - lower, rtol=1e-9)


# ------------------------------------------------------------------------------------------
# λ_FL
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("m", [0.001, 0.1, 1.0])
def test_two_mode_flutter_closed_form(m):
    sys = modal.full_system(*ss_panel(2))
    exact = lam_fl_2mode(m)
    f = fl.flutter_lambda(sys, m)
    assert f.kind == "flutter"
    assert f.lam_fl == pytest.approx(exact, rel=1e-7)
    assert f.omega_bar == pytest.approx(math.sqrt(KAPPA_CR_2MODE), rel=1e-7)
    q = fl.flutter_quadratic(sys, m)
    assert q.lam_fl == pytest.approx(exact, rel=1e-6)
    assert q.omega_bar == pytest.approx(math.sqrt(KAPPA_CR_2MODE), rel=1e-6)


def test_flutter_tends_to_critical_and_grows_with_damping(panel12):
    cr = fl.critical_lambda(panel12, rtol=1e-8)
    f0 = fl.flutter_lambda(panel12, 1e-9)
    assert f0.lam_fl == pytest.approx(cr.lam_cr, rel=1e-6)
    assert fl.flutter_lambda(panel12, 0.0).lam_fl == pytest.approx(cr.lam_cr, rel=1e-6)
    lam = [fl.flutter_lambda(panel12, m).lam_fl for m in (1e-4, 1e-3, 1e-2, 0.1, 1.0)]
    assert np.all(np.diff(lam) > 0)
    assert lam[0] >= cr.lam_cr * (1 - 1e-8)
    assert lam[0] == pytest.approx(cr.lam_cr, rel=1e-4)


@pytest.mark.parametrize("m", [0.01, 0.1, 1.0])
def test_flutter_point_satisfies_eqs_9_to_13(panel12, m):
    f = fl.flutter_lambda(panel12, m)
    kr, ki = f.kappa_fl.real, f.kappa_fl.imag
    assert ki < 0  # Eq. 9: κ = ω̄² - i ḡ ω̄ for the root s̄ = +iω̄
    assert f.g_bar == pytest.approx(math.sqrt(m * f.lam_fl), rel=1e-12)
    assert f.lam_fl * m == pytest.approx(ki**2 / kr, rel=1e-5)  # Eq. 13 (implicit)
    assert f.g_bar == pytest.approx(abs(ki) / math.sqrt(kr), rel=1e-5)  # Eq. 12
    assert f.omega_bar == pytest.approx(math.sqrt(kr), rel=1e-12)  # Eq. 10
    assert f.omega_bar == pytest.approx(abs(ki) / f.g_bar, rel=1e-5)  # corrected Eq. 11
    assert abs(f.s_bar.real) < 1e-5 * abs(f.s_bar)
    assert f.s_bar.imag == pytest.approx(f.omega_bar, rel=1e-5)


@pytest.mark.parametrize("m", [0.01, 0.1, 1.0])
def test_kappa_and_state_space_methods_agree(m):
    sys = modal.full_system(*ss_panel(8))
    a = fl.flutter_lambda(sys, m)
    b = fl.flutter_quadratic(sys, m)
    assert a.method == "kappa" and b.method == "state-space"
    assert b.lam_fl == pytest.approx(a.lam_fl, rel=1e-6)
    assert b.omega_bar == pytest.approx(a.omega_bar, rel=1e-5)
    assert b.kappa_fl == pytest.approx(a.kappa_fl, rel=1e-4)
    c = fl.flutter_quadratic(sys, lambda lam: math.sqrt(m * lam))
    assert c.lam_fl == pytest.approx(b.lam_fl, rel=1e-9)
    assert c.mu_over_mach is None


def test_state_space_with_proportional_damping():
    """C = 2M doubles ḡ: the same as C = M with 4 μ/M."""
    base = modal.full_system(*ss_panel(6))
    damped = base.with_damping(2.0 * base.Mr)
    assert not damped.damping_is_mass
    f_auto = fl.flutter_lambda(damped, 0.05)
    assert f_auto.method == "state-space"
    ref = fl.flutter_lambda(base, 0.2)
    assert f_auto.lam_fl == pytest.approx(ref.lam_fl, rel=1e-6)
    with pytest.raises(InvalidValueError, match=r"^method: .*C = M.*, got 'kappa'$"):
        fl.flutter_lambda(damped, 0.05, method="kappa")


def test_exact_eq6_damping_via_damping_factor(panel12):
    """Using ḡ²/λ of the exact Eq. 6 gives a λ_FL between λ_CR and the M ≫ 1 form at M = 2."""
    mu, mach = 0.1, 2.0
    exact = fl.flutter_lambda(panel12, aero.damping_factor(mu, mach))
    approx = fl.flutter_lambda(panel12, aero.damping_factor(mu, mach, approx=True))
    cr = fl.critical_lambda(panel12)
    # (μ/β)((M²-2)/(M²-1))² = 0.0257 < μ/M = 0.05 at M = 2
    assert cr.lam_cr < exact.lam_fl < approx.lam_fl


# ------------------------------------------------------------------------------------------
# input checks
# ------------------------------------------------------------------------------------------


def test_invalid_inputs_raise(panel12):
    with pytest.raises(InvalidValueError, match=r"^lam_max: a number > 0, got -1$"):
        fl.critical_lambda(panel12, lam_max=-1.0)
    with pytest.raises(InvalidValueError, match=r"^rtol: a number in \(0, 1\), got 0$"):
        fl.critical_lambda(panel12, rtol=0.0)
    with pytest.raises(InvalidValueError, match=r"^mu_over_mach: a number >= 0, got -0\.1$"):
        fl.flutter_lambda(panel12, -0.1)
    with pytest.raises(InvalidValueError, match=r"^g_of_lambda: a number >= 0, got -0\.1$"):
        fl.flutter_quadratic(panel12, -0.1)
    with pytest.raises(InvalidValueError, match=r"^n_low: an integer >= 1, got 0$"):
        fl.critical_lambda(panel12, n_low=0)
    with pytest.raises(InvalidValueError, match=r"^imag_tol: a number > 0, got 0$"):
        fl.critical_lambda(panel12, imag_tol=0.0)
    with pytest.raises(InvalidValueError, match=r"^method: one of 'auto', .*, got 'magic'$"):
        fl.flutter_lambda(panel12, 0.1, method="magic")  # type: ignore[arg-type]
    with pytest.raises(InvalidValueError, match=r"^rel_step: a number in \(0, 1\), got 1$"):
        fl.flutter_quadratic(panel12, 0.1, rel_step=1.0)
    with pytest.raises(InvalidValueError, match=r"^lam_min: a number in \(0, 100000\), got 0$"):
        fl.flutter_quadratic(panel12, 0.1, lam_min=0.0)
    with pytest.raises(InvalidValueError, match=r"^lam: a finite number, got nan$"):
        fl.eigenvalues(panel12, math.nan)
    with pytest.raises(InvalidValueError, match=r"^lambdas: an array of finite numbers"):
        fl.root_locus(panel12, [0.0, math.inf])
    with pytest.raises(InvalidValueError, match=r"^lambdas: at least one finite number"):
        fl.root_locus(panel12, [])
    with pytest.raises(InvalidValueError,
                       match=r"^sys: a lowest in-vacuo kappa > 0 \(K positive definite .*, "
                             r"got -1$"):
        fl.critical_lambda(modal.full_system(np.diag([-1.0, 2.0]), np.zeros((2, 2)), np.eye(2)))
