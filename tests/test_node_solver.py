"""The motor_program node's ``solver`` parameter, on real nodes and real DDS (loopback)."""

import math

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from elbow_motor_program.core.names import PLAN_SERVICE
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program_interfaces.srv import PlanMovement

from ros_helpers import call, spinning

#: Both solvers must find the same optimum (the speed issue's 0.1 %).
SAME_COST_REL = 1e-3


def fig2_request():
    return PlanMovement.Request(p0=math.radians(80), pf=math.radians(116), p_h=1.0, duration=0.25)


def test_solver_parameter_switches_to_fatrop_and_refuses_unknown_names(ros_context):
    node = MotorProgramNode(context=ros_context)
    client_node = Node("test_solver_client", context=ros_context)
    client = client_node.create_client(PlanMovement, PLAN_SERVICE)
    with spinning(ros_context, node, client_node) as executor:
        by_ipopt = call(executor, client, fig2_request())
        assert node.set_parameters([Parameter("solver", value="fatrop")])[0].successful
        by_fatrop = call(executor, client, fig2_request())
        assert by_ipopt.success and by_fatrop.success, (by_ipopt.message, by_fatrop.message)
        assert "IPOPT iterations" in by_ipopt.message and "Fatrop iterations" in by_fatrop.message
        assert by_fatrop.cost == pytest.approx(by_ipopt.cost, rel=SAME_COST_REL)
        result = node.set_parameters([Parameter("solver", value="snopt")])[0]
        assert not result.successful and "solver = 'snopt' is not one of" in result.reason
        assert node.get_parameter("solver").value == "fatrop"
