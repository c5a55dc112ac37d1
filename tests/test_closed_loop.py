"""core.closed_loop against the core plant (ROS-free), and planning from a measured state."""

import math

import numpy as np
import pytest

from elbow_motor_program.core.execution.closed_loop import CommandTrack, Goal, ramp_commands, simulate
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.request import MovementRequest

D = math.radians
NOMINAL = ModelParameters()
REACHED = D(0.5)  # the verdict for the closed loop
OPEN_LOOP_MISS = D(2.0)  # and for the open loop


def test_plan_from_a_measured_state_starts_there(planner):
    first = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    k = 40
    state = [first.theta[k] + D(3), first.theta_dot[k], first.beta[k], first.a_f[k],
             first.a_e[k], first.c[k]]
    program = planner.plan(MovementRequest.from_state(state, D(116), 1.0, 0.15))
    assert program.success, program.message
    np.testing.assert_allclose([program.theta[0], program.theta_dot[0], program.beta[0],
                                program.a_f[0], program.a_e[0], program.c[0]], state, atol=1e-9)
    assert program.verification.final_error_deg < 0.5  # independent re-simulation from the state


@pytest.mark.parametrize("state, words", [
    ([1.0, 0.0], "6 are required"),
    ([math.nan, 0, 1, 0.05, 0.05, 0.1], "not a finite number"),
    ([3.5, 0, 3.5, 0.05, 0.05, 0.1], "joint range"),
    ([1.0, 0, 1.7, 0.05, 0.05, 0.1], "constraint (10)"),
    ([1.0, 0, 1.0, 1.5, 0.05, 0.1], "a_f = 1.5 is outside the allowed range [0, 1]"),
])
def test_bad_initial_states_get_a_reason(state, words):
    with pytest.raises(InvalidInputError, match=words.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        MovementRequest.from_state(state, 1.0).validated(NOMINAL)


def test_ramps_have_no_step_and_the_track_follows_programs():
    commands = ramp_commands(1.0, 1.2, 1.0, 0.1, 0.1, 0.001)
    assert np.max(np.abs(np.diff(commands[2]))) <= 0.9 / 100 + 1e-12
    assert commands[1, 0] == 1.0 and commands[1, -1] == pytest.approx(1.2)
    track = CommandTrack(1.0, 0.1, 0.1)
    track.add(0.5, commands)
    assert track.command_at(0.2) == (1.0, 0.1)
    assert track.command_at(0.55)[0] == pytest.approx(1.1)
    assert track.command_at(0.7) == (pytest.approx(1.2), 0.1)


def test_closed_loop_removes_the_offset_of_a_weaker_flexor(planner):
    plant = NOMINAL.replace(kappa_f=0.7 * NOMINAL.kappa_f)
    open_loop = simulate(Goal(D(116), 1.0, 0.25, False), NOMINAL, plant, planner, theta0=D(80))
    closed = simulate(Goal(D(116), 1.0, 0.25, True), NOMINAL, plant, planner, theta0=D(80))
    assert open_loop["outcome"].final_error > OPEN_LOOP_MISS
    assert closed["outcome"].success and closed["outcome"].final_error < REACHED
    assert closed["outcome"].replans >= 1
    assert any(event.startswith("replan 1") for event in closed["events"])


#: The hold's prediction over its lead on the model the plant runs: RK4 at 1 ms against the
#: plant's 1 ms RK4 from a 5 ms sample, and the interpolation between samples near rest.
PREDICTION_DEG = 0.01


def test_holds_carry_the_state_predicted_at_their_start(planner):
    """What fes_stimulation converts a hold from: the state the loop predicts at its start."""
    run = simulate(Goal(D(116), 1.0, 0.25, True), NOMINAL, NOMINAL, planner, theta0=D(80))
    assert run["ramps"], "the closed loop's hold updates"
    for start, state in run["ramps"]:
        assert state is not None and len(state) == 6
        theta = np.interp(start, run["t"], run["theta"])
        assert abs(math.degrees(state[0] - theta)) < PREDICTION_DEG, (start, state[0], theta)


def test_a_sustained_push_is_rejected_by_the_loop(planner):
    push = (2.0, 0.125, 30.0)
    open_loop = simulate(Goal(D(116), 1.0, 0.25, False), NOMINAL, NOMINAL, planner, theta0=D(80),
                         push=push)
    closed = simulate(Goal(D(116), 1.0, 0.25, True), NOMINAL, NOMINAL, planner, theta0=D(80),
                      push=push)
    assert open_loop["outcome"].final_error > OPEN_LOOP_MISS
    assert closed["outcome"].final_error < REACHED
