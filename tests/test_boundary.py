"""The boundary co-activation option of the planner and the study's measurements."""

import math

import numpy as np
import pytest

from elbow_motor_program import InvalidInputError
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import REFERENCE
from elbow_motor_program.reproduction import analysis, boundary

D = math.radians
SLOW = MovementRequest(REFERENCE.p0, REFERENCE.pf, 0.3, 0.4)
#: "local optima of the NLP whose J differ by < 0.2 %" (docs/reproduction.md, Local optima).
LOCAL_OPTIMA = 0.002


def test_free_equal_ends_are_rest_postures_at_one_chosen_coactivation(planner):
    rest = planner.plan(SLOW)
    free = planner.plan(MovementRequest(SLOW.p0, SLOW.pf, SLOW.p_h, SLOW.duration, "free_equal"))
    assert rest.success and free.success, free.message
    assert rest.c[0] == rest.c[-1] == rest.parameters.c_rest
    assert free.c[0] == pytest.approx(free.c[-1], abs=1e-8)
    for end in (0, -1):
        assert free.a_f[end] == pytest.approx(0.5 * free.c[end], abs=1e-8)
        assert free.a_e[end] == pytest.approx(0.5 * free.c[end], abs=1e-8)
        assert free.theta_dot[end] == 0.0 and free.beta[end] == free.theta[end]
    assert 0.0 <= free.c[0] <= SLOW.p_h
    # c_rest = 0.1 <= P_h is one admissible choice of the free problem: it can only do better.
    assert free.cost < rest.cost
    assert free.verification.final_error_deg < 0.1, "re-simulated from its own rest posture"


def test_warm_starts_cross_the_boundary_choice(planner):
    rest = planner.plan(SLOW, verify=False)
    free = planner.plan(MovementRequest(SLOW.p0, SLOW.pf, SLOW.p_h, SLOW.duration, "free_equal"),
                        warm_start=rest, verify=False)
    back = planner.plan(SLOW, warm_start=free, verify=False)
    assert free.solver.converged and back.solver.converged
    # Back on "rest" it may land in a neighbouring local optimum, no further from the cold one
    # than the documented spread of local optima.
    assert back.cost == pytest.approx(rest.cost, rel=LOCAL_OPTIMA)


def test_an_unknown_boundary_choice_is_refused_by_name(planner):
    with pytest.raises(InvalidInputError, match="coactivation_ends = 'loose' is not one of "
                                                "'rest', 'free_equal'"):
        planner.plan(MovementRequest(SLOW.p0, SLOW.pf, 0.3, 0.4, "loose"))


def test_quiet_start_and_initial_acceleration(planner):
    program = planner.plan(MovementRequest(SLOW.p0, SLOW.pf, 1.0, 0.4), verify=False)
    quiet = analysis.quiet_start(program)
    assert 0.02 < quiet < 0.2, "the slow optimum waits with N = 0 before its first pulse"
    assert np.all(program.N[:-1][program.t[:-1] < quiet - 1e-9] <= analysis.QUIET_LEVEL)
    assert analysis.initial_acceleration(program) > 0


def test_the_study_measures_the_default_variant(planner):
    result = boundary.study_variant(planner, boundary.DEFAULT_VARIANT,
                                    heights=(1.0, 0.6, 0.4, 0.3, 0.2))
    assert result.t_ref == 0.22 and 0.2 < result.limit < 0.205
    assert result.constraint10_ms > 0 and result.quiet_ms[1.0] > result.quiet_ms[0.2]
    assert min(result.literal) > 5 * min(result.shifted), "the quiet start dominates the literal E"
    assert result.best_literal == 0.2 and 0.3 < result.best_shifted < 0.6
    assert set(boundary.criteria(result)) and 0 <= boundary.score(result) <= 6
    assert boundary.best_height([0.2, 0.3, 0.4], [2.0, 1.0, 2.0]) == pytest.approx(0.3)
