"""Replay: live republishing (order, timing, topics, QoS), offline re-execution, export."""

import csv
import math
import os
from pathlib import Path
import struct
import subprocess
import threading
import time

import pytest

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import ParameterEvent
from std_msgs.msg import Float64, Float64MultiArray

from elbow_motor_program import MotorProgramPlanner, MovementRequest
from elbow_motor_program.bag import BagReader, BagWriter, qos_profile
from elbow_motor_program.bag_commands import export_csv
from elbow_motor_program.bag_player_node import BagPlayerNode
from elbow_motor_program.cli import main
from elbow_motor_program.errors import LogError
from elbow_motor_program.recorder_node import RecorderNode
from elbow_motor_program.replay import EXACT, replay_offline
from elbow_motor_program.ros_conversions import matrix_to_multiarray
from elbow_motor_program.ros_qos import PARAMETERS_QOS, PROGRAM_QOS
from elbow_motor_program.spinal_plant_node import SpinalPlantNode
from elbow_motor_program.topics import PARAMETERS_TOPIC

from ros_helpers import next_domain, spin_until, spinning

D = math.radians


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """A real run recorded by the recorder node: the plant (inertia 0.12 kg*m^2) executes two
    programs, gets external torques, streamed commands and a parameter change."""
    planner = MotorProgramPlanner(60)
    programs = [planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25)).commands(),
                planner.plan(MovementRequest(D(116), D(95), 1.0, 0.3)).commands()]
    context = Context()
    rclpy.init(context=context, domain_id=next_domain())
    try:
        plant = SpinalPlantNode(context=context, parameter_overrides=[
            Parameter("inertia", value=0.12)])
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter("output_dir", value=str(tmp_path_factory.mktemp("bags"))),
            Parameter("max_chunk_duration", value=0.1),
            Parameter("parameter_nodes", value=["/spinal_plant"])])
        probe = Node("probe", context=context)
        program = probe.create_publisher(Float64MultiArray, "/motor_program/program", PROGRAM_QOS)
        torque = probe.create_publisher(Float64, "/spinal_plant/external_torque", 10)
        command = probe.create_publisher(Float64MultiArray, "/spinal_plant/descending_command", 10)
        snapshots = []
        probe.create_subscription(ParameterEvent, PARAMETERS_TOPIC, snapshots.append,
                                  PARAMETERS_QOS)
        with spinning(context, plant, recorder, probe, threads=1) as executor:
            def wait(seconds):
                spin_until(executor, lambda: False, timeout=seconds)

            topics = ["/joint_states", "/spinal_plant/state", "/motor_program/program",
                      "/spinal_plant/external_torque", "/spinal_plant/descending_command"]
            assert spin_until(executor, lambda: snapshots and all(
                recorder.bag.topic(t) for t in topics), timeout=15)
            wait(0.3)
            program.publish(matrix_to_multiarray(programs[0]))
            wait(0.6)
            torque.publish(Float64(data=0.4))
            wait(0.3)
            program.publish(matrix_to_multiarray(programs[1]))
            wait(0.6)
            for beta in (D(96), D(97), D(98)):
                command.publish(Float64MultiArray(data=[beta, 0.15]))
                wait(0.02)
            wait(0.3)
            plant.set_parameters([Parameter("viscosity_ratio", value=0.05)])
            wait(0.1)
            torque.publish(Float64(data=0.0))
            wait(0.4)
        return recorder.bag.path
    finally:
        rclpy.shutdown(context=context)


def test_offline_replay_reproduces_the_run(recorded_run, capsys):
    report = replay_offline(recorded_run)
    assert report.inputs == {"program": 2, "torque": 2, "command": 3, "parameters": 1}
    assert report.parameters_source.startswith("/recorder/parameters")
    assert report.max_theta_error < EXACT and report.first_unmatched is None
    assert max(report.max_errors.values()) < 1e-9, report.max_errors
    assert {"state.beta", "state.sigma", "state.torque", "theta_dot"} <= set(report.max_errors)
    assert len(report.programs) == 2 and all(p.samples > 50 for p in report.programs)
    assert all(-0.006 < p.start_offset < 0.02 for p in report.programs)
    assert main(["replay", str(recorded_run), "--offline"]) == 0
    output = capsys.readouterr().out
    assert "matches the recording" in output and "largest |recorded - re-executed|" in output


def copy_bag(source, target, skip=()):
    """Copy a bag message by message (a use of the core API), leaving out ``skip`` topics."""
    reader = BagReader(source)
    with BagWriter(target) as writer:
        channels = {t.name: writer.add_topic(t.name, t.type, offered_qos=t.offered_qos)
                    for t in reader.topics.values() if t.name not in skip}
        for message in reader.messages(list(channels)):
            writer.write(channels[message.topic], message.data, message.log_time,
                         message.publish_time, message.sequence)


def test_offline_replay_uses_the_recorded_parameters(recorded_run, tmp_path, capsys):
    copy_bag(recorded_run, tmp_path / "no_parameters", skip={PARAMETERS_TOPIC})
    report = replay_offline(tmp_path / "no_parameters")
    assert report.parameters_source.startswith("defaults")
    assert report.max_theta_error > 1e-4  # inertia 0.1 instead of the recorded 0.12
    assert report.first_unmatched[0] == "program"
    assert main(["replay", str(tmp_path / "no_parameters"), "--offline"]) == 1
    assert "DIFFERS from the recording" in capsys.readouterr().out
    copy_bag(recorded_run, tmp_path / "no_inputs", skip={
        "/motor_program/program", "/spinal_plant/descending_command",
        "/spinal_plant/external_torque"})
    with pytest.raises(LogError, match="holds no input of the plant"):
        replay_offline(tmp_path / "no_inputs")


def float64(value):
    return b"\x00\x01\x00\x00" + struct.pack("<d", value)


@pytest.fixture
def timed_bag(tmp_path):
    """/a: 30 Float64 values at irregular 10-45 ms gaps; /b: transient local, 2 messages."""
    times, t = [], 1_700_000_000_000_000_000
    with BagWriter(tmp_path / "timed") as writer:
        a = writer.add_topic("/a", "std_msgs/msg/Float64", offered_qos=[qos_profile()])
        b = writer.add_topic("/b", "std_msgs/msg/Float64", offered_qos=[
            qos_profile(durability="transient_local", depth=1)])
        for i in range(30):
            t += (10 + 35 * (i % 3 == 0) + 5 * (i % 2)) * 1_000_000
            writer.write(a, float64(i), t)
            times.append(("/a", float(i), t))
            if i in (10, 20):
                writer.write(b, float64(100 + i), t + 3_000_000)
                times.append(("/b", 100.0 + i, t + 3_000_000))
    return tmp_path / "timed", times


def receive(context, topics, name="listener"):
    """A node recording (topic, value, monotonic time) of Float64 messages on ``topics``."""
    node = Node(name, context=context)
    received = []
    for topic in topics:
        node.create_subscription(
            Float64, topic,
            lambda m, topic=topic: received.append((topic, m.data, time.monotonic())),
            PROGRAM_QOS if topic == "/b" else 100)
    return node, received


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_live_replay_keeps_order_and_timing(ros_context, timed_bag, rate):
    path, recorded = timed_bag
    listener, received = receive(ros_context, ["/a", "/b"])
    player = BagPlayerNode(BagReader(path), rate=rate, context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(listener)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 10
        while listener.count_publishers("/a") == 0 or player.count_subscribers("/a") == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)
        assert player.play() == len(recorded)
        deadline = time.monotonic() + 5
        while len(received) < len(recorded) and time.monotonic() < deadline:
            time.sleep(0.01)
        late, late_received = receive(ros_context, ["/b"], "late_listener")
        executor.add_node(late)
        deadline = time.monotonic() + 5
        while not late_received and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        executor.shutdown(timeout_sec=5)
        spinner.join(timeout=5)
        for node in executor.get_nodes() + [player]:
            node.destroy_node()
    assert [(topic, value) for topic, value, _ in received] == [(t, v) for t, v, _ in recorded]
    offsets = [(arrival - received[0][2]) - (stamp - recorded[0][2]) * 1e-9 / rate
               for (_, _, arrival), (_, _, stamp) in zip(received, recorded)]
    # Typical offsets are below 1 ms; the bounds leave room for a loaded 2-core machine while a
    # wrong rate (offsets of tens to hundreds of ms) still fails.
    errors = sorted(abs(offset) for offset in offsets)
    assert errors[int(0.9 * (len(errors) - 1))] < 0.005 and errors[-1] < 0.03, offsets
    assert [(t, v) for t, v, _ in late_received] == [("/b", 120.0)]  # transient local kept


def test_replay_command_selects_topics(ros_context, timed_bag):
    path, recorded = timed_bag
    listener, received = receive(ros_context, ["/a", "/b"])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(listener)
    from ament_index_python.packages import get_package_prefix
    executable = (Path(get_package_prefix("elbow_motor_program")) / "lib" / "elbow_motor_program"
                  / "elbow-motor-program")
    process = subprocess.Popen(
        [str(executable), "replay", str(path), "--topics", "/a", "--rate", "4", "--wait-for", "/a",
         "--delay", "0"],
        env=dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id())),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert spin_until(executor, lambda: len(received) == 30, timeout=20)
        output, _ = process.communicate(timeout=20)
    finally:
        executor.shutdown(timeout_sec=5)
        listener.destroy_node()
    assert process.returncode == 0, output
    assert "published 30 messages of 1 topics" in output, output
    assert [value for _, value, _ in received] == [float(i) for i in range(30)]
    with pytest.raises(LogError, match=r"has no topic /c \(it has /a, /b\)"):
        BagPlayerNode(BagReader(path), topics=["/c"], context=ros_context)


def read_csv(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def test_export_writes_csv_and_plot(recorded_run, tmp_path):
    written = export_csv(recorded_run, tmp_path / "csv")
    names = {path.name for path in written}
    assert {"joint_states.csv", "spinal_plant__state.csv", "motor_program__program.csv",
            "recorder__parameters.csv", "spinal_plant__external_torque.csv"} <= names
    reader = BagReader(recorded_run)
    joints = read_csv(tmp_path / "csv" / "joint_states.csv")
    assert len(joints) == reader.counts()["/joint_states"]
    assert list(joints[0]) == ["time [s]", "stamp [s]", "elbow.position [rad]",
                               "elbow.velocity [rad/s]", "elbow.effort [N*m]"]
    assert max(float(row["elbow.position [rad]"]) for row in joints) > D(110)
    state = read_csv(tmp_path / "csv" / "spinal_plant__state.csv")
    assert "sigma [N*m/rad]" in state[0] and "beta [rad]" in state[0]
    program = read_csv(tmp_path / "csv" / "motor_program__program_000.csv")
    assert list(program[0]) == ["t [s]", "beta [rad]", "N [-]"] and len(program) == 61
    assert float(program[-1]["beta [rad]"]) == pytest.approx(D(116))
    parameters = read_csv(tmp_path / "csv" / "recorder__parameters.csv")
    assert {"node": "/spinal_plant", "name": "inertia", "value": "0.12"}.items() <= next(
        row for row in parameters if row["name"] == "inertia").items()
    assert main(["export", str(recorded_run), "--plot", str(tmp_path / "run.png")]) == 0
    assert (tmp_path / "run.png").stat().st_size > 20_000
    assert main(["export", str(recorded_run)]) == 2  # nothing asked: an error, not a crash
