"""Replay: live republishing (order, timing, topics, QoS), offline re-execution, export."""

import csv
import math
import os
from pathlib import Path
import struct
import subprocess
import threading
import time

import numpy as np
import pytest

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from rcl_interfaces.msg import ParameterEvent
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from elbow_motor_program import MotorProgramPlanner
from elbow_motor_program import MovementRequest
from elbow_motor_program import plotting
from elbow_motor_program.recording.bag import BagReader, BagWriter, qos_profile
from elbow_motor_program.recording.export import export_csv, export_plot
from elbow_motor_program.ros.bag_player_node import BagPlayerNode
from elbow_motor_program.apps.cli import main
from elbow_motor_program.core.errors import LogError
from elbow_motor_program.core.execution.plant import PlantSimulator
from elbow_motor_program.ros.recorder_node import RecorderNode
from elbow_motor_program.recording.replay import EXACT, LATE_SEARCH, replay_offline
from elbow_motor_program.ros.conversions import commands_message
from elbow_motor_program_interfaces.msg import MotorProgram
from elbow_motor_program.ros.qos import PARAMETERS_QOS, PROGRAM_QOS
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode
from elbow_motor_program.core.names import JOINT_NAME, JOINT_STATES_TOPIC, PARAMETERS_TOPIC

from ros_helpers import matched, next_domain, spin_until, spinning

D = math.radians


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """A real run recorded by the recorder node: the plant (inertia 0.12 kg*m^2) executes two
    programs, rejects a malformed one, gets external torques, streamed commands and a parameter
    change."""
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
        program = probe.create_publisher(MotorProgram, "/motor_program/program", PROGRAM_QOS)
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
            assert matched(executor, (program, 2), (torque, 2), (command, 2),
                           (plant._joint_publisher, 1), (plant._state_publisher, 1))
            def stamped(commands):  # t = 0 a little ahead on the plant clock
                return commands_message(commands, "elbow", plant._stamp_ns(plant.plant.t + 0.02))

            program.publish(stamped(programs[0]))
            assert spin_until(executor, lambda: plant.programs_executed == 1
                              and plant.plant.mode == "hold")
            wait(0.2)
            torque.publish(Float64(data=0.2))  # program 2 still starts within 5 deg of theta
            wait(0.3)
            program.publish(stamped(programs[1]))
            wait(0.6)
            program.publish(stamped([[0.1, 0.0], [D(95), D(95)], [0.1, 0.1]]))
            wait(0.1)  # times not increasing: rejected, the plant holds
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
    assert report.inputs == {"program": 3, "torque": 2, "command": 3, "parameters": 1}
    assert report.rejected == {"program": 1}  # as by the plant node
    assert report.parameters_source.startswith(PARAMETERS_TOPIC)
    assert report.max_theta_error < EXACT and report.first_unmatched is None
    assert max(report.max_errors.values()) < 1e-9, str(report.max_errors)
    assert {"state.beta", "state.sigma", "state.torque", "theta_dot"} <= set(report.max_errors)
    assert len(report.programs) == 2
    # Each program is compared over its whole execution: at least the joint states recorded
    # while it ran (about 50 at 200 Hz; fewer when a busy CPU delays the plant's ticks).
    joint_times = np.array([m.log_time for m in BagReader(recorded_run).messages(
        [JOINT_STATES_TOPIC])])
    for replayed, duration in zip(report.programs, (0.25, 0.3)):  # the fixture's programs
        start = joint_times[0] + (replayed.received + replayed.start_offset) * 1e9
        during = np.count_nonzero((joint_times > start + 0.02e9)
                                  & (joint_times < start + (duration - 0.02) * 1e9))
        assert during > 10 and replayed.samples >= during, (replayed, during)
    # The plant takes a program when its callback runs (at its clock's whole step): at the
    # reception or after it, by the callback's latency in this test's single-threaded executor
    # (it shares it with the recorder); below zero only by a step and the interpolation of the
    # reception between 5 ms joint samples. That latency is ~1 ms here but tens of ms on a
    # loaded 2-core machine. A wrong step already fails the theta check above; the bounds catch
    # an offset in the wrong unit or from the wrong reference (seconds off).
    assert all(-0.006 < p.start_offset < 0.25 for p in report.programs), report.programs
    assert main(["replay", str(recorded_run), "--offline"]) == 0
    output = capsys.readouterr().out
    assert "matches the recording" in output and "largest |recorded - re-executed|" in output
    assert "rejected by the plant: program 1" in output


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


@pytest.mark.parametrize("delay", [0.0157, 0.0427, 0.2277])
def test_offline_replay_finds_an_input_the_plant_took_late(tmp_path, delay):
    """A plant whose callback ran late (a busy CPU) took an external torque ``delay`` after
    its reception (3 to 45 of its 5 ms ticks later; CI saw more than 5): beyond the ticks
    around the reception, still found, up to LATE_SEARCH."""
    assert delay < LATE_SEARCH
    plant, t0 = PlantSimulator(theta=D(90)), 1_700_000_000_000_000_000
    received = 0.1023  # s
    applied = received + delay
    with BagWriter(tmp_path / "late") as writer:
        joints = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
        torque = writer.add_topic("/spinal_plant/external_torque", "std_msgs/msg/Float64")
        writer.write(torque, float64(0.5), t0 + round(received * 1e9))
        for tick in range(121):  # 200 Hz for 0.6 s, stamps = reception times
            t = tick * 0.005
            if plant.t < applied <= t:
                plant.advance_to(applied)
                plant.set_external_torque(0.5)
            plant.advance_to(t)
            state, stamp = plant.state, t0 + round(t * 1e9)
            message = JointState(name=[JOINT_NAME], position=[state.theta],
                                 velocity=[state.theta_dot], effort=[state.torque])
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10**9)
            writer.write(joints, serialize_message(message), stamp)
    report = replay_offline(tmp_path / "late")
    assert report.first_unmatched is None and report.max_theta_error < EXACT, report
    assert report.max_errors["theta"] < EXACT and report.inputs == {"torque": 1}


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
    """A node recording (topic, value, publication time [ns]) of Float64 messages on ``topics``:
    the DDS source timestamp, when the player published (the listener's own scheduling delays
    on a busy machine are not the player's)."""
    node = Node(name, context=context)
    received = []
    for topic in topics:
        def on_message(message, info, topic=topic):
            received.append((topic, message.data, info["source_timestamp"]))

        node.create_subscription(Float64, topic, on_message,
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
        player.wait_for_subscribers(["/a", "/b"], timeout=10)  # matched, not only discovered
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
    # Lateness of each publication against its recorded time / rate, from the first one.
    offsets = [(published - received[0][2]) * 1e-9 - (stamp - recorded[0][2]) * 1e-9 / rate
               for (_, _, published), (_, _, stamp) in zip(received, recorded)]
    # Typically below 1 ms. A loaded 2-core machine wakes the player late now and then (tens
    # of ms), so: most on time, none very late, and no drift (the last third of the bag as
    # punctual as the first, to 5 ms). A wrong rate (hundreds of ms by the end) fails.
    third = len(offsets) // 3
    assert np.median(np.abs(offsets)) < 0.005 and max(map(abs, offsets)) < 0.1, offsets
    assert abs(np.median(offsets[-third:]) - np.median(offsets[:third])) < 0.005, offsets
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
        arrived = spin_until(executor, lambda: len(received) >= 30, timeout=30)
        if not arrived:
            process.kill()
        output, _ = process.communicate(timeout=20)
        assert arrived, (f"{len(received)} of 30 messages on /a; the player printed:\n{output}")
    finally:
        executor.shutdown(timeout_sec=5)
        listener.destroy_node()
    assert process.returncode == 0, output
    assert "published 30 messages of 1 topics" in output, output
    assert [value for _, value, _ in received] == [float(i) for i in range(30)]
    with pytest.raises(LogError, match=r"has no topic /c \(it has /a, /b\)"):
        BagPlayerNode(BagReader(path), topics=["/c"], context=ros_context)
    failed = subprocess.run(
        [str(executable), "replay", str(path), "--topics", "/c"],
        env=dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id())),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=30)
    assert failed.returncode == 1, failed.stdout
    assert "[FATAL]" in failed.stdout and "has no topic /c" in failed.stdout, failed.stdout
    assert "Traceback" not in failed.stdout


def read_csv(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def test_export_writes_csv_and_plot(recorded_run, tmp_path):
    written = export_csv(recorded_run, tmp_path / "csv")
    names = {path.name for path in written}
    assert {"joint_states.csv", "spinal_plant__state.csv", "motor_program__program.csv",
            "motor_program_recorder__parameters.csv", "spinal_plant__external_torque.csv",
            "spinal_plant__status.csv"} <= names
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
    parameters = read_csv(tmp_path / "csv" / "motor_program_recorder__parameters.csv")
    assert {"node": "/spinal_plant", "name": "inertia", "value": "0.12"}.items() <= next(
        row for row in parameters if row["name"] == "inertia").items()
    assert main(["export", str(recorded_run), "--plot", str(tmp_path / "run.png")]) == 0
    assert (tmp_path / "run.png").stat().st_size > 20_000
    assert main(["export", str(recorded_run)]) == 2  # nothing asked: an error, not a crash


def test_export_plot_takes_the_elbow_by_name(tmp_path, monkeypatch):
    """/joint_states may list other joints first: the plot shows the joint named JOINT_NAME."""
    with BagWriter(tmp_path / "two_joints") as writer:
        channel = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState",
                                   offered_qos=[qos_profile()])
        for i in range(5):
            message = JointState(name=["shoulder", JOINT_NAME], position=[9.0, 0.1 * i],
                                 velocity=[8.0, 0.2 * i], effort=[7.0, 0.3 * i])
            writer.write(channel, serialize_message(message), 1_700_000_000_000_000_000 + i)
        other = writer.add_topic("/other_joint_states", "sensor_msgs/msg/JointState")
        writer.write(other, serialize_message(JointState(name=["wrist"], position=[1.0])), 1)
    figures = []
    monkeypatch.setattr(plotting, "save", lambda figure, path: figures.append(figure))
    export_plot(tmp_path / "two_joints", tmp_path / "run.png")
    (figure,) = figures
    theta, theta_dot, torque = (figure.axes[k].lines[0].get_ydata() for k in (0, 1, 3))
    assert list(theta) == pytest.approx([0.1 * i for i in range(5)])
    assert list(theta_dot) == pytest.approx([0.2 * i for i in range(5)])
    assert list(torque) == pytest.approx([0.3 * i for i in range(5)])
    with BagWriter(tmp_path / "no_elbow") as writer:
        channel = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
        writer.write(channel, serialize_message(JointState(name=["wrist"], position=[1.0],
                                                           velocity=[0.0], effort=[0.0])), 1)
    with pytest.raises(LogError, match="holds no /joint_states of joint 'elbow' to plot"):
        export_plot(tmp_path / "no_elbow", tmp_path / "none.png")


#: MotorProgram as an earlier release defined it (an initial_state, no program id, no full state).
OLD_MOTOR_PROGRAM = """std_msgs/Header header
string joint_name
float64[] t
float64[] beta
float64[] n
float64[] theta
float64[] theta_dot
float64[] initial_state
float64 cost
string model_hash
"""


def test_a_bag_of_an_older_definition_is_replayed_converted(ros_context, tmp_path):
    """A MotorProgram recorded with an earlier definition: its CDR does not parse as the
    installed type, so the player decodes it with the recorded definition and converts it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from elbow_motor_program.recording.bag import DEFINITION_SEPARATOR, message_definition
    type_name = "elbow_motor_program_interfaces/msg/MotorProgram"
    header = message_definition(type_name).split(DEFINITION_SEPARATOR, 1)[1]
    old = OLD_MOTOR_PROGRAM + "\n" + DEFINITION_SEPARATOR + header
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(old, type_name))
    Old, Header, Time = (store.types[name] for name in (  # noqa: N806
        type_name, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    assert "program_id" not in Old.__dataclass_fields__
    recorded = Old(header=Header(stamp=Time(sec=3, nanosec=500), frame_id=""), joint_name="elbow",
                   t=np.array([0.0, 0.1]), beta=np.array([1.0, 1.2]), n=np.array([0.1, 0.1]),
                   theta=np.array([1.0, 1.1]), theta_dot=np.array([0.0, 0.5]),
                   initial_state=np.array([]), cost=42.0, model_hash="abc")
    writer = BagWriter(tmp_path / "old")
    channel = writer.add_topic("/motor_program/program", type_name, definition=old,
                               type_hash_string="", offered_qos=[qos_profile()])
    writer.write(channel, bytes(store.serialize_cdr(recorded, type_name)), 1_000_000)
    writer.close()
    node, received = Node("listener", context=ros_context), []
    node.create_subscription(MotorProgram, "/motor_program/program", received.append, 10)
    player = BagPlayerNode(BagReader(tmp_path / "old"), context=ros_context)
    with spinning(ros_context, node, threads=1) as executor:
        player.wait_for_subscribers(["/motor_program/program"], timeout=10)
        assert player.play() == 1
        assert spin_until(executor, lambda: received, timeout=10)
    player.destroy_node()
    message = received[0]
    assert (message.header.stamp.sec, message.header.stamp.nanosec) == (3, 500)
    assert list(message.beta) == [1.0, 1.2] and list(message.theta_dot) == [0.0, 0.5]
    assert message.cost == 42.0 and message.model_hash == "abc" and not len(message.a_f)
