"""The planner on the paper's movements: convergence, constraints, and the Fig. 2 features."""

import math

import numpy as np
import pytest

from elbow_motor_program import InvalidInputError
from elbow_motor_program import ModelParameters
from elbow_motor_program import MotorProgramPlanner
from elbow_motor_program import MovementRequest
from elbow_motor_program import SolverOptions
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.reproduction.analysis import runs

D = math.radians
FIG2 = MovementRequest(D(80), D(116), 1.0, 0.25)


@pytest.fixture(scope="module")
def fig2(planner):
    return planner.plan(FIG2)


def test_default_movement_converges_and_verifies(fig2):
    assert fig2.success, fig2.message
    assert fig2.solver.status == "Solve_Succeeded"
    assert fig2.verification.final_error_deg < 0.1
    assert fig2.verification.max_deviation_deg < 0.1
    np.testing.assert_allclose(fig2.decision[:6], model.rest_state(FIG2.p0, fig2.parameters), atol=1e-6)
    final = np.array([fig2.theta[-1], fig2.theta_dot[-1], fig2.beta[-1], fig2.a_f[-1], fig2.a_e[-1],
                      fig2.c[-1]])
    np.testing.assert_allclose(final, model.rest_state(FIG2.pf, fig2.parameters), atol=1e-6)


def test_constraints_hold(fig2):
    p, tol = fig2.parameters, 1e-7
    offset = fig2.beta - fig2.theta
    assert np.all(offset >= p.beta_offset_min - tol) and np.all(offset <= p.beta_offset_max + tol)
    assert np.all(fig2.N >= -tol) and np.all(fig2.N <= FIG2.p_h + tol)
    assert np.all(fig2.theta >= p.theta_min - tol) and np.all(fig2.theta <= p.theta_max + tol)
    assert np.all(fig2.u_f >= -tol) and np.all(fig2.u_e >= -tol)


def test_result_is_consistent_with_the_model(fig2):
    signals = model.derived_signals(fig2.theta, fig2.beta, fig2.a_f, fig2.a_e, fig2.c, fig2.parameters)
    for name, values in signals.items():
        np.testing.assert_allclose(getattr(fig2, name), values)
    # The cost is the integral of sigma * beta_dot^2 (trapezoid on the grid, within 2 %).
    effort = fig2.sigma[:-1] * fig2.beta_dot ** 2
    assert np.sum(effort * np.diff(fig2.t)) == pytest.approx(fig2.cost, rel=0.05)
    assert fig2.N[-1] == fig2.N[-2]


def test_equilibrium_trajectory_is_n_shaped(fig2):
    offset = fig2.beta - fig2.theta
    t = fig2.t / FIG2.duration
    early, middle, late = offset[(t > 0.02) & (t < 0.3)], offset[(t > 0.5) & (t < 0.8)], offset[t > 0.9]
    assert np.all(early > 0), "beta leads theta early"
    assert np.min(middle) < -0.05, "beta lags theta later"
    assert np.max(late[:-1]) > 0.05, "beta overshoots near the end"


def test_three_excitation_pulses(fig2):
    assert runs(fig2.N[:-1] >= FIG2.p_h - 1e-3) == 3


def test_triphasic_muscle_bursts(fig2):
    t = fig2.t
    burst_f1 = t[np.argmax(np.where(t < 0.1, fig2.u_f, 0))]
    burst_e = t[np.argmax(fig2.u_e)]
    late = t > burst_e + 0.05
    burst_f2 = t[late][np.argmax(fig2.u_f[late])]
    assert burst_f1 < burst_e < burst_f2
    assert fig2.u_e.max() > 3 * fig2.u_e[0] and fig2.u_f.max() > 3 * fig2.u_f[0]
    assert fig2.u_f[late].max() > 1.5 * fig2.u_f[-1], "third burst: agonist again"


def test_bell_shaped_asymmetric_velocity(fig2):
    v = fig2.theta_dot
    peak = int(np.argmax(v))
    assert np.all(np.diff(v[:peak + 1]) >= -1e-9) and np.all(np.diff(v[peak:]) <= 1e-9)
    assert fig2.t[peak] < 0.5 * FIG2.duration, "acceleration shorter than deceleration"


def test_stiffness_rises_during_the_movement(fig2):
    rest = fig2.sigma[0]
    assert rest == pytest.approx(fig2.parameters.kappa_f * fig2.parameters.c_rest)
    assert fig2.sigma.max() > 2 * rest
    assert 0.1 < fig2.t[np.argmax(fig2.sigma)] / FIG2.duration < 0.9


def test_fastest_movement_reaches_constraint_10_twice(planner):
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.22))
    assert program.success, program.message
    text = " ".join(program.solver.active_bounds)
    assert "beta leads theta by the maximum" in text and "beta lags theta by the maximum" in text


def test_extension_movement_mirrors_flexion(planner, fig2):
    program = planner.plan(MovementRequest(D(116), D(80), 1.0, 0.25))
    assert program.success, program.message
    assert program.cost == pytest.approx(fig2.cost, rel=1e-4)
    np.testing.assert_allclose(program.theta_dot, -fig2.theta_dot, atol=1e-3)
    np.testing.assert_allclose(program.u_f, fig2.u_e, atol=1e-3)


def test_lower_pulse_height_keeps_features_and_costs_more(planner):
    slow = [planner.plan(MovementRequest(D(80), D(116), p_h, 0.4)) for p_h in (0.3, 1.0)]
    assert all(program.success for program in slow)
    assert slow[0].cost > slow[1].cost, "J decreases as P_h rises (Fig. 4F)"
    assert slow[0].N.max() <= 0.3 + 1e-7
    assert runs(slow[0].N[:-1] >= 0.3 - 1e-3) == 3
    assert slow[0].sigma.max() < slow[1].sigma.max(), "stiffness rises with P_h (Fig. 4C)"


def test_warm_start_gives_the_same_optimum_faster(planner, fig2):
    neighbour = MovementRequest(D(80), D(118), 1.0, 0.26)
    cold = planner.plan(neighbour, verify=False)
    warm = planner.plan(neighbour, warm_start=fig2, verify=False)
    assert warm.solver.warm_started and warm.solver.converged
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    assert warm.solver.iterations < cold.solver.iterations


def test_ri_gain_is_a_parameter_not_a_rebuild(planner, fig2):
    program = planner.plan(FIG2, ModelParameters(r_f=2.0, r_e=2.0))
    assert program.success
    # Sect. 4.2: the kinematics and r * (beta - theta) barely change; J falls as r rises.
    assert np.degrees(np.max(np.abs(program.theta - fig2.theta))) < 1.0
    scaled_offset_change = 2.0 * (program.beta - program.theta) - (fig2.beta - fig2.theta)
    assert np.sqrt(np.mean(scaled_offset_change ** 2)) < 0.1
    assert program.cost < 0.5 * fig2.cost


def test_cost_converges_as_the_grid_is_refined():
    costs = [MotorProgramPlanner(n).plan(FIG2, verify=False).cost for n in (50, 100, 200)]
    assert abs(costs[1] - costs[2]) < abs(costs[0] - costs[1])
    assert abs(costs[1] - costs[2]) / costs[2] < 0.02


def test_too_fast_movement_fails_with_advice(planner):
    program = planner.plan(MovementRequest(D(80), D(116), 0.2, 0.12))
    assert not program.success
    assert "too fast" in program.message or "longer duration" in program.message
    assert program.solver.status != "Solve_Succeeded"
    assert program.verification.method == "not run (IPOPT did not converge)"


@pytest.mark.parametrize("request_fields, text", [
    ({"p0": D(-5)}, r"p0 = -0.08727 rad \(-5.0 deg\) is outside the joint range \[0, 2.793\] rad"),
    ({"pf": D(170)}, r"pf = 2.967 rad \(170.0 deg\) is outside the joint range .*\[0, 160\] deg"),
    ({"p_h": 0.0}, r"p_h = 0 is outside the allowed range \(0, 1\]"),
    ({"p_h": 1.2}, r"p_h = 1.2 is outside the allowed range \(0, 1\]"),
    ({"duration": -0.1}, r"duration = -0.1 s is outside the allowed range \(0, 10\] s"),
    ({"duration": 0.0}, r"duration = 0 s is outside"),
    ({"p0": math.nan}, "p0 = nan is not a finite number"),
    ({"duration": math.inf}, "duration = inf is not a finite number"),
])
def test_bad_requests_are_named(planner, request_fields, text):
    fields = {"p0": D(80), "pf": D(116), "p_h": 1.0, "duration": 0.25, **request_fields}
    with pytest.raises(InvalidInputError, match=text):
        planner.plan(MovementRequest(**fields))


@pytest.mark.parametrize("intervals", [5, 10**5])
def test_bad_interval_counts_are_named(intervals):
    with pytest.raises(InvalidInputError, match=f"intervals = {intervals:g} is outside the allowed range"):
        MotorProgramPlanner(intervals)


def _excursion(program):
    low, high = sorted((program.request.p0, program.request.pf))
    return max(0.0, program.theta.max() - high, low - program.theta.min())


@pytest.mark.parametrize("p0, pf", [(70.0, 110.0), (110.0, 70.0)], ids=["flexion", "extension"])
def test_a_plan_that_swings_past_pf_is_solved_again_from_a_second_start(planner, p0, pf):
    """40 deg in 0.8 s: from the minimum-jerk guess IPOPT settles in a local optimum 4.1 deg
    past Pf (J = 10.6); the second start finds the same OCP's lower optimum inside [P0, Pf]."""
    request = MovementRequest(D(p0), D(pf), 1.0, 0.8)
    first = MotorProgramPlanner(100, SolverOptions(second_start=0.0)).plan(request)
    second = planner.plan(request)
    assert first.success and _excursion(first) > D(3.0), first.message
    assert second.success, second.message  # verified by the independent re-simulation
    assert second.request == request.validated(second.parameters)  # the paper's OCP, no window
    assert _excursion(second) <= D(0.5)
    assert second.cost < 0.5 * first.cost, (first.cost, second.cost)
    assert "Second start" in second.message
    # a warm start of the paper's OCP from it stays there: a local optimum of that OCP
    again = planner.plan(request, warm_start=second)
    assert again.cost == pytest.approx(second.cost, rel=1e-4)


def test_a_second_start_that_finds_no_lower_cost_keeps_the_first_plan(planner):
    """20 deg in 1.6 s: J is about 1e-3 (sigma near 0): the effort criterion hardly charges the
    swing past Pf, and the windowed start's optimum costs more: the first plan stays."""
    request = MovementRequest(D(70), D(90), 1.0, 1.6)
    first = MotorProgramPlanner(100, SolverOptions(second_start=0.0)).plan(request)
    kept = planner.plan(request)
    assert _excursion(first) > D(0.5)
    assert kept.cost == pytest.approx(first.cost, rel=1e-9)
    assert "found no lower J" in kept.message


def test_no_second_start_for_plans_within_p0_pf_or_warm_starts(planner, fig2):
    assert _excursion(fig2) <= D(0.5) and "second start" not in fig2.message.lower()
    request = MovementRequest(D(70), D(110), 1.0, 0.8)
    swinging = MotorProgramPlanner(100, SolverOptions(second_start=0.0)).plan(request)
    warm = planner.plan(request, warm_start=swinging)
    assert "second start" not in warm.message.lower()


def test_the_second_start_option_is_validated():
    with pytest.raises(InvalidInputError, match="second_start"):
        SolverOptions(second_start=-0.1)


def test_no_second_start_from_a_moving_state_or_with_free_end_coactivations(planner):
    """A replan from a moving limb may have to swing past [P0, Pf]; a request whose ends'
    co-activation the optimisation chooses has no windowed variant (refused with a reason)."""
    rest = model.rest_state(D(70), ModelParameters())
    moving = tuple(rest + np.array([0.0, -1.0, 0.0, 0.0, 0.0, 0.0]))  # away from Pf
    request = MovementRequest.from_state(moving, D(110), 1.0, 0.8)
    program = planner.plan(request)
    assert _excursion(program) > D(3.0)  # it swings 4.3 deg below P0, and must
    assert "second start" not in program.message.lower()
    free = planner.plan(MovementRequest(D(70), D(110), 1.0, 0.8, coactivation_ends="free_equal"))
    assert "second start" not in free.message.lower()
    with pytest.raises(InvalidInputError, match="excursion_window needs fixed end co-activations"):
        MovementRequest(D(70), D(110), 1.0, 0.8, coactivation_ends="free_equal",
                        excursion_window=(D(69), D(111))).validated(ModelParameters())
