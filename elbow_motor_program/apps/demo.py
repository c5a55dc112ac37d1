"""``make demo``: the whole chain on the paper's Fig. 2 movement, the way ``ros2 run`` users run it.

Starts the installed ``motor_program_server``, ``spinal_plant``, ``motor_program_recorder`` and
``fes_stimulation`` executables as four processes, asks the service for the Fig. 2 movement (80 -> 116 deg,
P_h = 1, 0.25 s) with ``execute = true``, watches the plant execute it, and prints planned vs
executed final angle, peak velocity, tracking RMS and late cycles, and what exoskeleton and FES
controllers receive (joint trajectory, impedance schedule, stimulation pulses). Writes
``demo_out/<time>/``: the recorded bag, a figure of planned vs executed trajectories, the
bag's figure (``export --plot``: with the joint trajectory, impedance schedule and stimulation
pulses), a summary JSON and the processes' logs. DDS stays on loopback.

This is an application (it imports rclpy), not part of the ROS-free core.
"""

import argparse
from datetime import datetime
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np

HOLD_AFTER = 0.5  # s of holding posture observed after the program ends
EXECUTABLES = ("motor_program_server", "spinal_plant", "motor_program_recorder", "fes_stimulation")


class ChainError(RuntimeError):
    """A process of the chain died or did not come up."""


def _executable_dir():
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix("elbow_motor_program")) / "lib" / "elbow_motor_program"


def start_chain(out, p0):
    """Start the three executables; returns {name: (Popen, log path)}."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    arguments = {
        "motor_program_server": [],
        "spinal_plant": ["-p", f"initial_position:={p0}"],
        "motor_program_recorder": ["-p", f"output_dir:={out / 'bags'}"],
        # the installed example calibration, armed (the service stamps its programs' start)
        "fes_stimulation": ["-p", "armed:=true"],
    }
    processes = {}
    for name in EXECUTABLES:
        log = out / f"{name}.log"
        command = [str(_executable_dir() / name), "--ros-args", *arguments[name]]
        with log.open("w") as output:  # the child keeps its own copy of the descriptor
            processes[name] = (subprocess.Popen(command, stdout=output, stderr=subprocess.STDOUT),
                               log)
    return processes


def stop_chain(processes, timeout=15.0):
    """SIGINT every process (the recorder then closes its bag), wait; returns exit codes."""
    for process, _ in processes.values():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    codes = {}
    for name, (process, _) in processes.items():
        try:
            codes[name] = process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            codes[name] = process.wait()
    return codes


def _check_alive(processes):
    for name, (process, log) in processes.items():
        if process.poll() is not None:
            raise ChainError(f"{name} exited with code {process.returncode}:\n"
                             + log.read_text()[-2000:])


def run_client(processes, request_fields, timeout=60.0):
    """Request the movement with execute = true and record what the plant does."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from elbow_motor_program_interfaces.msg import MotorProgram, PlantStatus
    from elbow_motor_program_interfaces.srv import PlanMovement

    from elbow_motor_program.core.arrays import stamp_seconds
    from elbow_motor_program.core.names import (DIAGNOSTICS_TOPIC, JOINT_STATES_TOPIC, PLAN_SERVICE,
                                                PLANT_NODE, PROGRAM_TOPIC, STATUS_TOPIC, node_name)
    from elbow_motor_program.ros.qos import PROGRAM_INPUT_QOS, STATUS_QOS

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("demo_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    joint_states, arrivals, diagnostics, starts = [], [], {}, []
    outputs = _subscribe_controller_outputs(node)

    def on_joint_state(message):
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        joint_states.append((stamp, message.position[0], message.velocity[0]))

    def on_diagnostics(message):
        for status in message.status:
            if status.name == node_name(PLANT_NODE):
                diagnostics.update({v.key: v.value for v in status.values})

    def on_status(message):
        if message.mode == PlantStatus.EXECUTING and message.programs_executed >= 1:
            starts.append(stamp_seconds(message.start_stamp))  # the plant's own t = 0

    node.create_subscription(JointState, JOINT_STATES_TOPIC, on_joint_state, 100)
    node.create_subscription(PlantStatus, STATUS_TOPIC, on_status, STATUS_QOS)
    node.create_subscription(MotorProgram, PROGRAM_TOPIC,
                             lambda _: arrivals.append(node.get_clock().now().nanoseconds * 1e-9),
                             PROGRAM_INPUT_QOS)
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 10)
    client = node.create_client(PlanMovement, PLAN_SERVICE)

    def spin_until(condition, what):
        deadline = time.monotonic() + timeout
        while not condition():
            _check_alive(processes)
            if time.monotonic() > deadline:
                raise ChainError(f"timed out after {timeout:g} s waiting for {what}")
            executor.spin_once(timeout_sec=0.05)

    try:
        spin_until(client.service_is_ready, "the service /motor_program/plan")
        spin_until(lambda: joint_states, "joint states from spinal_plant")
        spin_until(lambda: node.count_subscribers(JOINT_STATES_TOPIC) >= 2
                   and node.count_subscribers(PROGRAM_TOPIC) >= 4, "the recorder's subscriptions")
        future = client.call_async(PlanMovement.Request(execute=True, **request_fields))
        spin_until(future.done, "the plan response")
        response = future.result()
        if not response.success:
            raise ChainError(f"planning failed: {response.message}")
        spin_until(lambda: arrivals, "the program on " + PROGRAM_TOPIC)
        spin_until(lambda: starts, "the plant's status: program started")
        end = starts[0] + response.duration + HOLD_AFTER
        spin_until(lambda: joint_states[-1][0] > end, "the plant to execute the program")
        diagnostics.clear()
        spin_until(lambda: diagnostics, "the plant's diagnostics")
        spin_until(lambda: outputs["trajectory"] and outputs["impedance"]
                   and len(outputs["stimulation"]) >= 10, "the controller-facing outputs")
        return response, starts[0], np.array(joint_states), dict(diagnostics), outputs
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _subscribe_controller_outputs(node):
    """Collect /motor_program/joint_trajectory, /motor_program/impedance and
    /fes_stimulation/command (what exoskeleton and FES controllers subscribe to)."""
    from trajectory_msgs.msg import JointTrajectory

    from elbow_motor_program.core.names import (IMPEDANCE_TOPIC, JOINT_TRAJECTORY_TOPIC,
                                                STIMULATION_TOPIC)
    from elbow_motor_program.ros.qos import EXECUTION_QOS
    from elbow_motor_program_interfaces.msg import ImpedanceTrajectory, StimulationCommand
    outputs = {"trajectory": [], "impedance": [], "stimulation": []}
    node.create_subscription(JointTrajectory, JOINT_TRAJECTORY_TOPIC, outputs["trajectory"].append,
                             EXECUTION_QOS)
    node.create_subscription(ImpedanceTrajectory, IMPEDANCE_TOPIC, outputs["impedance"].append,
                             EXECUTION_QOS)
    node.create_subscription(StimulationCommand, STIMULATION_TOPIC, outputs["stimulation"].append,
                             100)
    return outputs


def print_controller_outputs(outputs):
    """A few lines on what the controllers received."""
    trajectory, impedance = outputs["trajectory"][0], outputs["impedance"][0]
    peak = max(trajectory.points, key=lambda point: abs(point.accelerations[0]))
    print(f"joint trajectory: {len(trajectory.points)} points for {list(trajectory.joint_names)}, "
          f"peak acceleration {peak.accelerations[0]:.1f} rad/s^2, effort {peak.effort[0]:.2f} N*m")
    print(f"impedance: stiffness {min(impedance.stiffness):.1f}-{max(impedance.stiffness):.1f} "
          f"N*m/rad, damping up to {max(impedance.damping):.2f} N*m*s/rad, feedforward torque "
          f"{min(impedance.feedforward_torque):.2f}..{max(impedance.feedforward_torque):.2f} N*m")
    pulses = outputs["stimulation"]
    for i, channel in enumerate(pulses[0].channels):
        widths = [1e6 * p.pulse_width[i] for p in pulses]
        print(f"stimulation {channel} ({pulses[0].muscles[i]}): {len(pulses)} pulses at "
              f"{pulses[0].frequency:g} Hz, pulse width up to {max(widths):.0f} us")


def summarise(response, start, joint_states):
    """Planned vs executed numbers (angles in degrees, labelled) and the aligned trajectories."""
    from elbow_motor_program.core.arrays import multiarray_to_matrix
    prediction = multiarray_to_matrix(response.prediction, rows=len(response.prediction_names))
    planned = dict(zip(response.prediction_names, prediction))
    t_plan = multiarray_to_matrix(response.commands, rows=3)[0]
    t_exec = joint_states[:, 0] - start
    theta_exec = np.interp(t_plan, t_exec, joint_states[:, 1])
    during = (t_exec >= 0.0) & (t_exec <= t_plan[-1])
    summary = {
        "planned_final_deg": math.degrees(planned["theta"][-1]),
        "executed_final_deg": math.degrees(joint_states[-1, 1]),
        "planned_peak_velocity_rad_s": float(np.max(np.abs(planned["theta_dot"]))),
        "executed_peak_velocity_rad_s": float(np.max(np.abs(joint_states[during, 2]))),
        "tracking_rms_deg": math.degrees(float(np.sqrt(np.mean((theta_exec - planned["theta"]) ** 2)))),
        "cost": response.cost,
        "solve_time_s": response.solve_time,
        "joint_state_samples": int(len(joint_states)),
    }
    return summary, (t_plan, planned, t_exec, joint_states)


def figure(trajectories, path):
    from elbow_motor_program.plotting import save, subplots
    t_plan, planned, t_exec, joint_states = trajectories
    fig, (position, velocity) = subplots(1, 2, figsize=(11, 4))
    position.plot(t_plan, np.degrees(planned["theta"]), label="planned θ")
    position.plot(t_exec, np.degrees(joint_states[:, 1]), "--", label="executed θ (/joint_states)")
    velocity.plot(t_plan, planned["theta_dot"], label="planned θ̇")
    velocity.plot(t_exec, joint_states[:, 2], "--", label="executed θ̇")
    position.set_ylabel("joint angle (deg)")
    velocity.set_ylabel("joint velocity (rad/s)")
    for axis in (position, velocity):
        axis.set_xlabel("time since the program started on the plant (s)")
        axis.set_xlim(-0.05, t_plan[-1] + HOLD_AFTER)
        axis.grid(alpha=0.3)
        axis.legend()
    save(fig, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"),
                        help="parent folder of the run's output (default ./demo_out)")
    parser.add_argument("--closed-loop", action="store_true",
                        help="instead: open vs closed loop on mismatched plants (table, figure)")
    args = parser.parse_args(argv)
    out = args.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    if args.closed_loop:
        from elbow_motor_program.apps import closed_loop_demo
        return closed_loop_demo.main(out)
    request = {"p0": math.radians(80.0), "pf": math.radians(116.0), "p_h": 1.0, "duration": 0.25}
    print(f"demo: output in {out} (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, "
          "DDS on loopback)")
    processes = start_chain(out, request["p0"])
    try:
        response, start, joint_states, diagnostics, outputs = run_client(processes, request)
    except ChainError as error:
        print(f"demo: {error}", file=sys.stderr)
        return 1
    finally:
        codes = stop_chain(processes)
    summary, trajectories = summarise(response, start, joint_states)
    summary["late_cycles"] = int(float(diagnostics.get("late_cycles", "nan")))
    summary["exit_codes"] = codes
    summary["bags"] = sorted(str(p) for p in (out / "bags").glob("*") if p.is_dir())
    figure(trajectories, out / "planned_vs_executed.png")
    if summary["bags"]:  # the recorded run with what the controllers received
        from elbow_motor_program.recording.export import export_plot
        export_plot(summary["bags"][0], out / "recorded_run.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(response.message)
    print(f"final angle: planned {summary['planned_final_deg']:.2f} deg, executed "
          f"{summary['executed_final_deg']:.2f} deg (after {HOLD_AFTER} s of holding)")
    print(f"peak velocity: planned {summary['planned_peak_velocity_rad_s']:.3f} rad/s, executed "
          f"{summary['executed_peak_velocity_rad_s']:.3f} rad/s")
    print(f"tracking RMS (on the plant's program clock): {summary['tracking_rms_deg']:.3f} deg")
    print(f"late cycles of the plant: {summary['late_cycles']}")
    print_controller_outputs(outputs)
    print(f"recorded bag: {', '.join(summary['bags']) or 'none'}")
    print(f"figures: {out / 'planned_vs_executed.png'}, {out / 'recorded_run.png'} (the bag: "
          f"joint trajectory, impedance schedule, stimulation pulses); summary: "
          f"{out / 'summary.json'}")
    return 0 if all(code == 0 for code in codes.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
