"""Stage-wise NLP with IPOPT and Fatrop, the J >= 0 fix, and the compiled verification."""

import math

import numpy as np
import pytest

from elbow_motor_program import InvalidInputError
from elbow_motor_program.core.errors import ElbowMotorProgramError
from elbow_motor_program import MotorProgramPlanner
from elbow_motor_program import MovementRequest
from elbow_motor_program import SolverOptions
from elbow_motor_program.core.planning.ocp import join_decision, precompile, split_decision
from elbow_motor_program.core.planning.verification import resimulate

D = math.radians
MOVEMENTS = {
    "fig2": MovementRequest(D(80), D(116), 1.0, 0.25),
    "extension": MovementRequest(D(116), D(80), 1.0, 0.25),
    "low_pulse": MovementRequest(D(80), D(116), 0.3, 0.4),
}
#: Both solvers must find the same optimum: the speed issue's 0.1 % (two local optima of the
#: P_h = 0.3 movement differ by 0.06 %).
SAME_COST_REL = 1e-3
#: Verdict threshold of the planner (MotorProgramPlanner: 0.5 deg) and the agreement asked of
#: the two verification integrators (both integrate to 1e-8 rad or better).
REACH_DEG = 0.5
VERIFICATION_AGREEMENT_DEG = 1e-4
#: The smallest grid the planner accepts: the compiled-evaluation test compiles it in seconds.
MIN_GRID = 10


@pytest.fixture(scope="module")
def fatrop():
    return MotorProgramPlanner(100, SolverOptions(solver="fatrop"))


@pytest.mark.parametrize("name", sorted(MOVEMENTS))
def test_ipopt_and_fatrop_find_the_same_optimum(planner, fatrop, name):
    by_ipopt, by_fatrop = planner.plan(MOVEMENTS[name]), fatrop.plan(MOVEMENTS[name])
    assert by_ipopt.success and by_fatrop.success, (by_ipopt.message, by_fatrop.message)
    assert by_fatrop.solver.solver == "fatrop" and "Fatrop" in by_fatrop.message
    assert by_fatrop.cost == pytest.approx(by_ipopt.cost, rel=SAME_COST_REL)


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_warm_start_works_with_both_solvers(planner, fatrop, solver):
    chosen = planner if solver == "ipopt" else fatrop
    neighbour = MovementRequest(D(80), D(118), 1.0, 0.26)
    previous = chosen.plan(MOVEMENTS["fig2"], verify=False)
    cold = chosen.plan(neighbour, verify=False)
    warm = chosen.plan(neighbour, warm_start=previous, verify=False)
    assert warm.solver.warm_started and warm.solver.converged
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    assert warm.solver.iterations < cold.solver.iterations


def test_warm_start_across_solvers(planner, fatrop):
    previous = fatrop.plan(MOVEMENTS["fig2"], verify=False)
    warm = planner.plan(MovementRequest(D(80), D(118), 1.0, 0.26), warm_start=previous)
    assert warm.success, warm.message


def test_slow_movement_has_no_negative_effort(planner, fatrop):
    slow = MovementRequest(D(80), D(116), 1.0, 3.0)
    program = planner.plan(slow, verify=False)
    assert program.solver.converged
    assert program.cost >= 0.0 and np.all(program.sigma >= 0.0)
    alone = MotorProgramPlanner(100, SolverOptions(solver="fatrop", fallback=False)).plan(
        slow, verify=False)
    assert not alone.solver.converged or (alone.cost >= 0.0 and np.all(alone.sigma >= 0.0))
    other = fatrop.plan(slow, verify=False)  # falls back to IPOPT if Fatrop's J is negative
    assert other.solver.converged and other.cost >= 0.0 and np.all(other.sigma >= 0.0)


def test_stage_wise_decision_round_trip(planner):
    program = planner.plan(MOVEMENTS["fig2"], verify=False)
    states, controls = split_decision(program.decision, 100)
    np.testing.assert_array_equal(join_decision(states, controls), program.decision)
    np.testing.assert_array_equal(states[0], program.theta)
    np.testing.assert_array_equal(controls[1], program.N[:-1])
    np.testing.assert_allclose(controls[0], program.beta_dot, rtol=1e-6, atol=1e-6)


def test_fatrop_failure_falls_back_to_ipopt(fatrop):
    too_fast = MovementRequest(D(80), D(116), 0.2, 0.12)
    alone = MotorProgramPlanner(100, SolverOptions(solver="fatrop", fallback=False)).plan(too_fast)
    assert not alone.success and "Fatrop ended with" in alone.message
    assert alone.verification.method == "not run (Fatrop did not converge)"
    program = fatrop.plan(too_fast)
    assert not program.success and program.solver.solver == "ipopt"
    assert program.solver.status == "Infeasible_Problem_Detected"
    assert program.solver.fallback_from == "fatrop" and alone.solver.fallback_from == ""


def test_unknown_solver_is_named():
    with pytest.raises(InvalidInputError, match="solver = 'snopt' is not one of 'ipopt', 'fatrop'"):
        SolverOptions(solver="snopt")


@pytest.mark.parametrize("intervals, request_", [
    (100, MOVEMENTS["fig2"]),
    (100, MOVEMENTS["low_pulse"]),
    (100, MovementRequest(D(80), D(116), 1.0, 3.0)),  # fails: coarse for 3 s (0.57 deg)
    (20, MovementRequest(D(80), D(116), 1.0, 0.25)),  # coarse grid
    (100, MovementRequest(D(30), D(130), 1.0, 0.6)),
])
def test_compiled_verification_agrees_with_scipy(intervals, request_):
    program = MotorProgramPlanner(intervals).plan(request_, verify=False)
    assert program.solver.converged
    compiled, reference = resimulate(program), resimulate(program, method="scipy")
    assert "Dormand-Prince" in compiled.method and "solve_ivp" in reference.method
    for field in ("final_error_deg", "max_deviation_deg"):
        assert getattr(compiled, field) == pytest.approx(getattr(reference, field),
                                                         abs=VERIFICATION_AGREEMENT_DEG)
    verdict = [max(v.final_error_deg, v.max_deviation_deg) <= REACH_DEG for v in (compiled, reference)]
    assert verdict[0] == verdict[1]


def test_unknown_verification_method_is_named(planner):
    program = planner.plan(MOVEMENTS["fig2"], verify=False)
    with pytest.raises(ValueError, match="method = 'euler' is not one of"):
        resimulate(program, method="euler")


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_compiled_evaluation_is_cached_and_gives_the_same_program(tmp_path, solver):
    """Opt-in compiled NLP functions (a small grid: compiling 100 intervals takes about a
    minute): the first planner compiles into the cache, the second loads it."""
    request = MovementRequest(D(80), D(116), 1.0, 0.25)
    options = SolverOptions(solver=solver, compiled=True, cache_dir=str(tmp_path))
    compiled = MotorProgramPlanner(MIN_GRID, options)
    libraries = list(tmp_path.glob("*.so"))
    assert len(libraries) == 1 and solver in libraries[0].name
    stamp = libraries[0].stat().st_mtime_ns
    again = MotorProgramPlanner(MIN_GRID, options).plan(request, verify=False)
    assert [p.stat().st_mtime_ns for p in tmp_path.glob("*.so")] == [stamp], "loaded, not rebuilt"
    reference = MotorProgramPlanner(MIN_GRID, SolverOptions(solver=solver, compiled=False))
    assert reference.evaluation == "virtual machine" and compiled.evaluation == "compiled"
    reference = reference.plan(request, verify=False)
    program = compiled.plan(request, verify=False)
    assert program.solver.converged and again.solver.converged
    assert program.cost == pytest.approx(reference.cost, rel=1e-9)
    assert program.solver.iterations == reference.solver.iterations
    # the default, "auto": the cache's compiled file when it holds this NLP, never a compile
    auto = MotorProgramPlanner(MIN_GRID, SolverOptions(solver=solver, cache_dir=str(tmp_path)))
    assert auto.evaluation == "compiled"
    empty = tmp_path / "empty"
    auto = MotorProgramPlanner(MIN_GRID, SolverOptions(solver=solver, cache_dir=str(empty)))
    assert auto.evaluation == "virtual machine" and not empty.exists()


def test_precompile_fills_the_cache_once(tmp_path):
    first = precompile(MIN_GRID, ("ipopt",), cache_dir=str(tmp_path))
    second = precompile(MIN_GRID, ("ipopt",), cache_dir=str(tmp_path))
    assert [entry[4] for entry in first + second] == ["compiled", "cached"]
    assert first[0][2] == second[0][2] and first[0][2].exists()
    with pytest.raises(InvalidInputError, match="compiled = 'yes' is not one of"):
        SolverOptions(compiled="yes")


def test_a_damaged_cache_entry_falls_back_or_is_compiled_again(tmp_path):
    planner = MotorProgramPlanner(MIN_GRID, SolverOptions(compiled=False, cache_dir=str(tmp_path)))
    library = planner._compiled_path("ipopt", planner._nlps["rest"])
    library.write_bytes(b"not a shared object")
    auto = MotorProgramPlanner(MIN_GRID, SolverOptions(cache_dir=str(tmp_path)))
    assert auto.evaluation == "virtual machine"
    assert auto.plan(MovementRequest(D(80), D(116), 1.0, 0.25), verify=False).solver.converged
    repaired = MotorProgramPlanner(MIN_GRID, SolverOptions(compiled=True, cache_dir=str(tmp_path)))
    assert repaired.evaluation == "compiled" and library.read_bytes()[:4] == b"\x7fELF"


def test_a_compile_without_gcc_is_a_sentence(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # no gcc on it
    with pytest.raises(ElbowMotorProgramError, match="cannot compile the NLP functions.*virtual machine"):
        precompile(MIN_GRID, ("ipopt",), cache_dir=str(tmp_path / "cache"))
    assert not list((tmp_path / "cache").glob("*.so"))
