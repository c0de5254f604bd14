"""The statistics and the search behind ``aerodamage allowable`` (``analysis/allowable.py``):
the B-basis tolerance factor against the published CMH-17 table, the normal case in closed
form, the Anderson-Darling OSL against STAT17 and Lawless, and the allowable search on
synthetic life functions with known roots. Provenance: docs/verification.md, "Design
allowables". No evolution, no FMU: the fast tier.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from scipy import stats

from aerodamage.analysis.allowable import (
    Trial,
    anderson_darling_normal,
    anderson_darling_osl,
    b_basis,
    k_factor_normal,
    search_allowable,
)
from aerodamage.checks import InvalidValueError

#: CMH-17-1G Vol. 1, Table 8.5.10 (one-sided B-basis tolerance factors k_B, normal
#: distribution), as transcribed in cmstatr's tests (tests/testthat/test-basis-factors.R);
#: every value below checked against that transcription
CMH17_KB = {2: 20.581, 3: 6.157, 4: 4.163, 5: 3.408, 6: 3.007, 7: 2.756, 8: 2.583,
            9: 2.454, 10: 2.355, 11: 2.276, 12: 2.211, 13: 2.156, 14: 2.109, 15: 2.069,
            16: 2.034, 17: 2.002, 18: 1.974, 19: 1.949, 20: 1.927, 25: 1.839, 30: 1.778,
            40: 1.698, 50: 1.646, 60: 1.609, 70: 1.582, 80: 1.560, 95: 1.534}
#: the same handbook's A-basis factors k_A (Table 8.5.11), a few
CMH17_KA = {2: 37.094, 5: 5.741, 10: 3.981, 20: 3.295, 30: 3.064, 50: 2.862, 75: 2.748}
#: the two data sets of cmstatr's Anderson-Darling tests with the OSL that CMH-17's STAT17
#: spreadsheet gives for them (tests/testthat/test-adtest.R)
STAT17_A = [137.4438, 139.5395, 150.89, 141.4474, 141.8203, 151.8821, 143.9245, 132.9732,
            136.6419, 138.1723, 148.7668, 143.283, 143.5429, 141.7023, 137.4732, 152.338,
            144.1589, 128.5218]
STAT17_B = [79.9109621761937, 77.9447436346388, 79.717168019752, 87.3547460860547,
            76.2404769192413, 75.7026911300246, 79.5952709280298, 76.7833784980155,
            77.5791472067831, 78.4164523339268, 79.2819398818745, 77.6346481930964,
            81.2182937743241, 81.1826431730731, 86.0561762593461, 82.1837784884495,
            80.7564920650884, 79.3614980225488]


# ------------------------------------------------------------------- tolerance factors
@pytest.mark.parametrize("n", sorted(CMH17_KB))
def test_k_b_matches_the_cmh17_table(n: int) -> None:
    """The table is printed to 3 decimals; its values lie within 0.002 of the exact
    noncentral-t factor (the tolerance cmstatr validates its own factor with)."""
    assert k_factor_normal(n) == pytest.approx(CMH17_KB[n], abs=2e-3)


def test_k_b_for_ten_is_2355_and_k_a_matches_the_table() -> None:
    assert round(k_factor_normal(10), 3) == 2.355
    for n, ka in CMH17_KA.items():
        assert k_factor_normal(n, content=0.99) == pytest.approx(ka, abs=2e-3)


def test_k_b_tends_to_natrella_closed_form_and_to_z90() -> None:
    """Natrella's closed-form approximation k = (z_p + sqrt(z_p² − ab))/a,
    a = 1 − z_γ²/(2(n−1)), b = z_p² − z_γ²/n (NBS Handbook 91), becomes exact as n → ∞,
    and the factor tends to z_0.90 = 1.2816 as its first-order expansion says."""
    zp, zg = stats.norm.ppf(0.90), stats.norm.ppf(0.95)
    errors = []
    for n in (50, 200, 1000, 5000):
        a = 1.0 - zg**2 / (2.0 * (n - 1))
        b = zp**2 - zg**2 / n
        approx = (zp + math.sqrt(zp**2 - a * b)) / a
        errors.append(abs(k_factor_normal(n) / approx - 1.0))
    assert errors[-1] < 1e-4
    assert all(e2 < e1 for e1, e2 in zip(errors, errors[1:], strict=False))
    n = 100000  # first order: k = z_p + z_γ sqrt((1 + z_p²/2)/n), and k -> z_p
    assert k_factor_normal(n) == pytest.approx(zp + zg * math.sqrt((1 + zp**2 / 2) / n),
                                               rel=1e-4)


def test_b_basis_covers_the_tenth_percentile_with_95_percent_confidence() -> None:
    """The defining property, by simulation: for normal samples of size n, x̄ − k_B s lies
    below the population's 10 % quantile in 95 % of the samples (20000 samples each: the
    binomial standard error is 0.15 %)."""
    rng = np.random.default_rng(20261212)
    for n in (5, 12, 30):
        x = rng.normal(100.0, 7.0, size=(20000, n))
        basis = x.mean(axis=1) - k_factor_normal(n) * x.std(axis=1, ddof=1)
        covered = float(np.mean(basis <= 100.0 + 7.0 * stats.norm.ppf(0.10)))
        assert covered == pytest.approx(0.95, abs=0.006), (n, covered)


def test_b_basis_of_a_hand_worked_sample() -> None:
    """Six tensile strengths (a RIAC START sheet's data, from problem 6 of §8.3.7 of the
    MIL-HDBK-17 statistics chapter; mean 315.82, s 14.85): B = x̄ − k_B(6) s = 271.2 with
    the table's k_B = 3.007."""
    x = [338.7, 308.5, 317.7, 313.1, 322.7, 294.2]
    b = b_basis(x)
    mean = sum(x) / 6
    s = math.sqrt(sum((v - mean) ** 2 for v in x) / 5)
    assert (b.n, b.mean, b.std) == (6, pytest.approx(315.8167, abs=1e-4),
                                    pytest.approx(s, rel=1e-12))
    assert b.value == pytest.approx(mean - 3.007 * s, abs=2e-3 * s)
    assert b.value == pytest.approx(271.2, abs=0.05)
    assert b.as_dict()["b_basis"] == b.value


# ------------------------------------------------------------------ Anderson-Darling
def test_anderson_darling_matches_stat17() -> None:
    """OSL 0.465 (normal) and 0.480 with A = 0.277 (lognormal: the normal test of the
    logarithms) for data set A, OSL 0.0840 for data set B."""
    assert anderson_darling_normal(STAT17_A)[1] == pytest.approx(0.465, abs=2e-3)
    assert anderson_darling_normal(STAT17_B)[1] == pytest.approx(0.0840, abs=2e-3)
    ad_log, osl_log = anderson_darling_normal(np.log(STAT17_A))
    assert osl_log == pytest.approx(0.480, abs=2e-3)
    assert ad_log == pytest.approx(0.277, abs=5e-3)
    assert b_basis(STAT17_A).normal is True


@pytest.mark.parametrize("n", [5, 10, 20])
def test_anderson_darling_osl_matches_lawless_critical_values(n: int) -> None:
    """Critical values of the modified statistic AD* for the normal distribution with
    estimated parameters (Lawless 1982, p. 458): 0.576 -> 0.15, ..., 1.092 -> 0.01."""
    factor = 1.0 + 4.0 / n - 25.0 / n**2
    for ad_star, p in ((0.576, 0.15), (0.656, 0.10), (0.787, 0.05), (0.918, 0.025),
                       (1.092, 0.01)):
        assert anderson_darling_osl(ad_star / factor, n) == pytest.approx(p, abs=2e-3)


def test_anderson_darling_rejects_a_clearly_non_normal_sample() -> None:
    x = np.r_[np.zeros(15), np.full(5, 10.0)] + np.linspace(0, 0.1, 20)
    b = b_basis(x)
    assert b.osl is not None and b.osl < 0.05 and b.normal is False
    assert b.as_dict()["normality_rejected"] is True


def test_statistics_reject_bad_input() -> None:
    with pytest.raises(InvalidValueError, match=r"^n: an integer >= 2, got 1$"):
        k_factor_normal(1)
    with pytest.raises(InvalidValueError, match="content"):
        k_factor_normal(10, content=1.0)
    with pytest.raises(InvalidValueError, match="at least 2 finite values"):
        b_basis([1.0])
    with pytest.raises(InvalidValueError, match="at least 2 finite values"):
        b_basis([1.0, math.nan])
    with pytest.raises(InvalidValueError, match="not all equal"):
        anderson_darling_normal([2.0] * 5)
    with pytest.raises(InvalidValueError, match="at least 5 values"):
        anderson_darling_normal([1.0, 2.0, 3.0, 4.0])
    assert b_basis([1.0, 2.0, 3.0]).osl is None  # too few for the normality test
    same = b_basis([2.0] * 6)
    assert same.value == 2.0 and same.osl is None and same.normal is None


# ------------------------------------------------------------------------ the search
def life_trial(life_of: Callable[[float], float], life: float,
               calls: list[float]) -> Callable[[float], Trial]:
    """trial(λ) of a synthetic life function N_f(λ) and a required life."""

    def trial(lam: float) -> Trial:
        calls.append(lam)
        n_f = life_of(lam)
        failed = n_f < life
        return Trial(lam, failed, n_f if failed else None, "synthetic" if failed else None)

    return trial


def test_search_finds_the_root_of_a_monotone_life_to_0p1_percent() -> None:
    """N_f(λ) = 10⁶ exp(−10 (λ − 17.3)) (cycles, 0 beyond λ_FL = 20.4): N_f >= 10⁵ exactly for
    λ <= 17.3 + ln(10)/10 = 17.53026."""
    root = 17.3 + math.log(10.0) / 10.0
    calls: list[float] = []

    def n_f(lam: float) -> float:
        return 0.0 if lam >= 20.4 else 1e6 * math.exp(-10.0 * (lam - 17.3))

    res = search_allowable(life_trial(n_f, 1e5, calls), 20.4, 1e5)
    assert res.converged and res.monotone
    assert res.lam_allowable is not None and res.lam_fail is not None
    assert res.lam_allowable <= root < res.lam_fail
    assert (res.lam_fail - res.lam_allowable) <= 1e-3 * res.lam_allowable
    assert abs(res.lam_allowable - root) / root <= 1e-3
    assert len(res.trials) == len(calls) <= 14
    assert calls[0] == 20.4 and res.bracket_failure is not None
    assert res.bracket_failure.failure_mode == "synthetic"


def test_search_in_batches_finds_the_same_root_in_fewer_rounds() -> None:
    """Two trials at a time (two processes): trisection instead of bisection; the same root
    to 0.1 %, in fewer rounds of evaluations."""
    root = 17.3 + math.log(10.0) / 10.0

    def n_f(lam: float) -> float:
        return 0.0 if lam >= 20.4 else 1e6 * math.exp(-10.0 * (lam - 17.3))

    rounds = {}
    for batch in (1, 2, 3):
        calls: list[float] = []
        trial = life_trial(n_f, 1e5, calls)
        sizes: list[int] = []

        def evaluate(lams: Sequence[float], trial: Callable[[float], Trial] = trial,
                     sizes: list[int] = sizes) -> list[Trial]:
            sizes.append(len(lams))
            return [trial(lam) for lam in lams]

        res = search_allowable(trial, 20.4, 1e5, batch=batch, evaluate=evaluate)
        assert res.lam_allowable is not None and res.lam_fail is not None
        assert res.lam_allowable <= root < res.lam_fail
        assert (res.lam_fail - res.lam_allowable) <= 1e-3 * res.lam_allowable
        assert max(sizes) == batch and len(res.trials) == len(calls) == sum(sizes)
        rounds[batch] = len(sizes)
    assert rounds[3] < rounds[2] < rounds[1]
    with pytest.raises(InvalidValueError, match=r"^batch: an integer in \[1, 16\], got 0$"):
        search_allowable(trial, 20.4, 1e5, batch=0)


def test_search_with_a_run_out_threshold_and_a_tight_tolerance() -> None:
    """Unlimited life below λ* = 12.345, finite (below the requirement) above."""
    calls: list[float] = []
    res = search_allowable(life_trial(lambda lam: math.inf if lam <= 12.345 else 10.0,
                                      1e6, calls), 30.0, 1e6, rtol=1e-5)
    assert res.lam_allowable is not None
    assert res.lam_allowable <= 12.345 and abs(res.lam_allowable / 12.345 - 1.0) <= 1e-5


def test_search_handles_non_monotone_data_honestly() -> None:
    """A failure window [15, 16] below a safe band: the plain search answers ~19.5; the
    verification points find the window and the answer drops below it, flagged."""
    def n_f(lam: float) -> float:
        return 0.0 if lam >= 19.5 or 15.0 <= lam <= 16.0 else math.inf

    plain = search_allowable(life_trial(n_f, 1e4, []), 20.0, 1e4)
    assert plain.lam_allowable == pytest.approx(19.5, rel=1e-3) and plain.monotone
    for batch in (1, 2):
        checked = search_allowable(life_trial(n_f, 1e4, []), 20.0, 1e4,
                                   verify=10, verify_span=0.3, batch=batch)
        assert checked.lam_allowable is not None and checked.lam_allowable < 15.0
        assert checked.lam_allowable == pytest.approx(15.0, rel=1e-3)
        assert not checked.monotone
        below = [t for t in checked.trials if t.lam <= checked.lam_allowable]
        assert below and not any(t.failed for t in below)


def test_search_edge_cases_and_errors() -> None:
    always = search_allowable(life_trial(lambda lam: 0.0, 10.0, []), 5.0, 10.0)
    assert always.lam_allowable is None and always.converged
    assert always.trials[-1].lam == 0.0
    never = search_allowable(life_trial(lambda lam: math.inf, 10.0, []), 5.0, 10.0)
    assert never.lam_allowable == 5.0 and not never.converged and never.lam_fail is None
    trial = life_trial(lambda lam: 0.0, 10.0, [])
    for kwargs, key in (({"rtol": 0.0}, "rtol"), ({"rtol": 0.2}, "rtol"),
                        ({"verify": 21}, "verify"), ({"first_step": 0.0}, "first_step")):
        with pytest.raises(InvalidValueError, match=f"^{key}: "):
            search_allowable(trial, 5.0, 10.0, **kwargs)
    with pytest.raises(InvalidValueError, match=r"^life: a number >= 1, got 0$"):
        search_allowable(trial, 5.0, 0.0)
    with pytest.raises(InvalidValueError, match=r"^lam_upper: a number > 0, got -1$"):
        search_allowable(trial, -1.0, 10.0)
