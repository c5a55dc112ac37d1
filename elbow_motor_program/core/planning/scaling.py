"""Velocity scaling (eqs. 16-17 of the paper, Sect. 4.4): the measure, the reference movement and
the searches for velocity-scaled durations and pulse heights (used by the service for duration = 0).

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
``align=False`` gives the literal eqs. (16)-(17) with s = 0, the measure the paper uses; the
searches below take ``align`` too (the service keeps the shifted measure).

Searches. Feasibility is monotone in t_f and in P_h (a longer program can first wait at rest; a
larger P_h only relaxes (11)), and J grows without bound at the feasibility limit, so 1/J falls
to zero there: a secant on (x, 1/J) predicts the limit from feasible solves, which spares most
of the slow infeasible solves (0.3-1 s each, against 20-60 ms for a feasible one).
Scaled movements are found by a warm-started scan from a physical guess (or from a neighbouring
movement's value), in both directions until the error rises, followed by a bounded Brent
minimisation (scipy ``minimize_scalar``) in the bracket of the best scan point. A scan is needed
because the error is flat and slightly rugged: neighbouring warm starts can land in local optima
whose J differ by < 0.2 % but whose error differs by up to 0.002.
"""

from collections import OrderedDict
from dataclasses import dataclass, field
import math
import threading

import numpy as np
from scipy.optimize import minimize_scalar

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.program import MotorProgram
from elbow_motor_program.core.planning.request import MovementRequest

#: The reference movement of eqs. (16)-(17): Fig. 2, 36 deg at P_h = 1 in 0.22 s.
REFERENCE = MovementRequest(p0=math.radians(80.0), pf=math.radians(116.0), p_h=1.0, duration=0.22)


_GRID_POINTS = 2001       # samples of the common normalised time grid


_SHIFT_RANGE = 0.25       # search the time shift within +-0.25 t_ref of peak alignment


_PENALTY = 10.0           # scaling error reported for an infeasible point (errors are < 2)


_SCAN_RATIO = 0.8         # geometric duration scan: each point 0.8 times the previous


_PULSE_HEIGHT_STEP = 0.1  # uniform pulse-height scan from the upper bound down


_APPROACH = 0.25          # a scan step goes at most 3/4 of the way to the predicted limit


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


def velocity_difference(program, reference, low, high):
    """The common normalised time grid for shifts in [low, high] and the function giving the
    difference V'(t' + s) - V_ref(t') on it for a shift s."""
    t, v = normalised_velocity(program, reference)
    t_ref, v_ref = reference.t, velocity(reference)
    grid = np.linspace(min(0.0, t[0] - high), max(t_ref[-1], t[-1] - low), _GRID_POINTS)
    reference_on_grid = np.interp(grid, t_ref, v_ref, left=0.0, right=0.0)
    return grid, lambda shift: np.interp(grid + shift, t, v, left=0.0, right=0.0) - reference_on_grid


def relative_rms(grid, difference, reference):
    return math.sqrt(np.trapezoid(difference ** 2, grid) / reference.t[-1]) / peak_velocity(reference)


def scaling_error(program, reference, align=True):
    """The :class:`ScalingFit` of ``program`` against ``reference`` (shift optimised if ``align``)."""
    if not align:
        grid, difference = velocity_difference(program, reference, 0.0, 0.0)
        return ScalingFit(relative_rms(grid, difference(0.0), reference), 0.0)
    t, v = normalised_velocity(program, reference)
    centre = t[np.argmax(v)] - reference.t[np.argmax(velocity(reference))]
    low = centre - _SHIFT_RANGE * reference.t[-1]
    high = centre + _SHIFT_RANGE * reference.t[-1]
    grid, difference = velocity_difference(program, reference, low, high)
    best = minimize_scalar(lambda shift: relative_rms(grid, difference(shift), reference),
                           bounds=(low, high), method="bounded",
                           options={"xatol": 1e-5 * reference.t[-1]})
    return ScalingFit(float(best.fun), float(best.x))


#: How many reference programs :func:`reference_movement` keeps per process (least recently
#: used first out): a long-running service that is asked about many parameter sets stays bounded.
REFERENCE_CACHE_SIZE = 8


_references = OrderedDict()   # (intervals, ModelParameters) -> MotorProgram, successful or not


_references_lock = threading.Lock()


def reference_request(coactivation_ends="rest"):
    """:data:`REFERENCE` with the boundary co-activation ``coactivation_ends``."""
    return MovementRequest(REFERENCE.p0, REFERENCE.pf, REFERENCE.p_h, REFERENCE.duration,
                           coactivation_ends)


def _reference_program(planner, params, coactivation_ends="rest"):
    """The :data:`REFERENCE` program for ``params`` on ``planner``'s grid, from the LRU cache
    (a failed solve is cached too: it is deterministic, and an infeasible solve is the slow one)."""
    key = (planner.intervals, params, coactivation_ends, getattr(planner, "options", None))
    with _references_lock:
        if key in _references:
            _references.move_to_end(key)
            return _references[key]
    program = planner.plan(reference_request(coactivation_ends), params)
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


def reference_movement(planner, params=ModelParameters(), coactivation_ends="rest"):
    """The :data:`REFERENCE` program on ``planner``'s grid with ``params`` and the boundary
    co-activation ``coactivation_ends`` (the last :data:`REFERENCE_CACHE_SIZE` are cached per
    process).

    Raises InvalidInputError (and no other error) if the reference cannot be planned with
    ``params``, e.g. because 36 deg in 0.22 s is infeasible (c_rest = 0.05, inertia = 0.2):
    velocity scaling is then unavailable, but explicit durations still work.
    """
    program = _reference_program(planner, params, coactivation_ends)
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


def secant_limit(points):
    """Where 1/J reaches zero, by the secant through the last two of the feasible (x, J)
    ``points`` (x decreasing)."""
    (x1, j1), (x2, j2) = points[-2:]
    slope = (1.0 / j1 - 1.0 / j2) / (x1 - x2)
    return x2 - (1.0 / j2) / slope if slope > 0 else -math.inf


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
    return request, reference_movement(planner, params, request.coactivation_ends)


def _tune(planner, request_at, start, bounds, step, xatol, reference, params, warm_start,
          align=True):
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
            evaluated[x] = (scaling_error(program, reference, align).error if converged
                            else _PENALTY, program)
        return evaluated[x][0]

    def feasible():
        return sorted(x for x, (_, program) in evaluated.items() if program.solver.converged)

    def next_point(x, direction):
        proposal = step(x, direction)
        known = feasible()
        if direction < 0 and len(known) > 1:
            limit = secant_limit([(p, evaluated[p][1].cost) for p in reversed(known[:2])])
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
    return ScaledMovement(program, scaling_error(program, reference, align), len(evaluated) + 1,
                          [(float(y), error) for y, (error, _) in evaluated.items()])


def scaled_duration(planner, p0, pf, p_h, params=ModelParameters(), bounds=(0.05, 2.0),
                    xatol=0.01, warm_start=None, coactivation_ends="rest", align=True):
    """The t_f within ``bounds`` [s] whose normalised velocity best superimposes on the
    reference, for P0 -> Pf [rad] at pulse height ``p_h`` (Sect. 4.4, Fig. 7), to ``xatol`` [s];
    both planned with ``coactivation_ends``, the error shifted (``align``) or literal.

    The scan starts at the duration of ``warm_start`` (a neighbouring movement's program, which
    also seeds the first solve), else at t_ref / sqrt(P_h) (the time a constant acceleration
    proportional to P_h needs for the reference distance), and steps by factors of 0.8 (see
    :func:`_tune`). Returns a :class:`ScaledMovement`.
    """
    request, reference = _scaling_inputs(
        planner, MovementRequest(p0, pf, p_h, REFERENCE.duration, coactivation_ends), params)
    guess = (warm_start.request.duration if warm_start is not None
             else REFERENCE.duration / math.sqrt(request.p_h))
    start = min(max(guess, bounds[0]), bounds[1])
    return _tune(planner, lambda t: MovementRequest(request.p0, request.pf, request.p_h, t,
                                                    request.coactivation_ends),
                 start, bounds, lambda t, direction: t * _SCAN_RATIO ** -direction, xatol,
                 reference, params, warm_start, align)


def scaled_pulse_height(planner, p0, pf, duration, params=ModelParameters(), bounds=(0.05, 1.0),
                        xatol=0.01, warm_start=None, coactivation_ends="rest", align=True):
    """The P_h within ``bounds`` whose normalised velocity best superimposes on the reference,
    for P0 -> Pf [rad] in ``duration`` [s] (Sect. 4.4, Fig. 6), to ``xatol``; both planned with
    ``coactivation_ends``, the error shifted (``align``) or literal.

    The scan starts at the pulse height of ``warm_start`` (a neighbouring movement's program,
    which also seeds the first solve), else at (t_ref / t_f)^2 (the inverse of
    :func:`scaled_duration`'s guess), and steps by 0.1 (see :func:`_tune`).
    Returns a :class:`ScaledMovement`.
    """
    request, reference = _scaling_inputs(
        planner, MovementRequest(p0, pf, 1.0, duration, coactivation_ends), params)
    end = request.end_coactivations(params)[1]
    if request.coactivation_ends != "rest" and end is not None:  # c(t_f) <= P_h (eq. (7))
        bounds = (max(bounds[0], end), bounds[1])
    guess = (warm_start.request.p_h if warm_start is not None
             else (REFERENCE.duration / request.duration) ** 2)
    start = min(max(guess, bounds[0]), bounds[1])
    return _tune(planner, lambda p_h: MovementRequest(request.p0, request.pf, p_h, request.duration,
                                                      request.coactivation_ends),
                 start, bounds, lambda p_h, direction: p_h + direction * _PULSE_HEIGHT_STEP, xatol,
                 reference, params, warm_start, align)

