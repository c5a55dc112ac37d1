"""The analysis tools: velocity scaling (eqs. 16-17), sweeps, feasibility limit, scaled movements."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from elbow_motor_program import InvalidInputError
from elbow_motor_program import ModelParameters
from elbow_motor_program import MovementRequest
from elbow_motor_program.core.planning import scaling
from elbow_motor_program.reproduction import analysis
from elbow_motor_program.apps.cli import main

D = math.radians
P0 = D(80)


def minimum_jerk(duration, distance, delay=0.0):
    """A program-like record: minimum-jerk velocity of ``distance`` [rad] after ``delay`` [s]."""
    t = np.linspace(0.0, delay + duration, 401)
    s = np.clip((t - delay) / duration, 0.0, 1.0)
    velocity = distance / duration * 30 * s ** 2 * (1 - s) ** 2
    return SimpleNamespace(t=t, theta_dot=velocity,
                           request=MovementRequest(P0, P0 + distance, 1.0, delay + duration))


@pytest.fixture(scope="module")
def reference(planner):
    return scaling.reference_movement(planner)


def test_normalisation_maps_peak_and_distance_onto_the_reference():
    reference, movement = minimum_jerk(0.22, D(36)), minimum_jerk(0.5, D(60))
    t, v = scaling.normalised_velocity(movement, reference)
    assert v.max() == pytest.approx(scaling.peak_velocity(reference))
    assert np.trapezoid(v, t) == pytest.approx(D(36), rel=1e-3), "eq. (17) keeps d_ref"


def test_a_scaled_copy_superimposes_once_its_latency_is_aligned():
    reference = minimum_jerk(0.22, D(36))
    delayed = minimum_jerk(0.5, -D(60), delay=0.08)  # an extension, after a latency
    fit = scaling.scaling_error(delayed, reference)
    assert fit.error < 1e-3
    # The delay in normalised time: (VP / VP_ref) (d_ref / d) * 0.08 s = (0.22 / 0.5) * 0.08 s.
    assert fit.shift == pytest.approx(0.22 / 0.5 * 0.08, abs=1e-3)
    assert scaling.scaling_error(delayed, reference, align=False).error > 0.3


def test_different_shapes_do_not_superimpose():
    reference = minimum_jerk(0.22, D(36))
    t = np.linspace(0.0, 0.3, 301)
    triangle = SimpleNamespace(t=t, theta_dot=np.interp(t, [0.0, 0.05, 0.3], [0.0, 1.0, 0.0]),
                               request=MovementRequest(P0, P0 + D(20), 1.0, 0.3))
    assert scaling.scaling_error(triangle, reference).error > 0.05


def test_the_reference_is_cached_and_scales_onto_itself(planner, reference):
    assert scaling.reference_movement(planner) is reference
    assert reference.success and reference.request == scaling.REFERENCE
    assert scaling.scaling_error(reference, reference).error < 1e-9
    fit = scaling.scaling_error(reference, reference)
    acceleration, deceleration = analysis.phase_errors(reference, reference, fit)
    assert acceleration < 1e-9 and deceleration < 1e-9


def test_phase_errors_split_the_scaling_error(planner, reference):
    slow = planner.plan(MovementRequest(P0, P0 + D(36), 1.0, 0.4), verify=False)
    fit = scaling.scaling_error(slow, reference)
    parts = analysis.phase_errors(slow, reference, fit)
    assert math.hypot(*parts) == pytest.approx(fit.error, rel=1e-3)
    assert parts[0] > parts[1], "at P_h = 1 the difference is mainly in the acceleration phase"


def test_features_of_the_reference(reference):
    assert analysis.bell_shaped(reference)
    assert analysis.pulses(reference) == 3
    first, middle, third = analysis.triphasic_bursts(reference)
    assert 0 < first < middle < third < scaling.REFERENCE.duration
    acceleration, deceleration = analysis.phase_durations(reference)
    assert acceleration < deceleration
    assert analysis.beta_overshoot(reference) > D(5)
    assert analysis.co_contraction(reference) > 0
    assert analysis.peak_acceleration(reference) > 0


def test_extension_swaps_agonist_and_antagonist(planner, reference):
    extension = planner.plan(MovementRequest(scaling.REFERENCE.pf, P0, 1.0, 0.22), verify=False)
    agonist, antagonist = analysis.agonist_inputs(extension)
    np.testing.assert_allclose(agonist, reference.u_f, atol=1e-3)
    np.testing.assert_allclose(antagonist, reference.u_e, atol=1e-3)
    assert scaling.peak_velocity(extension) == pytest.approx(scaling.peak_velocity(reference), rel=1e-3)
    assert analysis.triphasic_bursts(extension) is not None


def test_amplitude_scaling_symmetry(planner, reference):
    """For fixed N(t) the model is linear in the amplitude: unless (10) is active, the optimum for
    twice the distance is twice the movement with the same N(t), sigma(t) and 4 times J."""
    small, large = (planner.plan(MovementRequest(P0, P0 + d, 0.3, 0.45), verify=False)
                    for d in (D(24), D(48)))
    np.testing.assert_allclose(large.N, small.N, atol=1e-4)
    np.testing.assert_allclose(large.sigma, small.sigma, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(large.theta_dot, 2 * small.theta_dot, atol=1e-5)
    assert large.cost == pytest.approx(4 * small.cost, rel=1e-6)
    assert scaling.scaling_error(large, reference).error == pytest.approx(
        scaling.scaling_error(small, reference).error, abs=1e-6)


@pytest.mark.parametrize("name, value, check", [
    ("amplitude", D(24), lambda r, p: r.pf == pytest.approx(P0 + D(24))),
    ("ri_gain", 3.0, lambda r, p: p.r_f == p.r_e == 3.0),
    ("p_h", 0.4, lambda r, p: r.p_h == 0.4),
    ("duration", 0.3, lambda r, p: r.duration == 0.3),
    ("tau_n", 0.04, lambda r, p: p.tau_n == 0.04),
])
def test_any_parameter_can_be_swept(name, value, check):
    request, params = analysis.varied(scaling.REFERENCE, ModelParameters(), name, value)
    assert check(request, params)


def test_unknown_sweep_names_are_refused():
    with pytest.raises(InvalidInputError, match="cannot sweep 'speed'"):
        analysis.varied(scaling.REFERENCE, ModelParameters(), "speed", 1.0)


def test_a_sweep_warm_starts_along(planner):
    slow = MovementRequest(P0, P0 + D(36), 1.0, 0.4)
    programs = analysis.sweep(planner, slow, "p_h", [1.0, 0.6, 0.3], verify=False)
    assert [p.solver.warm_started for p in programs] == [False, True, True]
    assert all(p.success for p in programs)
    costs = [p.cost for p in programs]
    assert costs == sorted(costs), "J rises as P_h falls (Fig. 4F)"


def test_chunks_are_contiguous_and_balanced():
    assert analysis.chunks(range(7), 2) == [[0, 1, 2, 3], [4, 5, 6]]
    assert analysis.chunks([5], 2) == [[5]]


def test_parallel_sweep_matches_the_serial_one(planner):
    durations = [0.22, 0.25, 0.3, 0.35]
    serial = analysis.sweep(planner, scaling.REFERENCE, "duration", durations, verify=False)
    with analysis.ParallelRunner(workers=2, intervals=100) as runner:
        parallel = runner.sweep(scaling.REFERENCE, "duration", durations, verify=False)
        assert runner.solves == len(durations)
    assert [p.request.duration for p in parallel] == durations
    assert [p.solver.warm_started for p in parallel] == [False, True, False, True]
    np.testing.assert_allclose([p.cost for p in parallel], [p.cost for p in serial], rtol=1e-6)


def test_shortest_duration_brackets_the_feasibility_limit(planner):
    limit = analysis.shortest_duration(planner, P0, P0 + D(36), 1.0)
    assert 0.2 < limit.infeasible < limit.duration < 0.21, "feasible at 0.22 s, not at 0.20 s"
    assert limit.duration - limit.infeasible <= 1e-3
    assert limit.program.success and limit.program.request.duration == limit.duration
    assert limit.solves <= 15
    assert not planner.plan(MovementRequest(P0, P0 + D(36), 1.0, limit.infeasible),
                            warm_start=limit.program, verify=False).solver.converged


def test_the_reference_is_its_own_best_scaled_duration(planner, reference):
    scaled = scaling.scaled_duration(planner, P0, P0 + D(36), 1.0)
    assert scaled.program.request.duration == pytest.approx(0.22, abs=0.006)
    assert scaled.fit.error < 0.003
    assert scaled.program.success and scaled.program.verification.final_error_deg < 0.1
    assert scaled.solves == len(scaled.tried) + 1 <= 20


def test_lower_pulse_heights_scale_at_longer_durations(planner):
    durations = [scaling.scaled_duration(planner, P0, P0 + D(36), p_h).program.request.duration
                 for p_h in (1.0, 0.5, 0.3)]
    assert durations == sorted(durations) and durations[-1] > 0.35


def test_scaled_pulse_height(planner):
    fast = scaling.scaled_pulse_height(planner, P0, P0 + D(36), 0.22)
    assert fast.program.request.p_h == 1.0 and fast.fit.error < 1e-6
    slow = scaling.scaled_pulse_height(planner, P0, P0 + D(36), 0.4)
    assert 0.3 <= slow.program.request.p_h <= 0.5
    untuned = planner.plan(MovementRequest(P0, P0 + D(36), 1.0, 0.4), verify=False)
    assert slow.fit.error < scaling.scaling_error(untuned, scaling.reference_movement(planner)).error


@pytest.mark.parametrize("p0, pf, p_h, text", [
    (D(80), D(80), 1.0, "velocity scaling needs a movement: pf = p0"),
    (D(80), D(116), 0.0, r"p_h = 0 is outside the allowed range \(0, 1\]"),
    (math.nan, D(116), 1.0, "p0 = nan is not a finite number"),
])
def test_bad_scaling_requests_are_named(planner, p0, pf, p_h, text):
    with pytest.raises(InvalidInputError, match=text):
        scaling.scaled_duration(planner, p0, pf, p_h)


def test_cli_plan_chooses_the_duration_by_velocity_scaling(tmp_path, capsys):
    assert main(["plan", "--duration", "auto", "--no-plot", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "program.json").read_text())
    assert data["success"] and data["inputs"]["duration"] == pytest.approx(0.22, abs=0.006)
    assert "chosen by velocity scaling" in capsys.readouterr().out
    assert main(["plan", "--duration", "auto", "--pf", "80", "--out", str(tmp_path)]) == 2
    assert "velocity scaling needs a movement" in capsys.readouterr().err


def test_the_reference_cache_is_a_bounded_lru(planner, reference):
    """A service asked about many RI gains keeps at most REFERENCE_CACHE_SIZE references."""
    size = scaling.REFERENCE_CACHE_SIZE
    gains = [1.0 + 0.25 * i for i in range(1, size + 2)]       # one more than fits
    programs = {}
    for gain in gains:
        programs[gain] = scaling.reference_movement(planner, ModelParameters(r_f=gain, r_e=gain))
        scaling.reference_movement(planner)                     # the default stays recent
        assert scaling.cached_references() <= size
    assert scaling.cached_references() == size
    assert scaling.reference_movement(planner) is reference, "recently used: kept"
    assert scaling.reference_movement(planner, ModelParameters(r_f=gains[-1], r_e=gains[-1])) \
        is programs[gains[-1]]
    again = scaling.reference_movement(planner, ModelParameters(r_f=gains[0], r_e=gains[0]))
    assert again is not programs[gains[0]], "least recently used: evicted and planned again"
    assert again.cost == pytest.approx(programs[gains[0]].cost, rel=1e-9)


class _CountingPlans:
    """A planner wrapper that counts plan() calls."""

    def __init__(self, planner):
        self._planner, self.calls = planner, 0
        self.intervals = planner.intervals

    def plan(self, *args, **kwargs):
        self.calls += 1
        return self._planner.plan(*args, **kwargs)


@pytest.mark.parametrize("changes, named", [({"c_rest": 0.05}, "c_rest = 0.05"),
                                            ({"inertia": 0.2}, "inertia = 0.2")])
def test_an_infeasible_reference_is_an_invalid_input_the_user_can_act_on(planner, changes, named):
    params = ModelParameters(**changes)
    counting = _CountingPlans(planner)
    for call in (scaling.warm_up, scaling.reference_movement, scaling.warm_up):
        with pytest.raises(InvalidInputError) as caught:
            call(counting, params)
        text = str(caught.value)
        assert text.startswith("velocity scaling (duration = 0) needs the reference movement")
        assert "it is infeasible (IPOPT: Infeasible_Problem_Detected)" in text
        assert f"with these model parameters: {named}." in text
        assert "Give the duration explicitly" in text
    assert counting.calls == 1, "the failed reference is cached, not re-solved per request"
    with pytest.raises(InvalidInputError, match="needs the reference movement"):
        scaling.scaled_duration(planner, P0, P0 + D(36), 0.5, params)
    explicit = planner.plan(MovementRequest(P0, P0 + D(36), 1.0, 0.4), params, verify=False)
    assert explicit.solver.converged, "explicit durations still work with these parameters"
