"""Timing of the fes_stimulation node at 40 Hz under planner load.

The node runs in a process of its own, spun as it ships (``ros.main.run_node``: a
SingleThreadedExecutor, one one-shot timer per pulse), while another process solves the paper's
OCP back to back (planner load). This process publishes a 4 s program and records when each
StimulationCommand arrives. Printed: the period between arrivals and the lateness of each
arrival behind its stamp (the pulse instant), p50 / p99 / max, and the same for the naive
reference measured in the same run: the node spun by a MultiThreadedExecutor (see
/work/shared/ROS-ON-PIP.md on its message rates).

    python benchmarks/bench_stimulation.py [--duration 4]
"""

import argparse
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CALIBRATION = REPO / "config" / "fes_calibration.yaml"

NODE = """
import sys
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from elbow_motor_program.ros.fes_stimulation_node import FesStimulationNode, main
overrides = ["--ros-args", "-p", "calibration_file:={calibration}", "-p", "watchdog_timeout:=10.0"]
if "{executor}" == "single":
    sys.exit(main(overrides))
rclpy.init(args=overrides)
node = FesStimulationNode()
executor = MultiThreadedExecutor(num_threads=2)
executor.add_node(node)
try:
    executor.spin()
except KeyboardInterrupt:
    pass
"""

LOAD = """
import math
from elbow_motor_program import MotorProgramPlanner, MovementRequest
planner = MotorProgramPlanner(100)
k = 0
while True:
    k += 1
    planner.plan(MovementRequest(math.radians(80), math.radians(80 + 10 + k % 40), 1.0, 0.4))
"""


def measure(executor_kind, program, duration, domain):
    import rclpy
    from elbow_motor_program_interfaces.msg import MotorProgram, StimulationCommand
    from rclpy.executors import SingleThreadedExecutor

    from elbow_motor_program.core.names import PROGRAM_TOPIC, STIMULATION_TOPIC
    from elbow_motor_program.ros.conversions import program_message
    from elbow_motor_program.ros.qos import PROGRAM_QOS

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    node = subprocess.Popen([sys.executable, "-c", NODE.format(calibration=CALIBRATION,
                                                              executor=executor_kind)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain)
    probe = rclpy.create_node("bench_probe", context=context)
    arrivals, stamps = [], []

    def on_command(message):
        arrivals.append(probe.get_clock().now().nanoseconds)
        stamps.append(message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec)

    probe.create_subscription(StimulationCommand, STIMULATION_TOPIC, on_command, 1000)
    publisher = probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    try:
        deadline = time.monotonic() + 30
        while probe.count_subscribers(PROGRAM_TOPIC) < 1 or probe.count_publishers(
                STIMULATION_TOPIC) < 1:
            if time.monotonic() > deadline or node.poll() is not None:
                raise RuntimeError("fes_stimulation did not come up")
            executor.spin_once(timeout_sec=0.05)
        start = probe.get_clock().now().nanoseconds + 2_000_000_000  # conversion fits before
        publisher.publish(program_message(program, "elbow", start))
        end = time.monotonic() + duration + 2.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.shutdown(context=context)
        node.terminate()
        node.wait(timeout=10)
    arrivals, stamps = np.array(arrivals) * 1e-9, np.array(stamps) * 1e-9
    return np.diff(arrivals), arrivals - stamps


def summary(label, periods, lateness):
    p = 1e3 * np.percentile(np.abs(periods - 0.025), [50, 99])
    late = 1e3 * np.percentile(lateness, [50, 99])
    print(f"{label:<28} {len(periods) + 1:4d} pulses  period jitter |T - 25 ms| p50 {p[0]:6.2f} "
          f"p99 {p[1]:6.2f} max {1e3 * np.abs(periods - 0.025).max():6.2f} ms; lateness p50 "
          f"{late[0]:6.2f} p99 {late[1]:6.2f} ms")
    return p


def conversion(programs, repeats=5):
    """Median time to convert each program with each drive design (period mean: the reference)."""
    from elbow_motor_program.core.outputs.stimulation import (DRIVE_DESIGNS, load_calibration,
                                                              stimulation_schedule)
    from elbow_motor_program.core.outputs.trajectory import program_states
    calibration = load_calibration(CALIBRATION)
    print("\n| program | " + " | ".join(f"{d} conversion (ms)" for d in DRIVE_DESIGNS)
          + " | ratio matched / period_mean |\n|---|---|---|---|")
    for label, program in programs:
        commands = program.commands()
        states = program_states(commands, program.parameters)
        times = {}
        for design in DRIVE_DESIGNS:
            samples = []
            for _ in range(repeats):
                begin = time.perf_counter()
                stimulation_schedule(commands, states, program.parameters, calibration, 40.0,
                                     design=design)
                samples.append(time.perf_counter() - begin)
            times[design] = 1e3 * float(np.median(samples))
        print(f"| {label} | " + " | ".join(f"{times[d]:.1f}" for d in DRIVE_DESIGNS)
              + f" | {times['matched'] / times['period_mean']:.1f} |")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0, help="program length [s]")
    args = parser.parse_args(argv)
    from elbow_motor_program import MotorProgramPlanner, MovementRequest
    # 10 ms intervals: on 100 intervals a 4 s program's RK4 steps (40 ms, tau_N = 29 ms) leave
    # the independent re-simulation 1.9 deg off the plan and the planner reports a failure
    intervals = max(100, int(math.ceil(args.duration / 0.01)))
    program = MotorProgramPlanner(intervals).plan(MovementRequest(
        math.radians(80), math.radians(116), 1.0, args.duration))
    assert program.success, program.message
    fig2 = MotorProgramPlanner(100).plan(MovementRequest(math.radians(80), math.radians(116), 1.0,
                                                         0.25))
    conversion([("Fig. 2 (0.25 s)", fig2), (f"80->116 deg in {args.duration:g} s", program)])
    domain = 1 + (int(os.environ.get("ROS_DOMAIN_ID", "42")) + 50) % 101
    load = subprocess.Popen([sys.executable, "-c", LOAD], stdout=subprocess.DEVNULL)
    try:
        time.sleep(1.0)  # the load process builds its planner first
        shipped = summary("SingleThreadedExecutor", *measure("single", program, args.duration,
                                                             domain))
        naive = summary("MultiThreadedExecutor (ref)", *measure("multi", program, args.duration,
                                                                domain))
    finally:
        load.terminate()
        load.wait(timeout=10)
    print(f"p99 jitter ratio reference / shipped: {naive[1] / shipped[1]:.2f}")


if __name__ == "__main__":
    main()
