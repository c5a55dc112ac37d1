"""The one planning entry point, shared by the service node and the CLI.

``plan(request)`` plans a :class:`~elbow_motor_program.core.planning.ocp.MovementRequest`; a request
whose ``duration`` is None has it chosen by velocity scaling (Sect. 4.4,
:func:`~elbow_motor_program.core.planning.scaling.scaled_duration`). Planners are built once per
(grid, solver options) and kept in a bounded LRU cache (:func:`planner_for`).
"""

import dataclasses
import functools

from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.ocp import MotorProgramPlanner
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.scaling import scaled_duration

DEFAULT_INTERVALS = 100
#: Planners (NLP and solvers) kept per process, least recently used first out.
PLANNER_CACHE_SIZE = 4


@functools.lru_cache(maxsize=PLANNER_CACHE_SIZE)
def planner_for(intervals=DEFAULT_INTERVALS, options=SolverOptions()):
    """The planner of this grid and these solver options (built on first use, then cached)."""
    return MotorProgramPlanner(intervals, options)


def plan(request, params=ModelParameters(), planner=None, warm_start=None):
    """A :class:`~elbow_motor_program.core.planning.ocp.MotorProgram` for ``request`` (never raises on
    a failed solve, only InvalidInputError on bad input). ``duration = None``: chosen by velocity
    scaling, the program's message says so. ``planner``: default :func:`planner_for` ()."""
    planner = planner or planner_for()
    if request.duration is not None:
        return planner.plan(request, params, warm_start=warm_start)
    request = request.validated(params, auto_duration=True)
    scaled = scaled_duration(planner, request.p0, request.pf, request.p_h, params,
                             warm_start=warm_start, coactivation_ends=request.coactivation_ends)
    program = scaled.program
    if request.initial_state is not None and program.success:
        # the duration of the movement from rest at the initial theta, planned from the state
        program = planner.plan(dataclasses.replace(request, duration=program.request.duration),
                               params, warm_start=program)
    program.message += (f" Duration {program.request.duration:.3f} s chosen by velocity scaling"
                        f" (scaling error {scaled.fit.error:.4f}, {scaled.solves} solves"
                        f"{', from rest at the initial theta' if request.initial_state else ''}).")
    return program
