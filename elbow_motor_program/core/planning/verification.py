"""Independent check of a planned program: re-simulate it with another, error-controlled
integrator.

The planner integrates with one fixed RK4 step per interval. The default check here
(``method="dopri"``) integrates the same equations with Dormand-Prince 5(4) steps of its own,
beta linear and N constant on each interval, compiled once per grid as a CasADi function
(``mapaccum`` over the intervals): the number of sub-steps per interval is doubled, starting at
:data:`START_SUBSTEPS`, until two successive results agree to :data:`DOPRI_ATOL` (in theta and
every other state), so the error is controlled, not assumed. A coarse grid or a defect the
solver left shows up as a difference between the planned and the re-simulated theta(t).
``method="scipy"`` is the former reference: scipy's ``solve_ivp`` (adaptive DOP853, rtol 1e-9,
atol 1e-11) interval by interval, about 15-25 ms for 100 intervals instead of about 1 ms.
"""

from dataclasses import dataclass, field
import functools
import math

import casadi
import numpy as np
from scipy.integrate import solve_ivp

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.model.parameters import ModelParameters, symbolic_parameters


@dataclass
class Verification:
    """Result of re-simulating a program with an independent, error-controlled integrator."""

    final_error_deg: float
    max_deviation_deg: float
    method: str
    theta: np.ndarray = field(repr=False, default=None)


RTOL = 1e-9
ATOL = 1e-11
METHOD = "DOP853"

START_SUBSTEPS = 4
MAX_SUBSTEPS = 1024
#: Agreement [state units, rad for theta] of two successive sub-step counts that ends the
#: refinement; far below the planner's 0.5 deg verdict (8.7e-3 rad).
DOPRI_ATOL = 1e-8

# Dormand-Prince 5(4) tableau (Hairer, Norsett, Wanner, Solving ODEs I, Table 5.2); the
# 5th-order weights advance the solution.
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)


@functools.lru_cache(maxsize=32)
def _dopri_simulator(intervals, substeps):
    """CasADi function (x0, controls 3 x N [beta_k, beta_dot, N], [h, model]) -> 6 x N states."""
    x, control = casadi.SX.sym("x", 6), casadi.SX.sym("control", 3)
    h = casadi.SX.sym("h")
    parameter_vector = casadi.SX.sym("model", len(ModelParameters.names()))
    p = symbolic_parameters(parameter_vector)
    u = control[1:]
    # beta is commanded, not integrated: it restarts from beta_k on every interval (no drift)
    y = casadi.vertcat(x[0], x[1], control[0], x[3], x[4], x[5])
    dt = h / substeps
    for _ in range(substeps):
        stages = []
        for row in _A:
            stage = y + dt * sum((a * k for a, k in zip(row, stages)), casadi.SX.zeros(6))
            stages.append(model.state_derivative(stage, u, p))
        y = y + dt * sum((b * k for b, k in zip(_B, stages)), casadi.SX.zeros(6))
    step = casadi.Function("dopri_interval", [x, control, casadi.vertcat(h, parameter_vector)], [y])
    return step.mapaccum(intervals)


def warm_up_verification(intervals):
    """Build the compiled simulators a typical check of this grid uses (about 60 ms, once)."""
    with model.BUILD_LOCK:
        _dopri_simulator(intervals, START_SUBSTEPS)
        _dopri_simulator(intervals, 2 * START_SUBSTEPS)


def simulate_dopri(t, beta, excitation, params, initial_state):
    """Integrate under piecewise-linear beta and piecewise-constant N with step doubling.

    Returns (6 x K states at ``t``, sub-steps per interval used). Requires a uniform grid.
    """
    steps = np.diff(t)
    if not np.allclose(steps, steps[0], rtol=1e-9, atol=0.0):
        raise ValueError("the compiled verification needs a uniform time grid")
    n = len(t) - 1
    controls = np.vstack([beta[:-1], np.diff(beta) / steps, excitation[:-1]])
    arguments = np.concatenate([[steps[0]], params.as_vector()])
    start = np.asarray(initial_state, dtype=float)
    substeps, previous = START_SUBSTEPS, None
    while True:
        with model.BUILD_LOCK:  # a cache miss builds a CasADi function
            simulator = _dopri_simulator(n, substeps)
        states = np.asarray(simulator(start, controls, arguments))
        if not np.isfinite(states).all():
            raise RuntimeError("the re-simulation is not finite")
        if previous is not None and np.max(np.abs(states - previous)) <= DOPRI_ATOL:
            break
        if substeps >= MAX_SUBSTEPS:
            raise RuntimeError(f"the verification did not reach {DOPRI_ATOL:g} with "
                               f"{substeps} sub-steps per interval")
        substeps, previous = 2 * substeps, states
    return np.hstack([start.reshape(6, 1), states]), substeps


def simulate_commands(t, beta, excitation, params, initial_state):
    """Integrate the model under piecewise-linear beta and piecewise-constant N with scipy.

    Returns the 6 x K planner-state trajectory at the samples ``t``.
    """
    states = np.empty((6, len(t)))
    states[:, 0] = initial_state
    x = np.asarray(initial_state, dtype=float)
    slopes = np.diff(beta) / np.diff(t)
    for k in range(len(t) - 1):
        control = (slopes[k], excitation[k])
        x = x.copy()
        x[2] = beta[k]  # beta is commanded, not integrated: no drift across intervals
        solution = solve_ivp(lambda _, y, control=control: model.state_derivative(y, control, params),
                             (t[k], t[k + 1]), x, method=METHOD, rtol=RTOL, atol=ATOL)
        if not solution.success:
            raise RuntimeError(f"solve_ivp failed on interval {k}: {solution.message}")
        x = solution.y[:, -1]
        states[:, k + 1] = x
    return states


METHODS = ("dopri", "scipy")


def resimulate(program, method="dopri"):
    """Re-simulate ``program`` from its start state and compare with its planned theta: the
    request's initial state, or rest at P0 with the program's initial co-activation c(0)
    (c_rest, or the value a request with ``coactivation_ends = "free_equal"`` left to the
    optimisation)."""
    start = program.request.start_state(program.parameters)
    if program.request.initial_state is None:
        start[3:] = 0.5 * program.c[0], 0.5 * program.c[0], program.c[0]
    if method == "dopri":
        try:
            states, substeps = simulate_dopri(program.t, program.beta, program.N,
                                              program.parameters, start)
        except RuntimeError as error:  # a diverging or non-finite re-simulation: a verdict
            return Verification(math.inf, math.inf, f"compiled Dormand-Prince 5(4): {error}")
        if not np.isfinite(states).all():
            return Verification(math.inf, math.inf,
                                "compiled Dormand-Prince 5(4): the re-simulation is not finite")
        description = (f"compiled Dormand-Prince 5(4), {substeps} sub-steps per interval "
                       f"(step doubling to {DOPRI_ATOL:g})")
    elif method == "scipy":
        states = simulate_commands(program.t, program.beta, program.N, program.parameters, start)
        description = f"scipy solve_ivp {METHOD}, rtol={RTOL:g}, atol={ATOL:g}, per interval"
    else:
        raise ValueError(f"method = {method!r} is not one of {', '.join(map(repr, METHODS))}")
    theta = states[0]
    # a planned stop ends where it chose to in its window; a movement at Pf
    target = program.theta[-1] if program.request.final_window is not None else program.request.pf
    return Verification(
        final_error_deg=math.degrees(abs(theta[-1] - target)),
        max_deviation_deg=math.degrees(float(np.max(np.abs(theta - program.theta)))),
        method=description,
        theta=theta,
    )
