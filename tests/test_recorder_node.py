"""The recorder node: the whole chain in-process, then the installed executable and signals."""

import math
import os
from pathlib import Path
import signal
import subprocess
import time

import numpy as np
import pytest
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import ParameterEvent
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from elbow_motor_program.ros import recorder_node
from elbow_motor_program.recording.bag import BagReader, reindex
from elbow_motor_program.core.errors import LogError
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.recorder_node import DEFAULT_TOPICS, RecorderNode
from elbow_motor_program.recording.replay import parameter_value
from elbow_motor_program.core.arrays import multiarray_to_matrix, program_commands
from elbow_motor_program.ros.qos import PARAMETERS_QOS
from elbow_motor_program.ros.fes_stimulation_node import FesStimulationNode
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode
from elbow_motor_program.recording.export import export_csv, run_figure
from elbow_motor_program.core.names import (COMMAND_TOPIC, DEVICE_SENT_TOPIC, DEVICE_STATUS_TOPIC,
                                            HEARTBEAT_TOPIC, JOINT_STATES_TOPIC, PARAMETERS_TOPIC,
                                            PLAN_RESPONSE_TOPIC, PLAN_SERVICE, PROGRAM_TOPIC,
                                            STIMULATION_STATUS_TOPIC, STIMULATION_STOP_SERVICE,
                                            STIMULATION_TOPIC, TORQUE_TOPIC, resolve)
from elbow_motor_program_interfaces.msg import MotorProgram, StimulationStatus
from elbow_motor_program_interfaces.srv import PlanMovement
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.arrays import stamp_seconds
from elbow_motor_program.devices.protocol import CURRENT_STEP, WIDTH_STEP
from elbow_motor_program.ros.conversions import program_message
from elbow_motor_program.ros.qos import PROGRAM_QOS

from ros_helpers import call, matched, spin_until, spinning

from elbow_motor_program.testing import spinning_in_background
from test_bag import assert_same


#: A time mapped onto the plot's axis and back [s]: float64 rounding.
ON_AXIS = 1e-9
#: The plot places stamps through the joint states' receptions, whose latency varies by a few ms
#: in a recorder of its own, and by up to 150 ms in this test's process, where a dozen threads
#: of five nodes share one interpreter [s].
RECEPTION_JITTER = 0.15


def contiguous(sequences):
    return list(sequences) == list(range(sequences[0], sequences[0] + len(sequences)))


#: What is recorded is judged here, not timing (tests/test_execute_report.py,
#: tests/test_controller_nodes.py, the realtime tests): in this process, where a dozen threads
#: share one interpreter, a program may reach the plant or the stimulation a few hundred ms
#: after its stamp, and a pulse may come late; neither may refuse nor stop here.
LENIENT = [Parameter("max_lateness", value=1.0), Parameter("max_start_delay", value=1.0)]


def test_chain_is_recorded_completely(ros_context, tmp_path):
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output_dir", value=str(tmp_path)), Parameter("max_chunk_duration", value=0.1)])
    server = MotorProgramNode(context=ros_context)
    plant = SpinalPlantNode(context=ros_context, parameter_overrides=[
        Parameter("max_start_delay", value=1.0)])
    stimulation = FesStimulationNode(context=ros_context, parameter_overrides=[Parameter(
        "calibration_file", value=str(Path(__file__).resolve().parents[1] / "config"
                                      / "fes_calibration.yaml")),
        Parameter("armed", value=True),
        # the heartbeat comes from a node of this process: on busy cores its executor starved
        # 0.5 s once, the watchdog ramped the stimulation down (a current axis on the plot)
        Parameter("watchdog_timeout", value=5.0),
        *LENIENT])
    probe = Node("probe", context=ros_context)
    command = probe.create_publisher(Float64MultiArray, "/spinal_plant/descending_command", 10)
    torque = probe.create_publisher(Float64, "/spinal_plant/external_torque", 10)
    client = probe.create_client(PlanMovement, PLAN_SERVICE)
    snapshots = []
    probe.create_subscription(ParameterEvent, PARAMETERS_TOPIC, snapshots.append, PARAMETERS_QOS)
    # every node on an executor of its own, as in the processes they run in (one loaded
    # multi-threaded executor for all: a pulse came 155 ms late, a program 140 ms after its
    # stamp); the server multi-threaded as it runs (an execute=true answer waits for the plant)
    with spinning_in_background(ros_context, stimulation), \
            spinning_in_background(ros_context, plant), \
            spinning_in_background(ros_context, recorder), \
            spinning_in_background(ros_context, server, threads=4), \
            spinning(ros_context, probe, threads=1) as executor:
        chain = [t for t in DEFAULT_TOPICS if not t.startswith("fes_device/")]  # no device here
        assert spin_until(executor, lambda: all(recorder.bag.topic(resolve(t)) for t in chain),
                          timeout=15)
        assert spin_until(executor, lambda: len(snapshots) == 3, timeout=10)
        # every recorded publisher matched with the recorder (and the plant, where it listens)
        assert matched(executor, (server._program_publisher, 2), (server._planned_publisher, 1),
                       (server._request_publisher, 1), (server._response_publisher, 1),
                       (command, 2), (torque, 2))
        request = PlanMovement.Request(p0=math.radians(80), pf=math.radians(116), p_h=1.0,
                                       duration=0.25, execute=True)
        response = call(executor, client, request)
        assert response.success
        assert spin_until(executor, lambda: plant.programs_executed == 1
                          and plant.plant.mode == "hold", timeout=10)
        assert spin_until(executor, lambda: len(stimulation.lateness) >= 12, timeout=10), \
            "the program's pulses sent"
        plant.set_parameters([Parameter("command_timeout", value=0.2)])
        torque.publish(Float64(data=0.5))
        for beta in (2.0, 2.05, 2.1):
            command.publish(Float64MultiArray(data=[beta, 0.2]))
            assert spin_until(executor, lambda beta=beta: plant.plant.state.beta_command == beta)
        assert spin_until(executor, lambda: recorder.bag.topic_message_count(COMMAND_TOPIC) == 3
                          and recorder.bag.topic_message_count(TORQUE_TOPIC) == 1
                          and recorder.bag.topic_message_count(PLAN_RESPONSE_TOPIC) == 1
                          and recorder.bag.topic_message_count(JOINT_STATES_TOPIC) > 100)
    path = recorder.bag.path
    assert path.parent == tmp_path and path.name.startswith("run_")

    reader = BagReader(path)
    assert reader.complete
    messages = {}
    for message in reader.messages():
        messages.setdefault(message.topic, []).append(message)
    decoded = {topic: [reader.decode(m) for m in items] for topic, items in messages.items()}
    assert_same(request, decoded["/motor_program/plan/request"][0])
    assert_same(response, decoded["/motor_program/plan/response"][0])
    program = program_commands(decoded["/motor_program/program"][0])
    assert program.tolist() == multiarray_to_matrix(response.commands, rows=3).tolist()
    assert [list(m.data) for m in decoded["/spinal_plant/descending_command"]] == [
        [2.0, 0.2], [2.05, 0.2], [2.1, 0.2]]
    assert [m.data for m in decoded["/spinal_plant/external_torque"]] == [0.5]
    snapshots = {e.node: {p.name: parameter_value(p.value) for p in e.new_parameters}
                 for e in decoded[PARAMETERS_TOPIC]}
    assert snapshots["/spinal_plant"]["inertia"] == 0.1
    assert snapshots["/motor_program"]["intervals"] == 100
    changes = [(e.node, p.name, parameter_value(p.value)) for e in decoded["/parameter_events"]
               for p in e.changed_parameters]
    assert ("/spinal_plant", "command_timeout", 0.2) in changes
    joint_states = messages["/joint_states"]
    assert len(joint_states) > 100  # 200 Hz, with ticks delayed by the solve
    assert contiguous([m.sequence for m in joint_states]), "a joint state was lost"
    assert contiguous([m.sequence for m in messages["/spinal_plant/state"]])
    assert max(s.position[0] for s in decoded["/joint_states"]) > math.radians(110)
    # the controller-facing outputs
    trajectory = decoded["/motor_program/joint_trajectory"][0]
    assert list(trajectory.joint_names) == ["elbow"] and len(trajectory.points) == 101
    impedance = decoded["/motor_program/impedance"][0]
    assert len(impedance.stiffness) == 101 and impedance.joint_name == "elbow"
    pulses = decoded["/fes_stimulation/command"]
    assert len(pulses) >= 10 and list(pulses[0].channels) == ["biceps", "triceps"]
    files = {p.name for p in export_csv(path, tmp_path / "csv")}
    assert {"motor_program__joint_trajectory.csv", "motor_program__impedance.csv",
            "fes_stimulation__command.csv"} <= files
    assert (tmp_path / "csv" / "motor_program__joint_trajectory_000.csv").read_text().startswith(
        "time_from_start [s],elbow.positions [rad]")
    header = (tmp_path / "csv" / "fes_stimulation__command.csv").read_text().splitlines()[0]
    assert "biceps.pulse_width [s]" in header and "triceps.current [A]" in header
    # ... and on the plot: the planned trajectory over the joint angle, one axis each for the
    # impedance schedule and the pulse widths (both channels modulate pulse width: no current axis)
    figure = run_figure(path)
    assert [axis.get_ylabel() for axis in figure.axes] == [
        "angle (rad)", "velocity (rad/s)", "(-)", "torque (N·m)", "stiffness (N·m/rad)",
        "pulse width (µs)", "damping (N·m·s/rad)"]
    planned = next(line for line in figure.axes[0].lines if line.get_label().startswith("planned"))
    t = planned.get_xdata()
    arrival = messages["/motor_program/joint_trajectory"][0].log_time
    # stamped ahead of its arrival by the server's execute_lead (0.05 s), placed at its stamp
    assert 0.0 < t[0] - (arrival - reader.start_time) * 1e-9 < 0.05 + RECEPTION_JITTER
    end = trajectory.points[-1].time_from_start
    assert t[-1] - t[0] == pytest.approx(end.sec + 1e-9 * end.nanosec, abs=RECEPTION_JITTER)
    assert planned.get_ydata()[-1] == trajectory.points[-1].positions[0]
    labelled = {line.get_label() for line in figure.axes[5].lines}  # "_..." : the arrival
    assert {label for label in labelled if not label.startswith("_")} == {
        "biceps pulse width", "triceps pulse width"}


@pytest.mark.parametrize("fes_chain_device", [True])
@pytest.mark.parametrize("fes_chain_parameters", [
    {"fes_device": [Parameter("max_lateness", value=0.3)]}])
def test_the_stimulation_chain_is_recorded_and_plotted(ros_context, fes_chain, tmp_path, planner):
    """The bridge's topics in a recorded bag (fes_device/sent, fes_device/status,
    fes_stimulation/status, and both nodes' parameters), and on its plot what fes_device wrote to
    the stimulator beside what fes_stimulation commanded, pulse width and current per channel."""
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output_dir", value=str(tmp_path)), Parameter("max_chunk_duration", value=0.1)])
    probe = Node("probe", context=ros_context)
    program = probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
    heartbeat = probe.create_publisher(Header, HEARTBEAT_TOPIC, 10)
    stop = probe.create_client(Trigger, STIMULATION_STOP_SERVICE)
    wanted = [STIMULATION_TOPIC, STIMULATION_STATUS_TOPIC, DEVICE_SENT_TOPIC, DEVICE_STATUS_TOPIC,
              JOINT_STATES_TOPIC]
    fig2 = planner.plan(MovementRequest(math.radians(80), math.radians(116), 1.0, 0.25))
    emulator = fes_chain.emulator
    with spinning(ros_context, recorder, probe, threads=1) as executor:
        assert spin_until(executor, lambda: all(recorder.bag.topic(t) for t in wanted)
                          and fes_chain.device.bridge.connected, timeout=20)
        spin_until(executor, lambda: False, timeout=0.5)  # the recorder's subscriptions match
        program.publish(program_message(fig2, "elbow", probe.get_clock().now().nanoseconds
                                        + 300_000_000, program_id="f" * 32))

        def beating(condition):
            def check():
                heartbeat.publish(Header())
                return condition()
            return check
        assert spin_until(executor, beating(lambda: len(emulator.pulses) >= 40), timeout=10)
        assert call(executor, stop, Trigger.Request()).success
        assert spin_until(executor, beating(lambda: emulator.stops), timeout=5)
        assert spin_until(executor, lambda: recorder.bag.topic_message_count(
            DEVICE_STATUS_TOPIC) >= 2, timeout=5)
        spin_until(executor, lambda: False, timeout=0.3)
    reader = BagReader(recorder.bag.path)
    decoded = {topic: [reader.decode(m) for m in reader.messages([topic])] for topic in wanted}
    sent, commanded = decoded[DEVICE_SENT_TOPIC], decoded[STIMULATION_TOPIC]
    active = [c for c in commanded if c.program_id == "f" * 32 and any(c.pulse_width)]
    # every command written, in order, as encoded, at or after its instant (but those the bridge
    # refused whole: here none, with max_lateness relaxed for four nodes in one loaded process)
    refused = len(fes_chain.device.refusals)
    assert len(sent) >= 20 and len(sent) >= len(active) - refused, fes_chain.device.refusals
    remaining = iter(active)
    for written in sent:
        when = stamp_seconds(written.header.stamp)
        assert list(written.channels) == ["biceps", "triceps"]
        assert any(np.allclose(written.pulse_width, c.pulse_width, atol=WIDTH_STEP / 2 + 1e-12)
                   and np.allclose(written.current, c.current, atol=CURRENT_STEP / 2 + 1e-12)
                   and -0.001 < when - stamp_seconds(c.header.stamp) < 0.5
                   for c in remaining), f"written pulse at {when:.4f} s matches no command"
    events = [s.event for s in decoded[DEVICE_STATUS_TOPIC]]
    assert StimulationStatus.STOPPED in events and StimulationStatus.OFF in events
    assert StimulationStatus.STARTED in [s.event for s in decoded[STIMULATION_STATUS_TOPIC]]
    snapshots = {e.node: {p.name: parameter_value(p.value) for p in e.new_parameters}
                 for e in (reader.decode(m) for m in reader.messages([PARAMETERS_TOPIC]))}
    assert snapshots["/fes_stimulation"]["calibration.biceps.max_pulse_width"] == 400e-6
    assert snapshots["/fes_device"]["layer"] == "low_level"
    # the plot: commanded pulses as steps, what was sent as markers at the instants written
    figure = run_figure(recorder.bag.path)
    labels = [axis.get_ylabel() for axis in figure.axes]
    assert labels[-2:] == ["pulse width (µs)", "current (mA)"], labels
    widths, currents = figure.axes[-2:]
    lines = {line.get_label(): line for line in widths.lines + currents.lines}
    for channel in ("biceps", "triceps"):
        marks = lines[f"{channel} pulse width sent to the device"]
        steps = lines[f"{channel} pulse width"]
        assert len(marks.get_xdata()) == len(sent) and marks.get_linestyle() == "None"
        assert np.allclose(sorted(marks.get_ydata()), sorted(
            1e6 * w.pulse_width[["biceps", "triceps"].index(channel)] for w in sent))
        assert min(marks.get_xdata()) >= min(steps.get_xdata()) - 0.01
        assert lines[f"{channel} current sent to the device"].get_ydata() == pytest.approx(
            1e3 * np.array([w.current[["biceps", "triceps"].index(channel)] for w in sent]))


def lookup_failing_for(monkeypatch, name, failing_type):
    """Make the recorder's ``name`` (message_class or message_definition) raise LogError for
    ``failing_type``, as for a type whose package is not installed here."""
    real = getattr(recorder_node, name)

    def lookup(type_name):
        if type_name == failing_type:
            raise LogError(f"interface package for {type_name} is not installed (test)")
        return real(type_name)

    monkeypatch.setattr(recorder_node, name, lookup)


@pytest.mark.parametrize("lookup", ["message_class", "message_definition"])
def test_a_topic_of_an_unknown_type_is_skipped(ros_context, tmp_path, monkeypatch, capfd, lookup):
    # A real publisher of a type whose package is not installed cannot be made from rclpy, so
    # the recorder's type lookup fails for the external torque's std_msgs/msg/Float64.
    lookup_failing_for(monkeypatch, lookup, "std_msgs/msg/Float64")
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output_dir", value=str(tmp_path)), Parameter("max_chunk_duration", value=0.1),
        Parameter("parameter_nodes", value=["/none"]),
        Parameter("topics", value=[TORQUE_TOPIC, JOINT_STATES_TOPIC])])
    probe = Node("probe", context=ros_context)
    torque = probe.create_publisher(Float64, TORQUE_TOPIC, 10)
    joints = probe.create_publisher(JointState, JOINT_STATES_TOPIC, 100)
    with spinning(ros_context, recorder, probe, threads=1) as executor:
        assert spin_until(executor, lambda: recorder.bag.topic(JOINT_STATES_TOPIC)
                          and recorder.get_publishers_info_by_topic(TORQUE_TOPIC), timeout=15)
        spin_until(executor, lambda: False, timeout=0.6)  # discovery passes: one warning only
        assert recorder.count_subscribers(JOINT_STATES_TOPIC) == 1
        assert recorder.count_subscribers(TORQUE_TOPIC) == 0
        for i in range(20):
            torque.publish(Float64(data=float(i)))
            message = JointState(name=["elbow"], position=[i * 1e-3], velocity=[0.0],
                                 effort=[0.0])
            message.header.stamp.nanosec = i
            joints.publish(message)
            spin_until(executor, lambda: False, timeout=0.01)
        assert spin_until(executor, lambda: recorder.bag.message_count == 20, timeout=10)
        assert recorder.context.ok()
    reader = BagReader(recorder.bag.path)
    assert reader.complete and set(reader.topics) == {JOINT_STATES_TOPIC}
    assert [reader.decode(m).header.stamp.nanosec for m in reader.messages()] == list(range(20))
    log = capfd.readouterr().err
    assert log.count(f"not recording {TORQUE_TOPIC}: interface package for std_msgs/msg/Float64 "
                     f"is not installed (test)") == 1, log


def test_a_bag_write_error_at_discovery_stops_the_recorder(ros_context, tmp_path, monkeypatch):
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("output_dir", value=str(tmp_path)), Parameter("parameter_nodes", value=["/none"]),
        Parameter("topics", value=[TORQUE_TOPIC])])

    def full_disk(*args, **kwargs):
        raise LogError("cannot write bag_0.mcap: No space left on device")

    monkeypatch.setattr(recorder.bag, "add_topic", full_disk)
    probe = Node("probe", context=ros_context)
    probe.create_publisher(Float64, TORQUE_TOPIC, 10)
    with spinning(ros_context, recorder, probe, threads=1) as executor:
        with pytest.raises(LogError, match="No space left on device"):
            spin_until(executor, lambda: False, timeout=15)  # run_node logs it, exit status 1


@pytest.fixture
def recorder_process(ros_context, tmp_path):
    """Start the installed recorder executable on the test's domain: a function of extra
    ``--ros-args`` returning the Popen."""
    from ament_index_python.packages import get_package_prefix
    executable = (Path(get_package_prefix("elbow_motor_program")) / "lib" / "elbow_motor_program"
                  / "motor_program_recorder")
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id()))
    processes = []

    def start(*parameters):
        arguments = [str(executable), "--ros-args", "-p", f"output_dir:={tmp_path}",
                     "-p", "max_chunk_duration:=0.1", "-p", "parameter_nodes:=['/none']"]
        for parameter in parameters:
            arguments += ["-p", parameter]
        processes.append(subprocess.Popen(arguments, env=env, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True))
        return processes[-1]

    yield start
    for process in processes:
        if process.poll() is None:
            process.kill()
            process.communicate()


def publish_joint_states(ros_context, count, rate=1000.0):
    """Wait for a subscriber of /joint_states, publish ``count`` messages at ``rate`` [Hz].

    As a rosbag2 user would for a 1 kHz topic: a history of 1000 (1 s), so a busy moment of
    the recorder (or of this machine) delays messages instead of dropping them; paced by
    sleeping to absolute deadlines, so the publisher does not take a core away from the
    recorder."""
    node = Node("publisher", context=ros_context)
    publisher = node.create_publisher(JointState, "/joint_states", 1000)
    deadline = time.monotonic() + 15
    while publisher.get_subscription_count() == 0:  # matched, not only discovered
        assert time.monotonic() < deadline, "the recorder never subscribed"
        time.sleep(0.05)  # nothing to spin here: this node only publishes
    start = time.monotonic()
    for i in range(count):
        message = JointState(name=["elbow"], position=[i * 1e-3], velocity=[0.0], effort=[0.0])
        message.header.stamp.nanosec = i
        publisher.publish(message)
        pause = start + (i + 1) / rate - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    assert publisher.wait_for_all_acked(Duration(seconds=10)), "the recorder did not receive all"
    node.destroy_node()


def wait_until_on_disk(folder, count, timeout=10.0):
    """Wait until the bag being recorded in ``folder`` holds ``count`` joint states on disk
    (chunks go out within max_chunk_duration = 0.1 s of their first message; the timeout
    leaves room for a loaded machine)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            (bag,) = folder.iterdir()
            found = len(list(BagReader(bag).messages(["/joint_states"])))
        except (ValueError, LogError):  # not created yet
            found = 0
        if found >= count or time.monotonic() > deadline:
            return found
        time.sleep(0.05)


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_executable_closes_the_bag_on_signals(ros_context, recorder_process, tmp_path, stop):
    process = recorder_process()
    publish_joint_states(ros_context, 500)
    wait_until_on_disk(tmp_path, 500)  # the signal comes once the recorder is done, however busy
    process.send_signal(stop)
    output, _ = process.communicate(timeout=20)
    assert process.returncode == 0, output
    assert "recording to " in output and "closed " in output and "Traceback" not in output
    (bag,) = tmp_path.iterdir()
    reader = BagReader(bag)
    assert reader.complete
    stamps = [reader.decode(m).header.stamp.nanosec for m in reader.messages(["/joint_states"])]
    assert stamps == list(range(500)), "messages lost at 1 kHz"


def test_sigkilled_executable_leaves_a_recoverable_bag(ros_context, recorder_process, tmp_path):
    process = recorder_process()
    publish_joint_states(ros_context, 300)
    wait_until_on_disk(tmp_path, 300)
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=20)
    (bag,) = tmp_path.iterdir()
    reader = BagReader(bag)
    assert not reader.complete
    stamps = [reader.decode(m).header.stamp.nanosec for m in reader.messages(["/joint_states"])]
    assert stamps == list(range(300)), "what was on disk before the kill is readable"
    assert reindex(bag).messages == 300 and BagReader(bag).complete


@pytest.mark.parametrize("parameter, text", [
    ("output_dir:=/proc/version/bags", "cannot create bag folder /proc/version/bags/run_"),
    ("min_free_space:=4611686018427387904", "MB free on the file system of"),
], ids=["folder under a file", "full file system"])
def test_unusable_output_is_an_error_at_start(recorder_process, parameter, text):
    process = recorder_process(parameter)
    output, _ = process.communicate(timeout=20)
    assert process.returncode == 1, output
    assert "[FATAL]" in output and text in output and "Traceback" not in output
