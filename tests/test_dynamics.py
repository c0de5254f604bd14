"""Tests of the exact modal time integration (aerodamage.kernels.dynamics), against closed forms.

Closed forms used (standard linear-vibration results, e.g. Meirovitch, "Fundamentals of
Vibrations", 2001, Ch. 2-3; Thomson & Dahleh, "Theory of Vibration with Applications"):

* SDOF  η'' + 2ζω η' + ω² η = F cos Ωt  -> steady state X cos(Ωt - φ),
  X = F / sqrt((ω² - Ω²)² + (2ζωΩ)²),  φ = atan2(2ζωΩ, ω² - Ω²).
* Free response, λ = σ ± iω_d (σ = -ζω, ω_d = ω sqrt(1 - ζ²)), η(0) = 1, η'(0) = 0:
  η = e^{σt} (cos ω_d t - (σ/ω_d) sin ω_d t).   Critically damped: η = (η0 + (v0 + ω η0) t) e^{-ωt}.
* Step response F: η = F/ω² [1 - e^{σt}(cos ω_d t - (σ/ω_d) sin ω_d t)];
  undamped ramp f = t from rest: η = t/ω² - sin(ωt)/ω³.
* Exact discrete matrices of the undamped SDOF (Van Loan integrals done by hand):
  Ad = [[c, s/ω], [-ω s, c]],  Γ1 = [(1 - c)/ω², s/ω],
  Γ2 = [(ωh - s)/(ω³ h), (1 - c)/(ω² h)],  c = cos ωh, s = sin ωh.
* Gaussian pulse f = exp(-(t - t0)²/(2 w²)) on a damped SDOF: Duhamel's integral
  η = Im(I)/ω_d, I(t) = ∫_{-∞}^t e^{p(t-τ)} f(τ) dτ, p = σ + iω_d, which evaluates to
  I = w sqrt(π/2) e^{-(t-t0)²/(2w²)} wofz(i z),  z = -(t - t0 + p w²)/(w sqrt 2)
  (Faddeeva function; the equivalent form with erfc(z) = 2 - e^{-z²} wofz(-i z) is used where
  Im(i z) < 0 to avoid overflow).
* Hold gains for a sampled harmonic e^{iΩt}: triangle hold sinc²(Ωh/2), zero-order hold
  sinc(Ωh/2) e^{-iΩh/2} (Franklin, Powell & Workman, "Digital Control of Dynamic Systems",
  3rd ed., Sec. 6.3.2 and 4.3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import wofz

from aerodamage.kernels import dynamics as dyn

# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def sdof(omega: float, zeta: float) -> dyn.ModalSystem:
    return dyn.ModalSystem(K=[[omega**2]], C=[[2.0 * zeta * omega]])


def reference_loop(disc: dyn.Discretisation, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Plain step-by-step recursion x_{k+1} = Ad x_k + Bd0 u_k + Bd1 u_{k+1}."""
    x = np.empty((u.shape[0], x0.size))
    x[0] = x0
    for k in range(u.shape[0] - 1):
        x[k + 1] = disc.Ad @ x[k] + disc.Bd0 @ u[k] + disc.Bd1 @ u[k + 1]
    return x


def random_system(rng: np.random.Generator, n: int, kind: str) -> dyn.ModalSystem:
    """Flutter-like modal system: K = diag(ω²) + skew coupling, C = damping (+/-)."""
    w2 = np.sort(rng.uniform(0.5, 6.0, n)) ** 2
    S = rng.standard_normal((n, n))
    skew = 0.3 * (S - S.T)
    R = rng.standard_normal((n, n))
    if kind == "stable":
        K = np.diag(w2) + skew
        C = 0.2 * np.eye(n) + 0.05 * R @ R.T
    else:  # negative damping in some modes and a strong circulatory coupling
        K = np.diag(w2) + 3.0 * skew
        C = 0.02 * (R + R.T) - 0.05 * np.eye(n)
    return dyn.ModalSystem(K=K, C=C)


def fit_harmonic(t: np.ndarray, y: np.ndarray, Om: float) -> complex:
    """Least-squares complex amplitude Y with y ≈ Re(Y e^{iΩt})."""
    M = np.column_stack([np.cos(Om * t), np.sin(Om * t)])
    (a, b), *_ = np.linalg.lstsq(M, y, rcond=None)
    return complex(a, -b)


def gaussian_response(t, omega, zeta, t0, w):
    """Duhamel integral of a Gaussian pulse on a damped SDOF (η, η'), from rest at t = -inf."""
    t = np.asarray(t, dtype=float)
    sig = -zeta * omega
    wd = omega * math.sqrt(1.0 - zeta**2)
    p = sig + 1j * wd
    z = -(t - t0 + p * w**2) / (w * math.sqrt(2.0))
    iz = 1j * z
    pref = w * math.sqrt(math.pi / 2.0)
    gauss = np.exp(-((t - t0) ** 2) / (2.0 * w**2))
    upper = iz.imag >= 0.0
    I_ = np.empty(t.shape, dtype=complex)
    I_[upper] = pref * gauss[upper] * wofz(iz[upper])
    lo = ~upper
    I_[lo] = pref * (2.0 * np.exp(p * (t[lo] - t0) + 0.5 * p**2 * w**2) - gauss[lo] * wofz(-iz[lo]))
    return I_.imag / wd, (p * I_).imag / wd


# ----------------------------------------------------------------------------------------------
# exact discretisation: closed-form matrices and exact responses
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("h", [0.01, 0.4, 3.0])
def test_discrete_matrices_undamped_sdof_closed_form(h):
    om = 1.7
    c, s = math.cos(om * h), math.sin(om * h)
    Ad = np.array([[c, s / om], [-om * s, c]])
    G1 = np.array([[(1 - c) / om**2], [s / om]])
    G2 = np.array([[(om * h - s) / (om**3 * h)], [(1 - c) / (om**2 * h)]])
    sysm = sdof(om, 0.0)
    z = dyn.discretise(sysm, h, hold="zoh")
    np.testing.assert_allclose(z.Ad, Ad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(z.Bd0, G1, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(z.Bd1, 0.0)
    f = dyn.discretise(sysm, h)  # default FOH
    assert f.hold == "foh"
    np.testing.assert_allclose(f.Ad, Ad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(f.Bd1, G2, rtol=0, atol=1e-13)
    np.testing.assert_allclose(f.Bd0, G1 - G2, rtol=0, atol=1e-13)


@pytest.mark.parametrize("method", ["auto", "diag", "schur"])
@pytest.mark.parametrize("hold", ["foh", "zoh"])
@pytest.mark.parametrize("dt", [0.01, 0.37, 1.9, 7.3])
def test_undamped_free_response_is_exact_for_any_dt(dt, hold, method):
    om = 2.7
    disc = dyn.discretise(sdof(om, 0.0), dt, hold=hold)
    nt = 2000
    t = dt * np.arange(nt + 1)
    x = dyn.simulate(disc, [1.0, 0.0], np.zeros((nt + 1, 1)), method=method)
    np.testing.assert_allclose(x[:, 0], np.cos(om * t), rtol=0, atol=1e-10)
    np.testing.assert_allclose(x[:, 1], -om * np.sin(om * t), rtol=0, atol=1e-10 * om)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_step_response_exact(hold):
    om, zeta, F, dt = 1.4, 0.07, 2.5, 0.8
    sig, wd = -zeta * om, om * math.sqrt(1 - zeta**2)
    nt = 200
    t = dt * np.arange(nt + 1)
    disc = dyn.discretise(sdof(om, zeta), dt, hold=hold)
    x = dyn.simulate(disc, [0.0, 0.0], np.full((nt + 1, 1), F))
    eta = F / om**2 * (1 - np.exp(sig * t) * (np.cos(wd * t) - sig / wd * np.sin(wd * t)))
    np.testing.assert_allclose(x[:, 0], eta, rtol=0, atol=1e-12)


def test_foh_exact_for_ramp_input():
    om, dt, nt = 1.9, 0.6, 300
    t = dt * np.arange(nt + 1)
    disc = dyn.discretise(sdof(om, 0.0), dt, hold="foh")
    x = dyn.simulate(disc, [0.0, 0.0], t[:, None])
    np.testing.assert_allclose(x[:, 0], t / om**2 - np.sin(om * t) / om**3, rtol=0, atol=1e-11)
    np.testing.assert_allclose(x[:, 1], (1 - np.cos(om * t)) / om**2, rtol=0, atol=1e-11)


# ----------------------------------------------------------------------------------------------
# harmonic forcing of a damped SDOF: steady state and convergence order
# ----------------------------------------------------------------------------------------------

OM_N, ZETA, OMEGA_F, F0 = 1.0, 0.1, 1.3, 1.0
X_EXACT = F0 / math.hypot(OM_N**2 - OMEGA_F**2, 2 * ZETA * OM_N * OMEGA_F)
PHI_EXACT = math.atan2(2 * ZETA * OM_N * OMEGA_F, OM_N**2 - OMEGA_F**2)


def sdof_harmonic(steps_per_period: int, hold: str, n_periods: int = 52):
    period = 2 * math.pi / OMEGA_F
    dt = period / steps_per_period
    nt = n_periods * steps_per_period
    t = dt * np.arange(nt + 1)
    disc = dyn.discretise(sdof(OM_N, ZETA), dt, hold=hold)
    x = dyn.simulate(disc, [0.0, 0.0], F0 * np.cos(OMEGA_F * t)[:, None])
    last = slice(nt + 1 - 10 * steps_per_period, nt + 1)  # last 10 periods (t > 200)
    return t[last], x[last, 0], dt


def test_sdof_harmonic_amplitude_and_phase_closed_form():
    # FOH, 250 steps per period: hold error (Ω dt)²/12 = 5.3e-5 < 1e-4.  (At 50 steps per
    # period the triangle hold alone costs 1.3e-3 in amplitude: see the next test.)
    t, eta, _ = sdof_harmonic(250, "foh")
    Y = fit_harmonic(t, eta, OMEGA_F)
    assert abs(abs(Y) - X_EXACT) / X_EXACT < 1e-4
    assert abs(-np.angle(Y) - PHI_EXACT) < 1e-4
    # the sampled signal really is X cos(Ωt - φ) (transients have died out)
    np.testing.assert_allclose(eta, X_EXACT * np.cos(OMEGA_F * t - PHI_EXACT), atol=1e-4 * X_EXACT)


@pytest.mark.parametrize("hold, tol", [("foh", 1e-6), ("zoh", 1e-5)])
def test_sdof_harmonic_50_steps_per_period_equals_hold_corrected_closed_form(hold, tol):
    """At 50 steps/period the only error is the known hold gain (sinc², or sinc·delay)."""
    t, eta, dt = sdof_harmonic(50, hold)
    Y = fit_harmonic(t, eta, OMEGA_F)
    Y_exact = X_EXACT * np.exp(-1j * PHI_EXACT) * complex(dyn.hold_gain(OMEGA_F, dt, hold))
    assert abs(Y - Y_exact) / abs(Y_exact) < tol
    if hold == "foh":
        # triangle hold: zero phase error, amplitude low by ≈ (Ω dt)²/12 (1.3e-3 here)
        assert abs(-np.angle(Y) - PHI_EXACT) < 1e-6
        assert abs(abs(Y) / X_EXACT - (1 - (OMEGA_F * dt) ** 2 / 12)) < 1e-5


def test_observed_order_of_convergence_harmonic():
    def err(spp, hold):
        t, eta, _ = sdof_harmonic(spp, hold)
        return np.max(np.abs(eta - X_EXACT * np.cos(OMEGA_F * t - PHI_EXACT)))

    spp = [25, 50, 100, 200]
    for hold, expected in [("foh", 2.0), ("zoh", 1.0)]:
        e = np.array([err(s, hold) for s in spp])
        orders = np.log2(e[:-1] / e[1:])
        assert np.all(np.abs(orders - expected) < 0.05), (hold, orders)


def test_sdof_harmonic_steady_state_function_closed_form():
    Y = dyn.harmonic_steady_state(sdof(OM_N, ZETA), [F0], OMEGA_F)
    assert Y.shape == (1,)
    assert abs(abs(Y[0]) - X_EXACT) < 1e-14
    assert abs(-np.angle(Y[0]) - PHI_EXACT) < 1e-14


# ----------------------------------------------------------------------------------------------
# energy balance (λ̄ = 0, symmetric K)
# ----------------------------------------------------------------------------------------------


def spd(rng, n, lo, hi):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return Q @ np.diag(rng.uniform(lo, hi, n)) @ Q.T


def test_energy_conserved_undamped_unforced():
    rng = np.random.default_rng(1)
    n = 6
    sysm = dyn.ModalSystem(K=spd(rng, n, 0.3, 20.0), C=np.zeros((n, n)))
    disc = dyn.discretise(sysm, 0.05)
    x0 = rng.standard_normal(2 * n)
    x = dyn.simulate(disc, x0, np.zeros((10_001, n)))
    E = dyn.modal_energy(sysm, x)
    assert E.shape == (10_001,)
    assert np.max(np.abs(E - E[0])) / E[0] < 1e-10


def test_energy_balance_damped_forced():
    rng = np.random.default_rng(2)
    n = 5
    K = spd(rng, n, 0.5, 10.0)
    C = spd(rng, n, 0.02, 0.5)
    sysm = dyn.ModalSystem(K=K, C=C)
    amp = rng.standard_normal((3, n))
    freqs = np.array([0.7, 1.9, 3.1])
    x0 = rng.standard_normal(2 * n)

    def run(dt, T=20.0):
        nt = round(T / dt)
        t = dt * np.arange(nt + 1)
        f = np.sin(np.outer(t, freqs) + 0.3) @ amp
        x = dyn.simulate(dyn.discretise(sysm, dt), x0, f)
        v = x[:, n:]
        power = np.einsum("ki,ki->k", v, f) - np.einsum("ki,ij,kj->k", v, C, v)
        work = np.trapezoid(power, dx=dt)
        E = dyn.modal_energy(sysm, x)
        scale = np.trapezoid(np.abs(power), dx=dt)
        return (E[-1] - E[0]) - work, scale

    r1, scale = run(2e-3)
    r2, _ = run(1e-3)
    # trapezoidal rule: error ≈ T dt²/12 |p''|; observed residual must shrink as dt²
    assert abs(r2) < 1e-6 * scale
    assert 3.5 < abs(r1 / r2) < 4.5


# ----------------------------------------------------------------------------------------------
# unstable systems (beyond flutter)
# ----------------------------------------------------------------------------------------------


def test_negative_damping_grows_at_eigenvalue_rate():
    om, zeta = 1.5, -0.02
    sig, wd = -zeta * om, om * math.sqrt(1 - zeta**2)
    sysm = sdof(om, zeta)
    assert dyn.growth_rate(sysm) == pytest.approx(sig, rel=1e-12)
    assert not dyn.is_stable(sysm)
    dt, nt = 0.1, 20_000  # t up to 2000: growth e^60
    t = dt * np.arange(nt + 1)
    x = dyn.simulate(dyn.discretise(sysm, dt), [1.0, 0.0], np.zeros((nt + 1, 1)))
    assert np.all(np.isfinite(x))
    exact = np.exp(sig * t) * (np.cos(wd * t) - sig / wd * np.sin(wd * t))
    np.testing.assert_allclose(x[:, 0] / np.exp(sig * t), exact / np.exp(sig * t), atol=1e-9)


def test_flutter_two_mode_growth_rate_closed_form():
    # K = [[w1², λ], [-λ, w2²]], C = g I: s² + g s + κ = 0, κ = eig(K) (paper Eq. 8 with C = ḡ I)
    w1, w2, lam, g = 1.0, 2.0, 2.0, 0.1
    mean, half = (w1**2 + w2**2) / 2, (w2**2 - w1**2) / 2
    kappa = mean + np.array([1, -1]) * np.sqrt(complex(half**2 - lam**2))
    s = np.concatenate([-g / 2 + sgn * np.sqrt(g**2 / 4 - kappa) for sgn in (1, -1)])
    rate = float(np.max(s.real))
    assert rate > 0  # beyond coalescence, flutter
    sysm = dyn.ModalSystem(K=[[w1**2, lam], [-lam, w2**2]], C=g * np.eye(2))
    assert dyn.growth_rate(sysm) == pytest.approx(rate, rel=1e-10)
    np.testing.assert_allclose(np.sort_complex(dyn.eigenvalues(sysm)), np.sort_complex(s))
    dt, nt = 0.05, 5_000  # t up to 250: growth e^89, no overflow
    t = dt * np.arange(nt + 1)
    x = dyn.simulate(dyn.discretise(sysm, dt), [1.0, 0.0, 0.0, 0.0], np.zeros((nt + 1, 2)))
    assert np.all(np.isfinite(x))
    logn = np.log(np.linalg.norm(x, axis=1))
    late = t > t[-1] / 2
    slope = np.polyfit(t[late], logn[late], 1)[0]
    assert slope == pytest.approx(rate, rel=1e-2)
    with pytest.raises(dyn.UnstableSystemError, match="not asymptotically stable"):
        dyn.harmonic_steady_state(sysm, [1.0, 0.0], 1.0)


# ----------------------------------------------------------------------------------------------
# non-symmetric stable 3-mode system: frequency domain = time domain
# ----------------------------------------------------------------------------------------------


def three_mode_system():
    K = np.diag([1.0, 4.0, 9.0]) + 0.4 * np.array([[0, 1, 0.5], [-1, 0, 1], [-0.5, -1, 0]])
    C = 0.15 * np.eye(3) + 0.02 * np.array([[1, 0.2, 0], [0.2, 1, 0.1], [0, 0.1, 1]])
    return dyn.ModalSystem(K=K, C=C)


@pytest.mark.parametrize("spp, corrected, tol", [(400, False, 1e-4), (50, True, 1e-6)])
def test_harmonic_steady_state_matches_time_domain_nonsymmetric(spp, corrected, tol):
    sysm = three_mode_system()
    assert not np.allclose(sysm.K, sysm.K.T)
    assert dyn.is_stable(sysm)
    f_hat = np.array([1.0, 0.5 - 0.3j, -0.2j])
    Om = 1.7
    eta_hat = dyn.harmonic_steady_state(sysm, f_hat, Om)
    period = 2 * np.pi / Om
    dt = period / spp
    t_settle = 40.0 / -dyn.growth_rate(sysm)
    n_per = math.ceil(t_settle / period) + 5
    nt = n_per * spp
    t = dt * np.arange(nt + 1)
    u = np.real(np.outer(np.exp(1j * Om * t), f_hat))
    x = dyn.simulate(dyn.discretise(sysm, dt), np.zeros(6), u)
    last = slice(nt + 1 - 5 * spp, nt + 1)
    gain = complex(dyn.hold_gain(Om, dt)) if corrected else 1.0
    expected = np.real(np.outer(np.exp(1j * Om * t[last]), gain * eta_hat))
    err = np.max(np.abs(x[last, :3] - expected)) / np.max(np.abs(eta_hat))
    assert err < tol


def test_harmonic_steady_state_array_of_frequencies_and_unchecked():
    sysm = three_mode_system()
    f_hat = np.array([1.0, 0.0, 2.0])
    om = np.array([0.3, 1.1, 2.5])
    Y = dyn.harmonic_steady_state(sysm, f_hat, om)
    assert Y.shape == (3, 3)
    for k, w in enumerate(om):
        Z = sysm.K - w**2 * np.eye(3) + 1j * w * sysm.C
        np.testing.assert_allclose(Z @ Y[k], f_hat, atol=1e-13)
    undamped = sdof(2.0, 0.0)
    assert not dyn.is_stable(undamped)  # marginal: no steady state
    with pytest.raises(dyn.UnstableSystemError):
        dyn.harmonic_steady_state(undamped, [1.0], 1.0)
    Y1 = dyn.harmonic_steady_state(undamped, [1.0], 1.0, check_stability=False)
    assert Y1[0] == pytest.approx(1.0 / 3.0, rel=1e-14)


# ----------------------------------------------------------------------------------------------
# smooth non-harmonic input: Gaussian pulse, analytic Duhamel integral
# ----------------------------------------------------------------------------------------------


def test_gaussian_pulse_converges_to_duhamel_integral():
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((2, 2)))
    om = np.array([2.0, 3.3])
    zeta = np.array([0.05, 0.12])
    t0 = np.array([4.0, 5.0])
    w = np.array([0.5, 0.7])
    sysm = dyn.ModalSystem(K=Q @ np.diag(om**2) @ Q.T, C=Q @ np.diag(2 * zeta * om) @ Q.T)
    T = 20.0
    errs = []
    for dt in [0.2, 0.1, 0.05, 0.025]:
        nt = round(T / dt)
        t = dt * np.arange(nt + 1)
        p = np.exp(-((t[:, None] - t0) ** 2) / (2 * w**2))  # decoupled forces
        x = dyn.simulate(dyn.discretise(sysm, dt), np.zeros(4), p @ Q.T)
        q = np.empty((t.size, 2))
        for j in range(2):
            q[:, j] = gaussian_response(t, om[j], zeta[j], t0[j], w[j])[0]
        eta_exact = q @ Q.T
        errs.append(np.max(np.abs(x[:, :2] - eta_exact)) / np.max(np.abs(eta_exact)))
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all(np.abs(orders - 2.0) < 0.1), orders
    assert errs[-1] < 2e-4


def test_gaussian_duhamel_helper_is_consistent():
    """Sanity check of the closed form itself (η' from the formula vs finite differences)."""
    t = np.linspace(0.0, 20.0, 20001)
    eta, deta = gaussian_response(t, 2.0, 0.05, 4.0, 0.5)
    np.testing.assert_allclose(np.gradient(eta, t)[1:-1], deta[1:-1], atol=1e-6)
    assert abs(eta[0]) < 1e-12 and abs(deta[0]) < 1e-12


# ----------------------------------------------------------------------------------------------
# fast recursion vs plain reference loop; step(); defective systems
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["auto", "diag", "schur"])
@pytest.mark.parametrize("hold", ["foh", "zoh"])
@pytest.mark.parametrize("kind", ["stable", "unstable"])
@pytest.mark.parametrize("n, seed", [(1, 10), (5, 11), (12, 12)])
def test_simulate_matches_reference_loop(n, seed, kind, hold, method):
    rng = np.random.default_rng(seed)
    sysm = random_system(rng, n, kind)
    if kind == "stable":
        assert dyn.is_stable(sysm)
    else:
        assert dyn.growth_rate(sysm) > 0
    dt, nt = 0.07, 1500
    disc = dyn.discretise(sysm, dt, hold=hold)
    x0 = rng.standard_normal(2 * n)
    u = rng.standard_normal((nt + 1, n))
    x = dyn.simulate(disc, x0, u, method=method)
    ref = reference_loop(disc, x0, u)
    assert x.shape == (nt + 1, 2 * n)
    np.testing.assert_array_equal(x[0], x0)
    nrm = np.linalg.norm(ref, axis=1)
    rel = np.linalg.norm(x - ref, axis=1) / (nrm + 1e-12 * nrm.max())
    assert np.max(rel) < 1e-9


def test_step_matches_simulate():
    rng = np.random.default_rng(4)
    sysm = random_system(rng, 4, "stable")
    disc = dyn.discretise(sysm, 0.2)
    x0 = rng.standard_normal(8)
    u = rng.standard_normal((51, 4))
    x = dyn.simulate(disc, x0, u)
    xs = x0
    for k in range(50):
        xs = dyn.step(disc, xs, u[k], u[k + 1])
        np.testing.assert_allclose(xs, x[k + 1], rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(
        dyn.step(disc, x0, u[0]), dyn.step(disc, x0, u[0], u[0]), rtol=0, atol=0
    )


def test_single_sample_input_returns_initial_state():
    disc = dyn.discretise(sdof(1.0, 0.1), 0.1)
    x = dyn.simulate(disc, [0.3, -0.2], np.zeros((1, 1)))
    np.testing.assert_array_equal(x, [[0.3, -0.2]])


@pytest.mark.parametrize("eps", [1e-2, 1e-6, 1e-9, 1e-12, 0.0])
def test_near_flutter_coalescence_auto_matches_reference_loop(eps):
    """Approaching the coalescence λ_c = (w2² - w1²)/2 the eigenvectors become parallel."""
    w1, w2, g = 1.0, 2.0, 0.1
    lam = 0.5 * (w2**2 - w1**2) * (1.0 - eps)
    disc = dyn.discretise(dyn.ModalSystem(K=[[w1**2, lam], [-lam, w2**2]], C=g * np.eye(2)), 0.05)
    if eps <= 1e-9:
        assert not disc.diagonalisable  # cond(V) > cond_max: Schur fallback
    rng = np.random.default_rng(5)
    x0, u = rng.standard_normal(4), rng.standard_normal((4001, 2))
    ref = reference_loop(disc, x0, u)
    x = dyn.simulate(disc, x0, u)
    assert np.max(np.linalg.norm(x - ref, axis=1)) < 1e-10 * np.max(np.linalg.norm(ref, axis=1))


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_defective_critically_damped_falls_back_to_schur(hold):
    om, dt, nt = 1.3, 0.25, 400
    disc = dyn.discretise(sdof(om, 1.0), dt, hold=hold)  # double eigenvalue -ω, one eigenvector
    assert not disc.diagonalisable
    t = dt * np.arange(nt + 1)
    eta0, v0 = 0.7, -0.4
    x = dyn.simulate(disc, [eta0, v0], np.zeros((nt + 1, 1)))
    exact = (eta0 + (v0 + om * eta0) * t) * np.exp(-om * t)
    np.testing.assert_allclose(x[:, 0], exact, rtol=0, atol=1e-12)


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_rigid_body_mode_nilpotent(hold):
    sysm = dyn.ModalSystem(K=[[0.0]], C=[[0.0]])
    dt, nt, F = 0.5, 100, 0.3
    disc = dyn.discretise(sysm, dt, hold=hold)
    assert not disc.diagonalisable
    t = dt * np.arange(nt + 1)
    x = dyn.simulate(disc, [1.0, 2.0], np.full((nt + 1, 1), F))
    np.testing.assert_allclose(x[:, 0], 1.0 + 2.0 * t + 0.5 * F * t**2, rtol=1e-13)
    np.testing.assert_allclose(x[:, 1], 2.0 + F * t, rtol=1e-13)
    if disc.Vinv is None:
        with pytest.raises(ValueError, match="defective"):
            dyn.simulate(disc, [1.0, 2.0], np.zeros((3, 1)), method="diag")


# ----------------------------------------------------------------------------------------------
# eigenvalues, energy, time scales
# ----------------------------------------------------------------------------------------------


def test_eigenvalues_satisfy_paper_eq8_for_uniform_mass():
    """C = ḡ I: the eigenvalues s = Ω/ω0 of A solve s² + ḡ s + κ = 0, κ = eig(K) (Eqs. 7-8)."""
    sysm = three_mode_system()
    g = 0.2
    sysm = dyn.ModalSystem(K=sysm.K, C=g * np.eye(3))
    s = dyn.eigenvalues(sysm)
    assert s.shape == (6,)
    assert np.all(np.diff(s.real) <= 0)
    kappa = np.linalg.eigvals(sysm.K)
    for sk in s:
        assert np.min(np.abs(sk**2 + g * sk + kappa)) < 1e-10


def test_modal_energy_closed_form():
    sysm = dyn.ModalSystem(K=[[4.0, 1.0], [-1.0, 9.0]], C=np.zeros((2, 2)))
    x = np.array([[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 1.0, 0.0]])
    E = dyn.modal_energy(sysm, x)
    # skew part of K does not store energy
    expected = [0.5 * (9 + 16) + 0.5 * (4 * 1 + 9 * 4), 0.5]
    np.testing.assert_allclose(E, expected, rtol=1e-15)
    assert dyn.modal_energy(sysm, x[0]).shape == ()
    assert dyn.modal_energy(sysm, np.zeros((3, 5, 4))).shape == (3, 5)


def test_time_scale_conversion():
    omega0, a, U = 250.0, 0.3, 600.0
    # τ = t U/a and t̄ = ω0 t
    t_phys = 0.01
    tbar = omega0 * t_phys
    assert dyn.tau_from_tbar(tbar, omega0, a, U) == pytest.approx(t_phys * U / a, rel=1e-15)
    arr = np.array([0.0, 1.0, 7.5])
    np.testing.assert_allclose(
        dyn.tbar_from_tau(dyn.tau_from_tbar(arr, omega0, a, U), omega0, a, U), arr, rtol=1e-15
    )
    assert isinstance(dyn.tau_from_tbar(1.0, omega0, a, U), float)


# ----------------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------------


def test_bad_system_input():
    with pytest.raises(ValueError, match="K"):
        dyn.ModalSystem(K=np.zeros((2, 3)), C=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="K"):
        dyn.ModalSystem(K=np.zeros(3), C=np.zeros(3))
    with pytest.raises(ValueError, match="C"):
        dyn.ModalSystem(K=np.eye(2), C=np.eye(3))
    with pytest.raises(ValueError, match="K"):
        dyn.ModalSystem(K=[[np.nan]], C=[[0.0]])
    with pytest.raises(ValueError, match="C"):
        dyn.ModalSystem(K=[[1.0]], C=[[np.inf]])
    with pytest.raises(ValueError, match="K"):
        dyn.ModalSystem(K=[[1j]], C=[[0.0]])
    with pytest.raises(ValueError, match="K"):
        dyn.ModalSystem(K=np.zeros((0, 0)), C=np.zeros((0, 0)))
    sysm = dyn.ModalSystem(K=np.eye(2), C=np.zeros((2, 2)))
    assert not sysm.K.flags.writeable


@pytest.mark.parametrize("dt", [0.0, -1.0, np.nan, np.inf, "x"])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        dyn.discretise(sdof(1.0, 0.1), dt)


def test_bad_discretise_and_simulate_input():
    sysm = dyn.ModalSystem(K=np.eye(2), C=0.1 * np.eye(2))
    with pytest.raises(ValueError, match="hold"):
        dyn.discretise(sysm, 0.1, hold="cubic")
    with pytest.raises(ValueError, match="system"):
        dyn.discretise(np.eye(2), 0.1)
    with pytest.raises(ValueError, match="dt"):
        dyn.discretise(dyn.ModalSystem(K=[[1.0]], C=[[-5.0]]), 1e3)  # e^(A dt) overflows
    disc = dyn.discretise(sysm, 0.1)
    u = np.zeros((10, 2))
    with pytest.raises(ValueError, match="x0"):
        dyn.simulate(disc, np.zeros(3), u)
    with pytest.raises(ValueError, match="x0"):
        dyn.simulate(disc, [np.nan, 0, 0, 0], u)
    with pytest.raises(ValueError, match="u"):
        dyn.simulate(disc, np.zeros(4), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="u"):
        dyn.simulate(disc, np.zeros(4), np.zeros(10))
    with pytest.raises(ValueError, match="u"):
        dyn.simulate(disc, np.zeros(4), np.zeros((0, 2)))
    bad = u.copy()
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match="u"):
        dyn.simulate(disc, np.zeros(4), bad)
    with pytest.raises(ValueError, match="method"):
        dyn.simulate(disc, np.zeros(4), u, method="fast")
    with pytest.raises(ValueError, match="disc"):
        dyn.simulate(sysm, np.zeros(4), u)
    with pytest.raises(ValueError, match="x"):
        dyn.step(disc, np.zeros(3), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="u0"):
        dyn.step(disc, np.zeros(4), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="u1"):
        dyn.step(disc, np.zeros(4), np.zeros(2), [np.nan, 0.0])


def test_bad_harmonic_energy_and_time_input():
    sysm = dyn.ModalSystem(K=np.eye(2), C=0.1 * np.eye(2))
    with pytest.raises(ValueError, match="f_hat"):
        dyn.harmonic_steady_state(sysm, [1.0, 2.0, 3.0], 1.0)
    with pytest.raises(ValueError, match="f_hat"):
        dyn.harmonic_steady_state(sysm, [np.nan, 2.0], 1.0)
    with pytest.raises(ValueError, match="omega"):
        dyn.harmonic_steady_state(sysm, [1.0, 2.0], np.nan)
    with pytest.raises(ValueError, match="omega"):
        dyn.harmonic_steady_state(sysm, [1.0, 2.0], np.ones((2, 2)))
    with pytest.raises(ValueError, match="x"):
        dyn.modal_energy(sysm, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="omega0"):
        dyn.tau_from_tbar(1.0, 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="a"):
        dyn.tbar_from_tau(1.0, 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="U"):
        dyn.tau_from_tbar(1.0, 1.0, 1.0, np.inf)
    with pytest.raises(ValueError, match="hold"):
        dyn.hold_gain(1.0, 0.1, "linear")


# ----------------------------------------------------------------------------------------------
# held + harmonic input over many steps (held_harmonic_operator)
# ----------------------------------------------------------------------------------------------


def _held_harmonic(sysm, dt, b, om, n_steps, x0, u, a, phase=0.0):
    """States at k dt, k = 1..n_steps, for f = b (u + a sin(om t + phase)) from x0 at t = 0."""
    op = dyn.held_harmonic_operator(sysm, dt, b, om, n_steps)
    z = np.concatenate([x0, [u, a * math.sin(phase), -a * math.cos(phase)]])
    return op @ z


def test_held_harmonic_operator_without_harmonic_is_the_zoh_recursion():
    rng = np.random.default_rng(3)
    sysm = random_system(rng, 5, "stable")
    b = rng.standard_normal(5)
    x0 = rng.standard_normal(10)
    disc = dyn.discretise(sysm, 0.07, hold="zoh")
    x = _held_harmonic(sysm, 0.07, b, 2.0, 300, x0, 1.3, 0.0)
    ref = reference_loop(disc, x0, np.tile(1.3 * b, (301, 1)))[1:]
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-11 * np.abs(ref).max())
    op = dyn.held_harmonic_operator(sysm, 0.07, b, 2.0, 7)
    assert op.shape == (7, 10, 13)
    np.testing.assert_allclose(op[6][:, :10], np.linalg.matrix_power(disc.Ad, 7), atol=1e-13)


def test_held_harmonic_step_knot_is_the_step_map_and_its_derivative():
    """E of held_harmonic_step_knot is held_harmonic_step's to round-off (expm_frechet's
    own scaling and squaring, not expm's), whose top rows are the one-step operator; its
    last three rows (u, c, s) do not depend on the parameter (dE
    zero there), and dE/dp is the central difference of E(p) along ∂A/∂p (a stiffness and a
    damping that both change with p)."""
    rng = np.random.default_rng(8)
    n = 4
    k0, c0 = random_system(rng, n, "stable").K, random_system(rng, n, "stable").C
    dk, dc = np.diag(rng.uniform(0.5, 1.5, n)), 0.1 * np.eye(n)
    b = rng.standard_normal(n)

    def system(p):
        return dyn.ModalSystem(K=k0 + p * dk, C=c0 + p * dc)

    d_a = np.zeros((2 * n, 2 * n))
    d_a[n:, :n], d_a[n:, n:] = -dk, -dc
    p, h, dt, om = 0.7, 1e-5, 0.13, 1.9
    e, de = dyn.held_harmonic_step_knot(system(p), d_a, dt, b, om)
    step = dyn.held_harmonic_step(system(p), dt, b, om)
    np.testing.assert_allclose(e, step, rtol=0, atol=1e-14 * np.abs(step).max())
    np.testing.assert_array_equal(step[: 2 * n],
                                  dyn.held_harmonic_operator(system(p), dt, b, om, 1)[0])
    assert np.all(de[2 * n:] == 0.0)
    fd = (dyn.held_harmonic_step(system(p + h), dt, b, om)
          - dyn.held_harmonic_step(system(p - h), dt, b, om)) / (2 * h)
    np.testing.assert_allclose(de, fd, rtol=0, atol=1e-8 * np.abs(de).max())
    with pytest.raises(ValueError, match="d_a"):
        dyn.held_harmonic_step_knot(system(p), np.zeros((n, n)), dt, b, om)


@pytest.mark.parametrize("k", [1, 2, 3, 7, 16, 33])
def test_power_orbit_and_step_powers_are_the_powers(k):
    """step_powers(E, k)[j - 1] = E^j and power_orbit(E, z, k)[j - 1] = E^j z for every j,
    against numpy's matrix_power (to round-off: other groupings of the same products)."""
    rng = np.random.default_rng(k)
    e = rng.standard_normal((7, 7)) / 3.0
    z = rng.standard_normal(7)
    powers = dyn.step_powers(e, k)
    orbit = dyn.power_orbit(e, z, k)
    assert powers.shape == (k, 7, 7) and orbit.shape == (k, 7)
    for j in range(1, k + 1):
        ref = np.linalg.matrix_power(e, j)
        scale = np.abs(ref).max() + np.linalg.norm(e, 2) ** j
        np.testing.assert_allclose(powers[j - 1], ref, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(orbit[j - 1], ref @ z, rtol=0,
                                   atol=1e-13 * scale * np.abs(z).sum())
    with pytest.raises(ValueError, match="n_steps"):
        dyn.power_orbit(e, z, 0)


@pytest.mark.parametrize("dt, n_steps", [(0.05, 1000), (0.9, 100), (7.0, 13)])
def test_held_harmonic_operator_sdof_closed_form(dt, n_steps):
    """η'' + 2ζω η' + ω² η = u + a sin(Ω t) from η(0) = 1, η'(0) = 0: transient + static
    u/ω² + steady state X sin(Ωt - φ), exact at any step (no hold error)."""
    om, zeta, Om, u, a = OM_N, ZETA, OMEGA_F, 0.4, F0
    sig, wd = -zeta * om, om * math.sqrt(1 - zeta**2)
    t = dt * np.arange(1, n_steps + 1)
    xp0 = -X_EXACT * math.sin(PHI_EXACT)  # particular η and η' at t = 0
    vp0 = X_EXACT * Om * math.cos(PHI_EXACT)
    e0, v0 = 1.0 - u / om**2 - xp0, -vp0  # the homogeneous part's initial conditions
    hom = np.exp(sig * t) * (e0 * np.cos(wd * t) + (v0 - sig * e0) / wd * np.sin(wd * t))
    eta = hom + u / om**2 + X_EXACT * np.sin(Om * t - PHI_EXACT)
    x = _held_harmonic(sdof(om, zeta), dt, [1.0], Om, n_steps, np.array([1.0, 0.0]), u, a)
    np.testing.assert_allclose(x[:, 0], eta, rtol=0, atol=1e-11)


def test_held_harmonic_operator_undamped_resonance_is_exact():
    """η'' + ω² η = sin(ω t) from rest: η = (sin ωt - ωt cos ωt) / (2ω²), growing
    linearly -- no particular solution exists, the exo-state form needs none."""
    om, dt, n = 1.7, 0.3, 400
    t = dt * np.arange(1, n + 1)
    x = _held_harmonic(sdof(om, 0.0), dt, [1.0], om, n, np.zeros(2), 0.0, 1.0)
    eta = (np.sin(om * t) - om * t * np.cos(om * t)) / (2 * om**2)
    np.testing.assert_allclose(x[:, 0], eta, rtol=0, atol=1e-10 * np.abs(eta).max())


def test_held_harmonic_operator_chunks_continue_exactly():
    """Two chunks (the second started from the first's last state and the harmonic's phase
    at that time) equal one long run: what a caller does to keep its memory bounded."""
    rng = np.random.default_rng(5)
    sysm = random_system(rng, 4, "stable")
    b = rng.standard_normal(4)
    dt, om, a, u = 0.11, 1.9, 0.7, -0.2
    x0 = rng.standard_normal(8)
    whole = _held_harmonic(sysm, dt, b, om, 200, x0, u, a)
    first = _held_harmonic(sysm, dt, b, om, 128, x0, u, a)
    second = _held_harmonic(sysm, dt, b, om, 72, first[-1], u, a, phase=om * 128 * dt)
    np.testing.assert_allclose(np.vstack([first, second]), whole, rtol=0,
                               atol=1e-12 * np.abs(whole).max())


def test_held_harmonic_operator_periodic_state_is_the_harmonic_steady_state():
    """Started on x_p(0) = (Re η̂, Re(iΩ η̂)) of harmonic_steady_state for f = b sin(Ωt)
    (f_hat = -i b), the response stays on x_p(t) = Re(η̂ e^{iΩt}) (no transient)."""
    sysm = three_mode_system()
    b = np.array([1.0, -0.5, 0.25])
    om = 1.1
    eta_hat = dyn.harmonic_steady_state(sysm, -1j * b, om)
    x0 = np.concatenate([eta_hat.real, (1j * om * eta_hat).real])
    t = 0.2 * np.arange(1, 501)
    x = _held_harmonic(sysm, 0.2, b, om, 500, x0, 0.0, 1.0)
    ref = (eta_hat[None, :] * np.exp(1j * om * t)[:, None]).real
    np.testing.assert_allclose(x[:, :3], ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_bad_held_harmonic_operator_input():
    sysm = dyn.ModalSystem(K=np.eye(2), C=0.1 * np.eye(2))
    with pytest.raises(ValueError, match="^system:"):
        dyn.held_harmonic_operator(np.eye(2), 0.1, [1.0, 1.0], 1.0, 4)
    with pytest.raises(ValueError, match="^dt:"):
        dyn.held_harmonic_operator(sysm, 0.0, [1.0, 1.0], 1.0, 4)
    with pytest.raises(ValueError, match="^b:"):
        dyn.held_harmonic_operator(sysm, 0.1, [1.0], 1.0, 4)
    with pytest.raises(ValueError, match="^omega:"):
        dyn.held_harmonic_operator(sysm, 0.1, [1.0, 1.0], -1.0, 4)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="^n_steps: an integer >= 1"):
            dyn.held_harmonic_operator(sysm, 0.1, [1.0, 1.0], 1.0, bad)
    with pytest.raises(ValueError, match="^dt:"):  # e^(A dt n) overflows
        dyn.held_harmonic_operator(dyn.ModalSystem(K=[[1.0]], C=[[-5.0]]), 10.0, [1.0], 1.0,
                                   64)
