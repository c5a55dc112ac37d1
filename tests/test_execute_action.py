"""The ~/execute action, launch-free: the motor_program and spinal_plant nodes and an
ActionClient on one executor, real DDS on loopback. The plant runs deterministically on
simulated time (4 ms per tick at 100 Hz: at most 0.4 x real time, slower under load), and the
action keeps time on the plant's clock, so the verdicts do not depend on the machine's load."""

import contextlib
import math

import pytest
import rclpy
from action_msgs.msg import GoalStatus
from elbow_motor_program_interfaces.action import ExecuteMovement
from elbow_motor_program_interfaces.msg import GoalRejection, MotorProgram, PlantStatus
from rclpy.action import ActionClient, get_action_names_and_types
from rclpy.parameter import Parameter
from ros_helpers import spin_until, spinning
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from elbow_motor_program.core.names import (JOINT_STATES_TOPIC, JOINT_TRAJECTORY_TOPIC,
                                            PROGRAM_TOPIC, STATE_LAYOUT, STATE_TOPIC)
from elbow_motor_program.core.names import STATUS_TOPIC as STATUS_TOPIC_NAME
from elbow_motor_program.ros.qos import PROGRAM_QOS, STATUS_QOS
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode

D = math.radians
ACTION = "/motor_program/execute"
#: The plant on simulated time, 4 ms per tick at 100 Hz (at most 0.4 x real time): fewer
#: messages than a 1 ms tick at 500 Hz, which this Python process (plant, planner with the
#: action, client) could not keep up with, so the plant's ticks fell seconds behind.
SAMPLE = 0.004  # s of plant time between two joint_states / ~/state samples
SLOW = [Parameter("publish_rate", value=100.0), Parameter("simulated_time_per_tick", value=SAMPLE),
        Parameter("initial_position", value=D(80.0))]
#: The goal's tolerance (0 = the documented default, 0.5 deg) and the issue's verdicts.
REACHED = D(0.5)
OPEN_LOOP_MISS = D(2.0)
#: Largest change of the plant's beta / N between two samples that is not a jump: the cancel
#: ramp moves N by at most 0.9 / 100 per ms and beta by at most 1.5 x 0.5 rad / 0.1 s, so
#: twice that per sample period.
MAX_BETA_STEP = 2 * 1.5 * 0.5 / 0.1 * SAMPLE  # rad
MAX_N_STEP = 2 * 0.9 / 100 / 0.001 * SAMPLE
#: How far the held posture may lie from the angle at the cancel request: the limb moves on
#: during the splice lead (up to 0.5 s of plant time under load) and the ramp (0.1 s).
HOLD_DRIFT = D(10.0)
TIMEOUT = 120.0  # s of wall time for one goal (the plant may run far slower than real time)


class Chain:
    def __init__(self, context, plant_overrides=()):
        self.plant = SpinalPlantNode(context=context, parameter_overrides=SLOW + list(plant_overrides))
        self.planner = MotorProgramNode(context=context)
        self.client_node = rclpy.create_node("execute_client", context=context)
        self.client = ActionClient(self.client_node, ExecuteMovement, ACTION)
        self.rejections, self.states, self.joints = [], [], []
        self.client_node.create_subscription(GoalRejection, ACTION + "/rejected",
                                             self.rejections.append, 10)
        self.client_node.create_subscription(Float64MultiArray, STATE_TOPIC, self.states.append, 5000)
        self.client_node.create_subscription(JointState, JOINT_STATES_TOPIC, self.joints.append, 5000)
        self.statuses = []
        self.client_node.create_subscription(PlantStatus, STATUS_TOPIC_NAME, self.statuses.append,
                                             STATUS_QOS)
        self.programs, self.trajectories = [], []  # what the plant and exoskeletons receive
        self.client_node.create_subscription(MotorProgram, PROGRAM_TOPIC, self.programs.append,
                                             PROGRAM_QOS)
        self.client_node.create_subscription(JointTrajectory, JOINT_TRAJECTORY_TOPIC,
                                             self.trajectories.append, PROGRAM_QOS)
        self.executor = None

    def send(self, pf=116.0, p_h=1.0, duration=0.25, replan=False, tolerance=0.0):
        assert self.client.wait_for_server(timeout_sec=20.0)
        feedback = []
        future = self.client.send_goal_async(
            ExecuteMovement.Goal(pf=D(pf), p_h=p_h, duration=duration, replan=replan,
                                 tolerance=tolerance),
            feedback_callback=lambda message: feedback.append(message.feedback))
        assert spin_until(self.executor, future.done, 20.0)
        return future.result(), feedback

    def result(self, handle, timeout=TIMEOUT):
        future = handle.get_result_async()
        assert spin_until(self.executor, future.done, timeout), "no result in time"
        return future.result()

    def signal(self, name):
        return [state.data[STATE_LAYOUT.index(name)] for state in self.states]


@contextlib.contextmanager
def chain(context, plant_overrides=()):
    harness = Chain(context, plant_overrides)
    with spinning(context, harness.plant, harness.planner, harness.client_node,
                  threads=6) as harness.executor:
        assert spin_until(harness.executor, lambda: len(harness.joints) > 5, 20.0)
        yield harness


def test_action_in_the_graph_and_open_loop_success(ros_context):
    """What `ros2 action send_goal --feedback` relies on: the action's name and type in the graph;
    then a goal with feedback and a successful result."""
    with chain(ros_context) as c:
        expected = (ACTION, ["elbow_motor_program_interfaces/action/ExecuteMovement"])
        assert spin_until(c.executor, lambda: expected in get_action_names_and_types(c.client_node),
                          10.0)
        handle, feedback = c.send()
        assert handle.accepted
        response = c.result(handle)
        result = response.result
        assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
        assert result.success and result.final_error < REACHED and result.replans == 0
        assert result.cost > 0
        phases = {f.phase for f in feedback}
        assert ExecuteMovement.Feedback.EXECUTING in phases, phases
        assert len(feedback) >= 5
        assert abs(c.joints[-1].position[0] - D(116)) < REACHED
        # the goal's program also went out as a joint trajectory, with the program's stamp
        assert spin_until(c.executor, lambda: c.programs and c.trajectories, 10.0)
        assert c.trajectories[-1].header.stamp == c.programs[-1].header.stamp
        assert c.trajectories[-1].points[-1].positions[0] == pytest.approx(D(116), abs=1e-6)


def test_bad_goals_rejected_with_a_reason(ros_context):
    with chain(ros_context) as c:
        for goal, words in (({"pf": 200.0}, "pf"), ({"p_h": 1.5}, "p_h"),
                            ({"duration": -1.0}, "duration"), ({"tolerance": -0.1}, "tolerance")):
            handle, _ = c.send(**goal)
            assert not handle.accepted
            assert spin_until(c.executor, lambda: len(c.rejections) >= 1, 10.0)
            reason = c.rejections.pop().reason
            assert words in reason and "range" in reason, reason


def test_new_goal_preempts_and_cancel_holds_without_a_jump(ros_context):
    with chain(ros_context) as c:
        first, feedback = c.send(pf=116.0, duration=0.5)
        assert first.accepted
        assert spin_until(c.executor, lambda: any(f.elapsed > 0.1 for f in feedback), TIMEOUT)
        second, feedback = c.send(pf=100.0, duration=0.5)
        assert second.accepted
        preempted = c.result(first)
        assert preempted.status == GoalStatus.STATUS_ABORTED
        assert "preempted" in preempted.result.message
        assert spin_until(c.executor, lambda: any(f.elapsed > 0.2 for f in feedback), TIMEOUT)
        start, theta_at_cancel = len(c.states), c.joints[-1].position[0]
        cancel = second.cancel_goal_async()
        assert spin_until(c.executor, cancel.done, 20.0)
        cancelled = c.result(second)
        assert cancelled.status == GoalStatus.STATUS_CANCELED, cancelled.result.message
        assert spin_until(c.executor, lambda: len(c.states) > start + 0.4 / SAMPLE, TIMEOUT)
        beta, n = c.signal("beta"), c.signal("N")
        beta_steps = [abs(b - a) for a, b in zip(beta[start:], beta[start + 1:])]
        k = max(range(len(beta_steps)), key=beta_steps.__getitem__)
        assert max(beta_steps) < MAX_BETA_STEP, (k, len(beta_steps), beta[start + k - 3:start + k + 4],
                                                 n[start + k - 3:start + k + 4])
        # N steps at the running program's own interval edges (N[k] is held per interval) until
        # the cancel's ramp starts, also within the 4 ms sample before it; from the ramp's start
        # on, no step: the plant's status gives it (its third program) as a joint-state stamp.
        # That the ramp starts at the command in force is the plant's splice (test_plant.py).
        assert spin_until(c.executor, lambda: any(s.programs_executed >= 3 for s in c.statuses))
        ramp = next(s for s in c.statuses if s.programs_executed >= 3).start_stamp
        ramp_ns = ramp.sec * 1_000_000_000 + ramp.nanosec
        first = next(i for i, joint in enumerate(c.joints)
                     if joint.header.stamp.sec * 1_000_000_000 + joint.header.stamp.nanosec >= ramp_ns)
        first -= len(c.joints) - len(c.states)  # the two topics come from the same ticks
        ramp_steps = [abs(b - a) for a, b in zip(n[first:], n[first + 1:])]
        assert ramp_steps and max(ramp_steps) < MAX_N_STEP, max(ramp_steps)
        assert n[-1] == pytest.approx(0.1)  # c_rest: holding
        # it holds near where it was: the mean of the last 0.3 s (the model's rest posture rings,
        # damping ratio 0.06) within HOLD_DRIFT of the angle at the cancel request
        holding = [joint.position[0] for joint in c.joints[-round(0.3 / SAMPLE):]]
        assert abs(sum(holding) / len(holding) - theta_at_cancel) < HOLD_DRIFT


def test_closed_loop_reaches_the_target_where_open_loop_misses(ros_context):
    """Flexor 30 % weaker in the plant than in the planner's model."""
    with chain(ros_context, [Parameter("kappa_f", value=175.0)]) as c:
        handle, _ = c.send(pf=116.0, replan=False)
        open_loop = c.result(handle).result
        assert not open_loop.success and open_loop.final_error > OPEN_LOOP_MISS, open_loop.message
        handle, _ = c.send(pf=80.0, duration=0.3, replan=True)  # back, closed loop
        assert c.result(handle).result.success
        handle, feedback = c.send(pf=116.0, replan=True)
        response = c.result(handle)
        closed_loop = response.result
        assert response.status == GoalStatus.STATUS_SUCCEEDED, closed_loop.message
        assert closed_loop.final_error < REACHED, closed_loop.message
        assert feedback[-1].replans == closed_loop.replans
        assert ExecuteMovement.Feedback.HOLDING in {f.phase for f in feedback}
