"""Coupled damage–aeroelastic evolution over the service life: response -> ply stresses ->
damage -> stiffness -> flutter boundary, repeated until saturation, failure or a cycle limit
(paper Eqs. 3, 21-25, Figs. 4-9).

:func:`evolve` runs at a fixed operating λ̄ under a periodic gust (harmonic, or one period of
any sampled history), on the reduced plant of ``model/plant.py``. Each evaluation computes
the periodic steady-state response of one gust period exactly (exact first-order-hold
discretisation, periodic initial state x0 = (I − A_dᴺ)⁻¹ x_forced), the transverse ply
stresses σ2 in every element, Gauss point and ply, and their rainflow damage sum (ASTM
E1049, tension only, ``kernels/rainflow.py``). ``method="cycle-jump"`` (default)
extrapolates the damage over many cycles with the cycle-jump method of Cojocaru & Karlsson
(2006, Int. J. Fatigue 28:1677): a jump ΔN bounded by the allowed change of the state
variables (max Δξ), a trapezoidal corrector with the rates at both ends, and step halving
when the predictor and corrector disagree by more than the tolerance. ``method="direct"``
integrates the response continuously, cycle by cycle, and updates the damage after every
cycle. The time-domain driver behind the FMU is :class:`.simulator.Simulator`.

Failure modes (``kernels/failure.py``, the case's ``[failure]``), checked in the order of
``failure.FAILURE_MODES``:

* ``"flutter"``: the operating λ̄ reaches the current λ̄_FL (the reduced system has a root
  with Re s ≥ 0: the response grows without bound). Always checked.
* ``"saturation"``: the characteristic damage state -- the saturated part of some ply's
  area (ξ >= saturation_fraction · ξ_sat) reaches saturation_extent.
* ``"ply_strength"``: the largest Hashin index of the damaged plies over a gust period
  (residual Y_T, S from the residual E2, G12) reaches 1. Checked at the stable states the
  evolution visits (every accepted jump), so not inside a jump that ends beyond flutter.

Each event inside a cycle jump is located by bisection of the jump (to rtol/10 relative in
N, as flutter always was). The evolution stops at the first mode reached
(``all_modes=False``, the default), so ``cycles_to_failure`` is the cycles of that mode and
``cycles_to_mode`` holds it (and any mode reached at the same N). With ``all_modes=True``
it carries on past the material modes -- the structure is taken to survive them -- and
records the cycles at which every further mode is first reached, until flutter, saturation
of the growth or the cycle limit; ``failed``, ``failure_mode`` and ``cycles_to_failure``
still describe the first mode, ``cycles`` and ``xi`` the end of the run (Fig. 6 of
``aerodamage reproduce`` uses it for one curve per mode). The fatigue threshold
(``failure.endurance_limit``) is part of the growth law (``DamageLaw.endurance``).

Gust loading. A gust is either a vertical gust velocity w_g, entering piston theory's
downwash (p = (2q/β)(M²−2)/(M²−1) w_g/U∞, ``aero.gust_pressure``), or a direct uniform
pressure [Pa]. The paper's G_A = 0.004 sin(120 τ) is read as a downwash angle
w_g/U∞ = 0.004 (nondimensional, so that the load grows with q, as the paper's Fig. 4 says of
the stresses) at 120 rad/s of physical time: the paper's τ = t U∞/a would put the forcing at
~10⁵ rad/s, far above every mode, whereas 120 rad/s sits just below the bending–torsion
coalescence frequency of the 6 in chord preset (ω0 √κ_CR ≈ 128 rad/s). Both are parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..case.loader import Case
from ..checks import check_choice, check_number, fail
from ..kernels import damage, dynamics, failure, flutter
from ..kernels.damage import DamageLaw
from ..kernels.gust import Gust
from ..kernels.laminate import stress_transform
from ..kernels.materials import Lamina, PlyStrengths, xi_limit
from ..model.assembly import damage_field
from ..model.plant import (
    Plant,
    StressOperators,
    current_plant,
    grows,
    operating_system,
    reduced_stiffness,
    reduced_system,
    stress_operators,
    transfer,
)

FloatArray = NDArray[np.float64]

# ------------------------------------------------------------------------------ gusts
def gust_pressure_per_unit(case: Case, lam: float, kind: str) -> float:
    """Pressure [Pa] per unit gust value at λ̄: 1 for "pressure"; for "downwash" the
    piston-theory gust pressure (2q/β)(M²−2)/(M²−1) per unit w_g/U∞ (``aero.gust_pressure``),
    which with 2q/β = λ̄ D_R/a³ (Eq. 5) is λ̄ (D_R/a³)(M²−2)/(M²−1). Plain float arithmetic:
    the FMU calls this every step."""
    if kind == "pressure":
        return 1.0
    m2 = case.aero.mach**2
    return lam * case.reference_stiffness / case.geometry.chord**3 * (m2 - 2.0) / (m2 - 1.0)


# --------------------------------------------------------------------- one gust period
@dataclass(frozen=True)
class PeriodResponse:
    """Periodic steady state over one gust period at one damage state.

    t : (N+1,) physical time [s]; eta : (N+1, n) modal amplitudes [m];
    sigma2 : (N, n_elem, n_gp, n_ply) transverse ply stress [Pa] (the N distinct samples);
    damage_sum : (n_elem, n_ply) rainflow Σ w σ̄^m, averaged over each element's Gauss points;
    stable : whether the aeroelastic system is stable (λ̄ < λ̄_FL); growth_rate : max Re s̄;
    strength_index : the largest Hashin index of the damaged plies over the period
    (:func:`strength_index`), None when the case does not check ply strength.
    """

    t: FloatArray
    eta: FloatArray
    sigma2: FloatArray
    damage_sum: FloatArray
    stable: bool
    growth_rate: float
    ops: StressOperators
    strength_index: float | None = None


def material_stress_operators(plant: Plant, ops: StressOperators) -> FloatArray:
    """(n_elem, n_gp, n_ply, 3, n) material-axis ply stress operators (σ1, σ2, τ12) [Pa per
    unit η]: the plate-axis ``ops.ply_xy`` turned by T(θ) of each ply."""
    t = stress_transform(plant.case.layup.theta)  # (n_ply, 3, 3): plate -> material axes
    return np.asarray(np.einsum("kij,egkjm->egkim", t, ops.ply_xy, optimize=True))


#: [(strengths, lamina, lines)] of the last call of :func:`_strength_lines`
_LINES_MEMO: list[tuple[PlyStrengths, Lamina, tuple[float, float, float, float]]] = []


def _strength_lines(strengths: PlyStrengths, lamina: Lamina
                    ) -> tuple[float, float, float, float]:
    """``failure.residual_strength_lines`` memoised on the identity of its (frozen, so
    immutable) arguments: its lru_cache hashes both dataclasses field by field on every
    call, a few us of the Simulator's damage update."""
    if _LINES_MEMO:
        m = _LINES_MEMO[0]
        if m[0] is strengths and m[1] is lamina:
            return m[2]
    lines = failure.residual_strength_lines(strengths, lamina)
    _LINES_MEMO[:] = [(strengths, lamina, lines)]
    return lines


def strength_index(plant: Plant, xi: FloatArray, ops: StressOperators, eta: FloatArray, *,
                   at_least: float | None = None, ops12: FloatArray | None = None,
                   abs_ops12: FloatArray | None = None, col_max: FloatArray | None = None,
                   envelope: FloatArray | None = None,
                   xi_range: tuple[float, float] | None = None) -> float:
    """The largest Hashin (1980) index of the damaged plies (``failure.ply_strength_index``:
    residual Y_T(ξ), S(ξ)) over the modal amplitudes ``eta`` (n_t, n) [m], at every element,
    Gauss point and ply, from the material-axis stress operators
    (:func:`material_stress_operators`, or ``ops12`` if given). Failure at >= 1.

    ``at_least``: first three upper bounds (``failure.hashin_upper_bound``), each returned
    instead of the exact index if below ``at_least`` (the Simulator's screen: it only asks
    whether the index reached 1), all from the modal envelope max_t |η_m| (``envelope``
    (n,) may give a bound of it): (1) every component's largest |σ| <= Σ_m max_points
    |op_m| · envelope_m against the weakest ply (the residual strengths are linear in ξ:
    weakest at ξ's least or largest value; ``col_max`` (3, n) may give the operators'
    largest absolute values per component); (2) the envelope point by point (|σ| <=
    Σ_m |op_m| envelope_m; ``abs_ops12`` (n_elem·n_gp·n_ply·3, n) may give the operators'
    absolute values); (3) the extreme values of each stress component over the samples.
    ``xi_range`` may give (ξ.min(), ξ.max()) (the Simulator knows them from its update)."""
    case = plant.case
    strengths = case.failure.strengths
    if strengths is None:
        fail("failure.strengths", "the ply strengths (for a strength index)", None)
    if ops12 is None:
        ops12 = material_stress_operators(plant, ops)
    n = ops12.shape[-1]
    if at_least is not None:
        amp = np.abs(eta).max(axis=0) if envelope is None else envelope
        flat = np.abs(ops12).reshape(-1, n) if abs_ops12 is None else abs_ops12
        cols = flat.reshape(-1, 3, n).max(axis=0) if col_max is None else col_max
        s1, s2, t12 = np.dot(cols, amp).tolist()  # the GEMV of cols @ amp, bit for bit
        yt0, dyt, s0, ds = _strength_lines(strengths, case.material)
        lo, hi = (float(xi.min()), float(xi.max())) if xi_range is None else xi_range
        bound = failure.hashin_bound_of_extremes(
            strengths, min(yt0 + dyt * lo, yt0 + dyt * hi), min(s0 + ds * lo, s0 + ds * hi),
            s1, s2, t12)
        if bound < at_least:
            return bound
    shape = ops12.shape[:-1]
    xi_b = xi[:, None, :]  # (n_elem, 1, n_ply) against (n_elem, n_gp, n_ply)
    if at_least is not None:
        env = (flat @ amp).reshape(shape)  # (n_elem, n_gp, n_ply, 3)
        bound = failure.hashin_upper_bound(strengths, case.material, env, -env, xi_b)
        if bound < at_least:
            return bound
    s12 = (eta @ ops12.reshape(-1, ops12.shape[-1]).T).reshape((eta.shape[0], *shape))
    if at_least is not None:
        bound = failure.hashin_upper_bound(strengths, case.material, s12.max(axis=0),
                                           s12.min(axis=0), xi_b)
        if bound < at_least:
            return bound
    idx = failure.ply_strength_index(strengths, case.material, s12, xi_b[None])
    return float(idx.max())


def periodic_response(plant: Plant, xi: FloatArray, lam: float, gust: Gust,
                      law: DamageLaw, x0: FloatArray | None = None) -> PeriodResponse:
    """Response over one gust period: the periodic steady state (``x0=None``) or the
    continuation from the state ``x0`` (2n,) (direct method)."""
    sys_ = operating_system(plant, reduced_stiffness(plant, xi), lam)
    g = gust.samples()
    n_t = g.size - 1
    dt_phys = gust.period / n_t
    disc = dynamics.discretise(sys_, plant.model.omega0 * dt_phys, "foh")
    p = g * gust_pressure_per_unit(plant.case, lam, gust.kind)
    u = p[:, None] * plant.load[None, :]
    rate_ = float(np.max(disc.s.real))
    stable = not grows(disc)
    if x0 is None:
        forced = dynamics.simulate(disc, np.zeros(2 * plant.n), u)[-1]
        ad_n = np.linalg.matrix_power(disc.Ad, n_t)
        x0 = np.linalg.solve(np.eye(2 * plant.n) - ad_n, forced)
    x = dynamics.simulate(disc, x0, u)
    eta = x[:, : plant.n]
    ops = stress_operators(plant, xi)
    s2 = np.einsum("egkm,tm->tegk", ops.sigma2, eta[:-1], optimize=True)
    dsum = damage.block_damage_sum(law, s2, periodic=True).mean(axis=1)
    t = np.arange(n_t + 1, dtype=np.float64) * dt_phys
    sidx = (strength_index(plant, xi, ops, eta[:-1]) if plant.case.failure.ply_strength
            and stable else None)
    return PeriodResponse(t=t, eta=x, sigma2=s2,
                          damage_sum=dsum, stable=stable, growth_rate=rate_, ops=ops,
                          strength_index=sidx)


def flutter_boundary(plant: Plant, xi: FloatArray) -> float:
    """λ̄_FL of the damage state ξ (Eqs. 12-13) on a basis within REBASE_DXI of ξ."""
    p = current_plant(plant, xi)
    return flutter.flutter_lambda(reduced_system(p, xi), p.damping_per_lambda).lam_fl


def endurance_lambda(plant: Plant, *, law: DamageLaw | None = None, gust: Gust | None = None,
                     rtol: float = 1e-4) -> float:
    """The lower bound of dynamic pressure of the fatigue threshold (the paper's Fig. 6): the
    λ̄ at which the largest peak transverse ply stress σ2 of the periodic gust response of
    the initial damage state reaches the endurance limit (``law.endurance``). Below it no
    cycle adds damage, so the damage never grows and no material mode is ever reached.
    Found by bisection in [0, λ̄_FL) to ``rtol`` relative (the peak grows with λ̄: the
    gust load grows with q and the response with the approach to flutter); λ̄_FL itself if
    the stresses stay below the limit up to it, 0 for a zero limit."""
    law = plant.case.damage_law if law is None else law
    gust = plant.case.gust if gust is None else gust
    check_number("rtol", rtol, 0.0, lo_open=True)
    if law.endurance == 0.0:
        return 0.0
    xi = damage_field(plant.model, plant.case.xi_uniform)
    lam_fl = flutter_boundary(plant, xi)

    def peak(lam: float) -> float:
        return float(periodic_response(plant, xi, lam, gust, law).sigma2.max())

    lo, hi = 0.0, lam_fl * (1.0 - 1e-6)
    if peak(hi) < law.endurance:
        return lam_fl
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if peak(mid) >= law.endurance else (mid, hi)
    return hi


# ----------------------------------------------------------------------------- evolve
@dataclass(frozen=True)
class EvolutionResult:
    """Outcome of :func:`evolve`.

    cycles_to_failure : cycles at which the FIRST failure mode was reached (None: no
    failure); for flutter, where λ̄_FL fell to the operating λ̄.
    failed : whether any mode was reached; saturated : damage stopped growing (no failure
    possible).
    failure_mode : the first mode reached, one of ``failure.FAILURE_MODES`` ("flutter",
    "saturation", "ply_strength"), None when nothing failed.
    cycles_to_mode : {mode: cycles at which it was first reached}; modes not reached are
    absent (with ``all_modes`` it holds the later modes too, module docstring).
    strength_index_max : the largest Hashin index met (None: ply strength not checked);
    saturated_extent : the largest saturated fraction of a ply's area at the end.
    cycles : cycles simulated; xi : (n_elem, n_ply) final damage (at failure if failed and
    not ``all_modes``).
    lambda_fl_history : ((N, λ̄_FL), ...); xi_history : ((N, ξ_max, ξ_mean), ...).
    snapshots : ((N, ξ field), ...) damage fields at N spaced by √10, and at the end;
    n_evaluations : gust periods solved.
    """

    lam: float
    method: str
    failed: bool
    saturated: bool
    cycles_to_failure: float | None
    cycles: float
    xi: FloatArray
    lambda_fl_history: tuple[tuple[float, float], ...]
    xi_history: tuple[tuple[float, float, float], ...]
    snapshots: tuple[tuple[float, FloatArray], ...]
    n_evaluations: int
    failure_mode: str | None = None
    cycles_to_mode: dict[str, float] = field(default_factory=dict)
    strength_index_max: float | None = None
    saturated_extent: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """The CLI's JSON keys (``evolve --json``): ``cycles_to_failure`` is the cycles of
        the first mode reached, ``failure_mode`` that mode (or null), ``cycles_to_mode``
        the cycles of each mode reached (in ``FAILURE_MODES`` order)."""
        return {
            "lambda": self.lam, "method": self.method, "failed": self.failed,
            "saturated": self.saturated, "cycles_to_failure": self.cycles_to_failure,
            "failure_mode": self.failure_mode,
            "cycles_to_mode": {m: self.cycles_to_mode[m] for m in failure.FAILURE_MODES
                               if m in self.cycles_to_mode},
            "cycles": self.cycles, "xi_max": float(self.xi.max()),
            "xi_mean": float(self.xi.mean()),
            "strength_index_max": self.strength_index_max,
            "saturated_extent": self.saturated_extent,
            "lambda_fl_history": [list(p) for p in self.lambda_fl_history],
            "n_evaluations": self.n_evaluations,
        }


def evolve(plant: Plant, lam: float, *, law: DamageLaw | None = None, gust: Gust | None = None,
           method: Literal["cycle-jump", "direct"] = "cycle-jump", max_cycles: float = 1e8,
           max_dxi: float = 0.01, rtol: float = 0.02,
           progress: Callable[[float, float], None] | None = None,
           stop_xi_mean: float | None = None, all_modes: bool = False) -> EvolutionResult:
    """Grow damage at the operating λ̄ under a periodic gust until failure, saturation or
    ``max_cycles`` (see the module docstring for the two methods and the failure modes).

    max_dxi : cycle-jump bound on the change of any ξ over one jump.
    rtol : cycle-jump error control: the trapezoidal corrector may differ from the predictor
        by at most rtol · max_dxi (else the jump is halved); a failure is located to rtol/10
        relative in N by bisection of the last jump.
    progress : optional callback progress(N, max_cycles).
    stop_xi_mean : cycle-jump only: stop (without failure) when the mean ξ over all
        elements and plies reaches this value, located by bisection of the last jump.
    all_modes : cycle-jump only: carry on past the material modes, recording when each
        further mode is reached (module docstring).
    """
    lam = check_number("lam", lam, 0.0)
    law = plant.case.damage_law if law is None else law
    gust = plant.case.gust if gust is None else gust
    damage.check_saturation(law, xi_limit(plant.case.material))
    check_choice("method", method, ("cycle-jump", "direct"))
    check_number("max_cycles", max_cycles, 1.0)
    xi = damage_field(plant.model, plant.case.xi_uniform)
    if method == "direct" and stop_xi_mean is not None:
        fail("stop_xi_mean", "None for method='direct' (only method='cycle-jump' stops at a "
             "mean xi)", stop_xi_mean)
    if not isinstance(all_modes, bool):
        fail("all_modes", "True or False", all_modes)
    if method == "direct" and all_modes:
        fail("all_modes", "False for method='direct' (only method='cycle-jump' carries on "
             "past a material failure)", all_modes)
    lam_fl = flutter_boundary(plant, xi)
    hist = _History([(0.0, lam_fl)], [(0.0, float(xi.max()), float(xi.mean()))],
                    [(0.0, xi.copy())], law.xi_sat, plant.case.failure)
    if lam >= lam_fl:  # beyond the boundary of the initial state: fails at once
        hist.reach("flutter", 0.0)
        return hist.result(lam, method, True, False, 0.0, 0.0, xi, 0)
    resp = periodic_response(plant, xi, lam, gust, law)
    hist.strength(resp)
    for mode in failure.material_failure(plant.case.failure, xi, law.xi_sat,
                                         resp.strength_index):
        hist.reach(mode, 0.0)  # the initial state has failed already
    if hist.modes and not all_modes:
        return hist.result(lam, method, True, False, 0.0, 0.0, xi, 1)
    if method == "direct":
        return _evolve_direct(plant, lam, law, gust, xi, resp, hist, int(max_cycles), progress)
    return _evolve_jump(plant, lam, law, gust, xi, resp, hist, float(max_cycles), max_dxi,
                        rtol, progress, stop_xi_mean, all_modes)


@dataclass
class _History:
    """What an evolution records as it goes (see :class:`EvolutionResult`)."""

    lfl: list[tuple[float, float]]
    xi: list[tuple[float, float, float]]
    snaps: list[tuple[float, FloatArray]]
    xi_sat: float
    criteria: failure.FailureCriteria
    modes: dict[str, float] = field(default_factory=dict)
    sidx: float | None = None

    def record(self, n: float, lam_fl: float, xi: FloatArray) -> None:
        self.lfl.append((n, lam_fl))
        self.xi.append((n, float(xi.max()), float(xi.mean())))

    def snapshot(self, n: float, xi: FloatArray) -> None:
        self.snaps.append((n, xi.copy()))

    def reach(self, mode: str, n: float) -> None:
        """Mode ``mode`` first reached at N = n (later reaches are ignored)."""
        self.modes.setdefault(mode, n)

    def strength(self, resp: PeriodResponse) -> None:
        """Keep the largest Hashin index met."""
        if resp.strength_index is not None:
            self.sidx = max(resp.strength_index, self.sidx or 0.0)

    def pending(self) -> tuple[str, ...]:
        """The material modes that are checked and not reached yet."""
        on = {"saturation": self.criteria.saturation,
              "ply_strength": self.criteria.ply_strength}
        return tuple(m for m in failure.MATERIAL_MODES if on[m] and m not in self.modes)

    def result(self, lam: float, method: str, failed: bool, saturated: bool,
               n_fail: float | None, cycles: float, xi: FloatArray,
               n_eval: int) -> EvolutionResult:
        first = min(self.modes, key=lambda m: (self.modes[m], failure.FAILURE_MODES.index(m)),
                    default=None)
        if first is not None:  # any mode reached: the first one is the failure
            failed, n_fail = True, self.modes[first]
        ext = failure.saturated_extent(xi, self.xi_sat, self.criteria.saturation_fraction)
        return EvolutionResult(lam, method, failed, saturated and not failed, n_fail, cycles,
                               xi, tuple(self.lfl), tuple(self.xi), tuple(self.snaps), n_eval,
                               first, dict(self.modes), self.sidx, float(ext.max()))


def _snapshot_due(n: float, snaps: list[tuple[float, FloatArray]]) -> bool:
    """Snapshots of the damage field at cycle counts spaced by a factor √10 (from N = 10)."""
    return n >= max(10.0, snaps[-1][0] * math.sqrt(10.0))


def _locate_event(law: DamageLaw, xi: FloatArray, d_avg: FloatArray, dn: float, lam: float,
                  plant: Plant, fails: bool, stops: bool, stop_xi_mean: float | None,
                  n_cyc: float, rtol: float) -> float:
    """Cycles into a jump of ``dn`` (from ξ at N = ``n_cyc``, damage sum ``d_avg``) at which
    the event happens: failure (λ̄ >= λ̄_FL) if ``fails``, else the mean ξ reaching
    ``stop_xi_mean``. Bisection of the monotone event to 0.1 rtol relative in N (1e-3 of
    that for the stop); returns the upper end."""
    lo, hi = 0.0, dn
    while hi - lo > max(1.0, 0.1 * rtol * (n_cyc + hi)) * (1e-3 if stops else 1.0):
        mid = 0.5 * (lo + hi)
        x = damage.grow(law, xi, d_avg, mid)
        if fails:
            reached = lam >= flutter_boundary(plant, x)
        else:
            reached = stop_xi_mean is not None and float(x.mean()) >= stop_xi_mean
        lo, hi = (lo, mid) if reached else (mid, hi)
    return hi


def _locate_material(mode: str, law: DamageLaw, xi: FloatArray, d_avg: FloatArray, dn: float,
                     lam: float, gust: Gust, plant: Plant, n_cyc: float, rtol: float) -> float:
    """Cycles into a jump of ``dn`` at which the material mode ``mode`` is first reached
    (bisection to 0.1 rtol relative in N, as a flutter failure); returns the upper end.
    The CDS is a function of ξ alone; ply strength needs the response at each trial ξ."""
    crit = plant.case.failure

    def reached(x: FloatArray) -> bool:
        if mode == "saturation":
            return failure.saturation_reached(crit, x, law.xi_sat)
        p = current_plant(plant, x)
        r = periodic_response(p, x, lam, gust, law)
        return r.strength_index is not None and r.strength_index >= 1.0

    lo, hi = 0.0, dn
    while hi - lo > max(1.0, 0.1 * rtol * (n_cyc + hi)):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if reached(damage.grow(law, xi, d_avg, mid)) else (mid, hi)
    return hi


def _predict_correct(plant: Plant, xi: FloatArray, resp: PeriodResponse, dn: float, lam: float,
                     gust: Gust, law: DamageLaw, tol: float
                     ) -> tuple[FloatArray, FloatArray, Plant, float, int]:
    """One cycle jump from ξ (response ``resp``) of up to ``dn`` cycles: Euler predictor,
    trapezoidal corrector, halving until they differ by at most ``tol`` (or dn = 1).
    Returns (ξ corrected, the averaged damage sum, the predictor's plant, dn, periods
    solved)."""
    k = 0
    while True:
        xi_p = damage.grow(law, xi, resp.damage_sum, dn)
        plant_p = current_plant(plant, xi_p)
        resp_p = periodic_response(plant_p, xi_p, lam, gust, law)
        k += 1
        d_avg = 0.5 * (resp.damage_sum + resp_p.damage_sum)
        xi_c = damage.grow(law, xi, d_avg, dn)
        err = float(np.max(np.abs(xi_c - xi_p)))
        if err <= tol or dn <= 1.0:
            return xi_c, d_avg, plant_p, dn, k
        dn = max(dn / 2.0, 1.0)


def _evolve_jump(plant: Plant, lam: float, law: DamageLaw, gust: Gust, xi: FloatArray,
                 resp: PeriodResponse, hist: _History, max_cycles: float, max_dxi: float,
                 rtol: float, progress: Callable[[float, float], None] | None,
                 stop_xi_mean: float | None, all_modes: bool) -> EvolutionResult:
    n_cyc = 0.0
    n_eval = 1
    failed = saturated = False
    n_fail: float | None = None
    crit = plant.case.failure
    while n_cyc < max_cycles:
        r = damage.rate(law, xi, resp.damage_sum)
        r_max = float(r.max())
        remaining = max_cycles - n_cyc
        if r_max <= 0.0 or r_max * remaining < 1e-6 * law.xi_sat:
            saturated = r_max * remaining < 1e-6 * law.xi_sat
            n_cyc = max_cycles if not saturated else n_cyc
            break
        dn = min(max(max_dxi / r_max, 1.0), remaining)
        xi_c, d_avg, plant_p, dn, k = _predict_correct(plant, xi, resp, dn, lam, gust, law,
                                                       rtol * max_dxi)
        n_eval += k
        # the corrector is within rtol·max_dxi of the predictor: one basis serves both
        plant_c = current_plant(plant_p, xi_c)
        lam_fl_c = flutter_boundary(plant_c, xi_c)
        fails = lam >= lam_fl_c
        stops = stop_xi_mean is not None and float(xi_c.mean()) >= stop_xi_mean
        resp_c: PeriodResponse | None = None
        if not (fails or stops):  # the response of the accepted state (the next start)
            resp_c = periodic_response(plant_c, xi_c, lam, gust, law)
            n_eval += 1
        pending = hist.pending()
        hits = [m for m in failure.material_failure(
            crit, xi_c, law.xi_sat, None if resp_c is None else resp_c.strength_index)
            if m in pending]
        n_event = None
        if fails or stops:  # flutter or the stop lies inside this jump: locate it
            n_event = _locate_event(law, xi, d_avg, dn, lam, plant_c, fails, stops,
                                    stop_xi_mean, n_cyc, rtol)
        at = {m: _locate_material(m, law, xi, d_avg, dn, lam, gust, plant_c, n_cyc, rtol)
              for m in hits}
        before = {m: n for m, n in at.items() if n_event is None or n <= n_event}
        for m, n in before.items():
            hist.reach(m, n_cyc + n)
        if before and not all_modes:  # a material mode first: the evolution ends there
            hi = min(before.values())
            xi = damage.grow(law, xi, d_avg, hi)
            n_cyc += hi
            plant = current_plant(plant_c, xi)
            hist.record(n_cyc, flutter_boundary(plant, xi), xi)
            hist.snapshot(n_cyc, xi)
            failed = True
            break
        if n_event is not None:
            hi = n_event
            xi = damage.grow(law, xi, d_avg, hi)
            n_cyc += hi
            failed = fails
            n_fail = n_cyc if fails else None
            if fails:
                hist.reach("flutter", n_cyc)
            plant = current_plant(plant_c, xi)
            hist.record(n_cyc, flutter_boundary(plant, xi), xi)
            hist.snapshot(n_cyc, xi)
            break
        assert resp_c is not None
        xi = xi_c
        n_cyc += dn
        plant = plant_c
        resp = resp_c
        hist.strength(resp)
        hist.record(n_cyc, lam_fl_c, xi)
        if _snapshot_due(n_cyc, hist.snaps):
            hist.snapshot(n_cyc, xi)
        if progress is not None:
            progress(n_cyc, max_cycles)
    if not failed and hist.snaps[-1][0] != n_cyc:
        hist.snapshot(n_cyc, xi)
    return hist.result(lam, "cycle-jump", failed, saturated and not failed, n_fail, n_cyc, xi,
                       n_eval)


def _evolve_direct(plant: Plant, lam: float, law: DamageLaw, gust: Gust, xi: FloatArray,
                   resp: PeriodResponse, hist: _History, max_cycles: int,
                   progress: Callable[[float, float], None] | None) -> EvolutionResult:
    x = resp.eta[-1]
    failed = saturated = False
    n_fail = None
    n = 0
    every = max(1, max_cycles // 200)
    crit = plant.case.failure
    while n < max_cycles:
        xi_new = damage.grow(law, xi, resp.damage_sum, 1.0)
        n += 1
        if np.array_equal(xi_new, xi):
            saturated = True
            xi = xi_new
            break
        xi = xi_new
        new = current_plant(plant, xi)
        if new is not plant:
            t = transfer(plant, new)
            x = np.concatenate([t @ x[: plant.n], t @ x[plant.n:]])
            plant = new
        resp = periodic_response(plant, xi, lam, gust, law, x0=x)
        x = resp.eta[-1]
        if not resp.stable:
            failed = True
            n_fail = float(n)
            hist.reach("flutter", n_fail)
        else:
            hist.strength(resp)
            for mode in failure.material_failure(crit, xi, law.xi_sat, resp.strength_index):
                hist.reach(mode, float(n))
                failed = True
        if failed or n % every == 0:
            hist.record(float(n), flutter_boundary(plant, xi), xi)
        if failed or _snapshot_due(float(n), hist.snaps):
            hist.snapshot(float(n), xi)
        if failed:
            break
        if progress is not None and n % every == 0:
            progress(float(n), float(max_cycles))
    return hist.result(lam, "direct", failed, saturated, n_fail, float(n), xi, n + 1)
