"""The stimulated hold on the measured joint angle (core.outputs.stimulation.hold), judged on the
limb: the stimulated plant after the Fig. 2 movement, the angle measured late, across the
closed-loop matrix's mismatches and pushes; the open-loop hold (constant pulses) beside it."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.execution.plant import PlantOptions, PlantSimulator
from elbow_motor_program.core.outputs.stimulation import (
    StimulatedHold,
    StimulationOptions,
    Stimulator,
    load_calibration,
    stimulation_schedule,
)
from elbow_motor_program.core.outputs.trajectory import states_of

D = math.radians
CALIBRATION = Path(__file__).resolve().parents[1] / "config" / "fes_calibration.yaml"
#: The hold's targets: the damped hold's final error and peak-to-peak (the closed loop's
#: matrix). The stimulated limb corrects a mismatch through the law's integrator (the open-loop
#: movement ends up to 45 deg off on these plants), so it is judged over the last 0.5 s of
#: DURATION; from 0.5 s after the planned end on it never reaches an end stop.
HOLD_ERROR_DEG = 0.5
HOLD_PEAK_TO_PEAK_DEG = 0.3
DURATION = 8.0
#: How old the measured angle is when a pulse uses it [s]: the plant's stimulation_lag (0.05),
#: the publish lead (0.02) and a joint-state period; and a host that delays it further.
DELAYS = (0.08, 0.3)


@pytest.fixture(scope="module")
def fig2(planner):
    return planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))


def _run(program, plant_params, feedback, delay, torque=0.0, late_pulse=None):
    """theta [rad] per ms of the stimulated plant (``plant_params``) under the program's pulses
    and then the hold, the hold's law fed the angle ``delay`` old; ``late_pulse``: (k, s) pulse
    k acts s late."""
    calibration = load_calibration(CALIBRATION)
    options = StimulationOptions()
    hold = StimulatedHold(calibration, program.parameters, options.frequency) if feedback else None
    stimulator = Stimulator(calibration, options, armed=True, hold=hold)
    stimulator.load(stimulation_schedule(program.commands(), states_of(program),
                                         program.parameters, calibration, options.frequency),
                    0.0, 0.0)
    plant = PlantSimulator(plant_params, PlantOptions(), float(program.theta[0]),
                           muscles="stimulated")
    plant.set_external_torque(torque)
    theta, theta_dot = [plant.state.theta], [0.0]
    lag = int(round(delay / plant.options.step))
    while plant.t < DURATION - 1e-9:
        due = stimulator.next_time()
        if due is not None and due <= plant.t + 1e-9:
            if hold is not None and len(theta) > lag:
                hold.measure(plant.t - delay, theta[-1 - lag], theta_dot[-1 - lag])
            stimulator.feed(due)
            pulse = stimulator.pulse(due)
            at = due + (late_pulse[1] if late_pulse and pulse.index == late_pulse[0]
                        and pulse.state == "running" else 0.0)
            plant.set_drives(*calibration.drives(calibration.names, pulse.pulse_width,
                                                 pulse.current), timeout=1.5 / options.frequency,
                             at=at)
        plant.step()
        theta.append(plant.state.theta)
        theta_dot.append(plant.state.theta_dot)
    return np.degrees(np.array(theta))


def _judge(theta):
    """|mean - Pf| and peak-to-peak over the last 0.5 s, the range from 0.5 s after the end [deg]."""
    tail, hold = theta[-500:], theta[750:]
    return abs(tail.mean() - 116.0), tail.max() - tail.min(), hold.min(), hold.max()


MISMATCHES = {
    "nominal": {}, "flexor -30 %": {"kappa_f": 175.0}, "extensor -30 %": {"kappa_e": 175.0},
    "inertia +50 %": {"inertia": 0.15}, "viscosity x2": {"viscosity_ratio": 0.06},
}


@pytest.mark.parametrize("delay", DELAYS)
@pytest.mark.parametrize("case, torque", [(name, 0.0) for name in MISMATCHES]
                         + [("nominal", 1.0), ("nominal", -1.0)])
def test_the_stimulated_hold_keeps_pf_across_mismatches(fig2, case, torque, delay):
    """After the movement the limb holds Pf within 0.5 deg and 0.3 deg peak-to-peak, off the
    end stops, with the angle up to 0.3 s old, on plants unlike the model and under a
    sustained push."""
    params = dataclasses.replace(fig2.parameters, **MISMATCHES[case])
    theta = _run(fig2, params, True, delay, torque)
    error, peak_to_peak, low, high = _judge(theta)
    print(f"{case}, push {torque:+.0f} N*m, angle {1e3 * delay:.0f} ms old: error {error:.3f} "
          f"deg, p2p {peak_to_peak:.3f} deg, range from 0.5 s after the end [{low:.1f}, "
          f"{high:.1f}] deg")
    assert error < HOLD_ERROR_DEG and peak_to_peak < HOLD_PEAK_TO_PEAK_DEG
    # the hold never brings the limb to an end stop (the open-loop movement may: on the weaker
    # extensor it overshoots to 159 deg, and the hold brings it back)
    stops = math.degrees(fig2.parameters.theta_min), math.degrees(fig2.parameters.theta_max)
    start = theta[750]
    assert low > min(stops[0] + 1.0, start) - 0.1 and high < max(stops[1] - 1.0, start) + 0.1


def test_the_open_loop_hold_drifts_where_the_stimulated_hold_corrects(fig2):
    """The defect the law removes: with constant hold pulses a weaker flexor drives the limb
    onto the extension stop, and one pulse 2 ms late leaves the posture off Pf for good."""
    weak = dataclasses.replace(fig2.parameters, kappa_f=175.0)
    drift = _judge(_run(fig2, weak, False, 0.08))
    assert drift[0] > 10.0 and drift[2] < math.degrees(fig2.parameters.theta_min) + 1.0
    late = _judge(_run(fig2, fig2.parameters, False, 0.08, late_pulse=(3, 0.002)))
    corrected = _judge(_run(fig2, fig2.parameters, True, 0.08, late_pulse=(3, 0.002)))
    print(f"flexor -30 %, open-loop hold: {drift[0]:.1f} deg off Pf, down to {drift[2]:.1f} deg; "
          f"pulse 3 acting 2 ms late: open-loop hold {late[0]:.3f} deg off Pf, stimulated hold "
          f"{corrected[0]:.3f} deg")
    assert late[0] > 0.3 and corrected[0] < 0.1


def test_without_a_fresh_angle_the_hold_is_the_open_loop_one(fig2):
    """No measurement (or one older than max_age): the final posture's constant pulses, as
    before, and the law says it is not in use."""
    calibration = load_calibration(CALIBRATION)
    hold = StimulatedHold(calibration, fig2.parameters, 40.0)
    hold.start(D(116))
    constant = np.array([1e-4, 1.2e-4])
    assert np.array_equal(hold.values(1.0, constant, constant), constant) and not hold.feedback
    hold.measure(0.5, D(117))
    assert np.array_equal(hold.values(1.0, constant, constant), constant)  # 0.5 s old
    values = hold.values(0.6, constant, constant)
    assert hold.feedback and not np.array_equal(values, constant)
    # flexed beyond Pf: the extensor is driven ahead of the flexor
    drives = calibration.drives(calibration.names,
                                *zip(*(c.pulse(v) for c, v in zip(calibration.channels, values))))
    assert drives[1] > drives[0], drives
