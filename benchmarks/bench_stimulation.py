"""fes_stimulation at 40 Hz while replans arrive: where the conversion runs, and what it costs.

Part 1, conversion cost (this process): each program converted with the period-mean design
(the reference), the matched design with CasADi's exact Jacobians (as shipped) and with finite
differences (the former design), with numpy's BLAS on one thread (as the node runs it) and, for
the matched design, on OpenBLAS's default threads; medians of ``--repeats``, ratios of the same
run.

Part 2, pulse timing: the node in a process of its own, as it ships (``ros.main.run_node``, a
SingleThreadedExecutor, one one-shot timer per pulse), while ``--load`` other processes solve
the paper's OCP back to back (both cores busy with the default 2). This process publishes a 4 s
program, then, while its pulses and its hold run, a 0.5 s replan and a 1.5 s replan (each
stamped 0.3 s ahead, spliced in), and records when each StimulationCommand arrives. Printed per
variant: the lateness of each arrival behind its stamp (the pulse instant; ``publish_lead`` 0),
p50 / p99 / max over the run and the max from each replan's publication to the end of its
conversion (+ 50 ms), and the conversion times the node logged (the base program's first).
Variants: ``conversion`` = process, thread, executor (on the pulse executor: the reference),
and executor on a MultiThreadedExecutor (the program subscription in a callback group of its
own).

    python benchmarks/bench_stimulation.py [--load 2] [--rounds 1] [--repeats 5]
"""

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CALIBRATION = REPO / "config" / "fes_calibration.yaml"
FREQUENCY = 40.0

NODE = """
import sys
import rclpy
from rclpy.executors import MultiThreadedExecutor
from elbow_motor_program.ros.fes_stimulation_node import FesStimulationNode, main
overrides = ["--ros-args", "-p", "calibration_file:={calibration}", "-p", "watchdog_timeout:=10.0",
             "-p", "armed:=true", "-p", "conversion:={conversion}"]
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

#: (label, conversion, executor) of the pulse-timing variants.
VARIANTS = (("process (shipped)", "process", "single"), ("thread", "thread", "single"),
            ("executor (reference)", "executor", "single"),
            ("executor, MultiThreadedExecutor", "executor", "multi"))
#: The scenario [s]: the base program's start after publication, when each replan is
#: published (from the base program's start), how far ahead it is stamped, how long after a
#: replan's publication its pulses count as "during the conversion", and the run's end.
BASE_LEAD, REPLAN_AT, REPLAN_LEAD, WINDOW, END = 3.0, (1.0, 2.5), 0.3, 0.3, 5.0
#: Pulses stamped up to this long after a replan's conversion ended count as "during" it [s].
MARGIN = 0.05


def plan_programs():
    """The 4 s program (10 ms intervals: on 100 the RK4 steps leave the re-simulation 1.9 deg
    off), a 0.5 s replan from its state at 1.3 s and a 1.5 s one from the 0.5 s one's final
    posture (rest), as a closed loop would send them; and Fig. 2."""
    from elbow_motor_program import MotorProgramPlanner, MovementRequest
    from elbow_motor_program.core.outputs.trajectory import states_of
    D = math.radians
    base = MotorProgramPlanner(400).plan(MovementRequest(D(80), D(116), 1.0, 4.0))
    assert base.success, base.message
    k = int(round((REPLAN_AT[0] + REPLAN_LEAD) / 4.0 * 400))
    short = MotorProgramPlanner(100).plan(
        MovementRequest.from_state(states_of(base)[:, k], D(110), 1.0, 0.5), verify=False)
    long = MotorProgramPlanner(150).plan(
        MovementRequest.from_state(states_of(short)[:, -1], D(95), 1.0, 1.5), verify=False)
    assert short.success and long.success, (short.message, long.message)
    fig2 = MotorProgramPlanner(100).plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    return base, short, long, fig2


# -- part 1: conversion cost ------------------------------------------------------------------
def conversion_costs(programs, repeats):
    from threadpoolctl import threadpool_limits

    from elbow_motor_program.core.outputs.stimulation import load_calibration, stimulation_schedule
    from elbow_motor_program.core.outputs.trajectory import states_of
    calibration = load_calibration(CALIBRATION)

    def median_ms(program, **options):
        samples = []
        for _ in range(repeats):
            begin = time.perf_counter()
            stimulation_schedule(program.commands(), states_of(program), program.parameters,
                                 calibration, FREQUENCY, **options)
            samples.append(time.perf_counter() - begin)
        return 1e3 * float(np.median(samples))

    columns = ("period_mean", "exact", "finite differences", "exact, BLAS default threads")
    print("\nConversion (ms, median of %d; BLAS on 1 thread as in the node unless said)" % repeats)
    print("| program | " + " | ".join(columns) + " | FD / exact | exact / period_mean "
          "| BLAS default / 1 thread |")
    print("|---|" + "---|" * (len(columns) + 3))
    rows = {}
    for label, program in programs:
        times = {"exact, BLAS default threads": median_ms(program)}
        with threadpool_limits(limits=1, user_api="blas"):
            times["period_mean"] = median_ms(program, design="period_mean")
            times["exact"] = median_ms(program)
            times["finite differences"] = median_ms(program, jacobian="finite_differences")
        rows[label] = times
        print(f"| {label} | " + " | ".join(f"{times[c]:.1f}" for c in columns)
              + f" | {times['finite differences'] / times['exact']:.2f}"
              f" | {times['exact'] / times['period_mean']:.1f}"
              f" | {times['exact, BLAS default threads'] / times['exact']:.2f} |")
    return rows


# -- part 2: pulse timing -----------------------------------------------------------------------
def measure(variant, programs, domain, log_path):
    import rclpy
    from elbow_motor_program_interfaces.msg import MotorProgram, StimulationCommand
    from rclpy.executors import SingleThreadedExecutor

    from elbow_motor_program.core.names import PROGRAM_TOPIC, STIMULATION_TOPIC
    from elbow_motor_program.ros.conversions import program_message
    from elbow_motor_program.ros.qos import PROGRAM_QOS

    _, conversion, executor_kind = variant
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    with open(log_path, "w") as log:
        node = subprocess.Popen([sys.executable, "-c", NODE.format(
            calibration=CALIBRATION, conversion=conversion, executor=executor_kind)],
            env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain)
    probe = rclpy.create_node("bench_probe", context=context)
    arrivals, stamps, published = [], [], []

    def on_command(message):
        arrivals.append(probe.get_clock().now().nanoseconds)
        stamps.append(message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec)

    probe.create_subscription(StimulationCommand, STIMULATION_TOPIC, on_command, 1000)
    publisher = probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)

    def spin_until(instant_ns):
        while probe.get_clock().now().nanoseconds < instant_ns:
            executor.spin_once(timeout_sec=0.005)

    try:
        deadline = time.monotonic() + 60
        while probe.count_subscribers(PROGRAM_TOPIC) < 1 or probe.count_publishers(
                STIMULATION_TOPIC) < 1 or "ready:" not in Path(log_path).read_text():
            if time.monotonic() > deadline or node.poll() is not None:
                raise RuntimeError(f"fes_stimulation did not come up:\n{Path(log_path).read_text()}")
            executor.spin_once(timeout_sec=0.05)
        base, short, long, _ = programs
        start = probe.get_clock().now().nanoseconds + int(BASE_LEAD * 1e9)
        publisher.publish(program_message(base, "elbow", start))
        for at, replan in zip(REPLAN_AT, (short, long)):
            spin_until(start + int(at * 1e9))
            published.append(probe.get_clock().now().nanoseconds)
            publisher.publish(program_message(replan, "elbow",
                                              published[-1] + int(REPLAN_LEAD * 1e9)))
        spin_until(start + int(END * 1e9))
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.shutdown(context=context)
        node.terminate()
        node.wait(timeout=10)
    text = Path(log_path).read_text()
    converted = [float(x) for x in re.findall(r"converted in ([0-9.]+) ms", text)]
    refused = [line for line in re.findall(r"(?:refused|stopped) [0-9a-f]+: [^\n]*", text)
               if "superseded" not in line and "shutting down" not in line]  # ramps and refusals
    arrivals, stamps = np.array(arrivals), np.array(stamps)
    during = np.zeros(len(stamps), dtype=bool)
    for number, instant in enumerate(published):  # from publication to the end of conversion
        length = converted[number + 1] * 1e-3 if number + 1 < len(converted) else WINDOW
        during |= (stamps >= instant) & (stamps <= instant + (length + MARGIN) * 1e9)
    return (arrivals - stamps) * 1e-9, during, converted, refused


def summary(label, lateness, during, converted, refused):
    late = 1e3 * lateness
    p50, p99 = np.percentile(late, [50, 99])
    print(f"| {label} | {len(late)} | {p50:.2f} | {p99:.2f} | {late.max():.2f} | "
          f"{late[during].max() if during.any() else math.nan:.2f} | "
          f"{', '.join(f'{c:.0f}' for c in converted)} |"
          + (f" {'; '.join(refused)}" if refused else ""))
    return p99, late.max(), late[during].max() if during.any() else math.nan


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--load", type=int, default=2, help="OCP-solving load processes")
    parser.add_argument("--rounds", type=int, default=1, help="runs of every variant")
    parser.add_argument("--repeats", type=int, default=5, help="conversions per median")
    parser.add_argument("--skip-timing", action="store_true", help="part 1 only")
    args = parser.parse_args(argv)
    programs = plan_programs()
    base, short, long, fig2 = programs
    conversion_costs([("Fig. 2 (0.25 s)", fig2), ("replan 0.5 s", short),
                      ("replan 1.5 s", long), ("80->116 deg in 4 s", base)], args.repeats)
    if args.skip_timing:
        return
    domain = 1 + (int(os.environ.get("ROS_DOMAIN_ID", "42")) + 50) % 101
    loads = [subprocess.Popen([sys.executable, "-c", LOAD], stdout=subprocess.DEVNULL)
             for _ in range(args.load)]
    results = {}
    try:
        time.sleep(2.0)  # the load processes build their planners first
        print(f"\nPulse timing at 40 Hz, lateness behind the stamps (ms), {args.load} load "
              f"processes, load average {os.getloadavg()[0]:.1f} at the start")
        print("| variant | pulses | p50 | p99 | max | max during a replan's conversion | "
              "conversions (ms) |\n|---|---|---|---|---|---|---|")
        with tempfile.TemporaryDirectory() as folder:
            for round_ in range(args.rounds):
                for number, variant in enumerate(VARIANTS):
                    log = Path(folder) / f"node_{round_}_{number}.log"
                    results.setdefault(variant[0], []).append(
                        summary(variant[0], *measure(variant, programs, domain, log)))
    finally:
        for load in loads:
            load.terminate()
            load.wait(timeout=10)
    reference = np.array(results[VARIANTS[2][0]])
    for label, values in results.items():
        if label != VARIANTS[2][0]:
            ratio = reference / np.array(values)
            print(f"{label}: reference / this, p99 {np.mean(ratio[:, 0]):.2f}, max "
                  f"{np.mean(ratio[:, 1]):.2f}, max during conversions {np.mean(ratio[:, 2]):.2f}")


if __name__ == "__main__":
    main()
