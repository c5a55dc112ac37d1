"""Independent check of a planned program: re-simulate it with an adaptive integrator.

The planner integrates with one fixed RK4 step per interval; here scipy's ``solve_ivp``
(adaptive Dormand-Prince, tight tolerances) integrates the same equations interval by interval,
with beta linear and N constant on each interval, so a coarse grid or a defect the solver left
shows up as a difference between the planned and the re-simulated theta(t).
"""

from dataclasses import dataclass, field
import math

import numpy as np
from scipy.integrate import solve_ivp

from elbow_motor_program.core import model


@dataclass
class Verification:
    """Result of re-simulating a program with an adaptive integrator (scipy solve_ivp)."""

    final_error_deg: float
    max_deviation_deg: float
    method: str
    theta: np.ndarray = field(repr=False, default=None)

RTOL = 1e-9
ATOL = 1e-11
METHOD = "DOP853"


def simulate_commands(t, beta, excitation, params, initial_state):
    """Integrate the model under piecewise-linear beta and piecewise-constant N.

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
        solution = solve_ivp(lambda _, y: model.state_derivative(y, control, params),
                             (t[k], t[k + 1]), x, method=METHOD, rtol=RTOL, atol=ATOL)
        if not solution.success:
            raise RuntimeError(f"solve_ivp failed on interval {k}: {solution.message}")
        x = solution.y[:, -1]
        states[:, k + 1] = x
    return states


def resimulate(program):
    """Re-simulate ``program`` from its start posture and compare with its planned theta.

    The start posture is at rest at P0 with the program's initial co-activation c(0): c_rest,
    or the value a request with ``coactivation_ends = "free_equal"`` left to the optimisation."""
    start = model.rest_state(program.request.p0, program.parameters)
    start[3:] = 0.5 * program.c[0], 0.5 * program.c[0], program.c[0]
    states = simulate_commands(program.t, program.beta, program.N, program.parameters, start)
    theta = states[0]
    return Verification(
        final_error_deg=math.degrees(abs(theta[-1] - program.request.pf)),
        max_deviation_deg=math.degrees(float(np.max(np.abs(theta - program.theta)))),
        method=f"scipy solve_ivp {METHOD}, rtol={RTOL:g}, atol={ATOL:g}, per interval",
        theta=theta,
    )
