"""The stimulator's safety at the limb (issue 21, item 1), ROS-free: plausible physical ranges
with the unit named, the arm step, freshness, ramps shaped above the motor threshold, the hold
that keeps the stimulated limb's posture, the events, and the exact (CasADi) drive design."""

import math

import numpy as np
import pytest

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.execution.plant import PlantSimulator
from elbow_motor_program.core.outputs.stimulation import (
    StimulationOptions,
    Stimulator,
    calibration_from_dict,
    calibration_to_dict,
    load_calibration,
    stimulation_schedule,
)
from elbow_motor_program.core.outputs.trajectory import states_of

D = math.radians
CALIBRATION = "config/fes_calibration.yaml"


@pytest.fixture(scope="module")
def calibration():
    return load_calibration(CALIBRATION)


@pytest.fixture(scope="module")
def fig2(planner):
    return planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))


def _with(calibration, **fields):
    data = calibration_to_dict(calibration)
    data["channels"]["biceps"].update(fields)
    return calibration_from_dict(data)


@pytest.mark.parametrize("field, value, unit, hint", [
    ("max_pulse_width", 400, "400 s", "400 us is 400.0e-6"),
    ("max_current", 40, "40 A", "40 mA is 0.040"),
    ("max_step", 200, "200 s", "400 us is 400.0e-6"),
    ("current", 0.2, "0.2 A", "150 mA"),
    ("threshold", 0.002, "0.002 s", "1 ms"),
])
def test_values_in_device_units_are_refused_with_the_unit_named(calibration, field, value, unit,
                                                                 hint):
    with pytest.raises(InvalidInputError) as error:
        _with(calibration, **{field: value})
    assert f"{field} = {unit}" in str(error.value) and hint in str(error.value), str(error.value)


@pytest.mark.parametrize("frequency", [0.5, 150.0])
def test_frequency_outside_1_to_100_hz_is_refused(frequency):
    with pytest.raises(InvalidInputError, match=r"frequency.*Hz"):
        StimulationOptions(frequency=frequency)


def _schedule(program, calibration, frequency=40.0):
    return stimulation_schedule(program.commands(), states_of(program), program.parameters,
                                calibration, frequency)


def _run(stimulator, until, fed=True):
    pulses = []
    while stimulator.next_time() is not None and stimulator.next_time() <= until:
        due = stimulator.next_time()
        if fed:
            stimulator.feed(due)
        pulses.append(stimulator.pulse(due))
    return pulses


def test_nothing_is_stimulated_before_the_arm_step(fig2, calibration):
    stimulator = Stimulator(calibration)
    with pytest.raises(InvalidInputError, match="not armed"):
        stimulator.load(_schedule(fig2, calibration), 0.0, 0.0, program_id="a" * 32)
    assert stimulator.next_time() is None and stimulator.pulse(0.0) is None
    assert [e[0] for e in stimulator.take_events()] == ["refused"]
    stimulator.arm(0.0)
    stimulator.load(_schedule(fig2, calibration), 0.0, 0.0, program_id="b" * 32)
    pulses = _run(stimulator, 0.2)
    assert pulses and any(p.pulse_width[0] > 0 for p in pulses)
    stimulator.disarm(0.2)
    rest = _run(stimulator, 5.0)
    assert stimulator.state == "idle" and not any(rest[-1].values)
    events = [e[0] for e in stimulator.take_events()]
    assert events == ["armed", "started", "stopped", "disarmed", "off"], events


def test_a_program_far_ahead_or_in_the_past_is_refused(fig2, calibration):
    stimulator = Stimulator(calibration, armed=True)
    with pytest.raises(InvalidInputError, match="ahead, beyond max_start_ahead"):
        stimulator.load(_schedule(fig2, calibration), 100.0, 0.0)
    with pytest.raises(InvalidInputError, match="stale"):
        stimulator.load(_schedule(fig2, calibration), 0.0, 1.0)


def test_ramps_stay_above_the_motor_threshold_and_keep_the_muscles_balanced(fig2, calibration):
    """Every pulse of a stop's ramp but the last recruits (its width above the channel's
    threshold), the charge falls monotonically, flexor and extensor drives fall in proportion,
    and the last pulse is the explicit zero on every channel."""
    stimulator = Stimulator(calibration, armed=True)
    stimulator.load(_schedule(fig2, calibration), 0.0, 0.0)
    _run(stimulator, 0.5)  # into the hold
    held = np.array(stimulator.last)
    stimulator.stop(0.5, "stop requested")
    ramp = _run(stimulator, 5.0)
    assert {p.state for p in ramp} == {"ramping"} and len(ramp) == StimulationOptions().ramp_pulses
    widths = np.array([p.pulse_width for p in ramp])
    charges = widths * np.array([p.current for p in ramp])
    thresholds = np.array([c.threshold for c in calibration.channels])
    assert np.all(widths[:-1] > thresholds) and not widths[-1].any()
    assert np.all(np.diff(charges, axis=0) <= 1e-18)
    drives = np.array([p.drives for p in ramp])[:-1]
    start = np.array([calibration.channels[i].recruitment(held[i]) for i in range(2)])
    assert np.allclose(drives / start, (drives / start)[:, :1], atol=1e-9)  # in proportion
    assert np.abs(np.diff(np.vstack([held, widths]), axis=0)).max() <= 200e-6 * (1 + 1e-9)


#: The hold: the stimulated limb at the final posture within this after several seconds.
HOLD_DRIFT_DEG = 0.5


def test_the_stimulated_limb_holds_its_posture_until_told_otherwise(fig2, calibration):
    """After the movement the final posture's pulses (the model's hold) go on until a stop:
    the stimulated plant stays at the final posture for 5 s, far from the end stops; the ramp
    that follows a stop leaves it within the joint range."""
    options = StimulationOptions()
    stimulator = Stimulator(calibration, options, armed=True)
    stimulator.load(_schedule(fig2, calibration), 0.0, 0.0)
    plant = PlantSimulator(fig2.parameters, theta=float(fig2.theta[0]), muscles="stimulated")
    theta, stopped = [], False
    while plant.t < 7.0:
        if not stopped and plant.t >= 5.25:
            stimulator.stop(plant.t, "stop requested")
            stopped = True
        due = stimulator.next_time()
        if due is not None and due <= plant.t + 1e-9:
            stimulator.feed(due)
            pulse = stimulator.pulse(due)
            plant.set_drives(*calibration.drives(calibration.names, pulse.pulse_width,
                                                 pulse.current), timeout=1.5 * options.period)
        plant.step()
        theta.append((plant.t, plant.state.theta))
    t, theta = np.array(theta).T
    hold = (t > 0.6) & (t < 5.25)
    assert stimulator.state == "idle"
    drift = math.degrees(np.abs(theta[hold] - fig2.theta[-1]).max())
    print(f"hold drift over 4.6 s: {drift:.3f} deg; after the ramp: "
          f"{math.degrees(theta[-1]):.2f} deg")
    assert drift < HOLD_DRIFT_DEG
    p = fig2.parameters
    assert np.all((theta > p.theta_min + D(5)) & (theta < p.theta_max - D(5)))


def test_exact_jacobians_give_the_finite_difference_design(fig2, calibration):
    exact = stimulation_schedule(fig2.commands(), states_of(fig2), fig2.parameters, calibration,
                                 40.0, jacobian="casadi")
    reference = stimulation_schedule(fig2.commands(), states_of(fig2), fig2.parameters,
                                     calibration, 40.0, jacobian="finite_differences")
    assert np.abs(exact.drives - reference.drives).max() < 1e-6
