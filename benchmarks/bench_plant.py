"""Plant speed: the cost of one 1 kHz step, and the spinal_plant node's timing in real time.

Part 1 (in this process): microseconds per PlantSimulator step, holding and executing the Fig. 2
program, per state snapshot, and a pure-numpy RK4 step of the same model for comparison.

Part 2 (three processes talking DDS over loopback): the node runs in real time at 200 Hz
(``--role plant``), a subscriber records every /joint_states message (``--role subscriber``)
and a planner solves Fig. 2-like requests back to back and publishes each program to the plant
(``--role planner``), all during the same ``--duration`` window. The programs arrive every
~60 ms, mid-movement, so the plant runs with ``program_start_tolerance`` = pi (it executes
them all, the load this benchmark is about); the rejected messages are reported. Reported: the
JointState period error |t_i+1 - t_i - 5 ms| (p50, p99, max) by the DDS source timestamps
(publish instants), the DDS reception timestamps and the subscriber's callback times; the node's
own tick period error; the sample latency (arrival - stamp); lost messages; late ticks; solves.

Prints a markdown table and writes it into docs/plant.md (between the bench_plant markers).
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is forced; ROS_DOMAIN_ID defaults to 71.
"""

import argparse
import datetime
import json
import math
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "plant.md"
BEGIN, END = "<!-- bench_plant:begin -->", "<!-- bench_plant:end -->"
RATE = 200.0  # Hz, the node's default publish rate
D = math.radians


def step_costs(repeats=5, steps=5000):
    """Median microseconds per step of the plant and its ingredients."""
    from elbow_motor_program import ModelParameters
    from elbow_motor_program import MotorProgramPlanner
    from elbow_motor_program import MovementRequest
    from elbow_motor_program.core.model import dynamics as model
    from elbow_motor_program.core.execution.plant import PlantSimulator

    params = ModelParameters()
    program = MotorProgramPlanner(100).plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    plant = PlantSimulator(params, theta=D(80))

    def per_step(run, count):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            run()
            times.append((time.perf_counter() - start) / count * 1e6)
        return statistics.median(times)

    def execute():
        plant.reset(D(80))
        plant.load_program(program.commands(), start_time=0.0)
        plant.advance_to(0.25)

    x, u = model.rest_state(D(80), params), np.array([0.0, params.c_rest])
    return {
        "hold": per_step(lambda: plant.advance_to(plant.t + steps * 1e-3), steps),
        "program": per_step(execute, 250),
        "snapshot": per_step(lambda: [plant.state for _ in range(steps)], steps),
        "numpy_rk4": per_step(
            lambda: [model.rk4_step(x, u, 1e-3, params) for _ in range(steps)], steps),
    }


# -- the three ROS processes ------------------------------------------------------------------
def run_plant(window_start, duration):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode

    class TimedPlantNode(SpinalPlantNode):
        """Records when each tick starts, to tell the node's own jitter from the transport's."""

        tick_times = []

        def _tick(self):
            self.tick_times.append(time.time())
            super()._tick()

    rclpy.init()
    # programs come mid-movement, faster than they last: execute them all (see the docstring)
    node = TimedPlantNode(parameter_overrides=[
        Parameter("program_start_tolerance", value=math.pi)])
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while time.time() < window_start:
            executor.spin_once(timeout_sec=0.05)
        late_before, simulated_before = node.late_cycles, node.plant.t
        rejected_before = node.rejected_messages
        first_tick = len(node.tick_times)
        while time.time() < window_start + duration:
            executor.spin_once(timeout_sec=0.05)
        result = {**node.counters, "late_cycles": node.late_cycles - late_before,
                  "rejected_messages": node.rejected_messages - rejected_before,
                  "simulated_s": node.plant.t - simulated_before,
                  "tick_times": node.tick_times[first_tick:]}
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(result))


def run_subscriber(window_start, duration):
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("bench_plant_subscriber")
    arrivals, published, received, sequence, latencies = [], [], [], [], []

    def record(message, info):
        now = time.time()
        if window_start <= now < window_start + duration:
            arrivals.append(now)
            published.append(info["source_timestamp"] * 1e-9)
            received.append(info["received_timestamp"] * 1e-9)
            sequence.append(info["publication_sequence_number"])
            latencies.append(now - message.header.stamp.sec - 1e-9 * message.header.stamp.nanosec)

    node.create_subscription(JointState, "/joint_states", record, 100)
    try:
        while time.time() < window_start + duration:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"arrivals": arrivals, "published": published, "received": received,
                      "sequence": sequence, "latencies": latencies}))


def run_planner(window_start, duration):
    import rclpy
    from elbow_motor_program import MotorProgramPlanner
    from elbow_motor_program import MovementRequest
    from elbow_motor_program.ros.conversions import matrix_to_multiarray
    from elbow_motor_program.ros.qos import PROGRAM_QOS
    from elbow_motor_program.core.names import PROGRAM_TOPIC
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node("bench_plant_planner")
    publisher = node.create_publisher(Float64MultiArray, PROGRAM_TOPIC, PROGRAM_QOS)
    planner = MotorProgramPlanner(100)
    solves, targets = 0, (D(116), D(80))
    try:
        while time.time() < window_start - 0.5:
            rclpy.spin_once(node, timeout_sec=0.05)
        while time.time() < window_start + duration:
            target = targets[solves % 2]
            program = planner.plan(MovementRequest(targets[(solves + 1) % 2], target, 1.0, 0.25))
            if program.success:
                publisher.publish(matrix_to_multiarray(program.commands()))
            solves += 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"solves": solves}))


def real_time(duration, settle=6.0):
    """Start the three roles, wait for them, return their JSON results."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONPATH=str(ROOT),
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", "71"), OMP_NUM_THREADS="1")
    window_start = time.time() + settle
    processes = {role: subprocess.Popen(
        [sys.executable, __file__, "--role", role, "--window-start", repr(window_start),
         "--duration", str(duration)], env=env, stdout=subprocess.PIPE, text=True)
        for role in ("plant", "subscriber", "planner")}
    results = {}
    for role, process in processes.items():
        output, _ = process.communicate(timeout=settle + duration + 60)
        if process.returncode != 0:
            raise RuntimeError(f"{role} process failed with code {process.returncode}")
        results[role] = json.loads(output.strip().splitlines()[-1])
    return results


def percentiles_ms(values):
    values = np.asarray(values) * 1e3
    return np.percentile(values, 50), np.percentile(values, 99), values.max()


def machine():
    model_name = next((line.split(":", 1)[1].strip() for line in
                       pathlib.Path("/proc/cpuinfo").read_text().splitlines()
                       if line.startswith("model name")), platform.processor())
    return (f"{os.cpu_count()} cores, {model_name}, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")


def report(costs, results, duration):
    subscriber = results["subscriber"]
    arrivals = np.asarray(subscriber["arrivals"])

    def period_errors(times):
        return "{:.3f} / {:.3f} / {:.3f}".format(
            *percentiles_ms(np.abs(np.diff(times) - 1.0 / RATE)))

    lat50, lat99, lat_max = percentiles_ms(results["subscriber"]["latencies"])
    plant, solves = results["plant"], results["planner"]["solves"]
    rows = [
        ("plant step, holding (µs per 1 kHz step; target < 50)", f"{costs['hold']:.1f}"),
        ("plant step, executing the Fig. 2 program (µs)", f"{costs['program']:.1f}"),
        ("state snapshot (µs)", f"{costs['snapshot']:.1f}"),
        ("for comparison: pure-numpy RK4 step of the model (µs)", f"{costs['numpy_rk4']:.1f}"),
        (f"JointState messages received in {duration:g} s (expected {RATE * duration:.0f}); "
         "lost (sequence-number gaps)",
         f"{arrivals.size}; {int(np.sum(np.diff(subscriber['sequence']) - 1))}"),
        ("node ticks in the window", f"{len(plant['tick_times'])}"),
        ("JointState publish period error, from the DDS source timestamps the subscriber "
         "receives, p50 / p99 / max (ms; target p99 < 2)", period_errors(subscriber["published"])),
        ("JointState period error at DDS reception in the subscriber, p50 / p99 / max (ms)",
         period_errors(subscriber["received"])),
        ("JointState period error at the subscriber's Python callback, p50 / p99 / max (ms)",
         period_errors(arrivals)),
        ("for comparison: tick period error inside the node, p50 / p99 / max (ms)",
         period_errors(plant["tick_times"])),
        ("sample latency, stamp to arrival, p50 / p99 / max (ms)",
         f"{lat50:.3f} / {lat99:.3f} / {lat_max:.3f}"),
        ("late ticks (> 1.5 periods after the previous one)", f"{plant['late_cycles']}"),
        ("simulated time in the window (s)", f"{plant['simulated_s']:.3f}"),
        ("planner solves published meanwhile (other process); programs rejected by the plant",
         f"{solves}; {plant['rejected_messages']}"),
    ]
    table = "\n".join(["| measurement | value |", "|---|---|"]
                      + [f"| {name} | {value} |" for name, value in rows])
    header = (f"Measured {datetime.date.today().isoformat()} on {machine()} (load average "
              f"{results['load']:.2f} before the run), "
              f"`python benchmarks/bench_plant.py --duration {duration:g}`:")
    return header, table


def write_doc(header, table):
    text = DOC.read_text() if DOC.exists() else f"{BEGIN}\n{END}\n"
    before, rest = text.split(BEGIN, 1)
    after = rest.split(END, 1)[1]
    DOC.write_text(f"{before}{BEGIN}\n{header}\n\n{table}\n{END}{after}")


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=10.0, help="measurement window [s]")
    parser.add_argument("--role", choices=("plant", "subscriber", "planner"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--window-start", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--no-doc", action="store_true", help="do not update docs/plant.md")
    args = parser.parse_args()
    if args.role:
        {"plant": run_plant, "subscriber": run_subscriber,
         "planner": run_planner}[args.role](args.window_start, args.duration)
        return
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    costs = step_costs()
    load = os.getloadavg()[0]
    results = dict(real_time(args.duration), load=load)
    header, table = report(costs, results, args.duration)
    print(header + "\n\n" + table)
    if not args.no_doc:
        write_doc(header, table)


if __name__ == "__main__":
    main()
