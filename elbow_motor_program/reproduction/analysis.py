"""The paper toolkit: features of a movement (pulses, bursts, phases), sweeps, parallel runners and
the feasibility limit in t_f. The velocity-scaling measure lives in
:mod:`elbow_motor_program.core.planning.scaling`.

Parallel sweeps. :class:`ParallelRunner` keeps worker processes (default 2: both cores), each
with its own planner per grid; a sweep is cut into one contiguous chunk per worker and every
worker warm-starts along its chunk (any task can be chained the same way). With ``client`` (a
``dask.distributed`` Client) the same runner submits to a Dask cluster instead, the engine the
program library is built on (elbow_motor_program.library); the reproduction keeps its process
pool (measured: no faster on 2 local cores, see the README's Speed section).
"""

from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, fields, replace
import math
import multiprocessing
import threading

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.ocp import MotorProgramPlanner
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.program import MotorProgram
from elbow_motor_program.core.planning.request import MAX_DURATION, MovementRequest
from elbow_motor_program.core.planning.scaling import (normalised_velocity, relative_rms, secant_limit,
                                                       velocity, velocity_difference)

#: Sweepable names besides the MovementRequest fields and the ModelParameters fields.
SWEEP_ALIASES = ("amplitude", "ri_gain")


def phase_errors(program, reference, fit):
    """The scaling error of ``fit`` split at the reference's peak into its acceleration and
    deceleration parts (RMS over t_ref as in :func:`scaling_error`; their squares add up to
    the grid's accuracy)."""
    grid, difference = velocity_difference(program, reference, fit.shift, fit.shift)
    peak_time = reference.t[np.argmax(velocity(reference))]
    rising = grid <= peak_time
    delta = difference(fit.shift)
    return (relative_rms(grid, np.where(rising, delta, 0.0), reference),
            relative_rms(grid, np.where(rising, 0.0, delta), reference))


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


#: N(t) below this counts as the quiet start (N at its lower bound 0 of (11)) [-].
QUIET_LEVEL = 1e-3

#: The initial rate of acceleration is read this long after the first pulse starts [s]: about
#: one excitation time constant tau_N (29 ms), while the first agonist burst builds up.
INITIAL_DELAY = 0.03


def quiet_start(program):
    """How long N(t) stays at 0 from t = 0 [s] (the program waits before its first pulse)."""
    active = np.flatnonzero(program.N[:-1] > QUIET_LEVEL)
    return float(program.t[active[0]]) if len(active) else float(program.t[-1])


def initial_acceleration(program, delay=INITIAL_DELAY):
    """The initial rate of acceleration: the joint acceleration along the movement direction
    ``delay`` after the first excitation pulse starts [rad/s^2] (interpolated on the grid)."""
    acceleration = np.gradient(velocity(program), program.t)
    return float(np.interp(quiet_start(program) + delay, program.t, acceleration))


def stiffness_against_beta_rate(program):
    """Spearman's rank correlation, over the intervals between the first and the last pulse's
    edges, of |beta_dot| and the joint stiffness sigma (interval means): negative where
    stiffness is low while beta varies fast (Sect. 5)."""
    sigma = 0.5 * (program.sigma[:-1] + program.sigma[1:])
    rate = np.abs(program.beta_dot)
    start = int(np.searchsorted(program.t, quiet_start(program)))
    ranks = [np.argsort(np.argsort(v[start:])) for v in (rate, sigma)]
    return float(np.corrcoef(*ranks)[0, 1])


def rising_slope(program, reference):
    """Slope of the rising edge of the normalised velocity V' (eqs. 16-17), from 10 % to 90 %
    of its peak, divided by the reference's [-]: below 1 a flatter edge (rotated
    counterclockwise about the reference's)."""
    def crossing(t, v, level):
        i = int(np.argmax(v > level))  # first sample above the level (i >= 1 for a rest start)
        return t[i - 1] + (level - v[i - 1]) * (t[i] - t[i - 1]) / (v[i] - v[i - 1])

    def slope(t, v):
        peak = v.max()
        return 0.8 * peak / (crossing(t, v, 0.9 * peak) - crossing(t, v, 0.1 * peak))

    return slope(*normalised_velocity(program, reference)) / slope(
        reference.t, velocity(reference))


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


def varied(request, params, name, value):
    """(request, params) with ``name`` set to ``value``: a MovementRequest field (p0, pf, p_h,
    duration [SI]), ``amplitude`` (pf = p0 + value [rad]), ``ri_gain`` (r_f = r_e = value
    [1/rad]) or any ModelParameters field."""
    if name == "amplitude":
        return replace(request, pf=request.p0 + value), params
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


_worker_planners = threading.local()  # per worker thread (Dask workers may be threads)


def _in_worker(grid, task, arguments):
    """In a worker: ``task(planner, **arguments)`` on this thread's planner for ``grid``
    (intervals, or (intervals, SolverOptions); built on first use); returns the result and the
    number of solves it took."""
    planners = _worker_planners.__dict__.setdefault("by_grid", {})
    if grid not in planners:
        intervals, options = grid if isinstance(grid, tuple) else (grid, SolverOptions())
        planners[grid] = _CountingPlanner(intervals, options)
    planner = planners[grid]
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
    """Worker processes (default 2, both cores), each with its own planner per grid; with
    ``workers=0`` every task runs in this process when submitted (inside a Dask task).

    Workers are spawned (not forked, so a caller with ROS or IPOPT threads is safe) and keep
    their planners between calls; ``solves`` counts the solves of every collected result.
    Use as a context manager.
    """

    def __init__(self, workers=2, intervals=100, client=None):
        self.intervals = int(intervals)
        self.solves = 0
        self._client = client
        self._pool = None
        if client is not None:  # a dask.distributed Client: its worker threads are the workers
            self.workers = sum(client.nthreads().values())
        else:
            self.workers = int(workers)
            if self.workers > 0:  # 0: in this process, each task when submitted (a Dask task)
                self._pool = ProcessPoolExecutor(self.workers,
                                                 mp_context=multiprocessing.get_context("spawn"))

    def _submit(self, *arguments):
        if self._client is not None:
            return self._client.submit(*arguments, pure=False)
        if self._pool is None:
            done = Future()
            done.set_result(arguments[0](*arguments[1:]))
            return done
        return self._pool.submit(*arguments)

    def submit(self, task, intervals=None, options=None, **kwargs):
        """Run ``task(planner, **kwargs)`` in a worker (on ``intervals``, default the runner's;
        a planner with solver ``options``, e.g. another criterion, if given)."""
        grid = intervals or self.intervals
        return Pending(self, [self._submit(
            _in_worker, grid if options is None else (grid, options), task, kwargs)], single=True)

    def submit_chains(self, task, items, count=None, **common):
        """:func:`run_chain` over ``items``, cut into ``count`` (default: one per worker)
        contiguous chunks, each a warm-started chain in a worker."""
        return Pending(self, [self._submit(_in_worker, self.intervals, run_chain,
                                           dict(common, task=task, items=chunk))
                              for chunk in chunks(items, count or max(self.workers, 1))],
                       single=False)

    def sweep(self, request, name, values, params=ModelParameters(), verify=True):
        """:func:`sweep` on every worker; returns the MotorPrograms in value order."""
        return self.submit_chains(plan_varied, [{"value": v} for v in values], request=request,
                                  name=name, params=params, verify=verify).result()

    def close(self):
        if self._pool is not None:  # a Dask client belongs to its caller
            self._pool.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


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


def shortest_duration(planner, p0, pf, p_h, params=ModelParameters(), start=0.5,
                      tolerance=1e-3, max_solves=40, coactivation_ends="rest"):
    """The shortest feasible t_f for P0 -> Pf [rad] at pulse height ``p_h``, to ``tolerance`` [s]
    (boundary co-activation ``coactivation_ends``, see :class:`MovementRequest`).

    Until a duration is shown infeasible, each trial goes halfway from the shortest feasible
    duration to the limit predicted by the secant on 1/J; then safeguarded secant steps
    (bisection when the secant leaves the inner 80 % of the bracket). Every trial is
    warm-started from the shortest feasible program so far. Returns a
    :class:`ShortestDuration`.
    """
    def solve(duration, warm):
        return planner.plan(MovementRequest(p0, pf, p_h, duration, coactivation_ends), params,
                            warm_start=warm, verify=False)

    high, solves = start, 1
    best = solve(high, None)
    while not best.solver.converged:
        if high >= MAX_DURATION:
            raise InvalidInputError(f"no feasible duration up to {MAX_DURATION:g} s: {best.message}")
        high, solves = min(2.0 * high, MAX_DURATION), solves + 1
        best = solve(high, None)
    points, low = [(high, best.cost)], 0.0
    while high - low > tolerance and solves < max_solves:
        predicted = secant_limit(points) if len(points) > 1 else 0.0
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

