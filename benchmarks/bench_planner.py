"""Planner speed: build time, cold and warm-started solve times for 50, 100 and 200 intervals.

Cold: the Fig. 2 movement from the default initial guess, repeated. Warm: a chain of neighbouring
requests (amplitude +1 deg and duration +5 ms per step), each warm-started from the previous
solution, as in a parameter sweep or a controller re-planning. Times are IPOPT wall times of
the solve (verification excluded; its cost is reported separately). Prints a markdown table.
"""

import argparse
import math
import statistics
import time

from elbow_motor_program import MotorProgramPlanner
from elbow_motor_program import MovementRequest
from elbow_motor_program.core.verification import resimulate

D = math.radians


def bench(intervals, repeats):
    start = time.perf_counter()
    planner = MotorProgramPlanner(intervals)
    build = time.perf_counter() - start
    fig2 = MovementRequest(D(80), D(116), 1.0, 0.25)
    cold = [planner.plan(fig2, verify=False) for _ in range(repeats)]
    previous, warm = cold[-1], []
    for step in range(1, repeats + 1):
        request = MovementRequest(D(80), D(116 + step), 1.0, 0.25 + 0.005 * step)
        previous = planner.plan(request, warm_start=previous, verify=False)
        warm.append(previous)
    start = time.perf_counter()
    resimulate(cold[-1])
    verify = time.perf_counter() - start
    assert all(p.solver.converged for p in cold + warm)
    return {
        "intervals": intervals,
        "build_s": build,
        "cold_ms": 1000 * statistics.median(p.solver.wall_s for p in cold),
        "cold_iter": cold[0].solver.iterations,
        "warm_ms": 1000 * statistics.median(p.solver.wall_s for p in warm),
        "warm_iter": statistics.median(p.solver.iterations for p in warm),
        "verify_ms": 1000 * verify,
        "cost": cold[0].cost,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    print("| intervals | build (s) | cold solve median (ms) | cold iterations | warm solve median (ms) "
          "| warm iterations (median) | verification (ms) | J |")
    print("|---|---|---|---|---|---|---|---|")
    for intervals in (50, 100, 200):
        r = bench(intervals, args.repeats)
        print(f"| {r['intervals']} | {r['build_s']:.2f} | {r['cold_ms']:.0f} | {r['cold_iter']} | "
              f"{r['warm_ms']:.0f} | {r['warm_iter']:.0f} | {r['verify_ms']:.0f} | {r['cost']:.2f} |")


if __name__ == "__main__":
    main()
