"""The boundary co-activation option of the planner and the study's measurements."""

import math
import re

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


# --- the start and end co-activation apart (issue 20, item 2) ------------------------------------

from elbow_motor_program.core.model import dynamics as model  # noqa: E402
from elbow_motor_program.core.model.parameters import ModelParameters  # noqa: E402
from elbow_motor_program.core.planning.request import (COACTIVATION_PRESETS,  # noqa: E402
                                                       rest_posture)


def test_ends_apart_are_rest_postures_at_their_own_coactivation(planner):
    program = planner.plan(MovementRequest(SLOW.p0, SLOW.pf, 0.3, 0.4, (0.0, 0.15)))
    assert program.success, program.message
    assert program.c[0] == 0.0 and program.c[-1] == pytest.approx(0.15, abs=1e-12)
    assert program.sigma[0] == 0.0 and program.sigma[-1] == pytest.approx(250 * 0.15)
    for end in (0, -1):
        assert program.theta_dot[end] == 0.0 and program.beta[end] == program.theta[end]
        assert program.a_f[end] == program.a_e[end] == pytest.approx(0.5 * program.c[end])
    # A limb with no co-activation at the start starts at once: no quiet start.
    assert analysis.quiet_start(program) <= program.t[1] + 1e-12
    assert program.verification.final_error_deg < 0.1, "re-simulated from its own start"


def test_the_preset_is_its_pair_and_a_free_start_chooses_no_coactivation(planner):
    c0, cf = COACTIVATION_PRESETS["relaxed_start"]
    preset = planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, 0.22, "relaxed_start"),
                          verify=False)
    pair = planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, 0.22, (c0, cf)),
                        verify=False)
    assert preset.request.coactivation_ends == "relaxed_start"
    assert preset.cost == pytest.approx(pair.cost, rel=1e-12)
    free = planner.plan(MovementRequest(REFERENCE.p0, REFERENCE.pf, 1.0, 0.22, (None, cf)),
                        warm_start=pair)
    assert free.success, free.message
    assert free.c[0] == pytest.approx(0.0, abs=1e-6), "the optimum starts relaxed"
    assert free.c[-1] == pytest.approx(cf, abs=1e-12) and free.cost <= pair.cost * (1 + 1e-6)


@pytest.mark.parametrize("ends, text", [
    ((0.0, 0.15, 0.2), "is neither one of"),
    ((-0.1, 0.1), "coactivation_ends c(0) = -0.1 is outside the allowed range [0, 1]"),
    ((0.0, math.nan), "coactivation_ends c(t_f) = nan is not a finite number"),
    ((0.0, 0.4), "c(t_f) = 0.4 cannot be reached: c follows N <= P_h = 0.3"),
    ("relaxed", "coactivation_ends = 'relaxed' is not one of 'rest', 'free_equal', 'relaxed_start'"),
])
def test_bad_ends_are_refused_by_name(planner, ends, text):
    with pytest.raises(InvalidInputError, match=re.escape(text)):
        planner.plan(MovementRequest(SLOW.p0, SLOW.pf, 0.3, 0.4, ends))


def test_the_rest_posture_is_a_steady_state_with_unequal_muscles():
    params = ModelParameters(kappa_f=275.0, kappa_e=225.0, r_f=1.2, b_f=0.3, b_e=-0.2)
    for c in (0.05, 0.1, 0.2):
        x = rest_posture(1.2, c, params)
        rates = model.state_derivative(x, np.array([0.0, c]), params)
        np.testing.assert_allclose(rates, 0.0, atol=1e-12)
        assert x[0] == 1.2 and x[2] != x[0], "beta held off theta by the imbalance"
    symmetric = ModelParameters()
    np.testing.assert_array_equal(rest_posture(1.2, symmetric.c_rest, symmetric),
                                  model.rest_state(1.2, symmetric))


def test_the_ends_study_measures_a_pair(planner):
    result = boundary.study_ends(planner, (0.0, 0.15), heights=(1.0, 0.3, 0.2))
    assert result.heights == [1.0, 0.3, 0.2] and result.start_coactivation == 0.0
    assert max(result.literal) < 0.1, "no quiet start: the literal measure is usable"
    assert 0.18 < result.limit < 0.2 and 0 < result.overshoot < 0.3
    assert set(boundary.ends_criteria(result)) and 0 <= boundary.ends_score(result) <= 8
    assert boundary.coactivation_at_rest(25.0) == pytest.approx(0.1)
