"""Time-domain aeroelastic response with damage growth: the physics behind the FMU.

:class:`Simulator` takes arbitrary inputs (dynamic pressure, gust velocity, gust pressure),
held over each step, and arbitrary steps. Its response is exact on the plant's
``mesh.n_modes_dynamics`` modes (``model/plant.py``): the reduced Eq. 3 with the held inputs
(zero-order hold) and the case's built-in harmonic ``[gust]`` integrated inside the step
(``dynamics.held_harmonic_operator``: no hold error, so the answer does not depend on the
communication step). Every ``flutter_update_interval`` of simulated time -- at the fixed
times k·interval, also inside a long step -- it grows the damage (Eqs. 21-25,
``kernels/damage.py``) by the rainflow damage of the ply stresses counted since the last
update, with the cycles scaled by ``time_scale`` (fatigue cycles per response cycle), and,
once the damage has moved by ``OPERATOR_DXI``, refreshes the stiffness, the stress operators
and the flutter boundary.

The flutter boundary λ̄_FL is the case's flutter analysis, on the case's ``mesh.n_modes``
modes as ``aerodamage flutter`` does (:func:`.stability.flutter_estimate`): at the start it is
the CLI's ``lambda_fl`` of the initial damage state, bit for bit; as the damage grows the
flutter basis is carried along by one subspace iteration per refresh instead of a new
eigensolution. The plate fails when the operating λ̄ reaches λ̄_FL (checked before each
stretch of response is computed, so a q∞ far beyond flutter never overflows), or when the
time-response system itself has a growing root; :attr:`Simulator.failure` then says why,
naming ``q_inf``.

Steps
-----
* Transactional: :meth:`Simulator.advance` computes into a new state and commits it at the
  end; if it raises, the state is exactly what it was before the call.
* Bounded memory: a step is cut at the damage-update times into segments and each segment
  into sub-steps of at most ``max_substep``, propagated in chunks of at most ``CHUNK``
  sub-steps by cached operators (one matrix-vector product per chunk, of the η rows of its
  sub-steps and the velocity rows of its last), so the memory of a step does
  not grow with its length; the operator cache is an LRU bounded in bytes
  (``CACHE_BYTES``), the modal samples waiting to be counted are counted early beyond
  ``MAX_BUFFER`` and stresses are counted in pieces of at most ``COUNT_BYTES`` (per
  signal row).
* Streaming rainflow, only where it matters (``kernels/modal_count.py``): the stresses are
  counted block by block with the direction of every signal carried from one block to the
  next, so that the total equals the rainflow count (ASTM E1049, full cycles plus half the
  residue) of the whole history, however it is cut into blocks. With the peak-driven damage
  of ``kernels/rainflow.py`` that count is a sum over the history's peaks, so only the
  peaks that can add damage (above the endurance limit) are looked for: a signal whose
  modal envelope stays below the limit adds exactly 0, and of the others only the
  intervals between coarse samples that can reach the limit and are not proven monotone
  are evaluated at every sample (~280 signals over ~54 of ~375 samples per update at the
  default case instead of 1760 over all; the same damage to round-off, tested against the
  dense count). ``cycles`` add the rainflow cycles of the signal with the most damage in
  each block (from its own stresses at every sample).
* Compiled kernels (``kernels/_native``, where the library is loaded): each chunk is one call
  of ``kernels/native_step`` (the held-q and the interpolated operators alike, with σ2 and
  its max at a segment's end), each counted piece one call of the compiled count
  (``modal_count.NativeCounter``) and the update's growth one pass of
  ``kernels/damage_update``; their numpy twins give the same answers to round-off
  (docs/ARCHITECTURE.md) and run where the library is absent or ``AERODAMAGE_NATIVE=0``.

Fast paths (controlled approximations)
--------------------------------------
Two settings trade an error far below the tests' tolerances for speed; 0 selects the exact
path for each (``tests/test_simulator_speed_paths.py`` compares both):

* ``count_tolerance`` ε (default ``COUNT_TOLERANCE`` = 1e-4): a stress point whose damage in
  an update interval is bounded (at most n_t/2 + 1 peaks at its modal envelope) below ε
  times the largest point's increment is not counted there (:meth:`Simulator._counted`,
  checked a posteriori against the increment counted, :meth:`Simulator._late`): it misses
  less than ε of the largest point's damage of the interval. With an endurance limit (the
  case's 7 MPa) every point that can add damage is counted anyway (the count is exact); the
  screen matters for a law without one, where every tensile peak adds.
* ``operator_tolerance`` (default ``OPERATOR_TOLERANCE`` = 1e-10): for a q∞ > 0 that
  changes from step to step (KNOT_AFTER_MOVES times since the last operator refresh) the
  one-sub-step map is the cubic Hermite interpolant in √λ̄ between cached knots (exponential
  and Fréchet derivative; in √λ̄ the system matrix is a polynomial), applied sub-step by
  sub-step, with the error of each knot interval's chunks measured at its middle against
  the exact operator and the interval halved (or the exact operator used) where it misses
  the tolerance (:meth:`Simulator._knot_within_tolerance`): a q∞ that changes every step
  costs a small combination and k small products, no matrix exponential. The growth
  check of such a q∞ compares λ̄ with the flutter boundary of the time-response system
  itself (computed once per operator state by the solver of λ̄_FL); near or beyond it,
  the n x n eigenvalues of K (the uniform damping ḡ I
  gives A's spectrum from them) with a margin, and the exact route otherwise.

Initial state and fatigue time scaling
--------------------------------------
With ``time_scale`` ≫ 1 every response cycle stands for ``time_scale`` fatigue cycles, and
the damage of many service cycles is applied at each update: any transient the simulation
adds is multiplied by ``time_scale``. Near flutter, where the damping is small, a transient
takes many cycles to die out and beats with the gust response, and the damage (∝ σ^(2n+1))
grows with the beats. Two such transients are avoided, so that the cycles to failure agree
with ``aerodamage evolve`` (which grows the damage from the periodic steady state of each
damage state) for the same case and λ̄:

* the start: ``initial_state = "periodic"`` (default) starts on the periodic steady state of
  the built-in gust at the q∞ of the first step, with the stress reversals of that periodic
  past, so the first cycles count as steady ones; ``"rest"`` starts at rest (a start-up
  transient: +14 % / -10 % cycles to failure at the cases below).
* the damage updates: when the operators are refreshed, the response's steady part (the
  periodic response to the built-in gust and the static response to the held inputs)
  becomes that of the new operators and only its transient part is carried over
  (:meth:`Simulator._refresh_operators`): in service the damage changes over many cycles and
  the response follows its slowly moving steady state, whereas switching the operators
  under a state would start a new transient at every update (cycles to failure 43 % of
  evolve's at λ̄ = 19.6, time_scale 100). Changes of the inputs (q∞, gusts) are real-time
  events and do start transients.

Measured against cycle-jump ``evolve`` (``tests/test_simulator_steps.py`` asserts 5 %):
λ̄ = 19.6 with time_scale 10 / 30 / 100 / 300: -1.4 / +2.4 / -0.1 / -7 %; λ̄ = 19.9 with
time_scale 20 / 50 / 100 / 200: +1.1 / -2.6 / -2.6 / +2.0 %. The failure is found at an update,
so its cycles are resolved to one ``flutter_update_interval``, time_scale × its cycles (96 of
2900 at λ̄ = 19.6 with time_scale 100): choose time_scale so that the life spans many
updates. ``cycles`` are counted at the most damaged point (in each counted block, the
signal with the largest damage sum since the start).
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.blas import ddot as _ddot

from ..case.loader import Case
from ..case.schema import FLUTTER_UPDATE_INTERVAL_MIN, INITIAL_STATES, MAX_SUBSTEP_MIN
from ..checks import InvalidValueError, check_choice, check_number, fail
from ..kernels import aero, damage, dynamics, failure, flutter, modal_count, native_step, rainflow
from ..kernels.damage import DamageLaw
from ..kernels.damage_update import DamageUpdate
from ..kernels.materials import xi_limit
from ..model.assembly import damage_field
from ..model.plant import (
    Plant,
    StressOperators,
    build_plant,
    current_plant,
    grows,
    operating_system,
    reduced_stiffness,
    reduced_system,
    stress_operators,
    transfer,
)
from .evolution import gust_pressure_per_unit, material_stress_operators, strength_index
from .stability import FlutterEstimate, flutter_estimate

__all__ = ["CACHE_BYTES", "CHUNK", "COUNT_BYTES", "COUNT_TOLERANCE", "DECAY_MARGIN",
           "INTERP_ROWS_MAX", "KNOT_AFTER_MOVES", "KNOT_SPACING", "MAX_BUFFER",
           "MAX_KNOT_LEVEL", "MAX_SUBSTEPS", "OPERATOR_DXI", "OPERATOR_TOLERANCE", "OUTPUT_NAMES",
           "SIGMA_LIMIT", "Simulator", "SimulatorSettings", "TOP_SWITCH", "TOP_TIE",
           "SimulatorState"]

FloatArray = NDArray[np.float64]
#: np.dot of a matrix and a vector is the GEMV that ``@`` calls (bit for bit) without
#: the ufunc dispatch of matmul; maximum.reduce is ndarray.max without its Python wrapper
_dot = np.dot
_max_reduce = np.maximum.reduce

#: the Simulator refreshes its stiffness, stress operators and λ̄_FL when any ξ has moved
#: this much since they were built (ξ itself is always integrated exactly)
OPERATOR_DXI = 1.0e-4
#: modal samples waiting to be counted beyond which they are counted early (the damage
#: still grows only at the update times; the streaming count does not depend on when)
MAX_BUFFER = 8192
#: sub-steps propagated by one cached operator (a chunk)
CHUNK = 256
#: byte budget of the operator cache (an LRU)
CACHE_BYTES = 48 * 2**20
#: bytes of one block of stresses counted at a time
COUNT_BYTES = 8 * 2**20
#: ply stress [Pa] beyond which a response is refused (10^4 times the strength of any
#: lamina: the linear plate model says nothing there, and its numbers would overflow)
SIGMA_LIMIT = 1.0e12
#: internal steps one call of advance may take: a bound on the time of one call (~20 s at
#: the default mesh; dt <= 280 s with the automatic max_substep of paper-cantilever)
MAX_SUBSTEPS = 2 * 10**6
#: default ε of ``SimulatorSettings.count_tolerance``: a point whose damage in an update
#: interval is bounded below 1e-4 of the largest point's is not counted there. The ξ it
#: misses per update is then < 1e-4 of the largest growth (the points that matter for the
#: stiffness and λ̄_FL are counted exactly). At the default case (endurance 7 MPa) no point
#: that can add damage is skipped
COUNT_TOLERANCE = 1.0e-4
#: default of ``SimulatorSettings.operator_tolerance``: the interpolated step operators
#: differ from the exact ones by at most 1e-10 of their largest entry (measured at the
#: middle of every knot interval, where the cubic Hermite error peaks), 10^3 times the
#: round-off of the exact ones and far below the tests' tolerances of the response (1e-9)
OPERATOR_TOLERANCE = 1.0e-10
#: coarsest spacing of the knots in √λ̄ (the intervals are halved, up to MAX_KNOT_LEVEL
#: times, where the interpolant misses operator_tolerance; at the default case the error of
#: 16-sub-step chunks at this spacing -- 2.1 in λ̄ at λ̄ = 18 -- is about 5e-11, so the
#: first level serves); √λ̄, not λ̄: A is a polynomial in √λ̄ (ḡ ∝ √λ̄ is not smooth in λ̄)
KNOT_SPACING = 0.25
#: finest knot level (spacing KNOT_SPACING / 2^MAX_KNOT_LEVEL); beyond it: exact operators
MAX_KNOT_LEVEL = 6
#: steps with a new q∞ since the last operator refresh after which the operators are
#: interpolated: the first knot interval of a damage state (two knots, an exact midpoint
#: and the time-response λ̄_FL of the growth check, ~4 ms at the default case) costs as much
#: as ~10 steps with an exact operator each (~0.45 ms), a further interval (~1 ms) two, so
#: knots are built only for a q∞ that keeps changing
KNOT_AFTER_MOVES = 16
#: relative margin below the time-response system's own λ̄_FL within which a changing q∞
#: is taken to decay without an eigensolution (the flutter solver's rtol is 1e-8)
DECAY_MARGIN = 1.0e-6
#: longest chunk (sub-steps) of an interpolated operator: the Hermite error grows as the
#: fourth power of the chunk's length (1e-6 of max|Φ| at the coarsest spacing for 256
#: sub-steps), and long communication steps have few values of q∞ to share knots over
INTERP_ROWS_MAX = 64
#: the point whose cycles ``cycles`` counts keeps counting until another point's damage sum
#: exceeds its own by this (relative): the per-block counts of two points differ by the
#: small, sampling-dependent reversals near their extremes, so a count hopping between
#: points of nearly equal damage would depend on the communication step (half a cycle per
#: hop); a point that has become clearly the most damaged takes over
TOP_SWITCH = 0.1
#: damage sums within this (relative) of the largest tie (the plate's mirror points, to
#: round-off): the first of them is taken
TOP_TIE = 1e-9
#: the names of :attr:`Simulator.outputs`, in the order of :meth:`Simulator.output_values`
OUTPUT_NAMES = ("time", "tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2",
                "xi_max", "xi_mean", "lambda_bar", "lambda_fl", "q_flutter", "flutter_margin",
                "cycles", "failed", "failure_mode")
#: relative tolerance of the number of sub-steps (masters pass 0.010000000000000009)
_TIME_RTOL = 1e-9
#: an update time this close (relative to the interval) to a step's end is done at its end
_UPDATE_RTOL = 1e-6
#: most step spans memoised (-> sub-steps, sub-step) before the memo starts again
_SPANS_MAX = 1024
#: (SIGMA_LIMIT / 2)²: a state whose ||x||² max_i ||S_i||² is below it has every ply
#: stress within the limit (the factor 2: far beyond the round-off of the stresses)
_SIGMA_BOUND2 = 0.25 * SIGMA_LIMIT**2
#: the held-q chunks (exact chunk operators) run in the compiled kernel
#: (``kernels/native_step.py``) when it is loaded; False: the numpy twin (tests switch it)
_NATIVE_STEP = native_step.available()
#: where a compiled chunk's scalars go (its res and plan blocks, ``native_step``)
_R_U, _R_AMP, _R_PHASE, _P_SEL = (native_step.R_U, native_step.R_AMP, native_step.R_PHASE,
                                  native_step.P_SEL)


@dataclass(frozen=True)
class SimulatorSettings:
    """Settings of the time-domain :class:`Simulator` (the FMU's non-case parameters).

    time_scale : fatigue cycles represented by each counted response cycle (> 0), so that
        a short co-simulation can stand for a long service life.
    flutter_update_interval : simulated time [s] between damage updates (growth by the
        stresses counted since the last one, stiffness update) and λ̄_FL re-evaluations,
        at the times k·interval (>= 1 ms: each update costs a rainflow count).
    damage : the growth law (``damage.DamageLaw``); None -> the case's ``damage_law``.
    max_substep : largest internal step [s] (>= 1 µs: one stress sample per internal
        step, so the cost of a step is at most dt / 1 µs samples); None -> 1/32 of the
        period of the 6th mode or of the built-in gust, whichever is shorter (>= 1 µs).
    n_modes : size of the modal basis of the time response; None -> the case's
        ``mesh.n_modes_dynamics``. (λ̄_FL always uses the case's ``mesh.n_modes``.)
    initial_state : "periodic" (the periodic steady state of the built-in gust at the
        q∞ of the first step) or "rest".
    count_tolerance : ε in [0, 0.01]: a stress point is not counted over an update
        interval when a bound of the damage it could add there is below ε times the
        damage of the largest point (``Simulator._counted``); 0 counts every point that
        can add damage (exact). Default ``COUNT_TOLERANCE``.
    operator_tolerance : in [0, 1e-6]: for a q∞ that changes from step to step (at
        λ̄ >= KNOT_SPACING) the step operators are interpolated in λ̄ between cached knots
        where the interpolant's measured error is at most this (relative to the operator's
        largest entry; ``Simulator._operator``), so that a new q∞ costs no matrix
        exponential; a held q∞ always takes the exact operator; 0 computes every operator
        exactly. Default ``OPERATOR_TOLERANCE``.
    """

    time_scale: float = 1.0
    flutter_update_interval: float = 0.05
    damage: DamageLaw | None = None
    max_substep: float | None = None
    n_modes: int | None = None
    initial_state: str = "periodic"
    count_tolerance: float = COUNT_TOLERANCE
    operator_tolerance: float = OPERATOR_TOLERANCE

    def __post_init__(self) -> None:
        check_number("time_scale", self.time_scale, 0.0, lo_open=True)
        check_number("flutter_update_interval", self.flutter_update_interval,
                     FLUTTER_UPDATE_INTERVAL_MIN, unit="s")
        if self.max_substep is not None:
            check_number("max_substep", self.max_substep, MAX_SUBSTEP_MIN, unit="s")
        check_choice("initial_state", self.initial_state, INITIAL_STATES)
        check_number("count_tolerance", self.count_tolerance, 0.0, 1e-2)
        check_number("operator_tolerance", self.operator_tolerance, 0.0, 1e-6)


class SampleStore:
    """Append-only rows of modal samples (n,) shared by the states of a stretch of steps.

    ``rows`` (capacity, n): rows [0, ``filled``) have been written, each once: nothing is
    written below ``filled`` again, so a state that owns rows [start, start + n_buffered) of
    the store (``SimulatorState.buffer_start``, ``n_buffered``) keeps seeing exactly the
    samples it had when it was taken, whatever later states append. A state appends in place
    only at the store's end (start + n_buffered == filled, room left); otherwise (another
    state appended first, e.g. after a failed step, or the store is full) it moves its own
    rows into a new store first (:meth:`Simulator._append`). A count leaves the last row
    where it is (the state's start moves to it): no copy. (A plain object: the FMU's state
    comparisons walk its attributes, and a copied state's store holds its rows only.)"""

    def __init__(self, rows: FloatArray, filled: int) -> None:
        self.rows = rows
        self.filled = filled


def _new_store(samples: FloatArray, room: int) -> SampleStore:
    """A store of the rows ``samples`` (m, n) with room for ``room`` more."""
    m, n = samples.shape
    rows = np.empty((m + room, n))
    rows[:m] = samples
    return SampleStore(rows, m)


@dataclass
class SimulatorState:
    """Everything of a :class:`Simulator` that changes in time (copied by get_state).

    plant : the reduced plant on the current modal basis (immutable, shared by copies).
    flutter : λ̄_FL of ``xi_ops`` and its flutter basis (immutable, shared by copies).
    time [s]; x : (2n,) modal state (η [m], dη/dt̄); xi : (n_elem, n_ply) damage;
    cycles : fatigue cycles counted at the most damaged point (times time_scale);
    failed : flutter reached;
    failure : why (None while not failed);
    q [Pa], gust_velocity [m/s], gust_pressure [Pa] : the inputs held;
    n_updates : damage updates done (the next at (n_updates + 1) · flutter_update_interval);
    buffer, buffer_start, n_buffered : the modal amplitudes not counted yet, rows
    [buffer_start, buffer_start + n_buffered) of the (shared, append-only)
    :class:`SampleStore` ``buffer`` (:attr:`samples`), the first the last sample counted;
    rising : (n_sig,) whether each signal rose into that sample (its last non-zero
    difference was > 0; ``kernels/modal_count.py``);
    damage_total : (n_sig,) rainflow damage sum of every signal since the start;
    top : the signal whose cycles ``cycles`` counts (the one with the most damage; another
    takes over when its damage exceeds it by TOP_SWITCH; -1 before any damage);
    dsum : (n_elem, n_gp, n_ply) rainflow damage sum counted since the last update;
    max_sigma2 : largest transverse ply stress at the end of the last step [Pa];
    damage_version : counter of operator refreshes; token : key of the operators in the
    cache (unique per operator state); xi_ops : the damage of the operators;
    started : a step has been taken (before it, the periodic initial state follows q∞).
    q_last, q_moves : the q∞ of the last step and how many steps since the operators were
    refreshed had a new q∞ (from KNOT_AFTER_MOVES on, a changing q∞: the operators are
    interpolated).

    Arrays are never modified in place (steps build new ones; the sample store is only
    written beyond the rows of every state that shares it), so a shallow copy is a
    snapshot.
    """

    plant: Plant
    flutter: FlutterEstimate
    time: float = 0.0
    x: FloatArray = field(default_factory=lambda: np.zeros(0))
    xi: FloatArray = field(default_factory=lambda: np.zeros(0))
    cycles: float = 0.0
    failed: bool = False
    failure: str | None = None
    q: float = 0.0
    gust_velocity: float = 0.0
    gust_pressure: float = 0.0
    n_updates: int = 0
    buffer: SampleStore = field(default_factory=lambda: SampleStore(np.zeros((0, 0)), 0))
    buffer_start: int = 0
    n_buffered: int = 0
    rising: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    damage_total: FloatArray = field(default_factory=lambda: np.zeros(0))
    top: int = -1
    dsum: FloatArray = field(default_factory=lambda: np.zeros(0))
    max_sigma2: float = 0.0
    damage_version: int = 0
    token: int = 0
    xi_ops: FloatArray = field(default_factory=lambda: np.zeros(0))
    started: bool = False
    q_last: float = 0.0
    q_moves: int = 0

    @property
    def samples(self) -> FloatArray:
        """(n_buffered, n) the modal amplitudes not counted yet (a view of the store's
        rows, which are never written again: read it, do not write it)."""
        start = self.buffer_start
        return self.buffer.rows[start:start + self.n_buffered]


def _copy_state(st: SimulatorState) -> SimulatorState:
    """A deep copy of ``st`` that shares its immutable plant and flutter estimate; its
    samples in a store of their own (the rows it owns only, at its start)."""
    memo: dict[int, Any] = {id(st.plant): st.plant, id(st.flutter): st.flutter,
                            id(st.buffer): _new_store(st.samples, 0)}
    new = copy.deepcopy(st, memo)
    new.buffer_start = 0
    return new


def _shallow_copy(st: SimulatorState) -> SimulatorState:
    """A shallow copy of ``st`` (its arrays are never modified in place: a snapshot), at
    a fraction of the cost of copy.copy of a dataclass."""
    new = object.__new__(SimulatorState)
    new.__dict__ = st.__dict__.copy()
    return new


def _nbytes(value: Any) -> int:
    """Bytes of the arrays in a cache entry (an array, a tuple or a dataclass of them)."""
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if isinstance(value, tuple):
        return sum(_nbytes(v) for v in value)
    if hasattr(value, "__dataclass_fields__"):
        return sum(_nbytes(getattr(value, f.name)) for f in fields(value))
    return 64


class _Cache:
    """Least-recently-used cache bounded in bytes (derived operators only: never state).

    In front of it, ``last``: one-entry memos of the per-step lookups (name -> a tuple
    whose first item is its key), so that a step whose operators did not change finds
    them by one tuple comparison instead of building and hashing keys and reordering the
    LRU; they hold values of deterministic functions of their keys, like the LRU, and are
    cleared with it (:meth:`Simulator.set_state` clears the cache: tokens may come from
    another simulator). A memo may keep a value the LRU has evicted alive: one entry per
    name. ``spans``: the sub-steps of a step's span (:meth:`remember_span`)."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self._items: OrderedDict[tuple[Any, ...], tuple[Any, int]] = OrderedDict()
        self.nbytes = 0
        self.last: dict[str, Any] = {}
        self.spans: dict[float, tuple[int, float]] = {}
        self._z = np.empty(0)

    def remember_span(self, span: float, n_sub: int, h: float) -> tuple[int, float]:
        """Memo of a step's span [s] -> (sub-steps, sub-step [s]) (a function of the span
        and the simulator's max_substep; spans repeat: a time summed from equal steps
        takes few distinct values), bounded to _SPANS_MAX entries."""
        if len(self.spans) >= _SPANS_MAX:
            self.spans.clear()
        self.spans[span] = (n_sub, h)
        return n_sub, h

    def scratch(self, size: int) -> FloatArray:
        """A (size,) work vector reused from step to step (the input [x; u; c; s] of a
        chunk operator: read by one product, never kept)."""
        if self._z.size != size:
            self._z = np.empty(size)
        return self._z

    def memo(self, slot: str, key: tuple[Any, ...], build: Callable[..., Any],
             *args: Any) -> Any:
        """The value of ``key``: from the one-entry memo ``last[slot]`` (a step like the
        last one costs one tuple comparison), else from the LRU entry (slot, *key), else
        ``build(*args)`` put there; the memo then holds it."""
        m = self.last.get(slot)
        if m is not None and m[0] == key:
            return m[1]
        ck = (slot, *key)
        hit = self.get(ck)
        if hit is None:
            hit = self.put(ck, build(*args))
        self.last[slot] = (key, hit)
        return hit

    def get(self, key: tuple[Any, ...]) -> Any:
        hit = self._items.get(key)
        if hit is None:
            return None
        self._items.move_to_end(key)
        return hit[0]

    def put(self, key: tuple[Any, ...], value: Any) -> Any:
        size = _nbytes(value)
        old = self._items.pop(key, None)
        if old is not None:
            self.nbytes -= old[1]
        while self._items and self.nbytes + size > self.budget:
            _, (_, freed) = self._items.popitem(last=False)
            self.nbytes -= freed
        self._items[key] = (value, size)
        self.nbytes += size
        return value

    def clear(self) -> None:
        self._items.clear()
        self.nbytes = 0
        self.last.clear()
        self.spans.clear()

    def __len__(self) -> int:
        return len(self._items)


def _chunk_rows(n: int) -> int:
    """Rows of the operator for a chunk of n sub-steps: a power of two, at most CHUNK."""
    return min(CHUNK, 1 << max(0, n - 1).bit_length())


class Simulator:
    """Time-domain aeroelastic response with damage growth (the FMU's physics).

    Inputs (SI): dynamic pressure q∞ [Pa] (>= 0), vertical gust velocity w_g [m/s] (enters
    piston theory's downwash, Eq. 2), direct gust pressure [Pa] (uniform, +z), all held over
    each step (FMI convention), plus the case's built-in harmonic gust ``[gust]``
    (``amplitude sin(omega t)``, a downwash angle or a pressure; amplitude 0 = off),
    integrated exactly inside the steps. Time is physical [s]. A sampled gust history
    (``gust.history``) is not supported: drive the gust inputs with it instead.

    The free-stream density follows from the case's μ (ρ∞ = μ ρ h / a, μ = (μ/M) M) and
    the speed from q (U∞ = √(2q/ρ∞)), as in the paper's nondimensional groups.
    """

    def __init__(self, case: Case, settings: SimulatorSettings | None = None,
                 plant: Plant | None = None) -> None:
        self.settings = SimulatorSettings() if settings is None else settings
        self.law = case.damage_law if self.settings.damage is None else self.settings.damage
        damage.check_saturation(self.law, xi_limit(case.material))
        if case.gust.history is not None:
            fail("gust.history", "none (the Simulator's built-in gust is harmonic; drive the "
                 "gust_pressure or gust_velocity input with a sampled gust instead)",
                 np.asarray(case.gust.history))
        self.case = case
        n_modes = self.settings.n_modes or case.mesh.n_modes_dynamics
        self._plant0 = build_plant(case, n_modes) if plant is None else plant
        kappa = self._plant0.basis.kappa0
        omega = case.omega0 * math.sqrt(max(kappa[min(5, kappa.size - 1)], 1e-12))
        if case.gust.amplitude != 0.0:  # the built-in gust resolved as well
            omega = max(omega, case.gust.omega)
        self.max_substep = (self.settings.max_substep if self.settings.max_substep is not None
                            else max(2.0 * math.pi / omega / 32.0, MAX_SUBSTEP_MIN))
        # ρ∞ (Eq. 6), λ̄ = q · lam_per_q (Eq. 5), the gust-velocity pressure
        # (2q/β)(M²-2)/(M²-1) w_g/U∞ per unit q w_g/U∞: fixed for the case, so the time step
        # does plain float arithmetic
        self._rho_inf = case.air_density
        self._lam_per_q = case.lambda_of_q(1.0)
        self._gust_per_q = float(aero.gust_pressure(1.0, case.aero.mach, 1.0, 1.0))
        self._xi0 = damage_field(self._plant0.model, case.xi_uniform)
        self._flutter0 = flutter_estimate(self._plant0.model, self._xi0)
        self._cache = _Cache(CACHE_BYTES)
        self._xi_stats: tuple[FloatArray | None, float, float] = (None, 0.0, 0.0)
        self._sigma_end: tuple[FloatArray | None, int, float, FloatArray | None] = \
            (None, -1, 0.0, np.zeros(0))
        self._next_token = 1  # token 0: the operators of the initial damage state
        self.reset()

    @property
    def plant(self) -> Plant:
        """The reduced plant on the current modal basis (re-based as damage grows)."""
        return self._s.plant

    @property
    def time(self) -> float:
        """The simulated time [s] (at the failure point once failed)."""
        return self._s.time

    @property
    def failure(self) -> str | None:
        """Why the plate failed, ending with the mode in parentheses: "... the plate has
        failed (flutter)" naming ``q_inf``, its value and ``q_flutter``, or
        "(saturation)" / "(ply_strength)" naming the quantity that reached its limit and
        the limit; None while it has not."""
        return self._s.failure

    @property
    def failure_mode(self) -> str | None:
        """The mode of :attr:`failure`: one of ``failure.FAILURE_MODES`` (None while the
        plate has not failed)."""
        msg = self._s.failure
        if msg is None:
            return None
        mode = msg.rsplit("(", 1)[-1].rstrip(")")
        return mode if mode in failure.FAILURE_MODES else "flutter"

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Back to the initial state: the case's initial damage, zero inputs, time 0, at
        rest or (``initial_state = "periodic"``) on the periodic state of the built-in gust
        at q∞ = 0 until inputs are set."""
        xi0 = self._xi0.copy()
        p = current_plant(self._plant0, xi0)
        pm = p.model
        n_sig = pm.n_elem * p.n_gp * pm.n_ply
        s = SimulatorState(plant=p, flutter=self._flutter0, x=np.zeros(2 * p.n), xi=xi0,
                           xi_ops=xi0.copy(), token=0,
                           dsum=np.zeros((pm.n_elem, p.n_gp, pm.n_ply)),
                           damage_total=np.zeros(n_sig))
        self._initial_condition(s)
        self._s = s

    def get_state(self) -> dict[str, Any]:
        """A copy of the whole internal state: response, damage field, counters, buffered
        stresses and the current reduced basis (picklable)."""
        return {"case": self.case, "settings": self.settings, "state": _copy_state(self._s)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (continuing is bit-identical)."""
        if not isinstance(state, dict) or not isinstance(state.get("state"), SimulatorState):
            raise ValueError("state: not a Simulator state")
        if state.get("case") != self.case or state.get("settings") != self.settings:
            raise ValueError("state: belongs to a simulator of another case or settings")
        if not isinstance(state["state"].buffer, SampleStore):  # (a pickle of an older one)
            raise ValueError("state: saved by another version of aerodamage (its samples are "
                             "not a SampleStore): continue it with the version that saved it")
        st = _copy_state(state["state"])
        self._cache.clear()  # its tokens may come from another simulator
        self._next_token = max(self._next_token, st.token + 1)
        self._s = st

    # ------------------------------------------------------------------------ inputs
    def set_inputs(self, q_pa: float | None = None, gust_velocity: float | None = None,
                   gust_pressure: float | None = None) -> None:
        """Set the inputs held over the next steps (InvalidValueError for NaN, inf, q < 0;
        ``q_pa`` is named ``q_inf`` as the FMU input). Before the first step a new q∞ moves
        the periodic initial state to the new q∞."""
        # the usual floats pass without the general check (which builds its message
        # first); NaN, inf, q < 0 and every other type take it
        if q_pa is not None and not (type(q_pa) is float and 0.0 <= q_pa < math.inf):
            check_number("q_inf", q_pa, 0.0, unit="Pa")
        if gust_velocity is not None and not (type(gust_velocity) is float
                                              and math.isfinite(gust_velocity)):
            check_number("gust_velocity", gust_velocity)
        if gust_pressure is not None and not (type(gust_pressure) is float
                                              and math.isfinite(gust_pressure)):
            check_number("gust_pressure", gust_pressure)
        s = self._s
        if q_pa is not None and not s.started and float(q_pa) != s.q:
            new = _shallow_copy(s)
            new.q = float(q_pa)
            self._initial_condition(new)
            self._s = s = new
        if q_pa is not None:
            s.q = float(q_pa)
        if gust_velocity is not None:
            s.gust_velocity = float(gust_velocity)
        if gust_pressure is not None:
            s.gust_pressure = float(gust_pressure)

    # ------------------------------------------------------------------- quantities
    @property
    def lambda_bar(self) -> float:
        """λ̄ of the current input q∞ (Eq. 5)."""
        return self._s.q * self._lam_per_q

    def _held_pressure(self, s: SimulatorState) -> float:
        """Uniform pressure [Pa] of the held gust inputs."""
        return s.gust_pressure + (self._velocity_pressure(s) if s.gust_velocity != 0.0
                                  else 0.0)

    def _velocity_pressure(self, s: SimulatorState) -> float:
        """Piston-theory pressure [Pa] of the held gust velocity (0 without air: U∞ = inf)."""
        if s.gust_velocity != 0.0 and s.q > 0.0 and self._rho_inf > 0.0:
            u = math.sqrt(2.0 * s.q / self._rho_inf)
            return self._gust_per_q * s.q * s.gust_velocity / u
        return 0.0

    def _gust_amplitude(self, q: float) -> float:
        """Pressure amplitude [Pa] of the built-in gust at q∞ = q (the last one memoised:
        a function of q and the case only)."""
        m = self._cache.last.get("amp")
        if m is not None and m[0] == q:
            return float(m[1])
        g = self.case.gust
        amp = 0.0 if g.amplitude == 0.0 else \
            g.amplitude * gust_pressure_per_unit(self.case, q * self._lam_per_q, g.kind)
        self._cache.last["amp"] = (q, amp)
        return amp

    def _kr(self, s: SimulatorState) -> FloatArray:
        key = ("kr", s.token)
        kr = self._cache.get(key)
        if kr is None:
            kr = self._cache.put(key, reduced_stiffness(s.plant, s.xi_ops))
        return kr

    def _system(self, s: SimulatorState) -> dynamics.ModalSystem:
        """The operating system at the held q∞."""
        key = ("sys", s.token, s.q)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache.put(key, operating_system(s.plant, self._kr(s),
                                                        s.q * self._lam_per_q))
        return hit

    def _grows(self, s: SimulatorState, h: float | None = None, rows: int = 1) -> bool:
        """Whether the operating system at the held q∞ has a growing root.

        First by :meth:`_certainly_decays` (for a changing q∞: below the time-response
        system's own λ̄_FL, else the n x n eigenvalues of K; no operator needed); then,
        with a sub-step ``h`` [s], from the exact chunk operator:
        ``dynamics.certainly_decays`` of its last power e^{A h̄ rows} proves decay with a
        few GEMMs; only what neither can prove (growing, marginal, barely decaying) takes
        the eigenvalues. The answer is the eigenvalues' (a proof of decay is one; for
        a changing q∞ below the time-response λ̄_FL, the flutter solver's), so it does not
        depend on the cache or on h.

        A changing q∞ below that boundary (the first test of :meth:`_certainly_decays`)
        is answered without a cache entry per value of q∞; the other answers are cached
        per (token, q∞), the last one memoised (one comparison per step)."""
        if self._interpolating(s) and \
                s.q * self._lam_per_q < self._lam_fl_dyn(s) * (1.0 - DECAY_MARGIN):
            return False
        key = ("grows", s.token, s.q)
        m = self._cache.last.get("grows")
        if m is not None and m[0] == key:
            return bool(m[1])
        hit = self._cache.get(key)
        if hit is None:
            decays = self._certainly_decays(s)
            if not decays and h is not None:
                try:
                    op = self._operator(s, h, rows)
                except (InvalidValueError, np.linalg.LinAlgError):  # overflow: growing fast
                    op = None
                n2 = 2 * s.plant.n
                decays = op is not None and dynamics.certainly_decays(op[-1][:, :n2])
            hit = self._cache.put(key, False if decays else
                                  grows(dynamics.eigenvalues(self._system(s))))
        self._cache.last["grows"] = (key, hit)
        return bool(hit)

    def _interpolating(self, s: SimulatorState) -> bool:
        """Whether the operators at s.q are interpolated in √λ̄: operator_tolerance > 0, a
        changing q∞ (at least KNOT_AFTER_MOVES steps with a new q∞ since the operators were
        refreshed) and q∞ > 0. A held q∞ (or a few changes) takes the exact operator, which
        it reuses: knots pay off only over many values of q∞. At q∞ = 0 (no aerodynamic
        damping: the roots may be marginal) the growth check takes the exact route, not
        the decay below the time-response λ̄_FL that an interpolated q∞ relies on
        (:meth:`_grows`). A function of the state, so a restored state continues exactly as
        the original."""
        return (self.settings.operator_tolerance > 0.0 and s.q_moves >= KNOT_AFTER_MOVES
                and s.q > 0.0)

    def _lam_fl_dyn(self, s: SimulatorState) -> float:
        """λ̄_FL of the n-mode time-response system itself (its operators' damage state; all
        n modes searched, ``flutter.flutter_lambda`` as for λ̄_FL), once per operator state;
        0 where the search finds none (then no shortcut)."""
        m = self._cache.last.get("lam-fl-dyn")
        if m is not None and m[0] == s.token:
            return float(m[1])
        key = ("lam-fl-dyn", s.token)
        hit = self._cache.get(key)
        if hit is None:
            try:
                res = flutter.flutter_lambda(reduced_system(s.plant, s.xi_ops),
                                             s.plant.damping_per_lambda, n_low=s.plant.n)
                hit = float(res.lam_fl)
            except (flutter.NoInstabilityError, ValueError, np.linalg.LinAlgError):
                hit = 0.0
            self._cache.put(key, hit)
        self._cache.last["lam-fl-dyn"] = (s.token, hit)
        return float(hit)

    def _certainly_decays(self, s: SimulatorState) -> bool:
        """True if the system at s.q decays (a changing q∞ only: :meth:`_interpolating`).

        Below the time-response system's own flutter boundary (:meth:`_lam_fl_dyn`, less
        DECAY_MARGIN) it decays: that is the flutter solver's answer, the same search that
        gives λ̄_FL (the first λ̄ at which a root loses its damping). Elsewhere: the
        operating system has C = ḡ I, so its roots follow from the eigenvalues of the
        n x n K (``dynamics.eigenvalues_uniform_damping``: 4x cheaper than those of the
        2n x 2n A, and no operator needed); True when the largest real part is below
        -1e-6 of the spectral radius (far beyond the round-off of either route, so that
        the answer is the one :func:`.plant.grows` gives on the eigenvalues of A); False:
        not proven (decide otherwise)."""
        if not self._interpolating(s):  # exact operators: their own certificate
            return False
        lam = s.q * self._lam_per_q
        if lam < self._lam_fl_dyn(s) * (1.0 - DECAY_MARGIN):
            return True
        g = math.sqrt(lam * s.plant.damping_per_lambda)
        k = self._kr(s) + lam * s.plant.KAr
        if not np.all(np.isfinite(k)):
            return False
        roots = dynamics.eigenvalues_uniform_damping(k, g)
        return bool(np.max(roots.real) < -1e-6 * max(float(np.max(np.abs(roots))), 1.0))

    def _operator(self, s: SimulatorState, h: float, rows: int) -> FloatArray:
        """(rows', 2n, 2n+3) exact chunk operator of ``dynamics.held_harmonic_operator`` at
        the held q∞ for the sub-step h [s] (rows' >= rows: a cached longer one serves too).
        (A changing q∞ never forms its operator: its chunks apply the interpolated
        one-sub-step map, :meth:`_interpolated_chunk` / :meth:`_native_any_chunk`.)"""
        r = rows
        while r <= CHUNK:
            hit = self._cache.get(("exact-op", s.token, s.q, h, r))
            if hit is not None:
                return hit
            r *= 2
        op = dynamics.held_harmonic_operator(self._system(s), self.case.omega0 * h,
                                             s.plant.load,
                                             self.case.gust.omega / self.case.omega0, rows)
        return self._cache.put(("exact-op", s.token, s.q, h, rows), op)

    def _interpolated_step(self, s: SimulatorState, h: float,
                           rows: int) -> FloatArray | None:
        """The (2n + 3, 2n + 3) one-sub-step map Ẽ at s.q: the cubic Hermite interpolant in
        √λ̄ (``dynamics.hermite_operator``) of the knots of :meth:`_knot_within_tolerance`
        for chunks of ``rows`` sub-steps, or None when no knot interval down to
        MAX_KNOT_LEVEL meets operator_tolerance."""
        knot = self._knot_within_tolerance(s, h, rows)
        if knot is None:
            return None
        _, w, u, (stack, _) = knot
        return dynamics.hermite_operator(stack, u, w)

    def _knot_within_tolerance(self, s: SimulatorState, h: float, rows: int
                               ) -> tuple[float, float, float, tuple[FloatArray, float]] | None:
        """The coarsest knot interval [a, a + w) in √λ̄ around s.q's (down to MAX_KNOT_LEVEL)
        whose measured error for chunks of ``rows`` sub-steps meets operator_tolerance:
        (a, w, the position u in [0, 1) of √λ̄ in it, its :meth:`_knot_interval` data);
        None when no level meets it.

        The last interval found is memoised: the intervals are dyadic (w = KNOT_SPACING /
        2^level, a = j w, both exact in floating point), so a √λ̄ in the same [a, a + w) lies
        in the same interval at every coarser level too, whose errors (functions of the
        interval) missed the tolerance: the search would end there again."""
        p = math.sqrt(s.q * self._lam_per_q)
        m = self._cache.last.get("knot")
        if m is not None:
            (tok, hm, rm, a, w), data = m
            if tok == s.token and hm == h and rm == rows and a <= p < a + w:
                return a, w, (p - a) / w, data
        for level in range(MAX_KNOT_LEVEL + 1):
            w = KNOT_SPACING / 2**level
            a = math.floor(p / w) * w
            data = self._knot_interval(s, h, rows, a, w)
            if data[1] <= self.settings.operator_tolerance:
                self._cache.last["knot"] = ((s.token, h, rows, a, w), data)
                return a, w, (p - a) / w, data
        return None

    def _interpolated_chunk(self, s: SimulatorState, h: float, rows: int, k: int,
                            z: FloatArray) -> FloatArray | None:
        """The response of one chunk of k <= rows sub-steps from z = [x_0; u; c_0; s_0]
        with the interpolated one-sub-step map Ẽ (:meth:`_interpolated_step`), applied
        sub-step by sub-step: the (k n + n,) vector [η_1 .. η_k, η'_k] (the η of the
        sub-steps, then the velocities of the last; :meth:`_propagate`) from the orbit
        Ẽ z .. Ẽ^k z (``dynamics.power_orbit``), or None when no knot interval meets
        operator_tolerance. (The numpy twin of the compiled :meth:`_native_any_chunk`.)"""
        e = self._interpolated_step(s, h, rows)
        if e is None:
            return None
        n = s.plant.n
        orbit = dynamics.power_orbit(e, z, k)
        return np.concatenate([orbit[:, :n].reshape(-1), orbit[k - 1, n : 2 * n]])

    def _knot_interval(self, s: SimulatorState, h: float, rows: int, a: float, w: float
                       ) -> tuple[FloatArray, float]:
        """Knot data of the interval [a, a + w] in √λ̄ -- the (4, 2n + 3, 2n + 3) stack
        E(a), dE/d√λ̄(a), E(a + w), dE/d√λ̄(a + w) of the one-sub-step map (:meth:`_knot`)
        -- and the error of chunks of ``rows`` sub-steps at its middle: the powers 1..rows
        of the interpolated Ẽ against those of the exact map there (the largest difference
        of their top rows relative to their largest entry; ∞ where a knot overflows)."""
        key = ("interval", s.token, h, rows, a, w)
        hit = self._cache.get(key)
        if hit is None:
            try:
                (ea, da), (eb, db) = self._knot(s, h, a), self._knot(s, h, a + w)
                stack = np.stack([ea, da, eb, db])
                n2 = 2 * s.plant.n
                # rows (u, c, s) do not depend on the state: zero there in exact arithmetic
                # (E is block triangular), and the compiled chunk takes them so
                stack[:, n2:, :n2] = 0.0
                mid = a + 0.5 * w
                exact = dynamics.held_harmonic_step(
                    operating_system(s.plant, self._kr(s), mid * mid), self.case.omega0 * h,
                    s.plant.load, self.case.gust.omega / self.case.omega0)
                with np.errstate(over="ignore", invalid="ignore"):
                    phi = dynamics.step_powers(exact, rows)[:, :n2]
                    diff = dynamics.step_powers(dynamics.hermite_operator(stack, 0.5, w),
                                                rows)[:, :n2]
                    diff -= phi
                    scale = max(float(phi.max()), -float(phi.min()))
                    err = max(float(diff.max()), -float(diff.min()))
                err = err / scale if scale > 0.0 and math.isfinite(err) else math.inf
            except InvalidValueError:  # overflow at a knot: growing fast there
                stack, err = np.zeros((0, 0, 0)), math.inf
            hit = self._cache.put(key, (stack, err))
        return hit

    def _knot(self, s: SimulatorState, h: float, p: float) -> tuple[FloatArray, FloatArray]:
        """The one-sub-step map E (2n + 3, 2n + 3) at the knot √λ̄ = p (>= 0) and its
        derivative dE/d√λ̄ (``dynamics.held_harmonic_step_knot``): in p, A is a polynomial
        (λ̄ = p² in the stiffness, ḡ = p √(ḡ²/λ̄) in the damping, so that ∂A/∂p has the
        blocks -2p K_A and -√(ḡ²/λ̄) I below those of A's zero and identity), smooth down to
        λ̄ = 0."""
        key = ("knot", s.token, h, p)
        hit = self._cache.get(key)
        if hit is None:
            pl = s.plant
            n = pl.n
            d_a = np.zeros((2 * n, 2 * n))
            d_a[n:, :n] = (-2.0 * p) * pl.KAr
            d_a[n:, n:] = -math.sqrt(pl.damping_per_lambda) * np.eye(n)  # dḡ/dp
            hit = self._cache.put(key, dynamics.held_harmonic_step_knot(
                operating_system(pl, self._kr(s), p * p), d_a, self.case.omega0 * h, pl.load,
                self.case.gust.omega / self.case.omega0))
        return hit

    def _ops(self, s: SimulatorState) -> tuple[StressOperators, FloatArray, FloatArray]:
        """Stress operators of the operators' damage state, σ2 as an (n_sig, n) matrix and
        [σ2 | |σ2|] (n_sig, 2n), the count's operator (``modal_count.joint_operator``)."""
        key = ("ops", s.token)
        hit = self._cache.get(key)
        if hit is None:
            ops = stress_operators(s.plant, s.xi_ops)
            sig2 = np.ascontiguousarray(ops.sigma2.reshape(-1, s.plant.n))
            hit = self._cache.put(key, (ops, sig2, modal_count.joint_operator(sig2)))
        return hit

    def _material_memo(self, s: SimulatorState) -> tuple[
            int, StressOperators, FloatArray, FloatArray, FloatArray]:
        """(token, the stress operators, *:meth:`_material_ops`) of the operators' damage
        state, memoised as ``last["ops12"]`` (one tuple comparison per damage update instead
        of two LRU lookups)."""
        m = self._cache.last.get("ops12")
        if m is None or m[0] != s.token:
            m = (s.token, self._ops(s)[0], *self._material_ops(s))
            self._cache.last["ops12"] = m
        return m

    def _material_ops(self, s: SimulatorState) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The material-axis stress operators of the operators' damage state
        (``evolution.material_stress_operators``), their absolute values flattened to
        (n_sig * 3, n) and the largest of those per component (3, n) (for the envelope
        bounds of the ply-strength index)."""
        key = ("ops12", s.token)
        hit = self._cache.get(key)
        if hit is None:
            ops12 = material_stress_operators(s.plant, self._ops(s)[0])
            flat = np.abs(ops12).reshape(-1, s.plant.n)
            hit = self._cache.put(key, (ops12, flat, flat.reshape(-1, 3, s.plant.n)
                                        .max(axis=0)))
        return hit

    # ------------------------------------------------- steady responses, initial state
    def _unit_responses(self, s: SimulatorState) -> tuple[NDArray[np.complex128], FloatArray]:
        """The steady responses of the operators at the held q∞ to a unit built-in gust
        pressure, η(t̄) = Re(η̂ e^{iΩ̄t̄}) for sin(Ω t), and to a unit held pressure, η_s
        (zeros where there is none: a growing or singular system)."""
        key = ("unit", s.token, s.q)
        hit = self._cache.get(key)
        if hit is None:
            n = s.plant.n
            eta = np.zeros(n, dtype=complex)
            static: FloatArray = np.zeros(n)
            stable = s.q * self._lam_per_q < s.flutter.lam_fl and not self._grows(s)
            if stable:
                sys_ = self._system(s)
                om = self.case.gust.omega / self.case.omega0
                with contextlib.suppress(np.linalg.LinAlgError):  # exactly at an undamped
                    # resonance there is no periodic state; sin(om t̄) = Re(-i e^{i om t̄})
                    eta = dynamics.harmonic_steady_state(sys_, -1j * s.plant.load, om,
                                                         check_stability=False)
                with contextlib.suppress(np.linalg.LinAlgError):  # K singular: divergence
                    static = np.asarray(np.linalg.solve(sys_.K, s.plant.load), dtype=float)
            hit = self._cache.put(key, (eta, static))
        return hit

    def _steady(self, s: SimulatorState, t: float, held: bool) -> FloatArray:
        """(2n,) the steady state at time t [s]: the periodic response to the built-in gust,
        plus (``held``) the static response to the held gust inputs."""
        eta_hat, static = self._unit_responses(s)
        om = self.case.gust.omega / self.case.omega0
        e = self._gust_amplitude(s.q) * eta_hat * complex(math.cos(self.case.gust.omega * t),
                                                          math.sin(self.case.gust.omega * t))
        x = np.concatenate([e.real, -om * e.imag])
        if held:
            x[: s.plant.n] += self._held_pressure(s) * static
        return x

    def _initial_condition(self, s: SimulatorState) -> None:
        """Set x, the buffer, the carried directions and max_sigma2 of ``s`` (at time 0) to
        rest or to the periodic state of the built-in gust at s.q."""
        n = s.plant.n
        sig2 = self._ops(s)[1]
        x = np.zeros(2 * n)
        rising = np.zeros(sig2.shape[0], dtype=bool)
        if (self.settings.initial_state == "periodic" and self._gust_amplitude(s.q) != 0.0
                and s.q * self._lam_per_q < s.flutter.lam_fl):  # beyond flutter: no such state
            x = self._steady(s, 0.0, held=False)
            # σ(t) = Re(σ̂ e^{i Ω t}) rises into t = 0 where dσ/dt = -Ω Im σ̂ > 0 (its last
            # reversal was the trough of that periodic past)
            sh = sig2 @ (self._gust_amplitude(s.q) * self._unit_responses(s)[0])
            rising = -sh.imag > 0.0
        s.x = x
        self._restart_samples(s, x[None, :n])
        s.rising = rising
        s.max_sigma2 = float((sig2 @ x[:n]).max())

    # --------------------------------------------------------------------- stepping
    def blas_free(self, dt: float) -> bool:
        """Whether :meth:`advance` (dt) [s] will call no BLAS routine that can run
        multi-threaded: True only for a step like the last one that the compiled kernels
        take whole -- the same operators, q∞, span and sub-steps (the plan memo holds its
        compiled chunk), the exact operators (no knot to build), no damage update due
        within it and no early count. Such a step runs the compiled chunk and the outputs'
        dot products of n entries, never threaded. (The FMU skips its BLAS thread guard
        then; False is always safe, and any doubt answers False.)"""
        s = self._s
        if not _NATIVE_STEP or s.failed or s.q != s.q_last or not 0.0 < dt < math.inf:
            return False
        t1 = s.time + dt
        interval = self.settings.flutter_update_interval
        if (s.n_updates + 1) * interval <= t1 + _UPDATE_RTOL * interval:
            return False  # an update is due: the count, the growth, maybe a refresh
        sub = self._cache.spans.get(t1 - s.time)  # the span _run hands to _propagate
        plan = self._cache.last.get("plan")
        if sub is None or plan is None or plan[7] is None or sub[0] > CHUNK:
            return False
        return (plan[0] == (s.token, sub[1], sub[0]) and plan[5] == s.q
                and s.n_buffered + sub[0] <= MAX_BUFFER and self._sigma_end[1] == s.token
                and not (s.q_moves >= KNOT_AFTER_MOVES and self._interpolating(s)))

    def advance(self, dt: float) -> bool:
        """Advance the simulated time by ``dt`` [s] with the inputs held.

        Returns False when the plate has failed (flutter: λ̄ >= λ̄_FL of the current damage
        state, or a growing root of the time response): the state then stays at the failure
        point (``time`` <= the step's end), with finite outputs and :attr:`failure` saying
        why. Transactional: if it raises (a bad dt, or any error inside), the state is
        exactly as before the call.
        """
        # the usual float passes without the general check (NaN, inf, <= 0 do not)
        dtv = dt if type(dt) is float and 0.0 < dt < math.inf else \
            check_number("dt", dt, 0.0, lo_open=True, unit="s")
        s = self._s
        if s.failed:
            return False
        if dtv / self.max_substep > MAX_SUBSTEPS:
            fail("dt", f"a step of at most {MAX_SUBSTEPS:g} internal steps of max_substep = "
                 f"{self.max_substep:.6g} s, i.e. <= {MAX_SUBSTEPS * self.max_substep:.6g} s",
                 dtv)
        new = _shallow_copy(s)
        ok = self._run(new, dtv)
        new.started = True
        memo = self._sigma_end
        new.max_sigma2 = memo[2] if memo[0] is new.x and memo[1] == new.token else \
            float((self._ops(new)[1] @ new.x[: new.plant.n]).max())  # operators changed
        self._s = new
        return ok

    def _run(self, s: SimulatorState, dt: float) -> bool:
        """Advance ``s`` (a copy) by dt: segments between the damage-update times."""
        if s.q != s.q_last:
            s.q_last = s.q
            s.q_moves += 1
        t1 = s.time + dt
        interval = self.settings.flutter_update_interval
        tol = _UPDATE_RTOL * interval  # a time summed from 50000 steps is off by ~1e-10 s
        t = s.time
        while True:
            t_u = (s.n_updates + 1) * interval
            due = t_u <= t1 + tol
            end = t_u if due and t_u < t1 - tol else t1
            if end > t and not self._propagate(s, t, end):
                return False
            t = s.time = end
            if due:
                s.n_updates += 1
                if not self._update(s):
                    return False
            if end == t1:
                return True

    def _propagate(self, s: SimulatorState, ta: float, tb: float) -> bool:
        """The response from ta to tb [s] with the inputs held (False: failed at ta).

        Chunk by chunk: the input z = [x_0; u; c_0; s_0] of a chunk of k sub-steps times
        its compact operator -- the η rows of the k sub-steps and the velocity rows of the
        last only (:meth:`_chunk_operator`; for a changing q∞ the Hermite combination of
        the knots', :meth:`_interpolated_chunk`) -- is one vector [η_1 .. η_k, η'_k]: its
        first k n entries are the (k, n) block appended to the buffer, its last 2n the
        state at the chunk's end. Then σ2 at the end (one GEMV) and its max
        (``max_sigma2``); the SIGMA_LIMIT refusal is decided by the bound
        |σ_i| <= ||S_i|| ||x|| (:meth:`_stress_end`) and only where the bound cannot
        decide it, by the stresses themselves: the same decision.

        With the compiled kernels (``_NATIVE_STEP``) and the exact operators (a held q∞:
        not :meth:`_interpolating`), each chunk -- z, the product, the new state and, after
        the last, σ2, its max and the SIGMA_LIMIT decision -- is one call of
        ``native_step`` (:meth:`_native_chunk`): the same arithmetic up to the summation
        order of the products (round-off); otherwise the numpy twin
        (:meth:`_propagate_numpy`).

        A step like the last one (the same operators, sub-step and number of sub-steps,
        and q∞) reuses the last one's sub-steps, stress matrix, growth check, gust
        amplitude and compiled chunk (the "plan" memo: all functions of that key) and its
        operator (the memo of :meth:`_chunk_operator`), so that it costs little more than
        its two GEMVs."""
        lam = s.q * self._lam_per_q
        if lam >= s.flutter.lam_fl:
            return self._fail(s, f"q_inf: {s.q:.6g} Pa is at or beyond the flutter dynamic "
                              f"pressure q_flutter = {s.flutter.q_flutter:.6g} Pa of the current "
                              f"damage state (lambda_bar = {lam:.6g} >= lambda_fl = "
                              f"{s.flutter.lam_fl:.6g}) at t = {ta:.6g} s: the plate has "
                              "failed (flutter)")
        cache = self._cache
        span = tb - ta
        sub = cache.spans.get(span)
        if sub is None:
            n_sub = max(1, math.ceil(span / self.max_substep * (1.0 - _TIME_RTOL)))
            # one operator for steps equal to round-off
            sub = cache.remember_span(span, n_sub, float(f"{span / n_sub:.12e}"))
        n_sub, h = sub
        key = (s.token, h, n_sub)
        plan = cache.last.get("plan")
        if plan is None or plan[0] != key:  # a new sub-step or operators
            n2 = s.x.shape[0]
            plan = (key, _chunk_rows(min(CHUNK, n_sub)), cache.scratch(n2 + 3),
                    *self._stress_end(s), None, 0.0, None)
        if plan[5] != s.q:  # a new q∞ (or plan): the growth check and the gust amplitude
            if self._grows(s, h, plan[1]):
                n = s.plant.n
                return self._fail(s, f"q_inf: {s.q:.6g} Pa gives the {n}-mode time-response "
                                  "system a growing root below q_flutter = "
                                  f"{s.flutter.q_flutter:.6g} Pa (lambda_bar = {lam:.6g}, "
                                  f"lambda_fl = {s.flutter.lam_fl:.6g}) at t = {ta:.6g} s: the "
                                  "response grows without bound, the plate has failed "
                                  "(flutter)")
            plan = (*plan[:5], s.q, self._gust_amplitude(s.q), None)
        cache.last["plan"] = plan
        u_held = s.gust_pressure + (self._velocity_pressure(s) if s.gust_velocity != 0.0
                                    else 0.0)  # _held_pressure
        if not _NATIVE_STEP:
            return self._propagate_numpy(s, ta, n_sub, h, plan, u_held)
        return self._propagate_native(s, ta, n_sub, h, plan, u_held)

    def _propagate_native(self, s: SimulatorState, ta: float, n_sub: int, h: float,
                          plan: tuple[Any, ...], u_held: float) -> bool:
        """:meth:`_propagate`'s chunks by the compiled kernel (the exact operators, or for
        a changing q∞ the Hermite knots', :meth:`_native_any_chunk`): the arguments of
        :meth:`_propagate_numpy`, the same results up to round-off."""
        cache = self._cache
        rows, amp, one = plan[1], plan[6], plan[7]
        interp = s.q_moves >= KNOT_AFTER_MOVES and self._interpolating(s)
        # the compiled chunks (native_step): each writes the new state into the scratch x
        # (copied here into a fresh array: states never share a written array) and its
        # (k, n) block into the scratch y; the last also the max of σ2 at the end (from the
        # token's row groups: the σ_i themselves are not kept, _sigma2_end recomputes them)
        # and the SIGMA_LIMIT decision
        om = self.case.gust.omega
        x = s.x
        done = 0
        while True:
            k = n_sub - done
            if interp:
                k = min(k, CHUNK)
                pl = self._native_any_chunk(s, h, rows if k == n_sub else _chunk_rows(k), k)
            elif k >= n_sub and n_sub <= CHUNK:  # the segment's one chunk: memoised in plan
                if one is None:
                    one = self._native_chunk(s, h, rows, k)
                    cache.last["plan"] = (*plan[:7], one)
                pl = one
            else:
                k = min(k, CHUNK)
                pl = self._native_chunk(s, h, _chunk_rows(k), k)
            sc = pl.scratch
            if sc.x_of is not x:
                sc.x[:] = x
            sc.x_of = None  # (if anything below raises, the scratch x is unknown)
            tc = ta + done * h
            done += k
            sel = 0 if done == n_sub else -1
            r = pl.res  # the call's scalars
            r[_R_U] = u_held
            r[_R_AMP] = amp
            r[_R_PHASE] = om * tc
            pl.plan[_P_SEL] = sel
            refused = pl.fn(pl.block)
            x = sc.x.copy()
            sc.x_of = x
            self._append(s, pl.y_block)
            if s.n_buffered > MAX_BUFFER:
                self._count(s)
            if sel >= 0:
                break
        if refused:
            self._too_large(s)
        s.x = x
        self._sigma_end = (x, s.token, pl.res[0], None)  # the max of σ2 at the end
        return True

    def _propagate_numpy(self, s: SimulatorState, ta: float, n_sub: int, h: float,
                         plan: tuple[Any, ...], u_held: float) -> bool:
        """:meth:`_propagate`'s chunks in numpy (the reference twin of the compiled ones,
        and the path of a changing q∞): n_sub sub-steps of h [s] from ta [s] with the
        held pressure u_held [Pa] and the step's plan (its rows, z scratch, stress matrix
        and bound, gust amplitude)."""
        _, rows, z, sig2, bound2, _, amp, _ = plan
        x = s.x
        n = x.shape[0] >> 1
        n2 = 2 * n
        om = self.case.gust.omega
        interp = s.q_moves >= KNOT_AFTER_MOVES and self._interpolating(s)
        done = 0
        while done < n_sub:
            k = n_sub - done
            if k > CHUNK:
                k = CHUNK
            r = rows if k == n_sub else _chunk_rows(k)
            tc = ta + done * h
            z[:n2] = x
            z[n2] = u_held
            z[n2 + 1] = amp * math.sin(om * tc)
            z[n2 + 2] = -amp * math.cos(om * tc)
            y = self._interpolated_chunk(s, h, r, k, z) \
                if interp and r <= INTERP_ROWS_MAX else None
            if y is None:
                y = _dot(self._chunk_operator(s, h, r, k), z)
            x = y[(k - 1) * n:]  # [η_k; η'_k]: a view of the new y (never modified)
            self._append(s, y[: k * n].reshape(k, n))
            done += k
            if s.n_buffered > MAX_BUFFER:
                self._count(s)
        sigma = _dot(sig2, x[:n])
        smax = float(_max_reduce(sigma))  # = sigma.max(), without its Python wrapper
        # x·x finite: every entry is; with ||S_i||² x·x <= (SIGMA_LIMIT/2)² every |σ_i| is
        # below the limit with a margin far beyond the round-off of σ. Otherwise (NaN, inf,
        # or large) the exact test: a sum is finite only if every entry is (an overflow of
        # finite entries means stresses far beyond SIGMA_LIMIT anyway). (BLAS ddot: a
        # fraction of numpy's call, and no floating-point warning where x·x overflows.)
        if not _ddot(x, x) * bound2 <= _SIGMA_BOUND2 and not (
                math.isfinite(float(x.sum()))
                and max(smax, -float(sigma.min())) <= SIGMA_LIMIT):
            self._too_large(s)
        s.x = x
        self._sigma_end = (x, s.token, smax, sigma)  # σ2 at the end and its max
        return True

    def _stress_end(self, s: SimulatorState) -> tuple[FloatArray, float]:
        """σ2 as an (n_sig, n) matrix (:meth:`_ops`) and max_i ||S_i||² of its rows, per
        operator token (one-entry memo: a step looks them up by one comparison)."""
        m = self._cache.last.get("stress")
        if m is not None and m[0] == s.token:
            return m[1]
        sig2 = self._ops(s)[1]
        hit = (sig2, float(np.max(np.einsum("ij,ij->i", sig2, sig2), initial=0.0)))
        self._cache.last["stress"] = (s.token, hit)
        return hit

    def _chunk_operator(self, s: SimulatorState, h: float, rows: int, k: int) -> FloatArray:
        """(k n + n, 2n + 3) compact exact operator of a chunk of k <= rows sub-steps: the η
        rows of the k sub-steps of :meth:`_operator` (exact), then the velocity rows of the
        last, so that ``op @ z`` = [η_1 .. η_k, η'_k] (half the rows of the full operator:
        the other velocities are never used). Row for row the product equals the full
        operator's (the same dot products; checked bit for bit in the tests)."""
        return self._cache.memo("chunk", (s.token, s.q, h, k), self._compact_operator, s, h,
                                rows, k)

    def _compact_operator(self, s: SimulatorState, h: float, rows: int, k: int
                          ) -> FloatArray:
        """:meth:`_chunk_operator`'s matrix, built from the exact operator of ``rows``."""
        full = self._operator(s, h, rows)
        n = s.plant.n
        return np.concatenate([full[:k, :n].reshape(k * n, -1), full[k - 1, n:]])

    def _native_chunk(self, s: SimulatorState, h: float, rows: int, k: int
                      ) -> native_step.HeldChunkPlan:
        """The compiled chunk (``native_step.HeldChunkPlan``) of :meth:`_chunk_operator`'s
        operator and :meth:`_stress_end`'s stress matrix: their transposed copies and the
        kernel's plan, cached with the operator (one-entry memo in front, like it). The
        stress matrix's transposed copy is made once per operator token and shared by the
        token's chunks; the work arrays are the simulator's (:meth:`_step_scratch`)."""
        return self._cache.memo("native-chunk", (s.token, s.q, h, k), self._exact_native_plan,
                                s, h, rows, k)[1]

    def _exact_native_plan(self, s: SimulatorState, h: float, rows: int, k: int
                           ) -> tuple[FloatArray, native_step.HeldChunkPlan]:
        """:meth:`_new_native_plan` of :meth:`_chunk_operator`'s operator."""
        return self._new_native_plan(s, self._chunk_operator(s, h, rows, k))

    def _native_any_chunk(self, s: SimulatorState, h: float, rows: int, k: int
                          ) -> native_step.HeldChunkPlan:
        """The compiled chunk for a changing q∞: the interpolated one-sub-step map's (rows
        <= INTERP_ROWS_MAX and a knot interval within the tolerance: the interval's knot
        stack, applied sub-step by sub-step with the Hermite weights of s.q set), else the
        exact operator's -- the choice of :meth:`_propagate_numpy`."""
        if rows <= INTERP_ROWS_MAX:
            knot = self._knot_within_tolerance(s, h, rows)
            if knot is not None:
                a, w, u, data = knot
                pl = self._cache.memo("native-knot-chunk", (s.token, h, rows, a, w, k),
                                      self._new_native_plan, s, data[0], k)[1]
                pl.res[4], pl.res[5], pl.res[6], pl.res[7] = dynamics.hermite_weights(u, w)
                return pl
        return self._native_chunk(s, h, rows, k)

    def _new_native_plan(self, s: SimulatorState, op: FloatArray, k: int | None = None
                         ) -> tuple[FloatArray, native_step.HeldChunkPlan]:
        """A compiled chunk plan of the operator op -- an exact compact chunk operator, or a
        knot stack (4, 2n + 3, 2n + 3) for chunks of k sub-steps -- and the token's stress
        matrix, as a cache entry (its transposed operator first: the bytes the LRU
        counts)."""
        sig2, bound2 = self._stress_end(s)
        st = self._stress_t(s)
        pl = native_step.HeldChunkPlan(self._step_scratch(s), op, sig2, bound2, SIGMA_LIMIT,
                                       st[1], k=k, groups=st[2])
        return pl.op_t, pl

    def _stress_t(self, s: SimulatorState) -> tuple[int, FloatArray, native_step.StressGroups]:
        """(token, the stress matrix transposed, its row groups): what the compiled chunks
        of a token share (``native_step.stress_groups``: the end-of-step max of σ2 from the
        groups that can hold it), once per operator token."""
        st = self._cache.last.get("stress-t")
        if st is None or st[0] != s.token:
            sig2 = self._stress_end(s)[0]
            st = (s.token, native_step.transposed(sig2), native_step.stress_groups(sig2))
            self._cache.last["stress-t"] = st
        return st

    def _step_scratch(self, s: SimulatorState) -> native_step.StepScratch:
        """The work arrays of the compiled chunks (one set per simulator and sizes; the
        plans refer to them, so they live as long as any plan does)."""
        n, n_sig = s.plant.n, self._stress_end(s)[0].shape[0]
        m = self._cache.last.get("step-scratch")
        if m is None or m[0] != (n, n_sig):
            m = ((n, n_sig), native_step.StepScratch(n, n_sig, CHUNK))
            self._cache.last["step-scratch"] = m
        return m[1]

    def _too_large(self, s: SimulatorState) -> None:
        """InvalidValueError naming the input that drove the stresses beyond SIGMA_LIMIT."""
        held = {"gust_pressure": abs(s.gust_pressure),
                "gust_velocity": abs(self._velocity_pressure(s))}
        name = max(held, key=lambda k: held[k])
        if held[name] == 0.0:
            fail("gust.amplitude", f"a gust for which the ply stresses stay below "
                 f"{SIGMA_LIMIT:g} Pa (the linear plate model)", self.case.gust.amplitude)
        fail(name, f"a value for which the ply stresses stay below {SIGMA_LIMIT:g} Pa (the "
             "linear plate model; the step is not taken)", getattr(s, name))

    def _fail(self, s: SimulatorState, message: str) -> bool:
        s.failed = True
        s.failure = message
        return False

    def _append(self, s: SimulatorState, block: FloatArray) -> None:
        """Append the samples ``block`` (k, n) to ``s``'s: in place at the end of its store
        when ``s`` owns that end and there is room, else into a new store of its rows with
        room to spare (:class:`SampleStore`: rows already written are never written
        again, so every other state sharing the store keeps its samples)."""
        b = s.buffer
        end = s.buffer_start + s.n_buffered
        k = block.shape[0]
        if b.filled != end or end + k > b.rows.shape[0]:
            # room for about two update intervals of samples (a chunk at least) beyond
            # these: the next count then finds its rows here and moves no sample
            room = max(2 * (s.n_buffered + k), 2 * self._rows_per_count + CHUNK)
            b = s.buffer = _new_store(s.samples, room)
            s.buffer_start, end = 0, s.n_buffered
        b.rows[end:end + k] = block
        b.filled = end + k
        s.n_buffered += k

    def _restart_samples(self, s: SimulatorState, samples: FloatArray) -> None:
        """Make ``samples`` (m, n) the samples of ``s`` (a new store of them)."""
        s.buffer = _new_store(samples, 2 * self._rows_per_count + CHUNK)
        s.buffer_start = 0
        s.n_buffered = samples.shape[0]

    #: the most samples counted at once so far (the stores are sized by it)
    _rows_per_count = 0
    #: count_tolerance's screen has needed a subset: pieces are screened first from then on
    _count_subsets = False

    def _count(self, s: SimulatorState) -> FloatArray | None:
        """Count the buffered response into ``s.dsum`` and the lifetime damage of every signal
        (streaming, ``kernels/modal_count.py``, exact up to round-off: the result does not
        depend on how the history is cut), and add to ``s.cycles`` time_scale x the rainflow
        cycles of the signal with the most damage (half its reversals in the block; once
        some damage exists). With count_tolerance ε > 0 a signal is skipped where its
        damage bound is below ε times the largest increment (:meth:`_counted`). The buffer
        keeps its last sample (the state's start moves to it; the store is not written).
        Returns the modal envelope (n,) of the counted samples (max_t |η_m| <= it), None if
        there were none.

        With the compiled count, each piece is one call of ``NativeCounter.piece``: the
        count, the lifetime sums, the top signal and its reversals (the same floats as the
        numpy bookkeeping below, which runs for the twin and once count_tolerance's screen
        needs a subset)."""
        n_t = s.n_buffered
        if n_t < 2:
            return None
        start = s.buffer_start
        eta = s.buffer.rows[start:start + n_t]
        if n_t > self._rows_per_count:
            self._rows_per_count = n_t
        native = modal_count.native_available()
        memo = self._cache.last.get("count")
        if memo is None or memo[0] != s.token or (memo[2] is not None) != native:
            sig2 = self._ops(s)[1]
            # the compiled count (kernels/_native/count.c) where present, bound to the
            # operator (cached with it); else numpy's twin
            memo = (s.token, sig2, self._counter(s) if native else None,
                    max(16, COUNT_BYTES // (8 * sig2.shape[0])))
            self._cache.last["count"] = memo
        _, sig2, counter, rows = memo
        total = s.damage_total
        rising = s.rising
        cycles = s.cycles
        top = s.top
        dsum = s.dsum
        envelope: FloatArray | None = None
        i = 0
        while i < n_t - 1:  # pieces sharing their boundary row
            j = min(n_t - 1, i + rows)
            piece = eta[i:j + 1]
            carried = rising
            bounds: modal_count.BlockBounds | modal_count.NativeBounds | None = None
            if counter is not None and not self._count_subsets:
                # one compiled call: the bounds, every signal's count, the sums, the top
                # signal and its reversals; then count_tolerance's screen: the subset's
                # results are those of the full count (each signal is counted on its own),
                # so skipping is masking (once a subset was needed, the subset is chosen
                # first: fewer signals to count)
                added, rising, summed, env_mode, top_c, turns = counter.piece(
                    piece, carried, total, top)
                envelope = env_mode if envelope is None else np.maximum(envelope, env_mode)
                subset, env = self._counted(s, piece.shape[0], env_mode, total)
                if subset is None or env is None:  # every signal counted: C's bookkeeping
                    total, top = summed, top_c
                    if turns >= 0:  # some sum > 0
                        cycles += self.settings.time_scale * 0.5 * turns
                    # (0 + added is added, bit for bit: added >= 0, never -0)
                    dsum = added.reshape(dsum.shape) if dsum is self._zero_dsum else \
                        dsum + added.reshape(dsum.shape)  # never in place: states share
                    i = j
                    continue
                self._count_subsets = True
                keep = np.zeros(added.size, dtype=bool)
                keep[subset] = True
                largest = float(added[keep].max(initial=0.0))
                keep[self._late(piece.shape[0], env, subset, largest)] = True
                added = np.where(keep, added, 0.0)
                rising = np.where(keep, rising, carried)
            else:
                part = np.zeros(eta.shape[1])
                added, rising, bounds = self._count_screened(s, piece, carried, total,
                                                             part, counter)
                envelope = part if envelope is None else np.maximum(envelope, part)
            total = total + added
            peak = float(total.max())
            if peak > 0.0:  # the cycles of the most damaged signal, from its stresses
                if top < 0 or peak > (1.0 + TOP_SWITCH) * total[top]:
                    # the first of those within TOP_TIE of the most (ties: mirror points)
                    top = int(np.argmax(total >= (1.0 - TOP_TIE) * peak))
                if counter is not None:  # compiled: σ as the count sums it
                    turns, rising[top] = counter.reversals(
                        piece, top, bool(carried[top]),
                        bounds if isinstance(bounds, modal_count.NativeBounds) else None)
                else:
                    turns, rising[top] = modal_count.count_reversals(piece @ sig2[top],
                                                                     bool(carried[top]))
                cycles += self.settings.time_scale * 0.5 * turns
            dsum = dsum + added.reshape(dsum.shape)  # never in place: states share
            i = j
        s.damage_total = total
        s.rising = rising
        s.cycles = cycles
        s.top = top
        s.dsum = dsum
        s.buffer_start = start + n_t - 1  # the last sample stays: the next block's first
        s.n_buffered = 1
        return envelope

    def _count_screened(self, s: SimulatorState, piece: FloatArray, carried: NDArray[np.bool_],
                        total: FloatArray, envelope: FloatArray,
                        counter: modal_count.NativeCounter | None
                        ) -> tuple[FloatArray, NDArray[np.bool_],
                                   modal_count.BlockBounds | modal_count.NativeBounds | None]:
        """One piece (n_t, n) of :meth:`_count` with count_tolerance's screen first
        (:meth:`_counted`: the signals to count, then :meth:`_late`'s): numpy's count, or the
        compiled one once a subset was needed (``counter``); its modal envelope into
        ``envelope`` (max, in place). -> (added, rising out, the bounds)."""
        law = self.law
        joint = self._ops(s)[2]
        bounds: modal_count.BlockBounds | modal_count.NativeBounds | None = None
        if counter is not None:
            bounds = counter.bounds(piece)
        elif piece.shape[0] >= 3:
            bounds = modal_count.block_bounds(piece)
        env_mode = np.abs(piece).max(axis=0) if bounds is None else bounds.envelope
        np.maximum(envelope, env_mode, out=envelope)
        subset, env = self._counted(s, piece.shape[0], env_mode, total)
        native = counter is not None
        added, rising = modal_count.count_block(
            piece, joint, carried, law.exponent, law.sigma_ref, law.endurance,
            bounds=bounds, subset=subset, native=native, counter=counter)
        if subset is not None and env is not None:  # a posteriori: the skipped signals
            late = self._late(piece.shape[0], env, subset, float(added.max(initial=0.0)))
            if late.size:
                more, r2 = modal_count.count_block(
                    piece, joint, carried, law.exponent, law.sigma_ref, law.endurance,
                    bounds=bounds, subset=late, native=native, counter=counter)
                added = added + more
                rising[late] = r2[late]
        return added, rising, bounds

    def _damage_bound(self, n_t: int, env: FloatArray) -> FloatArray:
        """(n_sig,) a bound of the damage each signal can add over a block of n_t samples
        whose stresses stay below ``env`` (n_sig,) [Pa]: at most n_t / 2 + 1 peaks, each
        adding at most f(env) (the law's σ̄^m, 0 below the endurance limit)."""
        law = self.law
        return (0.5 * n_t + 1.0) * rainflow.peak_damage(env, law.exponent, law.sigma_ref,
                                                        law.endurance)

    def _counted(self, s: SimulatorState, n_t: int, env_mode: FloatArray, total: FloatArray
                 ) -> tuple[NDArray[np.intp] | None, FloatArray | None]:
        """The signals to count in a block of n_t samples whose modal envelope is
        ``env_mode`` (n,) (None: all of them) and their stress envelopes (n_sig,) [Pa] (None
        when not needed): with count_tolerance ε > 0, those whose damage bound
        (:meth:`_damage_bound`) is at least ε times a quarter of the largest bound's (a
        provisional scale: the a-posteriori check of :meth:`_count` compares with the
        largest increment counted), and the one with the most damage so far (``total``: its
        cycles are counted). None also when it would skip only signals that cannot add
        damage (the count skips those itself, exactly): decided first from an upper bound
        of the largest envelope (the operator's largest |entry| per mode, cached)."""
        eps = self.settings.count_tolerance
        if eps == 0.0:
            return None, None
        m = self._cache.last.get("counted")  # what the first test needs, per operator token
        if m is None or m[0] != s.token:
            law = self.law
            lo = max(modal_count.damage_threshold(law.sigma_ref, law.endurance)
                     - law.sigma_ref, 0.0)
            m = (s.token, self._abs_col_max(s), lo, law.sigma_ref, law.exponent)
            self._cache.last["counted"] = m
        _, col_max, lo, sigma_ref, exponent = m
        # (np.dot of two vectors: the ddot that @ calls, without the ufunc dispatch)
        hi = float(_dot(col_max, env_mode)) - sigma_ref  # >= the largest - σ_ref
        if hi <= 0.0 or (lo / hi) ** exponent >= 0.25 * eps:
            return None, None  # every signal that can add damage stays
        env = self._abs_sig2(s) @ env_mode
        bound = self._damage_bound(n_t, env)
        top = float(bound.max(initial=0.0))
        if top == 0.0:
            return None, None
        keep = bound >= eps * 0.25 * top / (0.5 * n_t + 1.0)
        keep[int(np.argmax(total))] = True
        if not (bound > 0.0)[~keep].any():  # only signals that add nothing are skipped
            return None, None
        return np.flatnonzero(keep), env

    def _abs_col_max(self, s: SimulatorState) -> FloatArray:
        """(n,) the largest |σ2| per unit of each modal amplitude over all signals (an upper
        bound of every signal's envelope: Σ_m this_m · max_t |η_m|)."""
        key = ("abs-col-max", s.token)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache.put(key, self._abs_sig2(s).max(axis=0))
        return hit

    def _abs_sig2(self, s: SimulatorState) -> FloatArray:
        """(n_sig, n) |σ2|, C-contiguous (cached: :meth:`_counted`'s envelopes are one
        contiguous GEMV with it, half the memory of the joint operator's strided half)."""
        key = ("abs-sig2", s.token)
        hit = self._cache.get(key)
        if hit is None:
            sig2, joint = self._ops(s)[1:]
            hit = self._cache.put(key, np.ascontiguousarray(joint[:, sig2.shape[1]:]))
        return hit

    def _counter(self, s: SimulatorState) -> modal_count.NativeCounter:
        """The compiled count bound to the count's operator [σ2 | |σ2|] (its transpose and
        addresses; ``modal_count.NativeCounter``), cached with the operators."""
        key = ("native-counter", s.token)
        hit = self._cache.get(key)
        if hit is None:
            hit = modal_count.NativeCounter(self._ops(s)[2])
            law = self.law
            hit.configure(law.exponent, law.sigma_ref, law.endurance, 1.0 + TOP_SWITCH,
                          1.0 - TOP_TIE)
            self._cache.put(key, hit)
        return hit

    def _late(self, n_t: int, env: FloatArray, subset: NDArray[np.intp],
              largest: float) -> NDArray[np.intp]:
        """The signals :meth:`_counted` skipped whose damage bound reaches count_tolerance
        times the largest increment counted (they are counted after all): every signal
        skipped in the end misses less than ε times the largest point's damage."""
        bound = self._damage_bound(n_t, env)
        skipped = np.ones(bound.size, dtype=bool)
        skipped[subset] = False
        return np.flatnonzero(skipped & (bound >= self.settings.count_tolerance * largest))

    #: the damage update's kernel (built on the first update; it memoises what it knows
    #: of the last ξ by identity: ξ is never modified in place) and the all-zero dsum the
    #: updates leave (read-only, shared by the states): per instance, set on first use
    _damage_update: DamageUpdate | None = None
    _zero_dsum: FloatArray | None = None

    def _update(self, s: SimulatorState) -> bool:
        """A damage update at s.time: count, grow ξ by the damage counted since the last
        update, refresh the operators once ξ has moved by more than OPERATOR_DXI from the
        state they were built for (stiffness, stresses, λ̄_FL; the basis when ξ moved by
        REBASE_DXI). False when the plate has failed: flutter, then the material modes of
        the case's [failure] with the kernels ``evolve`` uses -- the CDS by the grown ξ, ply
        strength by the largest Hashin index over the samples buffered since the last count
        (the whole interval unless more than MAX_BUFFER samples were counted early).

        The growth, the refresh test, the saturated extent and ξ's extremes are one pass of
        ``kernels/damage_update.py`` (compiled when the library is there; the same floats
        as its numpy twin), memoised on the ξ array (never modified in place); the messages
        are built only on failure."""
        crit = self.case.failure
        eta = s.samples  # (its rows stay: the count only moves the state's start)
        envelope = self._count(s)
        upd = self._damage_update
        if upd is None:  # built on the first update: a function of the law and settings
            upd = self._damage_update = DamageUpdate(
                self.law, self.settings.time_scale, crit.saturation_fraction, OPERATOR_DXI)
        xi = s.xi
        sidx = None
        if crit.ply_strength and envelope is not None:
            _, ops, ops12, abs_ops12, col_max = self._material_memo(s)
            _, _, lo, hi = upd.describe(xi)  # memoised: known from the last update
            sidx = strength_index(s.plant, xi, ops, eta, at_least=1.0, ops12=ops12,
                                  abs_ops12=abs_ops12, col_max=col_max, envelope=envelope,
                                  xi_range=(lo, hi))
        dsum = s.dsum
        zero = self._zero_dsum
        if zero is None or zero.shape != dsum.shape:
            zero = np.zeros_like(dsum)
            zero.flags.writeable = False  # shared by the states: never written
            self._zero_dsum = zero
        res = upd(dsum, xi, s.xi_ops)
        s.dsum = zero
        if res.grew:
            s.xi = res.xi
            if res.refresh:
                self._refresh_operators(s)
        lam = s.q * self._lam_per_q
        if lam >= s.flutter.lam_fl:
            return self._fail(s, f"the damage grown by t = {s.time:.6g} s lowered the flutter "
                              f"dynamic pressure to q_flutter = {s.flutter.q_flutter:.6g} Pa "
                              f"(lambda_fl = {s.flutter.lam_fl:.6g}), at or below q_inf = "
                              f"{s.q:.6g} Pa (lambda_bar = {lam:.6g}): the plate has failed "
                              "(flutter)")
        if crit.saturation and res.extent_max >= crit.saturation_extent:
            ext = res.extent
            return self._fail(s, f"the damage grown by t = {s.time:.6g} s saturated "
                              f"{ext.max():.4g} of ply {int(ext.argmax()) + 1}'s area (xi >= "
                              f"{crit.saturation_fraction:g} xi_sat), at or above "
                              f"failure.saturation_extent = {crit.saturation_extent:g}: the "
                              "characteristic damage state is reached, the plate has failed "
                              "(saturation)")
        if sidx is not None and sidx >= 1.0:
            return self._fail(s, f"the largest Hashin failure index of the damaged plies "
                              f"reached {sidx:.6g} (>= 1) by t = {s.time:.6g} s at q_inf = "
                              f"{s.q:.6g} Pa: a ply has failed, the plate has failed "
                              "(ply_strength)")
        return True

    def _refresh_operators(self, s: SimulatorState) -> None:
        """Operators of the current ξ: a new version and cache token, the plant re-based when
        ξ moved by REBASE_DXI from its basis (the state carried over), and λ̄_FL on the
        flutter basis carried over from the previous estimate.

        The response follows the damage adiabatically: its steady part (the periodic
        response to the built-in gust and the static one to the held inputs) becomes that of
        the new operators, its transient part is carried over. Damage changes over many
        cycles, so in service the response tracks its slowly moving steady state; a sudden
        switch of the operators would instead start a transient that ``time_scale`` ≫ 1
        multiplies (near flutter, where the damping is small, it lasts many cycles and
        beats with the gust response)."""
        transient = s.x - self._steady(s, s.time, held=True)
        s.xi_ops = s.xi.copy()
        s.q_moves = 0  # new operators: exact ones until q∞ moves again
        s.damage_version += 1
        s.token = self._next_token
        self._next_token += 1
        new = current_plant(s.plant, s.xi)
        if new is not s.plant:
            t = transfer(s.plant, new)
            n = s.plant.n
            transient = np.concatenate([t @ transient[:n], t @ transient[n:]])
            self._restart_samples(s, s.samples @ t.T)
            s.plant = new
        s.flutter = flutter_estimate(new.model, s.xi, s.flutter)
        s.x = transient + self._steady(s, s.time, held=True)

    # ---------------------------------------------------------------------- outputs
    @property
    def outputs(self) -> dict[str, float | bool | int]:
        """Current outputs (SI): see the module docstring of the FMU for descriptions.
        ``failure_mode`` is an integer code: 0 while not failed, else 1 + the index of the
        mode in ``failure.FAILURE_MODES`` (1 flutter, 2 saturation, 3 ply_strength).

        The values of :meth:`output_values`, named by :data:`OUTPUT_NAMES`."""
        return dict(zip(OUTPUT_NAMES, self.output_values(), strict=True))

    def output_values(self) -> tuple[Any, ...]:
        """The values of :attr:`outputs` in the order of :data:`OUTPUT_NAMES`, as a tuple
        (no dict: the FMU's per-step read, ``plate_core.PlateCore.outputs``): Python floats,
        then ``failed`` a bool and ``failure_mode`` an int.

        Per step three dot products with η (:meth:`_output_rows`): BLAS ddot called
        directly (scipy's wrapper: about a quarter of numpy's call; the same kernel as
        ``np.dot`` of two vectors, bit for bit), not one (3, n) GEMV, whose other summation
        order would change the last bits; what changes only at updates (ξ's max and mean,
        the failure mode) is memoised on the arrays / message it comes from."""
        s = self._s
        m = self._cache.last.get("out-rows")
        _, te, le, mid_y = m if m is not None and m[0] == s.token else self._output_rows(s)
        x = s.x  # (2n,): ddot's n is the rows' (n,), so it reads η = x[:n] without a view
        w_te = _ddot(te, x)
        lam = s.q * self._lam_per_q
        fl = s.flutter
        lam_fl = fl.lam_fl
        stats = self._xi_stats
        if stats[0] is not s.xi:  # ξ changes only at updates (never in place)
            stats = self._xi_stats = (s.xi, float(s.xi.max()), float(s.xi.mean()))
        return (s.time, w_te, (_ddot(le, x) - w_te) / self.case.geometry.chord,
                _ddot(mid_y, x), s.max_sigma2, stats[1], stats[2], lam, lam_fl,
                fl.q_flutter, 1.0 - lam / lam_fl, float(s.cycles), s.failed,
                0 if s.failure is None else failure.mode_code(self.failure_mode))

    def _output_rows(self, s: SimulatorState
                     ) -> tuple[int, FloatArray, FloatArray, FloatArray]:
        """(token, tip_te, tip_le, mid_sigma_y), (n,) each: ``plant.tip_te``,
        ``plant.tip_le`` (tip deflections at the trailing and leading edge per unit η) and
        the stress operators' ``mid_sigma_y`` (mid-point σy per unit η) of the operator
        token (a new token with every refresh of the operators or of the plant's basis),
        memoised as ``last["out-rows"]``."""
        te, le, mid_y = (np.ascontiguousarray(v, dtype=np.float64) for v in
                         (s.plant.tip_te, s.plant.tip_le, self._ops(s)[0].mid_sigma_y))
        rows = (s.token, te, le, mid_y)
        self._cache.last["out-rows"] = rows
        return rows

    @property
    def xi(self) -> FloatArray:
        """Current damage field (n_elem, n_ply) (a copy)."""
        return self._s.xi.copy()

    def _sigma2_end(self, s: SimulatorState) -> FloatArray:
        """σ2 (n_sig,) [Pa] at the stress points for the state s, the σ2 whose max is the
        ``max_sigma2`` output: the last step's (the _sigma_end memo: its σ buffer, or where
        the compiled step found the max by its row groups, the same σ_i recomputed by the
        step's own arithmetic, ``native_step.stress``), else S η."""
        memo = self._sigma_end
        if memo[0] is not s.x or memo[1] != s.token:
            return np.asarray(self._ops(s)[1] @ s.x[: s.plant.n])
        if memo[3] is not None:
            return memo[3]
        return native_step.stress(self._stress_t(s)[1], s.x[: s.plant.n])

    def field_arrays(self) -> dict[str, FloatArray]:
        """The fields of the current state per element (copies, elements in mesh order:
        plate element e = j nx + i, i along the chord, j along the span).

        * ``xi`` (n_elem, n_ply): the damage parameter ξ of each ply (Eqs. 15-20);
        * ``peak_sigma2`` (n_elem, n_ply) [Pa]: the largest transverse ply stress σ2 (material
          axes) over the element's stress points (its 2 x 2 Gauss points) at the current
          time, from the same σ2 as ``outputs["max_sigma2"]``, which is its maximum;
        * ``centroids`` (n_elem, 2) [m]: element centroids (x along the chord from the
          leading edge, y along the span from the root; a beam: x along its axis, y = 0).
        """
        from ..kernels.plate import PlateMesh, element_centroids  # (this method's only use)

        s = self._s
        pm = s.plant.model
        peak = self._sigma2_end(s).reshape(pm.n_elem, -1, pm.n_ply).max(axis=1)
        mesh = pm.mesh
        if isinstance(mesh, PlateMesh):
            xy = element_centroids(mesh)
        else:
            xy = np.zeros((pm.n_elem, 2))
            xy[:, 0] = 0.5 * (mesh.nodes[:-1] + mesh.nodes[1:])
        return {"xi": s.xi.copy(), "peak_sigma2": peak,
                "centroids": xy * self.case.geometry.chord}
