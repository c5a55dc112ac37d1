"""Stability margin of the rest posture: the linearisation, and the nonlinear plant as its check."""

import math

import numpy as np
import pytest
from scipy.signal import find_peaks

from elbow_motor_program import InvalidInputError, ModelParameters
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.execution.plant import PlantSimulator
from elbow_motor_program.core.model.stability import R_RANGE, RINGING_FRACTION, rest_stability

D = math.radians
THETA0 = D(80)  # rest posture of the pushes
REPORTED = ModelParameters(r_f=3.0, r_e=3.0, c_rest=0.2)  # the user-experience issue
#: The issue's linear check: limit "near r = 1.37" at c_rest = 0.1 (two decimals stated).
ISSUE_LIMIT, ISSUE_LIMIT_TOLERANCE = 1.37, 0.01
#: The issue: the reported plant oscillates between 59.7 and 100.3 deg (one decimal stated).
ISSUE_RANGE_DEG, ISSUE_RANGE_TOLERANCE_DEG = (59.7, 100.3), 0.1
#: Decay or growth rate fitted to the plant's small-amplitude peaks vs the linear rate: the
#: 1 ms RK4 step and the nonlinearity at < 1 deg change it by far less than 1 % (relative).
RATE_TOLERANCE = 0.01
#: Time to 5 % of the first peak vs ln(20) / decay rate: the fast real modes and the sampling
#: of the peaks (one per half period, 0.29 s) make the measured time differ by < 5 % (relative).
RINGING_TOLERANCE = 0.05
#: Bracket of the r limit: 0.1 % either side must be stable / unstable.
BRACKET = 1e-3


def push_response(params, torque, duration, pulse=0.02, theta0=THETA0):
    """The plant at rest at theta0, pushed by ``torque`` [N*m] for ``pulse`` [s], then left
    alone: (t, theta - theta0) over ``duration`` [s] after the push began."""
    plant = PlantSimulator(params, theta=theta0)
    plant.set_external_torque(torque)
    plant.advance_to(pulse)
    plant.set_external_torque(0.0)
    t, deviation = [], []
    while plant.t < duration - 1e-9:
        plant.step()
        t.append(plant.t)
        deviation.append(plant.state.theta - theta0)
    return np.array(t), np.array(deviation)


def peak_rate(t, deviation, below=math.inf):
    """Exponential rate [1/s] fitted to the peaks of |deviation| smaller than ``below``."""
    peaks, _ = find_peaks(np.abs(deviation))
    peaks = peaks[np.abs(deviation[peaks]) < below]
    assert len(peaks) >= 5
    return np.polyfit(t[peaks], np.log(np.abs(deviation[peaks])), 1)[0]


def test_defaults_hold_still_with_a_margin():
    margin = rest_stability()
    assert margin.stable and margin.growth_rate < 0.0
    assert len(margin.eigenvalues) == 5  # theta, theta_dot, a_f, a_e, c; beta is held
    # the modes outside the loop: the excitation (-1/tau_N) and the common activation (-1/tau)
    real = sorted(v.real for v in margin.eigenvalues if v.imag == 0.0)
    assert -1.0 / ModelParameters().tau_n == pytest.approx(real[0])
    assert any(v == pytest.approx(-1.0 / ModelParameters().tau_f) for v in real)
    assert 0.0 < margin.damping_ratio < 0.1  # lightly damped: the ringing of the issue
    assert margin.frequency > 0.0
    assert margin.ringing_time == pytest.approx(math.log(1 / RINGING_FRACTION) / -margin.growth_rate)
    assert margin.r_limit > 1.0 and margin.gain_margin == pytest.approx(margin.r_limit)
    assert set(margin.key_values()) >= {"rest_growth_rate", "rest_damping_ratio", "rest_r_limit"}


def test_reported_case_is_unstable():
    margin = rest_stability(REPORTED)
    assert not margin.stable and margin.growth_rate > 0.0
    assert margin.damping_ratio < 0.0 and margin.ringing_time == math.inf
    assert margin.r_limit < 3.0 and margin.gain_margin < 1.0
    assert "UNSTABLE" in margin.summary() and "c_rest = 0.2" in margin.summary()


def test_r_limit_brackets_the_loss_of_stability_near_the_issues_value():
    margin = rest_stability(ModelParameters(c_rest=0.1))
    limit = margin.r_limit
    assert abs(limit - ISSUE_LIMIT) < ISSUE_LIMIT_TOLERANCE
    below = ModelParameters(r_f=limit * (1 - BRACKET), r_e=limit * (1 - BRACKET))
    above = ModelParameters(r_f=limit * (1 + BRACKET), r_e=limit * (1 + BRACKET))
    assert rest_stability(below).stable and not rest_stability(above).stable


def test_limit_grows_with_c_rest_and_margin_scales_both_gains():
    limits = [rest_stability(ModelParameters(c_rest=c)).r_limit
              for c in (0.05, 0.1, 0.2, 0.5, 1.0)]
    assert np.all(np.diff(limits) > 0.0)  # more co-activation, more viscosity
    asymmetric = ModelParameters(r_f=2.0, r_e=1.0)
    margin = rest_stability(asymmetric).gain_margin
    scaled = [ModelParameters(r_f=2.0 * k, r_e=1.0 * k) for k in (margin * (1 - BRACKET),
                                                                 margin * (1 + BRACKET))]
    assert rest_stability(scaled[0]).stable and not rest_stability(scaled[1]).stable


def test_without_viscosity_no_gain_holds_still():
    margin = rest_stability(ModelParameters(viscosity_ratio=0.0))
    assert not margin.stable and margin.r_limit == 0.0
    assert f"unstable for every r_f = r_e in [{R_RANGE[0]:g}" in margin.summary()


def test_equilibrium_and_margin_do_not_depend_on_theta0():
    for params in (ModelParameters(), ModelParameters(b_f=1.0)):
        margins = [rest_stability(params, theta0) for theta0 in (D(10), D(80), D(150))]
        offsets = [m.theta - m.beta for m in margins]
        assert np.allclose(offsets, offsets[0], atol=1e-12)
        assert all(np.allclose(m.eigenvalues, margins[0].eigenvalues, atol=1e-9) for m in margins)
    # with b_f = b_e the joint rests at beta; an offset b_f - b_e deflects it by (b_f - b_e) / S
    assert rest_stability(ModelParameters(), D(80)).theta == pytest.approx(D(80), abs=1e-12)
    offset = rest_stability(ModelParameters(b_f=1.0), D(80)).theta - D(80)
    assert offset == pytest.approx(1.0 / model.static_joint_stiffness(0.1, ModelParameters()))


def test_an_offset_the_rest_posture_cannot_hold_is_an_error():
    with pytest.raises(InvalidInputError, match="no rest posture"):
        rest_stability(ModelParameters(b_f=10.0))  # more than c_rest m kappa = 7.5 N*m


def test_plant_push_at_r_1_decays_as_the_linearisation_says():
    margin = rest_stability()
    t, deviation = push_response(ModelParameters(), torque=1.0, duration=10.0)
    assert peak_rate(t, deviation) == pytest.approx(margin.growth_rate, rel=RATE_TOLERANCE)
    first_peak = t[np.argmax(np.abs(deviation))]
    peak = np.max(np.abs(deviation))
    last_above = t[np.flatnonzero(np.abs(deviation) > RINGING_FRACTION * peak)[-1]]
    assert last_above - first_peak == pytest.approx(margin.ringing_time, rel=RINGING_TOLERANCE)
    assert np.max(np.abs(deviation[t > 9.0])) < 0.05 * peak  # and it has died away


def test_plant_push_in_the_reported_case_grows_into_the_reported_oscillation():
    margin = rest_stability(REPORTED)
    t, deviation = push_response(REPORTED, torque=0.01, pulse=0.01, duration=20.0)
    assert peak_rate(t, deviation, below=D(1)) == pytest.approx(margin.growth_rate,
                                                                rel=RATE_TOLERANCE)
    late = np.degrees(deviation[t > 15.0]) + 80.0  # the limit cycle (constraint (10) clamps)
    assert late.min() == pytest.approx(ISSUE_RANGE_DEG[0], abs=ISSUE_RANGE_TOLERANCE_DEG)
    assert late.max() == pytest.approx(ISSUE_RANGE_DEG[1], abs=ISSUE_RANGE_TOLERANCE_DEG)


@pytest.mark.parametrize("factor, grows", [(0.95, False), (1.05, True)])
def test_plant_either_side_of_the_r_limit(factor, grows):
    limit = rest_stability().r_limit
    params = ModelParameters(r_f=factor * limit, r_e=factor * limit)
    t, deviation = push_response(params, torque=0.1, duration=10.0)
    early = np.max(np.abs(deviation[t < 1.0]))
    late = np.max(np.abs(deviation[t > 9.0]))
    assert (late > early) == grows


def test_planning_at_r_5_is_fine_holding_is_not(planner):
    """Fig. 3 plans with r up to 5: a finite-horizon program, followed to Pf by the plant, whose
    rest posture at Pf then cannot hold (the plant drifts off it at the linear growth rate)."""
    from elbow_motor_program import MovementRequest
    from elbow_motor_program.core.execution.plant import execute_program
    params = ModelParameters(r_f=5.0, r_e=5.0)
    assert not rest_stability(params).stable
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.22), params)
    assert program.success, program.message  # verified by its own independent re-simulation
    trajectory = execute_program(program.commands(), params, duration=4.0)
    t, deviation = trajectory["t"], np.abs(trajectory["theta"] - D(116))
    at_end = np.searchsorted(t, 0.22 - 1e-9)
    assert deviation[at_end] < D(0.5)  # the movement is executed as planned ...
    assert np.max(deviation[t > 3.0]) > D(5.0)  # ... the hold at Pf is not
