"""The rival criteria (SolverOptions.criterion) on the paper's plant: each planned program is
verified like the default, and its J is the criterion's integral, recomputed here from the
program's own signals by other code (numpy, the trapezoidal rule on a finer re-simulation)."""

import math

import numpy as np
import pytest

from elbow_motor_program import InvalidInputError, MotorProgramPlanner, MovementRequest
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.planning import criteria
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.scaling import REFERENCE
from elbow_motor_program.core.planning.verification import simulate_dopri

D = math.radians


def _signals(program, fine=4):
    """theta_ddot-free quantities of the criteria on a fine re-simulation of ``program``: the
    state at ``fine`` points per interval (beta linear, N held) by the independent integrator."""
    t = np.linspace(0.0, program.request.duration, fine * program.intervals + 1)
    beta = np.interp(t, program.t, program.beta)
    excitation = np.repeat(program.N[:-1], fine)
    excitation = np.append(excitation, excitation[-1])
    start = np.array([program.theta[0], program.theta_dot[0], program.beta[0], program.a_f[0],
                      program.a_e[0], program.c[0]])
    states, _ = simulate_dopri(t, beta, excitation, program.parameters, start)
    return t, states


def _integral(program):
    """The criterion's J of ``program``, by the trapezoidal rule on the fine re-simulation, with
    the integrands written out here (not the planner's)."""
    p = program.parameters
    t, (theta, theta_dot, beta, a_f, a_e, c) = _signals(program)
    u_f, u_e = c * (0.5 + p.r_f * (beta - theta)), c * (0.5 - p.r_e * (beta - theta))
    a_f_dot, a_e_dot = (u_f - a_f) / p.tau_f, (u_e - a_e) / p.tau_e
    sigma = p.kappa_f * a_f + p.kappa_e * a_e
    torque = p.m_f * p.kappa_f * a_f - p.m_e * p.kappa_e * a_e + p.b_f - p.b_e
    theta_ddot = (torque - p.viscosity_ratio * sigma * theta_dot) / p.inertia
    torque_rate = p.m_f * p.kappa_f * a_f_dot - p.m_e * p.kappa_e * a_e_dot
    sigma_rate = p.kappa_f * a_f_dot + p.kappa_e * a_e_dot
    jerk = (torque_rate - p.viscosity_ratio * (sigma_rate * theta_dot + sigma * theta_ddot)) / p.inertia
    beta_dot = np.append(np.repeat(program.beta_dot, 4), program.beta_dot[-1])
    integrand = {"effort": sigma * beta_dot ** 2, "constant_stiffness": sigma * beta_dot ** 2,
                 "jerk": jerk ** 2, "torque_change": torque_rate ** 2,
                 "muscle_inputs": u_f ** 2 + u_e ** 2}[program.solver.criterion]
    return float(np.trapezoid(integrand, t))


#: A coarser grid than the default: the builds are the test's cost.
INTERVALS = 40


@pytest.fixture(scope="module")
def planners():
    return {name: MotorProgramPlanner(INTERVALS, SolverOptions(criterion=name))
            for name in criteria.CRITERIA}


@pytest.mark.parametrize("name", criteria.CRITERIA)
def test_each_criterion_plans_a_verified_program_and_reports_its_own_integral(planners, name):
    ends = (0.7, 0.7) if name == "constant_stiffness" else "rest"
    request = MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, 0.25, ends)
    effort = planners["effort"].plan(request, verify=False)
    program = planners[name].plan(request, warm_start=effort)
    assert program.success, program.message
    assert program.solver.criterion == name and program.to_dict()["solver"]["criterion"] == name
    assert program.verification.final_error_deg < 0.1
    # J is the criterion's integral (the planner's RK4 weights against a trapezoid here).
    assert program.cost == pytest.approx(_integral(program), rel=0.03)
    if name == "constant_stiffness":
        np.testing.assert_allclose(program.N[:-1], 0.7)
        np.testing.assert_allclose(program.sigma, 250 * 0.7, rtol=1e-9)
    elif name != "effort":
        # Each rival's optimum is not the effort's: it pays in the effort's currency.
        assert program.cost != pytest.approx(effort.cost, rel=1e-3)


def test_the_effort_criterion_is_the_default_nlp():
    default, named = SolverOptions(), SolverOptions(criterion="effort")
    assert default == named and default.criterion == "effort"


@pytest.mark.parametrize("options, request_ends, text", [
    ({"criterion": "snap"}, "rest", "criterion = 'snap' is not one of 'effort', 'jerk'"),
])
def test_an_unknown_criterion_is_refused(options, request_ends, text):
    with pytest.raises(InvalidInputError, match=text):
        SolverOptions(**options)


def test_constant_stiffness_needs_equal_fixed_ends(planners):
    planner = planners["constant_stiffness"]
    with pytest.raises(InvalidInputError, match="needs equal, fixed co-activations"):
        planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, 0.25, (0.0, 0.15)))
    with pytest.raises(InvalidInputError, match="above P_h = 0.5"):
        planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, 0.5, 0.25, (0.7, 0.7)))
    # At the resting co-activation (sigma = 25 N*m/rad throughout) Fig. 2 is out of reach.
    held = planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, 0.22))
    assert not held.success
    assert model.effort_rate is criteria.RATES["constant_stiffness"]
