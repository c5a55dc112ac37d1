"""Velocity-scaled requests to the motor_program service: PlanMovement with duration = 0.

Starts the node and a client in this process (DDS on loopback, ROS_DOMAIN_ID from the
environment), then times the round trip of each request from call to answer, repeated; the node
chooses the duration by velocity scaling (scaling.scaled_duration). Prints a markdown table.
Run: source tools/ros_env.sh && ROS_DOMAIN_ID=63 python benchmarks/bench_scaling.py
"""

import argparse
import math
import os
import statistics
import time

import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.core.names import PLAN_SERVICE
from elbow_motor_program_interfaces.srv import PlanMovement

#: (P0 [deg], Pf [deg], P_h): the paper's movements and a few others, flexion and extension.
MOVEMENTS = [(80, 116, 1.0), (80, 116, 0.3), (80, 104, 0.5), (80, 152, 0.3), (116, 80, 0.6),
             (40, 130, 0.4)]


def call(executor, client, request, timeout=30.0):
    start = time.perf_counter()
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    if not future.done():
        raise RuntimeError(f"no answer within {timeout} s")
    return future.result(), time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "63")))
    start = time.perf_counter()
    server = MotorProgramNode(context=context)
    startup = time.perf_counter() - start
    client_node = Node("bench_scaling_client", context=context)
    client = client_node.create_client(PlanMovement, PLAN_SERVICE)
    executor = MultiThreadedExecutor(num_threads=3, context=context)
    executor.add_node(server)
    executor.add_node(client_node)
    try:
        if not client.wait_for_service(timeout_sec=10.0):
            raise RuntimeError(f"{PLAN_SERVICE} not available")
        print(f"node start-up (planner, reference movement, warm-start solver): {startup:.2f} s\n")
        print("| P0 -> Pf (deg) | P_h | chosen t_f (s) | solves | round trip, first (ms) "
              f"| round trip, median of {args.repeats} (ms) | success |")
        print("|---|---|---|---|---|---|---|")
        worst = 0.0
        for p0, pf, p_h in MOVEMENTS:
            request = PlanMovement.Request(p0=math.radians(p0), pf=math.radians(pf), p_h=p_h,
                                           duration=0.0)
            answers = [call(executor, client, request) for _ in range(args.repeats)]
            response, first = answers[0]
            times = [elapsed for _, elapsed in answers]
            worst = max(worst, max(times))
            solves = response.message.split(" solves)")[0].rsplit(", ", 1)[-1]
            print(f"| {p0} -> {pf} | {p_h:g} | {response.duration:.3f} | {solves} | "
                  f"{1000 * first:.0f} | {1000 * statistics.median(times):.0f} | "
                  f"{response.success} |")
        print(f"\nslowest velocity-scaled request: {1000 * worst:.0f} ms "
              f"({'under' if worst < 1.0 else 'OVER'} the 1 s target)")
    finally:
        executor.shutdown(timeout_sec=5.0)
        server.destroy_node()
        client_node.destroy_node()
        rclpy.shutdown(context=context)


if __name__ == "__main__":
    main()
