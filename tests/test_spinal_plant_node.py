"""The spinal_plant node in-process: programs, streamed commands, bad messages, parameters."""

import contextlib
import math
import pathlib
import time

import pytest
import rclpy
from rclpy.time import Time
import yaml

from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from elbow_motor_program import MovementRequest
from elbow_motor_program.ros.conversions import commands_message
from elbow_motor_program_interfaces.msg import MotorProgram
from elbow_motor_program.ros.qos import PROGRAM_QOS
from elbow_motor_program.ros.spinal_plant_node import MAX_CATCH_UP, SpinalPlantNode
from elbow_motor_program.core.names import (COMMAND_TOPIC, JOINT_STATES_TOPIC, PROGRAM_TOPIC,
                                        STATE_LAYOUT, STATE_TOPIC, TORQUE_TOPIC)
from ros_helpers import spin_until, spinning

D = math.radians
CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config" / "spinal_plant.yaml"
#: 10 ms of simulated time per 2 ms tick: five times faster than real time, deterministic.
FAST = [Parameter("publish_rate", value=500.0), Parameter("simulated_time_per_tick", value=0.01)]


class Harness:
    """The plant node and a probe node that publishes its inputs and records its outputs."""

    def __init__(self, context, overrides):
        self.plant = SpinalPlantNode(context=context, parameter_overrides=list(overrides))
        self.probe = rclpy.create_node("probe", context=context)
        self.joint_states, self.arrivals, self.states = [], [], []
        self.probe.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_joint_state, 50)
        self.probe.create_subscription(Float64MultiArray, STATE_TOPIC, self.states.append, 50)
        self.program = self.probe.create_publisher(MotorProgram, PROGRAM_TOPIC, PROGRAM_QOS)
        self.command = self.probe.create_publisher(Float64MultiArray, COMMAND_TOPIC, 10)
        self.torque = self.probe.create_publisher(Float64, TORQUE_TOPIC, 10)
        self.executor = None

    def _on_joint_state(self, message):
        self.joint_states.append(message)
        self.arrivals.append(self.probe.get_clock().now().nanoseconds)

    def spin_until(self, condition, timeout=10.0):
        return spin_until(self.executor, condition, timeout, step=0.01)

    def wait_for_plant_subscriptions(self):
        assert self.spin_until(lambda: all(
            self.probe.count_subscribers(topic) >= 1
            for topic in (PROGRAM_TOPIC, COMMAND_TOPIC, TORQUE_TOPIC)))

    def state(self, name):
        return self.states[-1].data[STATE_LAYOUT.index(name)]

    def plant_clock_ns(self):
        assert self.spin_until(lambda: self.joint_states), "no joint states"
        return Time.from_msg(self.joint_states[-1].header.stamp).nanoseconds

    def stamped(self, commands, joint="elbow", lead=0.1, ago=None):
        """A program for the plant starting ``lead`` [s of plant time] ahead of its clock (or
        ``ago`` seconds in the past)."""
        start = self.plant_clock_ns() + int(1e9 * (lead if ago is None else -ago))
        return commands_message(commands, joint, start)


@contextlib.contextmanager
def running(context, overrides=FAST):
    """A Harness on a SingleThreadedExecutor (deterministic order, no thread hand-offs: the
    node's timing is what is tested); executor shut down and nodes destroyed afterwards."""
    harness = Harness(context, overrides)
    with spinning(context, harness.plant, harness.probe, threads=1) as harness.executor:
        yield harness


@pytest.fixture
def harness(ros_context):
    with running(ros_context) as harness:
        yield harness


def test_program_in_joint_states_out_final_angle_reached(harness, planner):
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    harness.wait_for_plant_subscriptions()
    harness.program.publish(harness.stamped(program.commands()))
    assert harness.spin_until(lambda: harness.plant.plant.mode == "program")
    start = harness.plant.plant.t
    assert harness.spin_until(lambda: harness.plant.plant.t > start + 0.5)

    last = harness.joint_states[-1]
    assert last.name == ["elbow"]
    assert (len(last.position), len(last.velocity), len(last.effort)) == (1, 1, 1)
    assert math.degrees(abs(last.position[0] - D(116))) < 0.5
    positions = [m.position[0] for m in harness.joint_states]
    assert any(D(85) < p < D(111) for p in positions)  # the movement was seen on the way
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in harness.joint_states]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    state = harness.states[-1]
    assert len(state.data) == len(STATE_LAYOUT) == 9
    assert state.layout.dim[0].label == ",".join(STATE_LAYOUT)
    assert harness.state("beta") == pytest.approx(D(116), abs=1e-6)
    assert harness.state("N") == pytest.approx(0.1)
    assert harness.plant.rejected_messages == 0


def test_watchdog_returns_to_holding_when_the_stream_stops(harness):
    harness.wait_for_plant_subscriptions()
    harness.command.publish(Float64MultiArray(data=[D(85), 0.5]))
    assert harness.spin_until(lambda: harness.states and harness.state("N") == 0.5)
    sent = harness.plant.plant.t
    assert harness.spin_until(lambda: harness.state("N") == pytest.approx(0.1))
    assert harness.plant.plant.t - sent >= 0.09  # 100 ms of simulated time, minus one tick
    assert harness.plant.plant.mode == "hold"
    assert harness.plant.counters["watchdog_timeouts"] == 1
    assert harness.state("beta") == pytest.approx(D(85), abs=0.01)


def test_bad_messages_are_counted_and_the_node_stays_alive(harness):
    harness.wait_for_plant_subscriptions()
    uneven = MotorProgram(joint_name="elbow", t=[0.0, 0.1], beta=[D(80), D(81)], n=[0.1])
    with_nan = harness.stamped([[0.0, 0.1], [D(80), math.nan], [0.1, 0.1]], "elbow")
    backwards = harness.stamped([[0.1, 0.0], [D(80), D(81)], [0.1, 0.1]], "elbow")
    other_joint = harness.stamped([[0.0, 0.1], [D(80), D(81)], [0.1, 0.1]], "shoulder")
    over_excited = harness.stamped([[0.0, 0.1], [D(80), D(81)], [1.5, 0.1]], "elbow")
    for count, message in enumerate((uneven, with_nan, backwards, other_joint, over_excited),
                                    start=1):
        harness.program.publish(message)  # one at a time: the program QoS keeps only the last
        assert harness.spin_until(lambda count=count: harness.plant.rejected_messages == count)
    harness.command.publish(Float64MultiArray(data=[1.0, 0.2, 0.3]))
    harness.command.publish(Float64MultiArray(data=[math.nan, 0.2]))
    harness.torque.publish(Float64(data=math.inf))
    assert harness.spin_until(lambda: harness.plant.rejected_messages == 8)
    assert harness.plant.programs_refused == 5 and harness.plant.programs_executed == 0
    count = len(harness.joint_states)
    assert harness.spin_until(lambda: len(harness.joint_states) > count + 5)  # still publishing
    assert harness.plant.plant.mode == "hold"
    assert harness.joint_states[-1].position[0] == pytest.approx(D(80), abs=1e-6)


def test_external_torque_deflects_the_joint(harness):
    harness.wait_for_plant_subscriptions()
    harness.torque.publish(Float64(data=1.0))
    assert harness.spin_until(lambda: harness.plant.plant.external_torque == 1.0)
    assert harness.spin_until(
        lambda: harness.joint_states and harness.joint_states[-1].position[0] > D(81))


def test_out_of_range_parameters_are_refused_with_a_reason(harness):
    result = harness.plant.set_parameters([Parameter("kappa_f", value=1e6)])[0]
    assert not result.successful and "kappa_f" in result.reason and "5000" in result.reason
    # cross-parameter check of the on-set callback: the range alone cannot catch this
    result = harness.plant.set_parameters([Parameter("theta_min", value=3.0)])[0]
    assert not result.successful
    assert "theta_min = 3" in result.reason and "theta_max" in result.reason
    result = harness.plant.set_parameters([Parameter("command_timeout", value=60.0)])[0]
    assert not result.successful and "command_timeout" in result.reason
    result = harness.plant.set_parameters([Parameter("publish_rate", value=100.0)])[0]
    assert not result.successful  # read-only
    assert harness.plant.plant.params.kappa_f == 250.0

    results = harness.plant.set_parameters([Parameter("kappa_f", value=300.0),
                                            Parameter("end_stop_stiffness", value=8000.0)])
    assert all(r.successful for r in results)
    assert harness.plant.plant.params.kappa_f == 300.0
    assert harness.plant.plant.options.stop_stiffness == 8000.0


def test_real_time_mode_catches_up_after_a_late_tick(ros_context):
    """No wall-clock bound on delivery (a loaded machine delays any message): the counted late
    ticks, the simulated time and the simulation's lag behind the node clock at each tick,
    which catch-up keeps below one step whatever the load."""
    with running(ros_context, overrides=[]) as harness:
        node = harness.plant
        samples = []  # (late cycles, simulated time, clock lag), about every millisecond
        node.create_timer(0.001, lambda: samples.append(
            (node.late_cycles, node.plant.t, node.clock_lag)))
        assert harness.spin_until(lambda: len(harness.joint_states) >= 5)
        before, late_before = len(harness.joint_states), node.late_cycles
        time.sleep(0.05)  # nothing spins: the next tick is late
        assert harness.spin_until(lambda: node.late_cycles > late_before
                                  and len(harness.joint_states) >= before + 3)
        step = node.plant.options.step
        jumps = [b[1] - a[1] for a, b in zip(samples, samples[1:])]
        assert max(jumps) > 0.045  # the late tick integrated the missed 50 ms ...
        after = [lag for late, _, lag in samples if late > late_before]
        assert after and max(after) < step + 1e-9  # ... up to the clock, within one step
        assert max(lag for _, _, lag in samples) < step + 1e-9
        assert node.skipped_time == 0.0
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in harness.joint_states]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        assert node.plant.t == pytest.approx(round(node.plant.t, 3), abs=1e-9)  # whole steps


def test_far_behind_the_clock_the_simulation_skips_ahead_without_integrating(ros_context):
    """MAX_CATCH_UP: the clock-following code, driven with made-up clock readings."""
    node = SpinalPlantNode(context=ros_context)  # not spun: only the calls below advance it
    try:
        plant, step = node.plant, node.plant.options.step
        start = 10**12  # ns, an arbitrary clock reading
        node.follow_clock(start)
        plant.set_external_torque(1.0)  # the joint moves whenever time is integrated
        node.follow_clock(start + 20_000_000)
        assert plant.t == pytest.approx(0.020) and node.skipped_time == 0.0
        node.follow_clock(start + 20_000_000 + int(0.9 * MAX_CATCH_UP * 1e9))  # still caught up
        assert plant.t == pytest.approx(0.020 + 0.9 * MAX_CATCH_UP, abs=step)
        assert node.skipped_time == 0.0 and node.clock_lag < step + 1e-9
        t, theta, moved = plant.t, plant.state.theta, plant.state.theta_dot != 0.0
        assert moved
        now = start + int(round(t * 1e9)) + 2_000_000_000  # 2 s behind: skip
        node.follow_clock(now)
        assert node.skipped_time == pytest.approx(2.0, abs=1e-9)
        assert plant.t == t and plant.state.theta == theta  # nothing integrated
        node.follow_clock(now + 10_000_000)  # then it follows the clock again from there
        assert plant.t == pytest.approx(t + 0.010, abs=1e-9)
        assert node.skipped_time == pytest.approx(2.0, abs=1e-9)
        assert node.counters["skipped_time"] == node.skipped_time
    finally:
        node.destroy_node()


def test_stale_program_is_refused_by_a_restarted_plant(ros_context, planner):
    """The program topic is transient local: a plant (re)started later gets the last program,
    and must not execute it: its start lies in the past (the plant says so); one planned from
    80 deg with the joint at 116 deg is refused even when on time."""
    program = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    overrides = FAST + [Parameter("initial_position", value=D(116))]
    with running(ros_context, overrides) as harness:
        harness.program.publish(harness.stamped(program.commands(), ago=6.0))
        assert harness.spin_until(lambda: harness.plant.rejected_messages == 1)
        assert harness.spin_until(lambda: harness.plant.programs_refused == 1)
        harness.program.publish(commands_message(program.commands(), "elbow"))  # no stamp
        assert harness.spin_until(lambda: harness.plant.programs_refused == 2)
        harness.program.publish(harness.stamped(program.commands(), lead=5.0))  # too far ahead
        assert harness.spin_until(lambda: harness.plant.programs_refused == 3)
        harness.program.publish(harness.stamped(program.commands()))  # another posture
        assert harness.spin_until(lambda: harness.plant.programs_refused == 4)
        start = harness.plant.plant.t
        assert harness.spin_until(lambda: harness.plant.plant.t > start + 0.3)
        assert harness.plant.plant.mode == "hold"
        assert all(abs(m.position[0] - D(116)) < 1e-6 for m in harness.joint_states)
        # a program too long is refused as well
        harness.program.publish(harness.stamped([[0.0, 61.0], [D(116), D(117)], [0.1, 0.1]]))
        assert harness.spin_until(lambda: harness.plant.programs_refused == 5)
        # with a wider tolerance the same program runs
        result = harness.plant.set_parameters([Parameter("program_start_tolerance",
                                                         value=D(40))])[0]
        assert result.successful and harness.plant.plant.options.program_start_tolerance == D(40)
        harness.program.publish(harness.stamped(program.commands()))
        assert harness.spin_until(lambda: harness.plant.plant.mode == "program")
        assert harness.plant.programs_refused == 5


def test_yaml_lists_every_parameter_and_loads(ros_context):
    values = yaml.safe_load(CONFIG.read_text())["spinal_plant"]["ros__parameters"]
    node = SpinalPlantNode(context=ros_context,
                           cli_args=["--ros-args", "--params-file", str(CONFIG)])
    try:
        declared = (set(node.list_parameters([], 0).names)
                    - {"use_sim_time", "start_type_description_service"})
        assert set(values) == declared
        assert all(node.get_parameter(name).value == (
            pytest.approx(value) if isinstance(value, float) else value)
                   for name, value in values.items())
    finally:
        node.destroy_node()


def test_diagnostics_report_the_counters(harness):
    from diagnostic_msgs.msg import DiagnosticArray
    reports = []
    harness.probe.create_subscription(DiagnosticArray, "/diagnostics", reports.append, 10)
    bad = Float64MultiArray(data=[math.nan, 0.5])
    harness.wait_for_plant_subscriptions()
    harness.command.publish(bad)
    assert harness.spin_until(lambda: harness.plant.rejected_messages == 1)
    assert harness.spin_until(lambda: any(
        {v.key: v.value for v in r.status[0].values}.get("rejected_messages") == "1" for r in reports),
        timeout=5)
    values = {v.key: v.value for v in reports[-1].status[0].values}
    assert {"late_cycles", "skipped_time", "watchdog_timeouts", "mode", "simulated_time"} <= set(values)
    assert reports[-1].status[0].name == "/spinal_plant"
