"""The ~/execute action, launch-free: the motor_program and spinal_plant nodes and an
ActionClient on one executor, real DDS on loopback. The plant runs deterministically on
simulated time (4 ms per tick at 100 Hz: at most 0.4 x real time, slower under load), and the
action keeps time on the plant's clock, so the verdicts do not depend on the machine's load.
Judged on the joint's motion theta(t) (joint_states)."""

import contextlib
import math

import numpy as np
import pytest
import rclpy
from action_msgs.msg import GoalStatus
from elbow_motor_program_interfaces.action import ExecuteMovement
from elbow_motor_program_interfaces.msg import GoalRejection, MotorProgram, PlantStatus
from elbow_motor_program_interfaces.srv import PlanMovement
from rclpy.action import ActionClient, get_action_names_and_types
from rclpy.parameter import Parameter
from ros_helpers import call, spin_until, spinning
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from elbow_motor_program.core.names import (EXECUTE_ACTION, EXECUTE_REJECTED_TOPIC,
                                            JOINT_STATES_TOPIC, JOINT_TRAJECTORY_TOPIC,
                                            PLAN_SERVICE, PROGRAM_TOPIC, STATE_LAYOUT, STATE_TOPIC)
from elbow_motor_program.core.names import STATUS_TOPIC as STATUS_TOPIC_NAME
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.qos import EXECUTION_QOS, PROGRAM_INPUT_QOS, STATUS_QOS
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode

D = math.radians
#: The plant on simulated time, 4 ms per tick at 100 Hz (at most 0.4 x real time).
SAMPLE = 0.004  # s of plant time between two joint_states / ~/state samples
SLOW = [Parameter("publish_rate", value=100.0), Parameter("simulated_time_per_tick", value=SAMPLE),
        Parameter("initial_position", value=D(80.0))]
REACHED = D(0.5)  # the goal's default tolerance and the issue's verdict
#: A cancel: at rest (|theta_dot| < 0.05 rad/s, peak-to-peak < 0.3 deg over the next 0.5 s)
#: within 0.6 s of plant time (the issue's target); no step of beta between two samples beyond
#: what the planned stop's fastest beta moves (plant's max_beta_rate is 300 rad/s).
REST_WITHIN = 0.6
MAX_BETA_STEP = 0.3  # rad per 4 ms sample: a step of beta would be a jump; 75 rad/s is not
TIMEOUT = 120.0  # s of wall time for one goal (the plant may run far slower than real time)


class Chain:
    def __init__(self, context, plant_overrides=()):
        self.plant = SpinalPlantNode(context=context, parameter_overrides=SLOW + list(plant_overrides))
        self.planner = MotorProgramNode(context=context)
        self.client_node = rclpy.create_node("execute_client", context=context)
        self.client = ActionClient(self.client_node, ExecuteMovement, EXECUTE_ACTION)
        self.rejections, self.states, self.joints, self.statuses = [], [], [], []
        self.programs, self.trajectories = [], []  # what the plant and exoskeletons receive
        node = self.client_node
        node.create_subscription(GoalRejection, EXECUTE_REJECTED_TOPIC, self.rejections.append, 10)
        node.create_subscription(Float64MultiArray, STATE_TOPIC, self.states.append, 5000)
        node.create_subscription(JointState, JOINT_STATES_TOPIC, self.joints.append, 5000)
        node.create_subscription(PlantStatus, STATUS_TOPIC_NAME, self.statuses.append, STATUS_QOS)
        node.create_subscription(MotorProgram, PROGRAM_TOPIC, self.programs.append,
                                 PROGRAM_INPUT_QOS)
        node.create_subscription(JointTrajectory, JOINT_TRAJECTORY_TOPIC, self.trajectories.append,
                                 EXECUTION_QOS)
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
        return np.array([state.data[STATE_LAYOUT.index(name)] for state in self.states])

    def motion(self, since=0):
        """(t [s, plant clock], theta) of the joint states from index ``since``."""
        joints = self.joints[since:]
        return (np.array([j.header.stamp.sec + 1e-9 * j.header.stamp.nanosec for j in joints]),
                np.array([j.position[0] for j in joints]))

    def plant_time(self):
        stamp = self.joints[-1].header.stamp
        return stamp.sec + 1e-9 * stamp.nanosec


@contextlib.contextmanager
def chain(context, plant_overrides=()):
    harness = Chain(context, plant_overrides)
    with spinning(context, harness.plant, harness.planner, harness.client_node,
                  threads=6) as harness.executor:
        assert spin_until(harness.executor, lambda: len(harness.joints) > 5, 20.0)
        yield harness


def at_rest_after(t, theta, start):
    """Plant time from ``start`` until the joint is at rest for good (see REST_WITHIN)."""
    velocity = np.gradient(theta, t)
    for i in np.flatnonzero(t >= start):
        window = (t >= t[i]) & (t <= t[i] + 0.5)
        if t[-1] >= t[i] + 0.5 and np.all(np.abs(velocity[window]) < 0.05) and \
                np.ptp(theta[window]) < D(0.3):
            return t[i] - start
    return math.inf


def test_action_in_the_graph_and_open_loop_success(ros_context):
    """What `ros2 action send_goal --feedback` relies on: the action's name and type in the
    graph; then a goal with feedback and a successful result; the programs went out with ids
    the plant reports, stamped ahead, and as joint trajectories with the same stamp."""
    with chain(ros_context) as c:
        expected = (EXECUTE_ACTION, ["elbow_motor_program_interfaces/action/ExecuteMovement"])
        assert spin_until(c.executor, lambda: expected in get_action_names_and_types(c.client_node),
                          10.0)
        handle, feedback = c.send()
        assert handle.accepted
        response = c.result(handle)
        result = response.result
        assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
        assert result.success and result.final_error < REACHED and result.replans == 0
        assert result.cost > 0 and abs(result.final_theta - D(116)) < REACHED
        assert list(result.estimate.names)[:2] == ["kappa_f", "kappa_e"]
        phases = {f.phase for f in feedback}
        assert ExecuteMovement.Feedback.EXECUTING in phases, phases
        assert len(feedback) >= 5
        assert abs(c.joints[-1].position[0] - D(116)) < REACHED
        movement = next(p for p in c.programs if p.purpose == MotorProgram.MOVEMENT)
        assert len(movement.program_id) == 32 and len(movement.a_f) == len(movement.t)
        assert spin_until(c.executor, lambda: any(
            s.program_id == movement.program_id and s.event == PlantStatus.STARTED
            for s in c.statuses), 10.0)
        accepted = next(s for s in c.statuses if s.program_id == movement.program_id
                        and s.event == PlantStatus.ACCEPTED)
        lead = (movement.header.stamp.sec + 1e-9 * movement.header.stamp.nanosec
                - accepted.header.stamp.sec - 1e-9 * accepted.header.stamp.nanosec)
        # ahead of its start as a rule; on a busy host it may come a little late (16 ms seen
        # in CI), within the plant's max_start_delay: the plant then runs it from its arrival
        # and the loop's mirror follows (tests/test_closed_loop.py, the late-start tests)
        assert lead > -0.05, f"the program arrived {-lead:.3f} s after its start"
        assert spin_until(c.executor, lambda: c.trajectories, 10.0)
        assert c.trajectories[0].header.stamp == movement.header.stamp
        assert c.trajectories[0].points[-1].positions[0] == pytest.approx(D(116), abs=1e-6)


def test_bad_goals_rejected_with_a_reason(ros_context):
    with chain(ros_context) as c:
        for goal, words in (({"pf": 200.0}, "pf"), ({"p_h": 1.5}, "p_h"),
                            ({"duration": -1.0}, "duration"), ({"tolerance": -0.1}, "tolerance")):
            handle, _ = c.send(**goal)
            assert not handle.accepted
            assert spin_until(c.executor, lambda: len(c.rejections) >= 1, 10.0)
            reason = c.rejections.pop().reason
            assert words in reason and "range" in reason, reason


#: The cancel's planned stop must be solved within stop_lead (0.06 s of plant time): the plant
#: at 0.2 x real time leaves the solver 0.3 s of wall time, room for a loaded machine.
SLOWER = [Parameter("simulated_time_per_tick", value=0.002)]


def test_preemption_splices_and_a_cancel_stops_the_limb_at_rest(ros_context):
    with chain(ros_context, SLOWER) as c:
        first, feedback = c.send(pf=116.0, duration=0.5)
        assert first.accepted
        assert spin_until(c.executor, lambda: any(f.elapsed > 0.1 for f in feedback), TIMEOUT)
        start = len(c.states)
        second, feedback = c.send(pf=100.0, duration=0.5)
        assert second.accepted
        preempted = c.result(first)
        assert preempted.status == GoalStatus.STATUS_ABORTED
        assert "preempted" in preempted.result.message
        assert spin_until(c.executor, lambda: any(f.elapsed > 0.15 for f in feedback), TIMEOUT)
        joints_before = len(c.joints)
        cancel_time = c.plant_time()
        cancel = second.cancel_goal_async()
        assert spin_until(c.executor, cancel.done, 20.0)
        cancelled = c.result(second)
        assert cancelled.status == GoalStatus.STATUS_CANCELED, cancelled.result.message
        assert "at rest at" in cancelled.result.message
        assert spin_until(c.executor, lambda: c.plant_time() > cancel_time + 1.2, TIMEOUT)
        t, theta = c.motion(joints_before)
        assert at_rest_after(t, theta, cancel_time) <= REST_WITHIN
        assert np.all((theta > 0.0) & (theta < D(160)))
        beta = c.signal("beta")[start:]
        assert np.max(np.abs(np.diff(beta))) < MAX_BETA_STEP, "beta never steps"
        assert any(p.purpose == MotorProgram.STOP for p in c.programs), "a planned stop"
        stop = next(p for p in c.programs if p.purpose == MotorProgram.STOP)
        assert spin_until(c.executor, lambda: any(tr.header.stamp == stop.header.stamp
                                                  for tr in c.trajectories), 10.0), \
            "the stop went to the exoskeletons' trajectory too"


def test_the_closed_loop_reaches_pf_on_a_weaker_flexor(ros_context):
    """The issue's case: flexor 30 % weaker in the plant than in the planner's model, an
    extension 111 -> 70 deg in 0.3 s with replan: within 0.5 deg 1 s after the planned end,
    the estimate of kappa_f in the result."""
    with chain(ros_context, [Parameter("kappa_f", value=175.0),
                             Parameter("initial_position", value=D(111.0))]) as c:
        handle, feedback = c.send(pf=70.0, duration=0.3, replan=True)
        response = c.result(handle)
        result = response.result
        assert response.status == GoalStatus.STATUS_SUCCEEDED, result.message
        assert result.final_error < REACHED, result.message
        assert feedback[-1].replans == result.replans >= 1
        names = list(result.estimate.names)
        assert result.estimate.values[names.index("kappa_f")] == pytest.approx(175.0, rel=0.1)
        end = c.plant_time()
        assert spin_until(c.executor, lambda: c.plant_time() > end + 0.5, TIMEOUT)
        t, theta = c.motion()
        assert abs(theta[-1] - D(70)) < REACHED and np.ptp(theta[t > end]) < D(0.3)


@pytest.mark.parametrize("p0, pf", [(80.0, 120.0), (120.0, 80.0)], ids=["flexion", "extension"])
def test_a_slow_movement_reaches_pf_without_swinging_past_it(ros_context, p0, pf):
    """40 deg in 0.8 s (a rehabilitation speed) with replan, judged on theta(t): the planner's
    second start gives the plan inside [P0, Pf] (its first local optimum swings 4 deg past
    Pf); the goal succeeds, theta stays within the issue's 2 deg of overshoot."""
    with chain(ros_context, [Parameter("initial_position", value=D(p0))]) as c:
        handle, _ = c.send(pf=pf, duration=0.8, replan=True)
        assert handle.accepted
        response = c.result(handle)
        assert response.status == GoalStatus.STATUS_SUCCEEDED, response.result.message
        t, theta = c.motion()
        sign = 1.0 if pf > p0 else -1.0
        assert np.max(sign * (theta - D(pf))) <= D(2.0), math.degrees(np.max(sign * (theta - D(pf))))
        assert abs(theta[-1] - D(pf)) < REACHED


def test_a_service_program_takes_over_from_the_hold(ros_context):
    """After a goal the damped hold runs; an execute=true request of the service is a program
    of another source: the hold stands down and the plant executes the service's program."""
    with chain(ros_context) as c:
        handle, _ = c.send(pf=100.0, duration=0.3)
        assert c.result(handle).status == GoalStatus.STATUS_SUCCEEDED
        service = c.client_node.create_client(PlanMovement, PLAN_SERVICE)
        response = call(c.executor, service, PlanMovement.Request(
            p0=c.joints[-1].position[0], pf=D(90), p_h=1.0, duration=0.3, execute=True))
        assert response.success, response.message
        sent = len(c.programs)
        assert spin_until(c.executor, lambda: abs(c.joints[-1].position[0] - D(90)) < REACHED
                          and abs(c.joints[-1].velocity[0]) < 0.02, TIMEOUT), (
            f"theta {math.degrees(c.joints[-1].position[0]):.2f} deg, theta_dot "
            f"{c.joints[-1].velocity[0]:.3f} rad/s; programs since the service: "
            f"{[p.purpose for p in c.programs[sent - 1:]]}")


def test_a_stimulation_stop_ends_the_goal(ros_context):
    """fes_stimulation reports a stop on its ~/status (its ~/stop, its watchdog: tested with the
    node in tests/test_stimulation_safety.py): the action hears it and ends the goal (aborted,
    with the stimulation's sentence) after a planned stop of the commands."""
    from elbow_motor_program_interfaces.msg import StimulationStatus

    from elbow_motor_program.core.names import STIMULATION_STATUS_TOPIC
    with chain(ros_context) as c:
        status = c.client_node.create_publisher(StimulationStatus, STIMULATION_STATUS_TOPIC,
                                                STATUS_QOS)
        handle, feedback = c.send(pf=116.0, duration=1.0)
        assert handle.accepted
        assert spin_until(c.executor, lambda: any(f.elapsed > 0.1 for f in feedback), TIMEOUT)
        status.publish(StimulationStatus(event=StimulationStatus.STOPPED,
                                         message="stop requested"))
        response = c.result(handle)
        assert response.status == GoalStatus.STATUS_ABORTED, response.result.message
        assert "the stimulation stopped (stop requested)" in response.result.message
        assert "at rest at" in response.result.message
        # a planned stop, or (not ready in time under load) the damped hold at once
        assert any(p.purpose in (MotorProgram.STOP, MotorProgram.HOLD) for p in c.programs)
