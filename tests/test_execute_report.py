"""execute=true answers say what the plant did with the program (real nodes, real DDS)."""

import math

from elbow_motor_program_interfaces.msg import MotorProgram
from elbow_motor_program_interfaces.srv import PlanMovement
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import call, spin_until, spinning

from elbow_motor_program.core.names import PLAN_SERVICE
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.qos import PROGRAM_QOS
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode

D = math.radians
#: The plant starts at its default initial_position, 80 deg (config/spinal_plant.yaml).
PLANT_START_DEG = 80.0
#: How long the answer waits for the plant's report here: the default (1 s) with the plant in
#: the same loaded test process was seen to pass before the report came.
ACK = [Parameter("execute_ack_timeout", value=10.0)]
#: The plant on simulated time (4 ms per tick at 100 Hz): a stall of this loaded test process
#: stalls its clock too, so the program's freshness (max_start_delay) does not depend on load.
SIMULATED = [Parameter("publish_rate", value=100.0), Parameter("simulated_time_per_tick", value=0.004)]


def request(p0_deg, pf_deg=116.0):
    return PlanMovement.Request(p0=D(p0_deg), pf=D(pf_deg), p_h=1.0, duration=0.25, execute=True)


def test_a_program_the_plant_refuses_is_a_failure_with_its_reason(ros_context):
    server = MotorProgramNode(context=ros_context, parameter_overrides=ACK)
    plant = SpinalPlantNode(context=ros_context, parameter_overrides=SIMULATED)
    client_node = Node("execute_client", context=ros_context)
    with spinning(ros_context, server, plant, client_node) as executor:
        client = client_node.create_client(PlanMovement, PLAN_SERVICE)
        assert spin_until(executor, lambda: server._status_subscription.get_publisher_count() >= 1
                          and server._program_publisher.get_subscription_count() >= 1)
        refused = call(executor, client, request(p0_deg=PLANT_START_DEG + 20.0), timeout=30)
        assert not refused.success
        assert refused.message.startswith("The plant refused the program: program refused:")
        assert "start" in refused.message, refused.message  # the plant's reason: its start posture
        assert plant.programs_refused == 1 and plant.programs_executed == 0

        accepted = call(executor, client, request(p0_deg=PLANT_START_DEG), timeout=30)
        assert accepted.success, accepted.message
        assert "the plant: executing a program of" in accepted.message
        assert plant.programs_executed == 1


def test_without_a_plant_the_answer_says_so(ros_context):
    server = MotorProgramNode(context=ros_context)
    client_node = Node("execute_client", context=ros_context)
    with spinning(ros_context, server, client_node) as executor:
        client = client_node.create_client(PlanMovement, PLAN_SERVICE)
        answer = call(executor, client, request(p0_deg=80.0), timeout=30)
    assert answer.success, answer.message
    assert "which nobody subscribes to: no plant executes it" in answer.message


def test_a_subscriber_that_is_not_a_plant_is_a_note(ros_context):
    """A subscriber that is not a plant (a recorder, a monitor): the answer cannot know.
    (Short execute_ack_timeout: the answer must not wait for a report that cannot come.)"""
    server = MotorProgramNode(context=ros_context, parameter_overrides=[
        Parameter("execute_ack_timeout", value=0.2)])
    monitor = Node("program_monitor", context=ros_context)
    received = []
    monitor.create_subscription(MotorProgram, "/motor_program/program", received.append, PROGRAM_QOS)
    with spinning(ros_context, server, monitor) as executor:
        client = monitor.create_client(PlanMovement, PLAN_SERVICE)
        assert spin_until(executor, lambda: server._program_publisher.get_subscription_count() >= 1)
        answer = call(executor, client, request(p0_deg=80.0), timeout=30)
        assert spin_until(executor, lambda: received)
    assert answer.success, answer.message
    assert "no plant reports on /spinal_plant/status: execution unknown" in answer.message
