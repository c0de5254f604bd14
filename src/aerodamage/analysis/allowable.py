"""Design allowables: the largest operating λ̄ whose cycles to failure reach a required life,
and the B-basis value of that allowable under material scatter (CMH-17).

Allowable of one case. The cycles to failure N_f(λ̄) of :func:`.evolution.evolve` fall as the
operating λ̄ (Eq. 5) rises: 0 at and beyond the undamaged flutter boundary λ̄_FL, long or
unlimited far below it. :func:`allowable` finds the largest λ̄ with N_f(λ̄) >= N (the required
life in load cycles) by

1. bracketing: the upper end is the undamaged λ̄_FL (the damage-free system is unstable
   there: life 0, no evolution needed); the lower end is found by stepping down from it,
   λ̄ = λ̄_FL (1 − s 2^k), s = ``first_step`` (2 %), k = 0, 1, ..., until a trial survives N
   cycles (below λ̄ = 0 the search stops: no λ̄ meets N);
2. root finding by bisection of the bracket [survives, fails] until its width is at most
   ``rtol`` (0.1 %) of its lower end. Each trial is one ``evolve`` up to ``max_cycles = N``
   only: whether it survives N cycles is all the search needs, so a survivor costs at most N
   cycles of cycle-jump evolution and a failure stops where it fails. With ``workers`` > 1
   processes the trials go in batches: ``workers`` steps down at a time, and the bracket is
   cut into workers + 1 parts instead of halves (same tolerance, fewer rounds).

The answer is the lower end of the final bracket: the largest λ̄ *evaluated* that meets N,
with every evaluated point below it meeting N too (the bracket is always the lowest failure
evaluated and the highest survivor below it). The life is monotone in λ̄ in this model
(higher λ̄, higher stresses, faster damage, lower λ̄_FL margin), but the search does not rely
on it blindly: ``verify`` extra points spaced evenly over ``verify_span`` below the answer
are evaluated, and if one of them fails the bracket restarts below that failure (the
answer is then the largest λ̄ below which every evaluated point meets N). The result says
whether the evaluated data were monotone (``monotone``: no survivor above a failure, and
the cycles to failure non-increasing in λ̄ to the evolution's own tolerance).

B-basis. Under material scatter each material sample has its own allowable; their B-basis
value is the one-sided lower tolerance bound that 90 % of the population exceeds with 95 %
confidence. :func:`b_basis` implements the *normal* model of CMH-17-1G Vol. 1 §8.3.4.3.3:
B = x̄ − k_B s, with the sample mean x̄, the sample standard deviation s (n − 1) and

    k_B = t'_{0.95}(n − 1, δ) / √n,   δ = z_{0.90} √n,

t'_{γ}(ν, δ) the γ quantile of the noncentral t distribution with ν degrees of freedom and
noncentrality δ (``scipy.stats.nct``), z_{0.90} = 1.2816 the standard normal 90 % quantile.
CMH-17 also prescribes Weibull, lognormal and nonparametric (rank-based, Hanson-Koopmans)
routes, chosen by goodness-of-fit; only the normal route is implemented here, with the
Anderson-Darling normality test of CMH-17 §8.3.4.1.2 (statistic AD, modified AD* = (1 + 4/n
− 25/n²) AD, observed significance level OSL = 1/(1 + exp(−0.48 + 0.78 ln AD* + 4.58 AD*));
normality is rejected when OSL <= 0.05) reported with it, so that a user sees when the
normal model is not supported by the data.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..case.loader import Case
from ..checks import check_integer, check_number, fail
from ..model.assembly import damage_field
from ..model.plant import Plant, build_plant
from .evolution import evolve, flutter_boundary

#: content (population fraction exceeded) and confidence of a B-basis value (CMH-17)
B_CONTENT = 0.90
B_CONFIDENCE = 0.95
#: significance level of the Anderson-Darling normality test (CMH-17)
AD_ALPHA = 0.05
#: smallest sample the Anderson-Darling test is applied to
AD_MIN_N = 5
#: relative tolerance of the allowable λ̄ (0.1 %)
DEFAULT_RTOL = 1e-3
#: first step of the downward bracketing, as a fraction of the upper end
DEFAULT_FIRST_STEP = 0.02
#: trials after which a search gives up (a bound, never reached by a monotone life)
MAX_TRIALS = 80
#: slack of the monotonicity check of the cycles to failure (relative): the cycle-jump
#: evolution locates a failure to rtol/10 = 0.2 % of N
MONOTONE_SLACK = 0.01


# ------------------------------------------------------------------------- statistics
def k_factor_normal(n: int, content: float = B_CONTENT,
                    confidence: float = B_CONFIDENCE) -> float:
    """One-sided tolerance factor k of a normal sample of size n: x̄ − k s is exceeded by the
    fraction ``content`` of the population with confidence ``confidence``;
    k = t'_conf(n − 1, z_content √n)/√n (noncentral t). B-basis: k_B (0.90, 0.95);
    A-basis: k_A (0.99, 0.95). n >= 2."""
    from scipy import stats

    n = check_integer("n", n, 2)
    content = check_number("content", content, 0.0, 1.0, lo_open=True, hi_open=True)
    confidence = check_number("confidence", confidence, 0.0, 1.0, lo_open=True, hi_open=True)
    delta = float(stats.norm.ppf(content)) * math.sqrt(n)
    return float(stats.nct.ppf(confidence, n - 1, delta)) / math.sqrt(n)


def anderson_darling_normal(values: ArrayLike) -> tuple[float, float]:
    """Anderson-Darling test of normality with mean and standard deviation estimated from
    the sample (CMH-17-1G §8.3.4.1.2): (AD, OSL), the statistic and its observed
    significance level; normality is rejected at α = 0.05 when OSL <= 0.05. n >= 5 (the
    small-sample modification 1 + 4/n − 25/n² is not positive below n = 4, and its
    tabulated checks start at 5) and the values not all equal (else InvalidValueError)."""
    from scipy import stats

    x = np.sort(np.asarray(values, dtype=np.float64))
    n = x.size
    if n < AD_MIN_N:
        fail("values", f"at least {AD_MIN_N} values for the Anderson-Darling test", n)
    s = float(x.std(ddof=1))
    if not s > 0.0:
        fail("values", "values that are not all equal", float(x[0]))
    z = (x - x.mean()) / s
    i = np.arange(1, n + 1, dtype=np.float64)
    log_f = stats.norm.logcdf(z)
    log_sf = stats.norm.logsf(z[::-1])
    ad = float(-n - np.sum((2.0 * i - 1.0) / n * (log_f + log_sf)))
    return ad, anderson_darling_osl(ad, n)


def anderson_darling_osl(ad: float, n: int) -> float:
    """Observed significance level of the Anderson-Darling statistic ``ad`` of a sample of
    size n tested for normality with estimated parameters (CMH-17-1G §8.3.4.1.2):
    OSL = 1/(1 + exp(−0.48 + 0.78 ln AD* + 4.58 AD*)), AD* = (1 + 4/n − 25/n²) AD."""
    n = check_integer("n", n, AD_MIN_N)
    ad = check_number("ad", ad, 0.0, lo_open=True)
    ad_star = (1.0 + 4.0 / n - 25.0 / n**2) * ad
    return 1.0 / (1.0 + math.exp(-0.48 + 0.78 * math.log(ad_star) + 4.58 * ad_star))


@dataclass(frozen=True)
class BasisValue:
    """A B-basis value of a sample under the normal model (:func:`b_basis`).

    n : sample size; mean, std : x̄ and s (n − 1); k_b : the tolerance factor; value :
    x̄ − k_b s; ad, osl : Anderson-Darling statistic and observed significance level
    (None for n < 5 or a sample without spread); normal : OSL > 0.05 (the normal model is
    not rejected), None when untested.
    """

    n: int
    mean: float
    std: float
    k_b: float
    value: float
    ad: float | None
    osl: float | None
    normal: bool | None
    model: str = "normal"

    def as_dict(self) -> dict[str, Any]:
        """JSON keys."""
        return {"model": self.model, "n": self.n, "mean": self.mean, "std": self.std,
                "k_b": self.k_b, "b_basis": self.value, "anderson_darling": self.ad,
                "osl": self.osl, "normality_rejected": (None if self.normal is None
                                                        else not self.normal)}


def b_basis(values: ArrayLike) -> BasisValue:
    """B-basis value (90 % content, 95 % confidence) of ``values`` under the normal model of
    CMH-17 (x̄ − k_B s), with the Anderson-Darling normality check. At least 2 finite
    values (InvalidValueError)."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size < 2 or not np.all(np.isfinite(x)):
        fail("values", "at least 2 finite values", f"{x.size} value(s)")
    n = int(x.size)
    mean, std = float(x.mean()), float(x.std(ddof=1))
    k = k_factor_normal(n)
    ad = osl = None
    if n >= AD_MIN_N and std > 0.0:
        ad, osl = anderson_darling_normal(x)
    return BasisValue(n=n, mean=mean, std=std, k_b=k, value=mean - k * std, ad=ad, osl=osl,
                      normal=None if osl is None else osl > AD_ALPHA)


# ------------------------------------------------------------------------------ search
@dataclass(frozen=True)
class Trial:
    """One evaluated point of a search: λ̄, whether it failed within the required life, its
    cycles to failure (None: survived) and the failure mode (None: survived)."""

    lam: float
    failed: bool
    cycles_to_failure: float | None = None
    failure_mode: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON keys."""
        return {"lambda": self.lam, "failed": self.failed,
                "cycles_to_failure": self.cycles_to_failure,
                "failure_mode": self.failure_mode}


@dataclass(frozen=True)
class AllowableSearch:
    """Outcome of :func:`search_allowable`.

    lam_allowable : the largest evaluated λ̄ that meets the life, every evaluated λ̄ below it
    meeting it too (None: none did, not even the lowest); lam_fail : the smallest evaluated
    λ̄ above it that fails (None: the upper end survived); converged : the bracket is within
    rtol; monotone : the evaluated data are monotone (see the module docstring); trials :
    every evaluation, in order.
    """

    life: float
    lam_allowable: float | None
    lam_fail: float | None
    converged: bool
    monotone: bool
    rtol: float
    trials: tuple[Trial, ...]

    @property
    def bracket_failure(self) -> Trial | None:
        """The trial at ``lam_fail`` (its failure mode and cycles)."""
        for t in self.trials:
            if t.lam == self.lam_fail and t.failed:
                return t
        return None


def _is_monotone(trials: Sequence[Trial]) -> bool:
    """No survivor above a failure, and cycles to failure non-increasing in λ̄ (with
    :data:`MONOTONE_SLACK`)."""
    fails = sorted((t for t in trials if t.failed), key=lambda t: t.lam)
    survivors = [t.lam for t in trials if not t.failed]
    if fails and survivors and max(survivors) > fails[0].lam:
        return False
    lives = [t.cycles_to_failure or 0.0 for t in fails]
    return all(b <= a * (1.0 + MONOTONE_SLACK) + 1.0 for a, b in zip(lives, lives[1:],
                                                                      strict=False))


class _Runner:
    """The trials of one search, in order, evaluated ``batch`` at a time by ``evaluate``,
    with the progress report."""

    def __init__(self, evaluate: Callable[[Sequence[float]], list[Trial]], batch: int,
                 progress: Callable[[float, float], None] | None, expected: float) -> None:
        self.evaluate = evaluate
        self.batch = batch
        self.progress = progress
        self.expected = expected
        self.trials: list[Trial] = []

    def run(self, lams: Sequence[float]) -> list[Trial]:
        """Evaluate the λ̄ values ``lams`` (one batch)."""
        if len(self.trials) + len(lams) > MAX_TRIALS:
            raise RuntimeError(f"allowable search: no answer after {MAX_TRIALS} trials")
        got = list(self.evaluate(list(lams)))
        self.trials.extend(got)
        if self.progress is not None:
            self.expected = max(self.expected, len(self.trials) + 1.0)
            self.progress(float(len(self.trials)), self.expected)
        return got

    def bracket_state(self) -> tuple[float | None, float]:
        """(lo, hi): hi the lowest failure evaluated, lo the highest survivor below it (None:
        none). Every evaluated λ̄ below lo survived, whatever order the data came in."""
        hi = min(t.lam for t in self.trials if t.failed)
        below = [t.lam for t in self.trials if not t.failed and t.lam < hi]
        return (max(below) if below else None), hi

    def bracket(self, first_step: float, k: int = 0) -> tuple[float | None, float]:
        """Step down from the lowest failure until a survivor below it, from the step
        ``k`` on: (lo, hi); (None, hi) when even λ̄ = 0 fails."""
        lo, hi = self.bracket_state()
        top = hi
        while lo is None:
            lams: list[float] = []
            while len(lams) < self.batch:
                lam = top * (1.0 - first_step * 2.0**k)
                k += 1
                lams.append(max(lam, 0.0))
                if lam <= 0.0:
                    break
            got = self.run(lams)
            lo, hi = self.bracket_state()
            if lo is None and got[-1].lam == 0.0:
                return None, hi
        return lo, hi

    def narrow(self, lo: float, hi: float, rtol: float, floor: float,
               verify: int) -> tuple[float, float]:
        """Bisection (``batch`` = 1) or (batch + 1)-section of [lo (survives), hi (fails)] to a
        width <= max(rtol lo, floor)."""
        ratio = max((hi - lo) / max(rtol * lo, floor), 1.0)
        n_more = math.ceil(math.log(ratio) / math.log(self.batch + 1.0)) * self.batch
        self.expected = len(self.trials) + n_more + verify
        while hi - lo > max(rtol * lo, floor):
            width = hi - lo
            self.run([lo + width * j / (self.batch + 1) for j in range(1, self.batch + 1)])
            new_lo, hi = self.bracket_state()
            lo = lo if new_lo is None else new_lo
        return lo, hi

    def failure_below(self, lo: float, verify: int, span: float) -> bool:
        """Evaluate ``verify`` points evenly over the fraction ``span`` below ``lo``, nearest
        first, ``batch`` at a time, until one fails; whether one did."""
        lams = [lo * (1.0 - span * j / verify) for j in range(1, verify + 1)]
        lams = [lam for lam in lams if lam > 0.0]
        for i in range(0, len(lams), self.batch):
            if any(t.failed for t in self.run(lams[i:i + self.batch])):
                return True
        return False


def search_allowable(trial: Callable[[float], Trial], lam_upper: float, life: float, *,
                     rtol: float = DEFAULT_RTOL, first_step: float = DEFAULT_FIRST_STEP,
                     verify: int = 0, verify_span: float = 0.2,
                     progress: Callable[[float, float], None] | None = None,
                     batch: int = 1,
                     evaluate: Callable[[Sequence[float]], list[Trial]] | None = None
                     ) -> AllowableSearch:
    """The largest λ̄ in [0, lam_upper] whose ``trial`` survives ``life`` cycles, by
    bracketing down from ``lam_upper`` and bisection (module docstring).

    trial : trial(λ̄) -> :class:`Trial` (failed: N_f(λ̄) < life).
    lam_upper : upper end (> 0), the undamaged λ̄_FL; it is evaluated too (a trial at or
        beyond λ̄_FL fails at once).
    rtol : the answer's relative tolerance (the final bracket's width / its lower end), in
        [1e-6, 0.1].
    first_step : first downward step as a fraction of lam_upper (in (0, 0.5]), doubled at
        each step.
    verify, verify_span : points evaluated below the answer (0 to 20), evenly over the
        fraction verify_span (in (0, 1]) of it; a failure among them restarts the search
        below it.
    progress : progress(trials done, trials expected).
    batch, evaluate : trials evaluated together (1 to 16): ``batch`` steps down at a time,
        and (batch + 1)-section instead of bisection; ``evaluate(lams)`` -> [Trial, ...] in
        the order of ``lams`` (e.g. on a pool of ``batch`` processes; default: ``trial`` one
        after the other).
    """
    lam_upper = check_number("lam_upper", lam_upper, 0.0, lo_open=True)
    life = check_number("life", life, 1.0)
    rtol = check_number("rtol", rtol, 1e-6, 0.1)
    first_step = check_number("first_step", first_step, 0.0, 0.5, lo_open=True)
    verify = check_integer("verify", verify, 0, 20)
    verify_span = check_number("verify_span", verify_span, 0.0, 1.0, lo_open=True)
    batch = check_integer("batch", batch, 1, 16)
    runner = _Runner(evaluate or (lambda lams: [trial(lam) for lam in lams]), batch,
                     progress, 10.0 + verify)

    def result(lo: float | None, hi: float | None, converged: bool) -> AllowableSearch:
        done = float(len(runner.trials))
        if progress is not None:
            progress(done, done)
        return AllowableSearch(life=life, lam_allowable=lo, lam_fail=hi, converged=converged,
                               monotone=_is_monotone(runner.trials), rtol=rtol,
                               trials=tuple(runner.trials))

    # the upper end fails at once: the first batch fills up with the first steps down
    first = [lam_upper * (1.0 - first_step * 2.0**k) for k in range(batch - 1)]
    if not runner.run([lam_upper, *(lam for lam in first if lam > 0.0)])[0].failed:
        return result(lam_upper, None, False)
    k0 = len(first)
    while True:
        lo, hi = runner.bracket(first_step, k0)
        k0 = 0
        if lo is None:
            return result(None, hi, True)
        lo, hi = runner.narrow(lo, hi, rtol, 1e-9 * lam_upper, verify)
        if not runner.failure_below(lo, verify, verify_span):
            return result(lo, hi, True)
        # not monotone: a failure below the answer; search again below it


# -------------------------------------------------------------------- allowable of a case
@dataclass(frozen=True)
class AllowableResult:
    """Design allowable of one case (:func:`allowable`).

    life : required life [load cycles]; lam_allowable : the largest λ̄ meeting it (None:
    none); q_allowable_pa : its dynamic pressure q∞ [Pa]; lam_fl : undamaged λ̄_FL; flutter_margin :
    1 − λ̄_allowable/λ̄_FL; lam_fail : smallest failing λ̄ evaluated above the answer;
    failure_mode, cycles_at_fail : mode and cycles to failure there; converged, monotone,
    rtol, trials : see :class:`AllowableSearch`; elapsed_s : wall time [s]. λ̄ values are
    referred to the D_R of ``d_r_ratio`` (1: the case's own).
    """

    case: str
    life: float
    lam_allowable: float | None
    q_allowable_pa: float | None
    lam_fl: float
    flutter_margin: float | None
    lam_fail: float | None
    failure_mode: str | None
    cycles_at_fail: float | None
    converged: bool
    monotone: bool
    rtol: float
    trials: tuple[Trial, ...]
    elapsed_s: float

    def as_dict(self) -> dict[str, Any]:
        """The CLI's JSON keys."""
        return {"case": self.case, "life": self.life, "lambda_allowable": self.lam_allowable,
                "q_allowable_pa": self.q_allowable_pa, "lambda_fl": self.lam_fl,
                "flutter_margin": self.flutter_margin, "lambda_fail": self.lam_fail,
                "failure_mode": self.failure_mode, "cycles_at_fail": self.cycles_at_fail,
                "converged": self.converged, "monotone": self.monotone, "rtol": self.rtol,
                "n_trials": len(self.trials), "trials": [t.as_dict() for t in self.trials],
                "elapsed_s": self.elapsed_s}


def evolution_trial(plant: Plant, life: float, *, d_r_ratio: float = 1.0,
                    max_dxi: float = 0.01) -> Callable[[float], Trial]:
    """trial(λ̄) of :func:`search_allowable` for ``plant``: ``evolve`` (cycle-jump) at
    λ̄/d_r_ratio up to ``life`` cycles (λ̄ referred to a D_R that is d_r_ratio times the
    plant's, e.g. the nominal case's for a material sample)."""

    def trial(lam: float) -> Trial:
        res = evolve(plant, lam / d_r_ratio, max_cycles=life, max_dxi=max_dxi)
        return Trial(lam=float(lam), failed=bool(res.failed),
                     cycles_to_failure=(None if res.cycles_to_failure is None
                                        else float(res.cycles_to_failure)),
                     failure_mode=res.failure_mode if res.failed else None)

    return trial


#: the trial of this worker process of :func:`allowable` (set by its pool's initializer)
_WORKER_TRIAL: list[Callable[[float], Trial]] = []


def _init_worker(case: Case, n_modes: int, life: float, d_r_ratio: float) -> None:
    """Initializer of a pool process of :func:`allowable`: its own plant of ``case``."""
    _WORKER_TRIAL[:] = [evolution_trial(build_plant(case, n_modes), life,
                                        d_r_ratio=d_r_ratio)]


def _worker_trial(lam: float) -> Trial:
    """One trial in a pool process of :func:`allowable`."""
    return _WORKER_TRIAL[0](lam)


@contextlib.contextmanager
def _trial_pool(plant: Plant, life: float, d_r_ratio: float, workers: int
                ) -> Iterator[Callable[[Sequence[float]], list[Trial]] | None]:
    """evaluate(lams) on a pool of ``workers`` spawned processes (each builds its own plant
    of the case on the undamaged basis: the results equal those of this process exactly),
    or None for one worker (in this process)."""
    if workers <= 1:
        yield None
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # spawned, not forked: the caller may have threads (a Dask client, a host's FMUs)
    with ProcessPoolExecutor(max_workers=workers,
                             mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker,
                             initargs=(plant.case, plant.n, life, d_r_ratio)) as pool:
        yield lambda lams: list(pool.map(_worker_trial, lams))


def allowable(plant: Plant, life: float, *, rtol: float = DEFAULT_RTOL, verify: int = 0,
              d_r_ratio: float = 1.0, first_step: float = DEFAULT_FIRST_STEP,
              progress: Callable[[float, float], None] | None = None,
              workers: int = 1) -> AllowableResult:
    """The design allowable of ``plant``'s case for a required life of ``life`` load cycles:
    the largest operating λ̄ whose cycles to failure (any failure mode of ``evolve``) are
    >= life, to ``rtol`` relative, with its q∞ [Pa] and flutter margin 1 − λ̄/λ̄_FL of the
    undamaged state (module docstring: bracketing from λ̄_FL down, bisection, ``verify``
    points below the answer). ``d_r_ratio``: λ̄ referred to d_r_ratio times the case's D_R
    (a material sample's λ̄ on the nominal reference). ``workers`` > 1 evaluates that many
    trials at once on a pool of processes ((workers + 1)-section instead of bisection: the
    same tolerance in fewer rounds; the points evaluated, and so the answer within rtol,
    differ from the serial search). InvalidValueError for a life < 1, an rtol outside
    [1e-6, 0.1], a verify outside [0, 20], workers outside [1, 16]."""
    t0 = time.perf_counter()
    life = check_number("life", life, 1.0)
    d_r_ratio = check_number("d_r_ratio", d_r_ratio, 0.0, lo_open=True)
    workers = check_integer("workers", workers, 1, 16)
    case = plant.case
    lam_fl = flutter_boundary(plant, damage_field(plant.model, case.xi_uniform)) * d_r_ratio
    with _trial_pool(plant, life, d_r_ratio, workers) as evaluate:
        search = search_allowable(evolution_trial(plant, life, d_r_ratio=d_r_ratio), lam_fl,
                                  life, rtol=rtol, first_step=first_step, verify=verify,
                                  progress=progress, batch=workers, evaluate=evaluate)
    lam = search.lam_allowable
    fail_at = search.bracket_failure
    return AllowableResult(
        case=case.name, life=life, lam_allowable=lam,
        q_allowable_pa=None if lam is None else case.q_of_lambda(lam / d_r_ratio),
        lam_fl=lam_fl, flutter_margin=None if lam is None else 1.0 - lam / lam_fl,
        lam_fail=search.lam_fail,
        failure_mode=None if fail_at is None else fail_at.failure_mode,
        cycles_at_fail=None if fail_at is None else fail_at.cycles_to_failure,
        converged=search.converged, monotone=search.monotone, rtol=search.rtol,
        trials=search.trials, elapsed_s=time.perf_counter() - t0)
