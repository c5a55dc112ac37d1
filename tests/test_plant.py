"""The plant simulator (ROS-free): open-loop fidelity, stiffness, end stops, command safety."""

import math

import casadi
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from elbow_motor_program import InvalidInputError
from elbow_motor_program import ModelParameters
from elbow_motor_program import MovementRequest
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.execution.commands import MAX_PROGRAM_DURATION, MAX_PROGRAM_SAMPLES
from elbow_motor_program.core.execution.plant import (SIGNALS, PlantOptions, PlantSimulator,
                                                      beta_range, execute_program)

D = math.radians
PARAMS = ModelParameters()


@pytest.fixture(scope="module")
def fig2(planner):
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    assert program.success, program.message
    return program


@pytest.fixture(scope="module")
def fast(planner):
    """The 0.22 s Fig. 2 movement: constraint (10) is active in both phases."""
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.22))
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


def test_commands_outside_the_envelope_are_refused_whole_and_the_command_holds(fig2):
    """N beyond [0, 1], beta beyond the joint range widened by (10), a beta step: refused."""
    plant = PlantSimulator(theta=D(90))
    plant.set_command(D(92), 0.3)
    plant.advance_to(0.05)
    low, high = beta_range(PARAMS)
    for beta, n, reason in ((D(92), 3.0, "N = 3 .* outside the allowed \\[0, 1\\]"),
                            (D(92), -0.1, "N = -0.1"),
                            (high + 0.01, 0.3, "outside the allowed"),
                            (low - 0.01, 0.3, "outside the allowed")):
        with pytest.raises(InvalidInputError, match=reason):
            plant.set_command(beta, n)
    commands = fig2.commands()
    too_high = commands.copy()
    too_high[2, 40] = 1.2
    with pytest.raises(InvalidInputError, match="N = 1.2 at sample 40"):
        plant.load_program(too_high)
    assert plant.rejected_commands == 5
    plant.advance_to(0.1)
    state = plant.state
    assert (state.beta_command, state.N, state.mode) == (pytest.approx(D(92)), 0.3, "stream")
    holding = PlantSimulator(theta=D(90))  # a stream that starts with a step of beta
    with pytest.raises(InvalidInputError, match="beta rate of 1047 rad/s .* max_beta_rate = 300"):
        holding.set_command(D(150), 0.3)
    slow = PlantSimulator(theta=D(90), options=PlantOptions(max_beta_rate=10.0))
    with pytest.raises(InvalidInputError, match=r"beta rate of \d+\.\d+ rad/s .* max_beta_rate = 10 "):
        slow.load_program(commands)


def test_stream_within_the_envelope_is_followed_and_muscle_inputs_stay_in_range():
    """A ramp of beta far ahead of theta at full excitation: accepted, and constraint (10)
    saturates the muscle inputs (u_f, u_e in [0, c]) as the spinal circuit does."""
    plant = PlantSimulator(theta=D(90))
    for k in range(1, 301):
        plant.set_command(D(90) + k * 0.004, 1.0)
        plant.step()
        state = plant.state
        assert state.N == 1.0
        assert state.beta - state.theta <= PARAMS.beta_offset_max + 1e-12
        assert state.u_f >= 0.0 and state.u_e >= -1e-12
    assert plant.rejected_commands == 0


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


def test_program_on_constraint_10_is_executed_unaltered(fast):
    """The clamp acts on every RK4 stage's theta: a program on the bound of (10) is not cut."""
    offset = fast.beta - fast.theta
    assert offset.max() > PARAMS.beta_offset_max - 1e-6  # (10) active while flexing ...
    assert offset.min() < PARAMS.beta_offset_min + 1e-6  # ... and while braking
    hold = 1.0
    trajectory = execute_program(fast.commands(), duration=fast.t[-1] + hold)
    t = trajectory["t"]
    during = t <= fast.t[-1] + 1e-9
    commanded = np.interp(t[during], fast.t, fast.beta)
    assert np.max(np.abs(trajectory["beta_command"][during] - commanded)) < 1e-9
    # applied beta differs only where the plan's own within-interval violation (7.7e-5 rad) is
    assert np.max(np.abs(trajectory["beta"][during] - commanded)) < 1e-4
    at_end = np.searchsorted(t, fast.t[-1] - 1e-9)
    assert math.degrees(abs(trajectory["theta"][at_end] - fast.request.pf)) < 0.005
    assert math.degrees(abs(trajectory["theta"][-1] - fast.request.pf)) < 0.005
    assert abs(trajectory["theta_dot"][-1]) < 3e-4  # rad/s, after holding for 1 s


def test_plant_integrates_the_clamped_model_exactly(fast):
    """Against an adaptive integrator of model.state_derivative(clamp_offset=True)."""
    x = model.rest_state(fast.request.p0, PARAMS)
    for k in range(len(fast.t) - 1):
        u = [(fast.beta[k + 1] - fast.beta[k]) / (fast.t[k + 1] - fast.t[k]), fast.N[k]]
        x = solve_ivp(lambda _, y, u=u: model.state_derivative(y, u, PARAMS, clamp_offset=True),
                      (fast.t[k], fast.t[k + 1]), x, method="DOP853", rtol=1e-10,
                      atol=1e-12).y[:, -1]
    trajectory = execute_program(fast.commands())
    assert math.degrees(abs(trajectory["theta"][-1] - x[0])) < 1e-4
    assert abs(trajectory["theta_dot"][-1] - x[1]) < 1e-4


@pytest.mark.parametrize("offset", [0.7, -0.9, 0.2])
def test_offset_clamp_is_generic_and_off_by_default(offset):
    x = np.array([1.4, 0.5, 1.4 + offset, 0.2, 0.1, 0.6])
    u = [3.0, 0.5]
    free = model.state_derivative(x, u, PARAMS)
    clamped = model.state_derivative(x, u, PARAMS, clamp_offset=True)
    bounded = min(max(offset, PARAMS.beta_offset_min), PARAMS.beta_offset_max)
    np.testing.assert_allclose(
        clamped, model.state_derivative(np.r_[x[:2], x[0] + bounded, x[3:]], u, PARAMS),
        rtol=1e-12)
    assert (abs(offset) <= 0.5) == np.allclose(free, clamped)
    u_f, u_e = model.muscle_inputs(x[0], x[2], x[5], PARAMS, clamp_offset=True)
    assert 0.0 <= u_f <= x[5] and 0.0 <= u_e <= x[5]
    xs, us = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    step = casadi.Function("f", [xs, us], [model.rk4_step(xs, us, 0.001, PARAMS,
                                                          clamp_offset=True)[0]])
    np.testing.assert_allclose(np.asarray(step(x, u)).ravel(),
                               model.rk4_step(x, u, 0.001, PARAMS, clamp_offset=True)[0],
                               rtol=1e-12)


def test_program_planned_from_another_posture_is_refused(fig2):
    """A stale program (e.g. re-sent by a transient-local topic to a restarted plant)."""
    plant = PlantSimulator(theta=D(116))
    with pytest.raises(InvalidInputError, match="program_start_tolerance"):
        plant.load_program(fig2.commands())
    assert plant.rejected_commands == 1
    plant.advance_to(0.5)
    assert plant.mode == "hold" and plant.state.theta == pytest.approx(D(116), abs=1e-9)
    near = PlantSimulator(theta=D(84))  # within the default 5 deg: executed
    near.load_program(fig2.commands())
    assert near.mode == "program" and near.rejected_commands == 0
    tolerant = PlantSimulator(options=PlantOptions(program_start_tolerance=D(40)), theta=D(116))
    tolerant.load_program(fig2.commands())
    assert tolerant.mode == "program"
    with pytest.raises(InvalidInputError, match="program_start_tolerance"):
        PlantOptions(program_start_tolerance=-0.1)


def test_oversized_or_overlong_programs_are_refused():
    plant = PlantSimulator(theta=D(90))
    longest = np.array([np.linspace(0.0, MAX_PROGRAM_DURATION, MAX_PROGRAM_SAMPLES),
                        np.full(MAX_PROGRAM_SAMPLES, D(90)), np.full(MAX_PROGRAM_SAMPLES, 0.1)])
    plant.load_program(longest)  # the limits themselves are accepted
    assert plant.rejected_commands == 0
    too_many = np.array([np.linspace(0.0, 1.0, MAX_PROGRAM_SAMPLES + 1),
                         np.full(MAX_PROGRAM_SAMPLES + 1, D(90)),
                         np.full(MAX_PROGRAM_SAMPLES + 1, 0.1)])
    with pytest.raises(InvalidInputError, match="samples"):
        plant.load_program(too_many)
    with pytest.raises(InvalidInputError, match="last 61 s"):
        plant.load_program([[0.0, 61.0], [D(90), D(95)], [0.1, 0.1]])
    with pytest.raises(InvalidInputError, match="start at"):
        plant.load_program([[61.0, 61.5], [D(90), D(95)], [0.1, 0.1]])
    assert plant.rejected_commands == 3


def test_a_later_program_splices_onto_the_running_one_without_a_step(fig2):
    """A program stamped to start later: the running program goes on until then (no hold of the
    command at arrival, which would step beta at the start); one whose beta[0] is not the
    command in force at its start is refused."""
    plant = PlantSimulator(theta=D(80))
    plant.load_program(fig2.commands(), start_time=0.0)
    plant.advance_to(0.1)
    splice_at = 0.15
    beta_at_splice = float(np.interp(splice_at, fig2.t, fig2.beta))
    n_at_splice = float(fig2.N[np.searchsorted(fig2.t, splice_at, side="right") - 1])
    tail = [[0.0, 0.2], [beta_at_splice, D(116)], [n_at_splice, n_at_splice]]
    plant.load_program(tail, start_time=splice_at)
    betas, excitations = [], []
    while plant.t < 0.3:
        plant.step()
        betas.append(plant.state.beta_command)
        excitations.append(plant.state.N)
    steps = np.abs(np.diff(betas))
    assert steps.max() < PlantOptions().max_beta_rate * PlantOptions().step  # no step of beta
    at = int(round((splice_at - 0.1) / 0.001))  # N goes on through the splice
    assert excitations[at - 1] == pytest.approx(n_at_splice, abs=1e-6)
    assert excitations[at] == pytest.approx(n_at_splice, abs=1e-6)
    assert betas[int(round((splice_at - 0.1) / 0.001)) - 1] == pytest.approx(beta_at_splice, abs=0.05)
    with pytest.raises(InvalidInputError, match="from the beta command in force at its start"):
        plant.load_program([[0.0, 0.2], [D(100), D(116)], [0.2, 0.2]], start_time=0.35)


def test_a_program_that_continues_another_is_refused_once_another_came_between(fig2):
    """``supersedes``: a closed loop's replan, stop or hold continues the program it believes
    runs; once another source's program (a service's) or a command stream was loaded in between
    it is refused whole and what runs goes on; an unconditional program always loads."""
    hold = [[0.0, 0.01], [D(80), D(80)], [0.1, 0.1]]
    plant = PlantSimulator(theta=D(80))
    plant.load_program(hold, program_id="hold-1")
    plant.load_program(hold, program_id="hold-2", supersedes="hold-1")  # the loop's sequence
    plant.load_program(fig2.commands(), start_time=0.05, program_id="service")
    before = plant.state.beta_command
    with pytest.raises(InvalidInputError, match="'service' came in between"):
        plant.load_program(hold, program_id="hold-3", supersedes="hold-2")
    assert plant.rejected_commands == 1
    plant.advance_to(0.05 + fig2.request.duration + 0.5)
    assert plant.state.theta == pytest.approx(fig2.theta[-1], abs=D(1.0))  # the service's ran
    assert before == pytest.approx(D(80))
    plant.set_command(fig2.beta[-1], 0.1)
    with pytest.raises(InvalidInputError, match="a command stream or the hold came in between"):
        plant.load_program([[0.0, 0.01], [fig2.beta[-1]] * 2, [0.1, 0.1]], supersedes="service")
    plant.load_program([[0.0, 0.01], [fig2.beta[-1]] * 2, [0.1, 0.1]], program_id="any")


def test_the_reported_excitation_is_the_one_integrated_at_a_program_start_on_a_step_end(fig2):
    """A program stamped to start exactly where a step ends: during that step the hold's N is
    integrated, and the state after it reports that N, not the program's (a rounding of its
    start by 1e-16 s once flipped the report, and an offline replay of a run disagreed)."""
    for offset in (0.0, 1e-16, -1e-16):
        plant = PlantSimulator(theta=D(80))
        plant.advance_to(0.1)
        plant.load_program(fig2.commands(), start_time=0.101 + offset)
        plant.step()
        assert plant.state.N == pytest.approx(plant.params.c_rest), offset
        plant.step()
        assert plant.state.N == pytest.approx(fig2.N[0], abs=1e-6), offset
