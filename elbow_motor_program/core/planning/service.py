"""The one path every caller plans through: the ``~/plan`` service, the ``~/execute`` action
(first plans, replans, stops), the CLI and the program-library build.

:class:`PlanningService` answers a :class:`~elbow_motor_program.core.planning.request.MovementRequest`
in this order: a program library's exact entry (shifted and mirrored, re-verified; no solve) ->
a warm start (the library's nearest entry, or one the caller gives) -> a solve, in this process
or in a pool of solver processes -> the independent verification (inside every solve). A request
whose ``duration`` is None has it chosen by velocity scaling (Sect. 4.4,
:func:`~elbow_motor_program.core.planning.scaling.scaled_duration`).

Planners (NLP and solvers, about 0.3 s to build) are kept in one cache per process
(:func:`planner_for`, bounded LRU); each has a lock, since one solver instance must not be
called from two threads at once (solving separate instances in parallel is fine, and the pool's
processes are what runs solves in parallel).
"""

from collections import OrderedDict
from dataclasses import dataclass, replace
import threading

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.ocp import MAX_INTERVALS, MIN_INTERVALS, MotorProgramPlanner
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.scaling import scaled_duration

DEFAULT_INTERVALS = 100
#: Planners (NLP and solvers) kept per process, least recently used first out.
PLANNER_CACHE_SIZE = 6
#: Where an answer came from (the service response's ``source``).
SOURCES = ("library", "library_warm_start", "solve")

_cache = OrderedDict()  # (intervals, options) -> (planner, lock)
_cache_lock = threading.Lock()


def planner_entry(intervals=DEFAULT_INTERVALS, options=SolverOptions()):
    """(planner, its lock) of this grid and these solver options, built on first use."""
    key = (int(check_range("intervals", intervals, MIN_INTERVALS, MAX_INTERVALS)), options)
    with _cache_lock:
        if key in _cache:
            _cache.move_to_end(key)
            return _cache[key]
    entry = (MotorProgramPlanner(*key), threading.Lock())  # built outside the cache lock
    with _cache_lock:
        entry = _cache.setdefault(key, entry)
        _cache.move_to_end(key)
        while len(_cache) > PLANNER_CACHE_SIZE:
            _cache.popitem(last=False)
    return entry


def planner_for(intervals=DEFAULT_INTERVALS, options=SolverOptions()):
    """The planner of this grid and these solver options (from :func:`planner_entry`'s cache;
    call it from one thread at a time, or plan through :func:`plan`)."""
    return planner_entry(intervals, options)[0]


def plan(request, params=ModelParameters(), intervals=DEFAULT_INTERVALS, options=SolverOptions(),
         warm_start=None, planner=None):
    """A :class:`~elbow_motor_program.core.planning.program.MotorProgram` for ``request``, solved
    in this process on the cached planner of (``intervals``, ``options``) or on ``planner``
    (never raises on a failed solve, only InvalidInputError on bad input). ``duration = None``:
    chosen by velocity scaling, the program's message says so."""
    if planner is None:
        planner, lock = planner_entry(intervals, options)
    else:
        lock = threading.Lock()
    with lock:
        return _solve(planner, request, params, warm_start)


def _solve(planner, request, params, warm_start):
    if warm_start is not None and warm_start.intervals != planner.intervals:
        warm_start = None
    if request.duration is not None:
        return planner.plan(request, params, warm_start=warm_start)
    request = request.validated(params, auto_duration=True)
    scaled = scaled_duration(planner, request.p0, request.pf, request.p_h, params,
                             warm_start=warm_start, coactivation_ends=request.coactivation_ends)
    program = scaled.program
    if request.initial_state is not None and program.success:
        # the duration of the movement from rest at the initial theta, planned from the state
        program = planner.plan(replace(request, duration=program.request.duration), params,
                               warm_start=program)
    program.message += (f" Duration {program.request.duration:.3f} s chosen by velocity scaling"
                        f" (scaling error {scaled.fit.error:.4f}, {scaled.solves} solves"
                        f"{', from rest at the initial theta' if request.initial_state else ''}).")
    return program


@dataclass
class Answer:
    """A planned program and where it came from (one of :data:`SOURCES`)."""

    program: object
    source: str


class PlanningService:
    """Answers requests: library -> warm start -> solve (here or in ``pool``) -> verification.

    ``library``: a :class:`~elbow_motor_program.core.planning.library.ProgramLibrary` or None;
    ``pool``: a :class:`~elbow_motor_program.core.planning.pool.SolverPool` or None (solve in
    this process); ``warm_start_last``: warm-start a solve from the last successful program of
    its grid (faster for neighbouring requests; off: every answer is reproducible)."""

    def __init__(self, library=None, pool=None, warm_start_last=False):
        self.library, self.pool, self.warm_start_last = library, pool, warm_start_last
        self._last = {}  # intervals -> last successful program

    def plan(self, request, params=ModelParameters(), intervals=DEFAULT_INTERVALS,
             options=SolverOptions(), warm_start=None, use_library=True):
        """The :class:`Answer` for ``request`` (InvalidInputError on bad input)."""
        answered = None
        if use_library and request.initial_state is None and warm_start is None:
            answered = self._from_library(request, params, intervals, options)
            if answered is not None and answered[2]:
                return Answer(answered[0], answered[1])
        warm = answered[0] if answered is not None else warm_start
        if warm is None and self.warm_start_last:
            warm = self._last.get(intervals)
        if warm is not None and warm.intervals != intervals:
            warm = None
        if self.pool is not None:
            program = self.pool.plan(request, params, intervals, options, warm)
        else:
            program = plan(request, params, intervals, options, warm)
        if program.success:
            self._last[intervals] = program
        return Answer(program, "library_warm_start" if answered is not None else "solve")

    def _from_library(self, request, params, intervals, options):
        """(program, source, final): an exact library answer (source "library") or a
        velocity-scaled one (final), or the nearest entry as a warm start (not final); None
        without a library, with other parameters or grid, or nothing near."""
        library = self.library
        if library is None or params != library.params or intervals != library.intervals:
            return None
        request = request.validated(params, auto_duration=True)
        if request.final_window is not None or request.excursion_window is not None:
            return None
        if request.duration is None:
            if request.pf == request.p0:
                return None
            planner, lock = planner_entry(intervals, options)
            with lock:
                scaled = library.scaled(planner, request)
            if scaled is None:
                nearest = library.nearest(request)
                if nearest is None:
                    return None
                entry = library.entry_program(nearest, replace(
                    request, duration=float(library.durations[nearest[2]])), exact=False,
                    verify=False)
                return entry, "library_warm_start", False
            program, error, solves, compared = scaled
            program.message += (f" Duration {program.request.duration:.3f} s chosen by velocity "
                                f"scaling over {compared} library entries (scaling error "
                                f"{error:.4f}, {solves} solves).")
            return program, "library" if solves == 0 else "library_warm_start", True
        answer = library.answer(request)
        if answer is None:
            return None
        if answer.kind == "library":
            return answer.program, "library", True
        return answer.warm_start, "library_warm_start", False

    def close(self):
        if self.pool is not None:
            self.pool.close()


def check_intervals(value, name="intervals"):
    """``value`` as a grid size in [MIN_INTERVALS, MAX_INTERVALS]; InvalidInputError otherwise."""
    if isinstance(value, bool) or int(value) != value:
        raise InvalidInputError(f"{name} = {value!r} is not a whole number")
    return int(check_range(name, value, MIN_INTERVALS, MAX_INTERVALS))
