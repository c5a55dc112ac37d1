"""Velocity scaling (eqs. 16-17), parameter sweeps and velocity-scaled movements (Sect. 4.4).

Reference movement. Eqs. (16)-(17) normalise against "the fastest movement with P_h = 1". We take
the paper's Fig. 2 movement, 80 -> 116 deg in t_ref = 0.22 s (:data:`REFERENCE`), not the
shortest feasible duration: at 100 intervals that limit is 0.2030 s, where J diverges (J = 1476 at
0.22 s, 5496 at 0.205 s, 36760 at 0.20297 s) because beta must jump from one bound of (10) to the
other; the effort-optimal program there degenerates into the time-optimal one.

Scaling error (:func:`scaling_error`). With V'(t') the normalised velocity of a movement and
V_ref(t') that of the reference (both zero outside their windows),

    E = min_s sqrt( (1 / t_ref) * integral (V'(t' + s) - V_ref(t'))^2 dt' ) / VP_ref,

the RMS difference over the reference duration, relative to the reference peak velocity. The
time shift s is free (least squares): our optimal programs of slower movements start with a
latency (N = 0 while the co-activation decays from its resting value, which lowers sigma before
beta moves) that eqs. (16)-(17), measured from t = 0, would turn into a shape difference.
``align=False`` gives the literal eqs. (16)-(17) with s = 0.

Searches. Feasibility is monotone in t_f and in P_h (a longer program can first wait at rest; a
larger P_h only relaxes (11)), and J grows without bound at the feasibility limit, so 1/J falls
to zero there: a secant on (x, 1/J) predicts the limit from feasible solves, which spares most
of the slow infeasible solves (0.3-1 s each, against 20-60 ms for a feasible one).
Scaled movements are found by a warm-started scan from a physical guess (or from a neighbouring
movement's value), in both directions until the error rises, followed by a bounded Brent
minimisation (scipy ``minimize_scalar``) in the bracket of the best scan point. A scan is needed
because the error is flat and slightly rugged: neighbouring warm starts can land in local optima
whose J differ by < 0.2 % but whose error differs by up to 0.002.

Parallel sweeps. :class:`ParallelRunner` keeps worker processes (default 2: both cores), each
with its own planner per grid; a sweep is cut into one contiguous chunk per worker and every
worker warm-starts along its chunk (any task can be chained the same way).
"""

from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, fields
import math
import multiprocessing
import threading

import numpy as np
from scipy.optimize import minimize_scalar

from .errors import InvalidInputError
from .parameters import ModelParameters
from .planner import MAX_DURATION, MotorProgram, MotorProgramPlanner, MovementRequest

#: The reference movement of eqs. (16)-(17): Fig. 2, 36 deg at P_h = 1 in 0.22 s.
REFERENCE = MovementRequest(p0=math.radians(80.0), pf=math.radians(116.0), p_h=1.0, duration=0.22)

#: Sweepable names besides the MovementRequest fields and the ModelParameters fields.
SWEEP_ALIASES = ("amplitude", "ri_gain")

_GRID_POINTS = 2001       # samples of the common normalised time grid
_SHIFT_RANGE = 0.25       # search the time shift within +-0.25 t_ref of peak alignment
_PENALTY = 10.0           # scaling error reported for an infeasible point (errors are < 2)
_SCAN_RATIO = 0.8         # geometric duration scan: each point 0.8 times the previous
_PULSE_HEIGHT_STEP = 0.1  # uniform pulse-height scan from the upper bound down
_APPROACH = 0.25          # a scan step goes at most 3/4 of the way to the predicted limit


# --- velocity scaling, eqs. (16)-(17) -------------------------------------------------------

def amplitude(program):
    """Movement distance |Pf - P0| [rad]."""
    return abs(program.request.pf - program.request.p0)


def velocity(program):
    """Joint velocity along the movement direction [rad/s] (positive for flexion and extension)."""
    return math.copysign(1.0, program.request.pf - program.request.p0) * program.theta_dot


def peak_velocity(program):
    """VP: the peak of :func:`velocity` [rad/s]."""
    return float(np.max(velocity(program)))


def normalised_velocity(program, reference):
    """Eqs. (16)-(17): (t', V') with t' = (VP/VP_ref)(d_ref/d) t [s], V' = (VP_ref/VP) V [rad/s]."""
    peak, peak_ref = peak_velocity(program), peak_velocity(reference)
    return ((peak / peak_ref) * (amplitude(reference) / amplitude(program)) * program.t,
            (peak_ref / peak) * velocity(program))


@dataclass(frozen=True)
class ScalingFit:
    """How well a normalised velocity superimposes on the reference one.

    Attributes:
        error: RMS difference over t_ref divided by VP_ref [-] (see the module docstring).
        shift: normalised-time shift s of the movement's profile [s] (0 without alignment).
    """

    error: float
    shift: float


def _difference(program, reference, low, high):
    """The common normalised time grid for shifts in [low, high] and the function giving the
    difference V'(t' + s) - V_ref(t') on it for a shift s."""
    t, v = normalised_velocity(program, reference)
    t_ref, v_ref = reference.t, velocity(reference)
    grid = np.linspace(min(0.0, t[0] - high), max(t_ref[-1], t[-1] - low), _GRID_POINTS)
    reference_on_grid = np.interp(grid, t_ref, v_ref, left=0.0, right=0.0)
    return grid, lambda shift: np.interp(grid + shift, t, v, left=0.0, right=0.0) - reference_on_grid


def _rms(grid, difference, reference):
    return math.sqrt(np.trapezoid(difference ** 2, grid) / reference.t[-1]) / peak_velocity(reference)


def scaling_error(program, reference, align=True):
    """The :class:`ScalingFit` of ``program`` against ``reference`` (shift optimised if ``align``)."""
    if not align:
        grid, difference = _difference(program, reference, 0.0, 0.0)
        return ScalingFit(_rms(grid, difference(0.0), reference), 0.0)
    t, v = normalised_velocity(program, reference)
    centre = t[np.argmax(v)] - reference.t[np.argmax(velocity(reference))]
    low = centre - _SHIFT_RANGE * reference.t[-1]
    high = centre + _SHIFT_RANGE * reference.t[-1]
    grid, difference = _difference(program, reference, low, high)
    best = minimize_scalar(lambda shift: _rms(grid, difference(shift), reference),
                           bounds=(low, high), method="bounded",
                           options={"xatol": 1e-5 * reference.t[-1]})
    return ScalingFit(float(best.fun), float(best.x))


def phase_errors(program, reference, fit):
    """The scaling error of ``fit`` split at the reference's peak into its acceleration and
    deceleration parts (RMS over t_ref as in :func:`scaling_error`; their squares add up to
    the grid's accuracy)."""
    grid, difference = _difference(program, reference, fit.shift, fit.shift)
    peak_time = reference.t[np.argmax(velocity(reference))]
    rising = grid <= peak_time
    delta = difference(fit.shift)
    return (_rms(grid, np.where(rising, delta, 0.0), reference),
            _rms(grid, np.where(rising, 0.0, delta), reference))


#: How many reference programs :func:`reference_movement` keeps per process (least recently
#: used first out): a long-running service that is asked about many parameter sets stays bounded.
REFERENCE_CACHE_SIZE = 8

_references = OrderedDict()   # (intervals, ModelParameters) -> MotorProgram, successful or not
_references_lock = threading.Lock()


def _reference_program(planner, params):
    """The :data:`REFERENCE` program for ``params`` on ``planner``'s grid, from the LRU cache
    (a failed solve is cached too: it is deterministic, and an infeasible solve is the slow one)."""
    key = (planner.intervals, params)
    with _references_lock:
        if key in _references:
            _references.move_to_end(key)
            return _references[key]
    program = planner.plan(REFERENCE, params)
    with _references_lock:
        _references[key] = program
        while len(_references) > REFERENCE_CACHE_SIZE:
            _references.popitem(last=False)
    return program


def cached_references():
    """Number of reference programs cached in this process (at most
    :data:`REFERENCE_CACHE_SIZE`)."""
    return len(_references)


def _changed_parameters(params):
    """The fields of ``params`` that differ from the defaults, as "name = value" text."""
    default = ModelParameters()
    changed = [f"{name} = {getattr(params, name):g}" for name in ModelParameters.names()
               if getattr(params, name) != getattr(default, name)]
    return ", ".join(changed) or "the defaults"


def reference_movement(planner, params=ModelParameters()):
    """The :data:`REFERENCE` program on ``planner``'s grid with ``params`` (the last
    :data:`REFERENCE_CACHE_SIZE` parameter sets are cached per process).

    Raises InvalidInputError (and no other error) if the reference cannot be planned with
    ``params``, e.g. because 36 deg in 0.22 s is infeasible (c_rest = 0.05, inertia = 0.2):
    velocity scaling is then unavailable, but explicit durations still work.
    """
    program = _reference_program(planner, params)
    if not program.success:
        if program.solver.converged:
            problem = (f"does not verify (the re-simulation ends "
                       f"{program.verification.final_error_deg:.2f} deg from Pf)")
            remedy = "use more intervals"
        else:
            problem = f"is infeasible (IPOPT: {program.solver.status})"
            remedy = "change these parameters"
        raise InvalidInputError(
            "velocity scaling (duration = 0) needs the reference movement of eqs. (16)-(17), "
            f"80 -> 116 deg in 0.22 s at P_h = 1; it {problem} with these model parameters: "
            f"{_changed_parameters(params)}. Give the duration explicitly, or {remedy}.")
    return program


def warm_up(planner, params=ModelParameters()):
    """Plan the reference and re-solve it warm-started, so that a later scaled request pays
    neither the reference solve nor the construction of the warm-start solver (about 0.4 s).

    Raises InvalidInputError, as :func:`reference_movement`, if the reference is infeasible
    with ``params``."""
    reference = reference_movement(planner, params)
    planner.plan(REFERENCE, params, warm_start=reference, verify=False)
    return reference


# --- features of a movement, for the paper's qualitative claims -------------------------------

def _local_maxima(signal):
    inner = (signal[1:-1] > signal[:-2]) & (signal[1:-1] >= signal[2:])
    return np.flatnonzero(inner) + 1


def agonist_inputs(program):
    """(agonist, antagonist) muscle inputs: (u_f, u_e) for flexion, (u_e, u_f) for extension."""
    if program.request.pf >= program.request.p0:
        return program.u_f, program.u_e
    return program.u_e, program.u_f


def runs(mask):
    """Number of separate runs of True in a boolean array."""
    mask = np.asarray(mask, dtype=int)
    return int(np.sum(np.diff(np.concatenate([[0], mask])) == 1))


def pulses(program):
    """Number of excitation pulses: runs of N above P_h / 2."""
    return runs(program.N[:-1] > 0.5 * program.request.p_h)


def pulse_time(program):
    """Total time N(t) spends above P_h / 2 [s]."""
    return float(np.sum(np.diff(program.t)[program.N[:-1] > 0.5 * program.request.p_h]))


def movement_onset(program, threshold=0.05):
    """First time the velocity exceeds ``threshold`` times its peak [s]."""
    v = velocity(program)
    return float(program.t[np.argmax(v > threshold * v.max())])


def phase_durations(program, threshold=0.05):
    """(acceleration, deceleration) phase durations [s]: from :func:`movement_onset` to the
    velocity peak, and from the peak to the last sample above ``threshold`` times it."""
    v = velocity(program)
    peak = program.t[np.argmax(v)]
    end = program.t[np.flatnonzero(v > threshold * v.max())[-1]]
    return float(peak - movement_onset(program, threshold)), float(end - peak)


def peak_acceleration(program):
    """Largest joint acceleration along the movement direction [rad/s^2]."""
    return float(np.max(np.gradient(velocity(program), program.t)))


def bell_shaped(program, tolerance=0.01):
    """True if the velocity never reverses (beyond ``tolerance`` times its peak) and has a single
    local maximum above 5 % of the peak, so that theta(t) is sigmoidal."""
    v = velocity(program)
    peaks = _local_maxima(v)
    return bool(v.min() >= -tolerance * v.max() and np.sum(v[peaks] > 0.05 * v.max()) == 1)


def triphasic_bursts(program):
    """Times [s] of the agonist burst, the antagonist burst (the antagonist's peak) and the
    second agonist burst (the largest local maxima of the agonist input before and after it),
    or None if there is no such agonist-antagonist-agonist pattern of bursts each above 1.5
    times the resting input."""
    agonist, antagonist = agonist_inputs(program)
    threshold = 1.5 * agonist[0]
    middle = int(np.argmax(antagonist))
    peaks = _local_maxima(agonist)
    before, after = peaks[peaks < middle], peaks[peaks > middle]
    if antagonist[middle] <= threshold or not len(before) or not len(after):
        return None
    first, third = (int(side[np.argmax(agonist[side])]) for side in (before, after))
    if min(agonist[first], agonist[third]) <= threshold:
        return None
    return float(program.t[first]), float(program.t[middle]), float(program.t[third])


def co_contraction(program):
    """Peak co-contraction: the largest simultaneous input to both muscles, max min(u_f, u_e) [-]."""
    return float(np.max(np.minimum(program.u_f, program.u_e)))


def beta_overshoot(program):
    """Largest excursion of beta beyond Pf, in the movement direction [rad]."""
    direction = math.copysign(1.0, program.request.pf - program.request.p0)
    return float(np.max(direction * (program.beta - program.request.pf)))


# --- sweeps -------------------------------------------------------------------------------------

def varied(request, params, name, value):
    """(request, params) with ``name`` set to ``value``: a MovementRequest field (p0, pf, p_h,
    duration [SI]), ``amplitude`` (pf = p0 + value [rad]), ``ri_gain`` (r_f = r_e = value
    [1/rad]) or any ModelParameters field."""
    if name == "amplitude":
        return MovementRequest(request.p0, request.p0 + value, request.p_h, request.duration), params
    if name == "ri_gain":
        return request, params.replace(r_f=value, r_e=value)
    if name in {f.name for f in fields(MovementRequest)}:
        return MovementRequest(**{**request.__dict__, name: value}), params
    if name in ModelParameters.names():
        return request, params.replace(**{name: value})
    raise InvalidInputError(
        f"cannot sweep {name!r}: use a MovementRequest field, one of {SWEEP_ALIASES} or a "
        "ModelParameters field")


def plan_varied(planner, value, warm_start=None, *, request, name, params=ModelParameters(),
                verify=True):
    """One sweep point: plan ``request`` with ``name`` = ``value`` (see :func:`varied`)."""
    request, params = varied(request, params, name, value)
    return planner.plan(request, params, warm_start=warm_start, verify=verify)


def sweep(planner, request, name, values, params=ModelParameters(), verify=True, warm_start=None):
    """Plan ``request`` for each value of ``name`` in order, each solve warm-started from the
    last converged one; returns the list of MotorPrograms (one solve each)."""
    return run_chain(planner, plan_varied, [{"value": v} for v in values], warm_start,
                     request=request, name=name, params=params, verify=verify)


def run_chain(planner, task, items, warm_start=None, **common):
    """``task(planner, warm_start=previous, **item, **common)`` for each item dict, in order,
    warm-starting each from the last converged program; returns the results."""
    results = []
    for item in items:
        result = task(planner, warm_start=warm_start, **item, **common)
        program = result if isinstance(result, MotorProgram) else result.program
        if program.solver.converged:
            warm_start = program
        results.append(result)
    return results


class _CountingPlanner(MotorProgramPlanner):
    """A planner that counts its solves."""

    solves = 0

    def plan(self, *args, **kwargs):
        self.solves += 1
        return super().plan(*args, **kwargs)


_worker_planners = {}


def _in_worker(intervals, task, arguments):
    """In a worker: ``task(planner, **arguments)`` on this process's planner for the grid
    (built on first use); returns the result and the number of solves it took."""
    if intervals not in _worker_planners:
        _worker_planners[intervals] = _CountingPlanner(intervals)
    planner = _worker_planners[intervals]
    before = planner.solves
    result = task(planner, **arguments)
    return result, planner.solves - before


def chunks(items, count):
    """``items`` cut into at most ``count`` contiguous, nearly equal, non-empty chunks."""
    items = list(items)
    bounds = np.linspace(0, len(items), min(count, len(items)) + 1).round().astype(int)
    return [items[a:b] for a, b in zip(bounds[:-1], bounds[1:])]


class Pending:
    """Work submitted to a :class:`ParallelRunner`; :meth:`result` waits for it."""

    def __init__(self, runner, futures, single):
        self._runner, self._futures, self._single = runner, futures, single
        self._results = None

    def result(self):
        """The result (``submit``) or the results in item order (``submit_chains``)."""
        if self._results is None:
            outputs = [future.result() for future in self._futures]
            self._runner.solves += sum(solves for _, solves in outputs)
            self._results = (outputs[0][0] if self._single
                             else [result for results, _ in outputs for result in results])
        return self._results


class ParallelRunner:
    """Worker processes (default 2, both cores), each with its own planner per grid.

    Workers are spawned (not forked, so a caller with ROS or IPOPT threads is safe) and keep
    their planners between calls; ``solves`` counts the solves of every collected result.
    Use as a context manager.
    """

    def __init__(self, workers=2, intervals=100):
        self.workers = int(workers)
        self.intervals = int(intervals)
        self.solves = 0
        self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, task, intervals=None, **kwargs):
        """Run ``task(planner, **kwargs)`` in a worker (on ``intervals``, default the runner's)."""
        return Pending(self, [self._pool.submit(
            _in_worker, intervals or self.intervals, task, kwargs)], single=True)

    def submit_chains(self, task, items, count=None, **common):
        """:func:`run_chain` over ``items``, cut into ``count`` (default: one per worker)
        contiguous chunks, each a warm-started chain in a worker."""
        return Pending(self, [self._pool.submit(_in_worker, self.intervals, run_chain,
                                                dict(common, task=task, items=chunk))
                              for chunk in chunks(items, count or self.workers)], single=False)

    def sweep(self, request, name, values, params=ModelParameters(), verify=True):
        """:func:`sweep` on every worker; returns the MotorPrograms in value order."""
        return self.submit_chains(plan_varied, [{"value": v} for v in values], request=request,
                                  name=name, params=params, verify=verify).result()

    def close(self):
        self._pool.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- feasibility limit and velocity-scaled movements -----------------------------------------

@dataclass
class ShortestDuration:
    """The feasibility limit in t_f of a movement.

    Attributes:
        duration: shortest duration found feasible [s].
        infeasible: longest duration shown infeasible [s] (within the tolerance below).
        program: the (verified) program at ``duration``.
        solves: number of solves spent.
    """

    duration: float
    infeasible: float
    program: MotorProgram
    solves: int


def _secant_limit(points):
    """Where 1/J reaches zero, by the secant through the last two of the feasible (x, J)
    ``points`` (x decreasing)."""
    (x1, j1), (x2, j2) = points[-2:]
    slope = (1.0 / j1 - 1.0 / j2) / (x1 - x2)
    return x2 - (1.0 / j2) / slope if slope > 0 else -math.inf


def shortest_duration(planner, p0, pf, p_h, params=ModelParameters(), start=0.5,
                      tolerance=1e-3, max_solves=40):
    """The shortest feasible t_f for P0 -> Pf [rad] at pulse height ``p_h``, to ``tolerance`` [s].

    Until a duration is shown infeasible, each trial goes halfway from the shortest feasible
    duration to the limit predicted by the secant on 1/J; then safeguarded secant steps
    (bisection when the secant leaves the inner 80 % of the bracket). Every trial is
    warm-started from the shortest feasible program so far. Returns a
    :class:`ShortestDuration`.
    """
    def solve(duration, warm):
        return planner.plan(MovementRequest(p0, pf, p_h, duration), params, warm_start=warm,
                            verify=False)

    high, solves = start, 1
    best = solve(high, None)
    while not best.solver.converged:
        if high >= MAX_DURATION:
            raise InvalidInputError(f"no feasible duration up to {MAX_DURATION:g} s: {best.message}")
        high, solves = min(2.0 * high, MAX_DURATION), solves + 1
        best = solve(high, None)
    points, low = [(high, best.cost)], 0.0
    while high - low > tolerance and solves < max_solves:
        predicted = _secant_limit(points) if len(points) > 1 else 0.0
        if low == 0.0:
            trial = 0.5 * (high + max(predicted, 0.0))
        elif low + 0.1 * (high - low) < predicted < high - 0.1 * (high - low):
            trial = predicted
        else:
            trial = 0.5 * (low + high)
        trial = min(trial, high - 0.5 * tolerance)
        program, solves = solve(trial, best), solves + 1
        if program.solver.converged:
            high, best = trial, program
            points.append((trial, program.cost))
        else:
            low = trial
    program = planner.plan(best.request, params, warm_start=best)
    return ShortestDuration(high, low, program, solves + 1)


@dataclass
class ScaledMovement:
    """A movement tuned so that its normalised velocity superimposes on the reference.

    Attributes:
        program: the chosen (verified) program.
        fit: its :class:`ScalingFit` against the reference.
        solves: number of solves spent (the reference's excluded).
        tried: every (value, scaling error) evaluated, in order (infeasible: error 10).
    """

    program: MotorProgram
    fit: ScalingFit
    solves: int
    tried: list = field(default_factory=list)


def _scaling_inputs(planner, request, params):
    """``request`` validated, and the reference to scale it against (InvalidInputError if the
    request or the reference cannot be)."""
    request = request.validated(params)
    if request.pf == request.p0:
        raise InvalidInputError("velocity scaling needs a movement: pf = p0")
    return request, reference_movement(planner, params)


def _tune(planner, request_at, start, bounds, step, xatol, reference, params, warm_start):
    """Minimise the scaling error over x in ``bounds``; ``request_at(x)`` is the request at x,
    ``step(x, direction)`` the next scan point (direction -1 towards infeasibility, +1 away).

    Scan: ``start`` (moved up until feasible) and its upper neighbour, then downwards, each step
    at most 3/4 of the way to the feasibility limit predicted by the secant on 1/J through the
    two lowest feasible points, until the error rises above the best so far, the problem turns
    infeasible or the bound is reached; upwards likewise if the upper neighbour was better.
    Solves are warm-started along the scan. Then bounded Brent in the best point's bracket,
    warm-started from the best scan point; the best program is re-solved with verification.
    """
    low, high = bounds
    evaluated = {}

    def error_at(x, warm):
        if x not in evaluated:
            program = planner.plan(request_at(x), params, warm_start=warm, verify=False)
            converged = program.solver.converged
            evaluated[x] = (scaling_error(program, reference).error if converged else _PENALTY,
                            program)
        return evaluated[x][0]

    def feasible():
        return sorted(x for x, (_, program) in evaluated.items() if program.solver.converged)

    def next_point(x, direction):
        proposal = step(x, direction)
        known = feasible()
        if direction < 0 and len(known) > 1:
            limit = _secant_limit([(p, evaluated[p][1].cost) for p in reversed(known[:2])])
            proposal = max(proposal, limit + _APPROACH * (x - limit))
        return min(max(proposal, low), high)

    def scan(x, direction):
        """Scan from x (evaluated and feasible) until the error rises; returns the first point
        below the scan not known to be feasible (None when scanning up)."""
        while True:
            others = [error for y, (error, _) in evaluated.items() if y != x]
            if others and evaluated[x][0] > min(others):
                return None
            proposal = next_point(x, direction)
            if abs(proposal - x) < xatol:
                return proposal if direction < 0 else None
            error_at(proposal, evaluated[x][1])
            if not evaluated[proposal][1].solver.converged:
                return proposal if direction < 0 else None
            x = proposal

    x, warm = start, warm_start
    while error_at(x, warm) == _PENALTY and x < high:
        warm, x = None, next_point(x, +1)
    if not evaluated[x][1].solver.converged:
        raise InvalidInputError(f"no feasible movement up to the bound: {evaluated[x][1].message}")
    above = next_point(x, +1)
    if above > x:
        error_at(above, evaluated[x][1])
    frontier = scan(x, -1)
    best = min(feasible(), key=lambda y: evaluated[y][0])
    if best > x:
        scan(best, +1)
    points = feasible()
    index = min(range(len(points)), key=lambda i: evaluated[points[i]][0])
    lower = points[index - 1] if index > 0 else (
        points[index] if frontier is None else frontier)
    upper = points[index + 1] if index + 1 < len(points) else points[index]
    if upper - lower > xatol:
        best = evaluated[points[index]][1]
        minimize_scalar(lambda value: error_at(value, best), bounds=(lower, upper),
                        method="bounded", options={"xatol": xatol})
    value = min(feasible(), key=lambda y: evaluated[y][0])
    best = evaluated[value][1]
    program = planner.plan(best.request, params, warm_start=best)
    return ScaledMovement(program, scaling_error(program, reference), len(evaluated) + 1,
                          [(float(y), error) for y, (error, _) in evaluated.items()])


def scaled_duration(planner, p0, pf, p_h, params=ModelParameters(), bounds=(0.05, 2.0),
                    xatol=0.01, warm_start=None):
    """The t_f within ``bounds`` [s] whose normalised velocity best superimposes on the
    reference, for P0 -> Pf [rad] at pulse height ``p_h`` (Sect. 4.4, Fig. 7), to ``xatol`` [s].

    The scan starts at the duration of ``warm_start`` (a neighbouring movement's program, which
    also seeds the first solve), else at t_ref / sqrt(P_h) (the time a constant acceleration
    proportional to P_h needs for the reference distance), and steps by factors of 0.8 (see
    :func:`_tune`). Returns a :class:`ScaledMovement`.
    """
    request, reference = _scaling_inputs(
        planner, MovementRequest(p0, pf, p_h, REFERENCE.duration), params)
    guess = (warm_start.request.duration if warm_start is not None
             else REFERENCE.duration / math.sqrt(request.p_h))
    start = min(max(guess, bounds[0]), bounds[1])
    return _tune(planner, lambda t: MovementRequest(request.p0, request.pf, request.p_h, t),
                 start, bounds, lambda t, direction: t * _SCAN_RATIO ** -direction, xatol,
                 reference, params, warm_start)


def scaled_pulse_height(planner, p0, pf, duration, params=ModelParameters(), bounds=(0.05, 1.0),
                        xatol=0.01, warm_start=None):
    """The P_h within ``bounds`` whose normalised velocity best superimposes on the reference,
    for P0 -> Pf [rad] in ``duration`` [s] (Sect. 4.4, Fig. 6), to ``xatol``.

    The scan starts at the pulse height of ``warm_start`` (a neighbouring movement's program,
    which also seeds the first solve), else at (t_ref / t_f)^2 (the inverse of
    :func:`scaled_duration`'s guess), and steps by 0.1 (see :func:`_tune`).
    Returns a :class:`ScaledMovement`.
    """
    request, reference = _scaling_inputs(planner, MovementRequest(p0, pf, 1.0, duration), params)
    guess = (warm_start.request.p_h if warm_start is not None
             else (REFERENCE.duration / request.duration) ** 2)
    start = min(max(guess, bounds[0]), bounds[1])
    return _tune(planner, lambda p_h: MovementRequest(request.p0, request.pf, p_h, request.duration),
                 start, bounds, lambda p_h, direction: p_h + direction * _PULSE_HEIGHT_STEP, xatol,
                 reference, params, warm_start)
