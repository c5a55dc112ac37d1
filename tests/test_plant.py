"""The plant simulator (ROS-free): open-loop fidelity, stiffness, end stops, command safety."""

import math

import numpy as np
import pytest

from elbow_motor_program import InvalidInputError, ModelParameters, MovementRequest, model
from elbow_motor_program.plant import SIGNALS, PlantOptions, PlantSimulator, execute_program

D = math.radians
PARAMS = ModelParameters()


@pytest.fixture(scope="module")
def fig2(planner):
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    assert program.success, program.message
    return program


def test_open_loop_program_reproduces_the_plan(fig2):
    trajectory = execute_program(fig2.commands(), duration=0.5)
    assert set(trajectory) == set(SIGNALS)
    theta = np.interp(fig2.t, trajectory["t"], trajectory["theta"])
    rms = math.degrees(np.sqrt(np.mean((theta - fig2.theta) ** 2)))
    assert rms < 0.5
    at_end = np.searchsorted(trajectory["t"], fig2.t[-1] - 1e-9)
    assert math.degrees(abs(trajectory["theta"][at_end] - fig2.request.pf)) < 0.5
    # then the final posture holds: beta = Pf, N = c_rest, still at Pf
    assert trajectory["beta"][-1] == pytest.approx(fig2.request.pf, abs=1e-9)
    assert trajectory["N"][-1] == PARAMS.c_rest
    assert math.degrees(abs(trajectory["theta"][-1] - fig2.request.pf)) < 0.5


def test_step_that_does_not_divide_the_grid_follows_the_commands_exactly(fig2):
    """2.5 ms command intervals, 1 ms and 0.7 ms steps: steps are split at the samples."""
    for step in (0.001, 0.0007):
        trajectory = execute_program(fig2.commands(), options=PlantOptions(step=step))
        beta = np.interp(trajectory["t"], fig2.t, fig2.beta)
        assert np.max(np.abs(trajectory["beta"] - beta)) < 1e-9
        theta = np.interp(fig2.t, trajectory["t"], trajectory["theta"])
        assert math.degrees(np.max(np.abs(theta - fig2.theta))) < 0.05


def test_program_starts_at_its_start_time_and_previous_command_holds_until_then(fig2):
    plant = PlantSimulator(theta=D(80))
    plant.load_program(fig2.commands(), start_time=0.1)
    plant.advance_to(0.0995)
    assert plant.mode == "waiting"
    assert plant.state.theta == pytest.approx(D(80), abs=1e-9)
    plant.advance_to(0.2)
    assert plant.mode == "program" and plant.state.theta > D(81)
    plant.advance_to(0.36)
    assert plant.mode == "hold"


def test_constant_torque_at_rest_deflects_by_torque_over_static_stiffness():
    stiffness = model.static_joint_stiffness(PARAMS.c_rest, PARAMS)
    assert stiffness == pytest.approx(15.0)  # not sigma = 25
    torque = 1.0  # N*m; within (10): deflection 0.067 rad < 0.5 rad
    plant = PlantSimulator(theta=D(80))
    plant.set_external_torque(torque)
    assert plant.advance_to(15.0) == 15000  # lightly damped: about 10 s to settle
    late = []
    for _ in range(1000):
        plant.step()
        late.append(plant.state.theta)
    deflection = np.mean(late) - D(80)
    assert deflection == pytest.approx(torque / stiffness, rel=2e-3)
    assert plant.state.sigma == pytest.approx(25.0, rel=0.01)


@pytest.mark.parametrize("theta0, torque, limit", [(150.0, 100.0, 160.0), (10.0, -100.0, 0.0)])
def test_end_stops_hold_against_a_large_torque(theta0, torque, limit):
    """100 N*m, far beyond what the posture resists (7.5 N*m), pushes the joint into a stop."""
    penetration = abs(torque) / PlantOptions().stop_stiffness  # the muscles help: a bound
    plant = PlantSimulator(theta=D(theta0))
    plant.set_external_torque(torque)
    overshoot = 0.0
    for _ in range(2000):
        plant.step()
        overshoot = max(overshoot, math.copysign(1.0, torque) * (plant.state.theta - D(limit)))
    state = plant.state
    assert overshoot < 2 * penetration  # the damped stop barely overshoots its static depth
    assert abs(state.theta - D(limit)) <= penetration
    assert abs(state.theta_dot) < 1e-6
    assert state.stop_torque + state.torque + torque == pytest.approx(0.0, abs=1e-6)


def test_non_finite_commands_are_rejected_counted_and_the_last_command_holds():
    plant = PlantSimulator(theta=D(90))
    plant.set_command(D(95), 0.3)
    plant.advance_to(0.05)
    for beta, n in ((math.nan, 0.3), (D(95), math.inf)):
        with pytest.raises(InvalidInputError, match="not finite"):
            plant.set_command(beta, n)
    with pytest.raises(InvalidInputError, match="not finite"):
        plant.set_external_torque(math.nan)
    with pytest.raises(InvalidInputError, match="non-finite"):
        plant.load_program([[0.0, 0.1], [1.0, math.nan], [0.1, 0.1]])
    with pytest.raises(InvalidInputError, match="increase strictly"):
        plant.load_program([[0.0, 0.0], [1.0, 1.0], [0.1, 0.1]])
    assert plant.rejected_commands == 5
    plant.advance_to(0.1)
    state = plant.state
    assert (state.beta_command, state.N, state.mode) == (pytest.approx(D(95)), 0.3, "stream")
    assert np.all(np.isfinite([getattr(state, name) for name in SIGNALS]))


def test_safety_clamps_keep_muscle_inputs_in_range():
    """N beyond [0, 1] is clamped; beta far from theta is clamped to constraint (10)."""
    plant = PlantSimulator(theta=D(90))
    plant.set_command(D(150), 3.0)
    for _ in range(300):
        plant.step()
        state = plant.state
        assert state.N == 1.0
        assert state.beta - state.theta <= PARAMS.beta_offset_max + 1e-12
        assert state.u_f >= 0.0 and state.u_e >= -1e-12


def test_watchdog_timeout_returns_to_holding_posture():
    plant = PlantSimulator(theta=D(90))
    plant.set_command(D(92), 0.4, timeout=0.1)
    plant.advance_to(0.099)
    assert (plant.mode, plant.state.N) == ("stream", 0.4)
    plant.advance_to(0.2)
    assert (plant.mode, plant.state.N, plant.watchdog_timeouts) == ("hold", PARAMS.c_rest, 1)
    assert plant.state.beta_command == pytest.approx(D(92))


def test_advance_to_integrates_whole_steps_only():
    plant = PlantSimulator(options=PlantOptions(step=0.001))
    assert plant.advance_to(0.0125) == 12
    assert plant.t == pytest.approx(0.012)
    assert plant.advance_to(0.0125) == 0
    assert plant.advance_to(0.0) == 0


def test_parameters_and_options_change_at_run_time():
    plant = PlantSimulator(theta=D(90))
    plant.advance_to(0.01)
    plant.options = PlantOptions(step=0.0005)
    assert plant.advance_to(0.02) == 20 and plant.t == pytest.approx(0.02)
    plant.params = PARAMS.replace(c_rest=0.2)
    plant.set_external_torque(1.0)
    plant.advance_to(10.0)
    assert plant.state.c == pytest.approx(0.2, rel=1e-3)


def test_reset_refuses_angles_outside_the_joint_range():
    with pytest.raises(InvalidInputError, match="theta"):
        PlantSimulator(theta=D(170))
    with pytest.raises(InvalidInputError, match="step"):
        PlantOptions(step=0.5)
