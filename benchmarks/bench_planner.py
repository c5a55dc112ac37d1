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
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.model.parameters import symbolic_parameters
from elbow_motor_program.core.planning.ocp import initial_guess, split_decision
from elbow_motor_program.core.planning.verification import resimulate

D = math.radians
FIG2 = MovementRequest(D(80), D(116), 1.0, 0.25)
TARGET = 0.35


def naive_reference(planner, request, params):
    """A function timing one naive reference solve: () -> (wall [s], iterations, J)."""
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

    def reorder(decision):  # the planner's stage-wise vector to states-then-controls
        s, c = split_decision(decision, n)
        return np.concatenate([s.ravel(order="F"), c.ravel(order="F")])
    lbx, ubx, _, _ = planner.bounds(request, params)
    arguments = {"x0": reorder(initial_guess(request, params, n)), "lbx": reorder(lbx),
                 "ubx": reorder(ubx),
                 "lbg": np.concatenate([np.zeros(6 * n), np.full(n + 1, params.beta_offset_min)]),
                 "ubg": np.concatenate([np.zeros(6 * n), np.full(n + 1, params.beta_offset_max)]),
                 "p": np.concatenate([[request.duration], params.as_vector()])}

    def solve():
        start = time.perf_counter()
        solution = solver(**arguments)
        wall = time.perf_counter() - start
        assert solver.stats()["success"]
        return wall, solver.stats()["iter_count"], float(solution["f"])
    return solve


def timed_plan(planner, request, warm_start=None):
    start = time.perf_counter()
    program = planner.plan(request, warm_start=warm_start)
    assert program.success, program.message
    return time.perf_counter() - start, program


def bench(repeats, configurations, intervals=100):
    """Round robin, so that every configuration and the reference see the same load: per
    repeat one reference solve, then per configuration one cold plan() of Fig. 2 and one warm
    plan() of the next request of a chain of neighbours (amplitude +1 deg, duration +5 ms)."""
    params = ModelParameters()
    rows = []
    for name, options in configurations:
        start = time.perf_counter()
        planner = MotorProgramPlanner(intervals, options)
        rows.append({"solver": name, "intervals": intervals, "planner": planner,
                     "build_s": time.perf_counter() - start, "cold": [], "warm": [],
                     "previous": planner.plan(FIG2, verify=False)})
    reference = naive_reference(rows[0]["planner"], FIG2, params)
    reference_runs = []
    for step in range(1, repeats + 1):
        reference_runs.append(reference())
        neighbour = MovementRequest(D(80), D(116 + step), 1.0, 0.25 + 0.005 * step)
        for row in rows:
            row["cold"].append(timed_plan(row["planner"], FIG2))
            row["warm"].append(timed_plan(row["planner"], neighbour, row["previous"]))
            row["previous"] = row["warm"][-1][1]
    for row in rows:
        cold, warm = row.pop("cold"), row.pop("warm")
        row.update({
            "cold_ms": 1000 * statistics.median(p.solver.wall_s for _, p in cold),
            "cold_plan_ms": 1000 * statistics.median(t for t, _ in cold),
            "cold_iter": cold[0][1].solver.iterations,
            "warm_ms": 1000 * statistics.median(p.solver.wall_s for _, p in warm),
            "warm_plan_ms": 1000 * statistics.median(t for t, _ in warm),
            "warm_iter": statistics.median(p.solver.iterations for _, p in warm),
            "cost": cold[0][1].cost, "program": cold[-1][1],
        })
    wall = 1000 * statistics.median(w for w, _, _ in reference_runs)
    return rows, (wall, reference_runs[0][1], reference_runs[0][2])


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
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--compiled", action="store_true",
                        help="also the opt-in compiled evaluation (a first run compiles each "
                             "solver's NLP for one to two minutes; the build column shows it)")
    args = parser.parse_args()
    # the default options first (compiled="auto": compiled if `make build` cached the NLP), then
    # each solver on CasADi's virtual machine; --compiled adds Fatrop compiled (compiles once)
    configurations = [("ipopt (default)", SolverOptions()),
                      ("ipopt", SolverOptions(compiled=False)),
                      ("fatrop", SolverOptions(solver="fatrop", compiled=False))]
    if args.compiled:
        configurations += [("fatrop", SolverOptions(solver="fatrop", compiled=True))]
    rows, (reference_ms, reference_iter, reference_cost) = bench(args.repeats, configurations)
    print(f"naive reference (SX nlpsol, IPOPT defaults, states-then-controls, cold, Fig. 2, 100 "
          f"intervals): {reference_ms:.1f} ms, {reference_iter} iterations, J = {reference_cost:.3f}")
    print()
    print("| solver | evaluation | intervals | build (s) | cold solve median (ms) | cold iterations "
          "| cold plan() with verification (ms) | ratio to reference | warm solve median (ms) "
          "| warm iterations (median) | warm plan() with verification (ms) | ratio to reference | J |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['planner'].evaluation} | {r['intervals']} | {r['build_s']:.2f} | "
              f"{r['cold_ms']:.1f} | "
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
