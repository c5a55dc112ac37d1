"""Planner speed against a naive reference solve measured in the same run.

Naive reference: the same OCP (RK4 multiple shooting, 100 intervals, t_f and the model
parameters as NLP parameters) as one CasADi SX ``nlpsol`` with IPOPT defaults, variables
states-then-controls, cold from the minimum-jerk guess. Against it, for IPOPT and Fatrop:
in-process ``plan()`` with verification, cold (the Fig. 2 movement from the default guess) and
warm (a chain of neighbouring requests, amplitude +1 deg and duration +5 ms per step, each
warm-started from the previous solution); target: plan() at most 0.35 x the reference. Also the
verification alone (compiled Dormand-Prince against scipy's solve_ivp). Prints markdown tables.
"""

import argparse
import math
import statistics
import time

import casadi
import numpy as np

from elbow_motor_program import ModelParameters, MotorProgramPlanner, MovementRequest, SolverOptions
from elbow_motor_program.core import model
from elbow_motor_program.core.parameters import symbolic_parameters
from elbow_motor_program.core.planner import initial_guess, split_decision
from elbow_motor_program.core.verification import resimulate

D = math.radians
FIG2 = MovementRequest(D(80), D(116), 1.0, 0.25)
TARGET = 0.35


def naive_reference(planner, request, params, repeats):
    """Median wall time [s], iterations and J of the naive reference solve."""
    n = planner.intervals
    states, controls = casadi.SX.sym("x", 6, n + 1), casadi.SX.sym("u", 2, n)
    duration = casadi.SX.sym("t_f")
    vector = casadi.SX.sym("model", len(ModelParameters.names()))
    x, u = casadi.SX.sym("x1", 6), casadi.SX.sym("u1", 2)
    # The RK4 step mapped over the grid as in the planner: the ratios then show what ordering,
    # options, scaling and the compiled verification buy, not a different expression graph.
    step = casadi.Function("rk4", [x, u, vector, duration],
                           list(model.rk4_step(x, u, duration / n, symbolic_parameters(vector))))
    next_states, efforts = step.map(n)(states[:, :-1], controls, vector, duration)
    nlp = {"x": casadi.vertcat(casadi.vec(states), casadi.vec(controls)),
           "p": casadi.vertcat(duration, vector), "f": casadi.sum2(efforts),
           "g": casadi.vertcat(casadi.vec(states[:, 1:] - next_states),
                               (states[2, :] - states[0, :]).T)}
    solver = casadi.nlpsol("naive", "ipopt", nlp, {"ipopt": {"print_level": 0, "sb": "yes"},
                                                  "print_time": False})
    # Same bounds as the planner's, reordered to states-then-controls.
    def reorder(vector):
        s, c = split_decision(vector, n)
        return np.concatenate([s.ravel(order="F"), c.ravel(order="F")])
    lbx, ubx, lbg, ubg = planner.bounds(request, params)
    lbg = np.concatenate([np.zeros(6 * n), np.full(n + 1, params.beta_offset_min)])
    ubg = np.concatenate([np.zeros(6 * n), np.full(n + 1, params.beta_offset_max)])
    arguments = {"x0": reorder(initial_guess(request, params, n)), "lbx": reorder(lbx),
                 "ubx": reorder(ubx), "lbg": lbg, "ubg": ubg,
                 "p": np.concatenate([[request.duration], params.as_vector()])}
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        solution = solver(**arguments)
        times.append(time.perf_counter() - start)
    assert solver.stats()["success"]
    return statistics.median(times), solver.stats()["iter_count"], float(solution["f"])


def timed_plans(planner, requests, warm):
    results, previous = [], None
    for request in requests:
        start = time.perf_counter()
        program = planner.plan(request, warm_start=previous if warm else None)
        results.append((time.perf_counter() - start, program))
        previous = program
    assert all(program.success for _, program in results), [p.message for _, p in results]
    return results


def bench(intervals, repeats, params=ModelParameters()):
    rows = []
    for solver in ("ipopt", "fatrop"):
        start = time.perf_counter()
        planner = MotorProgramPlanner(intervals, SolverOptions(solver=solver))
        build = time.perf_counter() - start
        cold = timed_plans(planner, [FIG2] * repeats, warm=False)
        chain = [MovementRequest(D(80), D(116 + s), 1.0, 0.25 + 0.005 * s) for s in range(repeats + 1)]
        warm = timed_plans(planner, chain, warm=True)[1:]
        rows.append({
            "solver": solver, "intervals": intervals, "build_s": build,
            "cold_ms": 1000 * statistics.median(p.solver.wall_s for _, p in cold),
            "cold_plan_ms": 1000 * statistics.median(t for t, _ in cold),
            "cold_iter": cold[0][1].solver.iterations,
            "warm_ms": 1000 * statistics.median(p.solver.wall_s for _, p in warm),
            "warm_plan_ms": 1000 * statistics.median(t for t, _ in warm),
            "warm_iter": statistics.median(p.solver.iterations for _, p in warm),
            "cost": cold[0][1].cost, "program": cold[-1][1], "planner": planner,
        })
    return rows


def verification_ms(program, method, repeats):
    resimulate(program, method)  # builds the compiled simulators once
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        resimulate(program, method)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    rows = bench(100, args.repeats)
    reference_s, reference_iter, reference_cost = naive_reference(
        rows[0]["planner"], FIG2, ModelParameters(), args.repeats)
    reference_ms = 1000 * reference_s
    print(f"naive reference (SX nlpsol, IPOPT defaults, states-then-controls, cold, Fig. 2, 100 "
          f"intervals): {reference_ms:.1f} ms, {reference_iter} iterations, J = {reference_cost:.3f}")
    print()
    print("| solver | intervals | build (s) | cold solve median (ms) | cold iterations | cold plan() "
          "with verification (ms) | ratio to reference | warm solve median (ms) "
          "| warm iterations (median) | warm plan() with verification (ms) | ratio to reference | J |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['intervals']} | {r['build_s']:.2f} | {r['cold_ms']:.1f} | "
              f"{r['cold_iter']} | {r['cold_plan_ms']:.1f} | {r['cold_plan_ms'] / reference_ms:.2f} | "
              f"{r['warm_ms']:.1f} | {r['warm_iter']:.0f} | {r['warm_plan_ms']:.1f} | "
              f"{r['warm_plan_ms'] / reference_ms:.2f} | {r['cost']:.3f} |")
    print(f"\ntarget: plan() with verification at most {TARGET} x the reference "
          f"({TARGET * reference_ms:.1f} ms)")
    program = rows[0]["program"]
    compiled, scipy_ms = verification_ms(program, "dopri", args.repeats), verification_ms(
        program, "scipy", max(3, args.repeats // 3))
    print(f"\n| verification of Fig. 2 | median (ms) | ratio to reference |\n|---|---|---|\n"
          f"| compiled Dormand-Prince (default) | {compiled:.2f} | {compiled / reference_ms:.3f} |\n"
          f"| scipy solve_ivp DOP853 (former) | {scipy_ms:.2f} | {scipy_ms / reference_ms:.3f} |")


if __name__ == "__main__":
    main()
