"""Core of the controller-facing outputs: trajectory points, impedance rendering, stimulation
(calibration, recruitment, schedule, safety properties) and the stimulated-muscle round trip."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.outputs.impedance import impedance_schedule
from elbow_motor_program.core.execution.plant import (MAX_DRIVE_LEAD, PlantOptions, PlantSimulator,
                                                      execute_program)
from elbow_motor_program.core.outputs.stimulation import (
    ChannelCalibration,
    StimulationOptions,
    Stimulator,
    calibration_from_dict,
    calibration_to_dict,
    load_calibration,
    stimulation_schedule,
)
from elbow_motor_program.core.outputs.trajectory import (
    program_from_dict,
    program_states,
    states_of,
    trajectory_points,
)

D = math.radians
CALIBRATION = "config/fes_calibration.yaml"
#: The issue's agreement figure: rendered torque and round trip within 0.5 deg.
AGREEMENT_DEG = 0.5
#: program_states rebuilds the planner's states by its own transcription: they agree to the
#: NLP's constraint tolerance (IPOPT tol 1e-8; seen 9e-8 rad).
TRANSCRIPTION_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def fig2(planner):
    return planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))


@pytest.fixture(scope="module")
def calibration():
    return load_calibration(CALIBRATION)


def test_program_states_rebuild_the_plan(fig2):
    states = program_states(fig2.commands(), fig2.parameters)
    assert np.abs(states - states_of(fig2)).max() < TRANSCRIPTION_TOLERANCE


@pytest.mark.parametrize("spacing", [None, 0.001, 0.01])
def test_trajectory_points_follow_the_model(fig2, spacing):
    p = fig2.parameters
    points = trajectory_points(fig2.commands(), states_of(fig2), p, spacing)
    assert points.time[0] == 0.0 and points.time[-1] == pytest.approx(0.25)
    if spacing:
        assert np.allclose(np.diff(points.time)[:-1], spacing)
    # the acceleration is eq. (8) at every point, the effort I * theta_ddot
    x = points.states
    _, theta_ddot, *_ = model.rates(x[0], x[1], x[3], x[4], x[5], x[2], 0.0, p)
    assert np.allclose(points.theta_ddot, theta_ddot)
    assert np.allclose(points.effort, p.inertia * points.theta_ddot)
    # points on grid instants are the planned states (continued by the transcription between)
    on_grid = [(j, int(np.argmin(np.abs(fig2.t - t)))) for j, t in enumerate(points.time)
               if np.abs(fig2.t - t).min() < 1e-9]
    assert len(on_grid) >= 5
    for j, k in on_grid:
        assert np.allclose(points.states[:, j], states_of(fig2)[:, k], atol=1e-9)


def test_rendered_impedance_drives_a_rigid_forearm_along_the_plan(fig2):
    """I theta_ddot = k (beta - theta) - b theta_dot + tau_ff, integrated by scipy."""
    p = fig2.parameters
    for spacing in (None, 0.005):
        schedule = impedance_schedule(trajectory_points(fig2.commands(), states_of(fig2), p,
                                                        spacing), p)
        assert np.allclose(schedule.damping, p.viscosity_ratio * schedule.stiffness)
        if spacing is None:
            assert np.allclose(schedule.stiffness, fig2.K_f + fig2.K_e)

        def forearm(t, y, schedule=schedule):
            return [y[1], schedule.torque(t, y[0], y[1]) / p.inertia]

        solution = solve_ivp(forearm, (0.0, 0.25), [fig2.theta[0], 0.0], method="DOP853",
                             rtol=1e-10, atol=1e-12, max_step=5e-4, dense_output=True)
        error = np.abs(solution.sol(fig2.t)[0] - fig2.theta).max()
        assert math.degrees(error) < AGREEMENT_DEG, (spacing, math.degrees(error))


def test_rendered_impedance_resists_a_deviation_with_the_planned_stiffness(fig2):
    """Started 2 deg off, the deviation decays (the spring and damper act on it)."""
    p = fig2.parameters
    schedule = impedance_schedule(trajectory_points(fig2.commands(), states_of(fig2), p), p)
    solution = solve_ivp(lambda t, y: [y[1], schedule.torque(t, y[0], y[1]) / p.inertia],
                         (0.0, 1.5), [fig2.theta[0] + D(2.0), 0.0], rtol=1e-9, atol=1e-12,
                         max_step=1e-3)
    assert abs(solution.y[0, -1] - fig2.theta[-1]) < D(0.5)


# -- calibration --------------------------------------------------------------------------------
def _channel(**changes):
    values = dict(name="biceps", muscle="flexor", threshold=100e-6, saturation=300e-6,
                  current=0.03, max_pulse_width=400e-6, max_current=0.04, max_step=200e-6)
    values.update(changes)
    return ChannelCalibration(**values)


@pytest.mark.parametrize("changes, field", [
    ({"threshold": 300e-6}, "threshold"),
    ({"threshold": 400e-6, "saturation": 300e-6}, "threshold"),
    ({"threshold": -1e-6}, "threshold"),
    ({"saturation": math.nan}, "saturation"),
    ({"max_current": math.inf}, "max_current"),
    ({"muscle": "biceps"}, "muscle"),
    ({"shape": "cubic"}, "shape"),
    ({"current": 0.05}, "current"),
    ({"max_step": 50e-6}, "max_step"),
])
def test_bad_calibrations_are_refused_naming_the_field(changes, field):
    with pytest.raises(InvalidInputError, match=field):
        _channel(**changes)


def test_calibration_file_round_trip_and_unknown_fields(calibration, tmp_path):
    assert calibration_from_dict(calibration_to_dict(calibration)) == calibration
    data = calibration_to_dict(calibration)
    data["channels"]["biceps"]["gain"] = 2.0
    with pytest.raises(InvalidInputError, match="gain"):
        calibration_from_dict(data)
    path = tmp_path / "bad.yaml"
    path.write_text("channels: {a: {muscle: deltoid}}")
    with pytest.raises(InvalidInputError, match="muscle|missing"):
        load_calibration(path)


@pytest.mark.parametrize("shape", ["linear", "sigmoid"])
@pytest.mark.parametrize("modulation", ["pulse_width", "current"])
def test_inverse_recruitment_inverts_the_curve(shape, modulation):
    if modulation == "current":
        channel = _channel(shape=shape, modulation="current", threshold=0.01, saturation=0.03,
                           pulse_width=300e-6, max_current=0.04, max_step=0.02)
    else:
        channel = _channel(shape=shape)
    drives = np.linspace(0.01, 1.0, 50)
    q = channel.stimulation(drives)
    assert np.all(np.diff(q) > 0) and q[0] > channel.threshold
    assert np.allclose(channel.recruitment(q), drives, atol=1e-9)
    assert channel.stimulation(0.5 * channel.deadband) == 0.0  # below the deadband: no pulse
    assert channel.recruitment(channel.threshold) == 0.0
    assert channel.recruitment(channel.saturation) == pytest.approx(1.0)


def test_ramp_that_cannot_reach_zero_in_time_is_refused(calibration):
    with pytest.raises(InvalidInputError, match="ramp_down_time"):
        Stimulator(calibration, StimulationOptions(ramp_down_time=0.03))  # one pulse: 400 us at once


# -- safety properties over random programs ----------------------------------------------------
def _random_programs(planner, count, seed):
    rng = np.random.default_rng(seed)
    programs = []
    while len(programs) < count:
        p0 = rng.uniform(D(20), D(140))
        pf = np.clip(p0 + rng.choice([-1, 1]) * rng.uniform(D(5), D(60)), D(5), D(155))
        program = planner.plan(MovementRequest(p0, pf, rng.uniform(0.4, 1.0),
                                               rng.uniform(0.25, 0.8)), verify=False)
        if program.solver.converged:
            programs.append(program)
    return programs, rng


def _run(stimulator, start, end):
    """Every pulse from start to end (each at its due time)."""
    pulses = []
    while stimulator.next_time() is not None and stimulator.next_time() <= end:
        due = stimulator.next_time()
        stimulator.feed(due)
        pulses.append(stimulator.pulse(due))
    return pulses


def _check_limits_and_steps(calibration, pulses, previous=None):
    last = np.zeros(len(calibration.channels)) if previous is None else previous
    for pulse in pulses:
        values = np.array(pulse.values)
        for i, channel in enumerate(calibration.channels):
            assert 0.0 <= pulse.pulse_width[i] <= channel.max_pulse_width
            assert 0.0 <= pulse.current[i] <= channel.max_current
            assert abs(values[i] - last[i]) <= channel.max_step * (1 + 1e-9)
        last = values
    return last


def _tight(calibration):
    """Lower limits and step bounds: some random programs need more and are refused whole."""
    data = calibration_to_dict(calibration)
    for channel in data["channels"].values():
        channel.update(max_pulse_width=260e-6, max_step=140e-6)
    return calibration_from_dict(data)


@pytest.mark.parametrize("tight", [False, True])
def test_stimulation_safety_properties_over_random_programs(planner, calibration, tight):
    """Never above the limits, change per pulse bounded, and stop / stale program / watchdog
    ramp every channel to zero within ramp_down_time, for many random programs; programs that
    need more than the calibration allows are refused whole."""
    options = StimulationOptions(ramp_down_time=0.5, hold_after_end=0.5) if tight else \
        StimulationOptions(hold_after_end=0.5)
    calibration = _tight(calibration) if tight else calibration
    programs, rng = _random_programs(planner, 25, seed=10)
    accepted = refused = 0
    for program in programs:
        states = states_of(program)
        try:
            schedule = stimulation_schedule(program.commands(), states, program.parameters,
                                            calibration, options.frequency)
        except InvalidInputError as error:
            refused += 1
            assert "channel" in str(error) or "drive" in str(error)
            continue
        accepted += 1
        stimulator = Stimulator(calibration, options, armed=True)
        stimulator.load(schedule, 0.0, 0.0)
        event = rng.choice(["stop", "stale", "watchdog", "end"])
        stop_at = rng.uniform(0.0, program.request.duration)
        pulses = _run(stimulator, 0.0, stop_at)
        last = _check_limits_and_steps(calibration, pulses)
        if event == "stop":
            stimulator.stop(stop_at, "stop requested")
        elif event == "stale":
            with pytest.raises(InvalidInputError, match="stale"):
                stimulator.load(schedule, stop_at - 1.0, stop_at)
        elif event == "watchdog":
            stimulator.feed(stop_at - options.watchdog_timeout - 0.01)
            due = stimulator.next_time()
            pulse = stimulator.pulse(due)  # not fed: the watchdog trips
            assert pulse.state == "ramping" and "watchdog" in pulse.message
            last = _check_limits_and_steps(calibration, [pulse], last)
        ramp_start = stimulator.next_time()
        rest = _run(stimulator, stop_at, stop_at + 120.0)
        _check_limits_and_steps(calibration, rest, last)
        assert stimulator.state == "idle" and not any(rest[-1].values)
        if event != "end":
            zero = next(p.time for p in rest if not any(p.values))
            assert zero - ramp_start <= options.ramp_down_time + 1e-9
    print(f"safety properties: {accepted} programs stimulated, {refused} refused whole")
    assert accepted >= 5, (accepted, refused)
    assert refused >= 1 if tight else refused == 0


def test_a_program_beyond_a_limit_is_refused_whole(fig2, calibration):
    tight = calibration_from_dict({"channels": {
        **calibration_to_dict(calibration)["channels"],
        "biceps": {**calibration_to_dict(calibration)["channels"]["biceps"],
                   "max_pulse_width": 150e-6, "max_step": 140e-6}}})
    with pytest.raises(InvalidInputError, match="biceps.*at most"):
        stimulation_schedule(fig2.commands(), states_of(fig2), fig2.parameters, tight, 40.0)


# -- round trip ---------------------------------------------------------------------------------
def _stimulated_run(program, calibration, duration, frequency=40.0, design="matched"):
    p = program.parameters
    schedule = stimulation_schedule(program.commands(), states_of(program), p, calibration,
                                    frequency, design=design)
    plant = PlantSimulator(p, PlantOptions(), float(program.theta[0]), muscles="stimulated")
    stimulator = Stimulator(calibration, StimulationOptions(frequency=frequency), armed=True)
    stimulator.load(schedule, 0.0, 0.0)
    theta = [plant.state.theta]
    while plant.t < duration - 1e-9:
        due = stimulator.next_time()
        if due is not None and due <= plant.t + 1e-9:
            stimulator.feed(due)
            pulse = stimulator.pulse(due)
            plant.set_drives(*calibration.drives(calibration.names, pulse.pulse_width,
                                                 pulse.current), timeout=1.5 / frequency)
        plant.step()
        theta.append(plant.state.theta)
    return np.array(theta), schedule


#: The round trip of the period-mean design (held means, no spinal reflex correcting deviations):
#: measured 0.41, 0.41, 0.58 deg at 40 Hz for the three movements below (largest in the final
#: posture of the slow one), 0.30, 0.29, 0.27 deg at 50 Hz.
PERIOD_MEAN_40HZ_DEG = 0.75
#: The matched design stays near the period means (core.stimulation.DESIGN_WEIGHT; measured: at
#: most 0.04 of full drive apart).
MATCHED_DEPARTURE = 0.1


@pytest.mark.parametrize("movement", [(80, 116, 1.0, 0.25), (100, 60, 1.0, 0.4),
                                      (40, 100, 0.8, 0.6)])
def test_round_trip_stimulated_muscles_match_direct_execution(planner, calibration, movement):
    """program -> pulses -> recruitment -> u_i in the plant vs the program executed directly,
    over the movement and 0.3 s of the final posture, at the default 40 Hz: within the issue's
    0.5 deg with the default (matched) drives, within PERIOD_MEAN_40HZ_DEG with period means."""
    p0, pf, p_h, duration = movement
    program = planner.plan(MovementRequest(D(p0), D(pf), p_h, duration))
    assert program.success
    direct = execute_program(program.commands(), program.parameters, duration=duration + 0.3)
    schedules = {}
    for design, bound in (("matched", AGREEMENT_DEG), ("period_mean", PERIOD_MEAN_40HZ_DEG)):
        stimulated, schedules[design] = _stimulated_run(program, calibration, duration + 0.3,
                                                        40.0, design)
        n = min(len(direct["theta"]), len(stimulated))
        error = math.degrees(np.abs(stimulated[:n] - direct["theta"][:n]).max())
        print(f"round trip {movement} at 40 Hz, {design} drives: {error:.3f} deg")
        assert error < bound, (design, error)
    departure = np.abs(schedules["matched"].drives - schedules["period_mean"].drives).max()
    assert 0.0 < departure < MATCHED_DEPARTURE


def test_stimulated_plant_refuses_programs_and_relaxes_without_pulses():
    plant = PlantSimulator(muscles="stimulated", theta=D(90))
    with pytest.raises(InvalidInputError, match="stimulated"):
        plant.load_program([[0, 1], [D(90), D(90)], [0.1, 0.1]])
    plant.set_drives(0.3, 0.0, timeout=0.05)
    plant.advance_to(0.04)
    assert plant.drives[0] == 0.3
    plant.advance_to(0.06)
    assert not plant.drives.any() and plant.state.u_f == 0.0
    with pytest.raises(InvalidInputError, match="u_f"):
        plant.set_drives(1.5, 0.0)


#: RK4 with 0.5 and 1 ms steps on the stimulated muscles (tau = 50 ms) over 30 ms: agreement to
#: about 1e-10; a switch one step off would differ by about 1e-5 rad.
SPLIT_TOLERANCE = 1e-8


def test_stimulated_plant_applies_drives_at_their_instant():
    """Drives set for a later instant wait for it (the step is split there); ones already past
    act at once and are reported late; beyond MAX_DRIVE_LEAD they are refused."""
    plant = PlantSimulator(muscles="stimulated", theta=D(90))
    assert plant.set_drives(0.3, 0.1, timeout=0.05, at=0.0125) is False  # inside step 13
    plant.advance_to(0.012)
    assert plant.drives[0] != 0.3
    plant.advance_to(0.013)
    assert plant.drives[0] == 0.3 and plant.drives[1] == 0.1
    # the same switch on a 0.5 ms grid, where 12.5 ms is a step boundary: the same movement
    fine = PlantSimulator(options=PlantOptions(step=0.0005), muscles="stimulated", theta=D(90))
    fine.advance_to(0.0125)
    fine.set_drives(0.3, 0.1, timeout=0.05)
    plant.advance_to(0.03)
    fine.advance_to(0.03)
    assert plant.state.theta == pytest.approx(fine.state.theta, abs=SPLIT_TOLERANCE)
    assert plant.state.a_f == pytest.approx(fine.state.a_f, abs=SPLIT_TOLERANCE)
    plant.advance_to(0.063)  # until 12.5 ms + 50 ms, then no stimulation
    assert not plant.drives.any()
    late = PlantSimulator(muscles="stimulated", theta=D(90))
    late.advance_to(0.02)
    assert late.set_drives(0.3, 0.1, timeout=0.05, at=0.01) is True
    assert late.drives[0] == 0.3
    with pytest.raises(InvalidInputError, match="ahead, beyond"):
        late.set_drives(0.3, 0.1, at=0.02 + MAX_DRIVE_LEAD + 0.1)


def test_a_later_program_is_spliced_in_at_its_start(planner, fig2, calibration):
    """While a program runs or holds, one stamped for later waits: the running one's pulses go
    on (its grid) until the new start, then the new program's grid begins there."""
    options = StimulationOptions()
    schedule = stimulation_schedule(fig2.commands(), states_of(fig2), fig2.parameters,
                                    calibration, options.frequency)
    back = planner.plan(MovementRequest(D(116), D(80), 1.0, 0.25))
    second = stimulation_schedule(back.commands(), states_of(back), back.parameters,
                                  calibration, options.frequency)
    stimulator = Stimulator(calibration, options, armed=True)
    stimulator.load(schedule, 0.0, 0.0)
    pulses = _run(stimulator, 0.0, 0.3)
    stimulator.load(second, 0.51, 0.3)  # fig2 holds its final posture until then
    pulses += _run(stimulator, 0.3, 0.6)
    times = np.array([pulse.time for pulse in pulses])
    before, after = times[times < 0.51 - 1e-9], times[times >= 0.51 - 1e-9]
    assert np.allclose(before, np.arange(len(before)) * options.period)  # fig2's grid, no gap
    # the last pulse before the splice at least half a period before it (no doublet), the gap
    # below the 1.5 periods a pulse lasts in the plant
    assert before[-1] == pytest.approx(0.475) and after[0] == pytest.approx(0.51)
    assert np.allclose(np.diff(after), options.period)
    assert {p.state for p in pulses if 0.26 < p.time < 0.51} == {"holding"}
    assert pulses[len(before)].values == tuple(second.values[:, 0]) and pulses[len(before)].index == 0
    _check_limits_and_steps(calibration, pulses)


def test_a_program_replacing_the_running_one_keeps_half_a_period_from_its_last_pulse(
        fig2, calibration):
    options = StimulationOptions()
    schedule = stimulation_schedule(fig2.commands(), states_of(fig2), fig2.parameters,
                                    calibration, options.frequency)
    stimulator = Stimulator(calibration, options, armed=True)
    stimulator.load(schedule, 0.0, 0.0)
    sent = _run(stimulator, 0.0, 0.1)  # the last pulse at 0.1 s
    stimulator.load(schedule, 0.101, 0.101)  # starts "now": 1 ms after that pulse
    assert stimulator.next_time() == pytest.approx(sent[-1].time + 0.5 * options.period)
    assert _run(stimulator, 0.101, 0.2)[0].index == 0


def test_splices_beyond_the_hold_or_interrupted_end_in_a_ramp(planner, fig2, calibration):
    options = StimulationOptions(hold_after_end=0.5)
    schedule = stimulation_schedule(fig2.commands(), states_of(fig2), fig2.parameters,
                                    calibration, options.frequency)
    stimulator = Stimulator(calibration, options, armed=True)
    stimulator.load(schedule, 0.0, 0.0)
    _run(stimulator, 0.0, 0.3)
    with pytest.raises(InvalidInputError, match="after the running program's final posture ends"):
        stimulator.load(schedule, 5.0, 0.3)  # the hold would stretch to 5 s
    assert stimulator.state == "ramping"
    # a pending splice dropped by a stop: the ramp begins at once and nothing restarts
    stimulator = Stimulator(calibration, options, armed=True)
    stimulator.load(schedule, 0.0, 0.0)
    _run(stimulator, 0.0, 0.1)
    stimulator.load(schedule, 0.4, 0.1)
    stimulator.load(schedule, 0.45, 0.1)  # replaces the pending one
    assert stimulator._pending[1] == 0.45
    stimulator.stop(0.11, "stop requested")
    rest = _run(stimulator, 0.11, 2.0)
    assert {p.state for p in rest} == {"ramping"} and not any(rest[-1].values)
    assert stimulator.state == "idle"


def test_a_program_from_a_measured_state_converts_from_that_state(planner, fig2, calibration):
    """The FES node re-derives a program's states from its commands and the message's
    initial_state: for a replan from mid-movement, the same drives as from the planned states."""
    state = states_of(fig2)[:, 40]
    replan = planner.plan(MovementRequest.from_state(state, D(110), 1.0, 0.2))
    assert replan.success
    derived = program_states(replan.commands(), replan.parameters, initial_state=state)
    assert np.allclose(derived, states_of(replan), atol=1e-6)
    from_rest = program_states(replan.commands(), replan.parameters)
    assert not np.allclose(from_rest, states_of(replan), atol=1e-3)
    with pytest.raises(InvalidInputError, match="initial_state has 2 values"):
        program_states(replan.commands(), replan.parameters, initial_state=[1.0, 2.0])


def test_program_from_dict_reads_plan_output(fig2):
    commands, states, params = program_from_dict(fig2.to_dict())
    assert np.allclose(commands, fig2.commands()) and np.allclose(states, states_of(fig2))
    assert params == fig2.parameters
    with pytest.raises(InvalidInputError, match="lacks"):
        program_from_dict({"t": [0, 1]})


def test_cli_stimulation_writes_a_csv_per_channel_and_a_figure(fig2, tmp_path, capsys):
    import json

    from elbow_motor_program.apps.cli import main
    (tmp_path / "program.json").write_text(json.dumps(fig2.to_dict()))
    out = tmp_path / "stim"
    assert main(["stimulation", "--program", str(tmp_path / "program.json"),
                 "--calibration", CALIBRATION, "--out", str(out)]) == 0
    rows = (out / "biceps.csv").read_text().splitlines()
    assert rows[0] == "time [s],flexor drive [-],pulse_width [s],current [A]" and len(rows) == 11
    assert (out / "triceps.csv").exists() and (out / "stimulation.png").stat().st_size > 10_000
    bad = tmp_path / "bad.yaml"
    bad.write_text((open(CALIBRATION).read()).replace("threshold: 100.0e-6", "threshold: 400.0e-6"))
    assert main(["stimulation", "--program", str(tmp_path / "program.json"),
                 "--calibration", str(bad), "--out", str(out)]) == 2
    assert "threshold" in capsys.readouterr().err
