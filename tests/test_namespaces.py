"""Node-relative names: two chains under /left_arm and /right_arm on one domain move their arms
independently; in the root namespace the names are the documented defaults."""

import math

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from elbow_motor_program.core import names
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode
from elbow_motor_program_interfaces.srv import PlanMovement

from ros_helpers import call, spin_until, spinning

D = math.radians
#: The plants run 5 times faster than real time, deterministically (10 ms per 2 ms tick).
FAST = [Parameter("publish_rate", value=500.0), Parameter("simulated_time_per_tick", value=0.01)]
#: A planned movement ends within this of Pf when executed by the same model (the planner's
#: own success criterion, core.planner._REACH_TOLERANCE_DEG).
REACH_DEG = 0.5


def test_root_namespace_names_are_the_documented_defaults():
    assert names.PLAN_SERVICE == "/motor_program/plan"
    assert names.PROGRAM_TOPIC == "/motor_program/program"
    assert names.JOINT_STATES_TOPIC == "/joint_states"
    assert names.STATE_TOPIC == "/spinal_plant/state"
    assert names.STATUS_TOPIC == "/spinal_plant/status"
    assert names.resolved("program", "/left_arm") == "/left_arm/motor_program/program"
    assert names.resolved("diagnostics", "/left_arm") == "/diagnostics"
    assert all(not name.startswith("/") or key in ("diagnostics", "parameter_events")
               for key, (_, name) in names.NAMES.items())


def test_two_namespaced_chains_move_their_arms_independently(ros_context):
    arms = {"/left_arm": 116.0, "/right_arm": 60.0}
    nodes, final = [], {}
    for namespace in arms:
        # the plant runs 5 x real time: the default execute_lead (0.05 s of plant time) is 10 ms
        # of real time, and a program delivered 25 ms late on busy cores was stale on arrival
        nodes.append(MotorProgramNode(context=ros_context, namespace=namespace,
                                      parameter_overrides=[Parameter("execute_lead", value=0.5)]))
        nodes.append(SpinalPlantNode(context=ros_context, namespace=namespace,
                                     parameter_overrides=FAST))
    client_node = Node("two_arm_client", context=ros_context)
    joint_states = {namespace: [] for namespace in arms}
    for namespace in arms:
        client_node.create_subscription(
            JointState, names.resolved("joint_states", namespace),
            joint_states[namespace].append, 50)
    with spinning(ros_context, *nodes, client_node) as executor:
        plants = {node.get_namespace(): node for node in nodes if isinstance(node, SpinalPlantNode)}
        for namespace, pf in arms.items():
            plant_program = names.resolved("program", namespace)
            assert spin_until(executor, lambda name=plant_program: client_node.count_subscribers(name) >= 1)
            client = client_node.create_client(PlanMovement, names.resolved("plan_service", namespace))
            response = call(executor, client, PlanMovement.Request(
                p0=D(80), pf=D(pf), p_h=1.0, duration=0.3, execute=True), timeout=30)
            assert response.success, response.message
        assert spin_until(executor, lambda: all(
            plant.programs_executed == 1 and plant.plant.mode == "hold"
            and plant.plant.t > 0.5 for plant in plants.values()), timeout=30)
        assert spin_until(executor, lambda: all(
            states and states[-1].header.stamp.sec * 1e9 + states[-1].header.stamp.nanosec
            > plants[ns]._stamp_ns(plants[ns].plant.t - 0.05) for ns, states in joint_states.items()))
        final = {namespace: math.degrees(states[-1].position[0])
                 for namespace, states in joint_states.items()}
    for namespace, pf in arms.items():
        assert final[namespace] == pytest.approx(pf, abs=REACH_DEG), namespace
    assert all(plant.programs_executed == 1 for plant in plants.values()), "each plant got its own"
