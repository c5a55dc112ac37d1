"""A test of your own controller against the chain, launch-free (the README's example)."""

import math

from elbow_motor_program_interfaces.srv import PlanMovement
from rclpy.node import Node
from sensor_msgs.msg import JointState

from elbow_motor_program.testing import wait_for

#: An executed program ends within 0.5 deg of its target (the planner's success criterion).
REACH_TOLERANCE = math.radians(0.5)


class ReachController(Node):
    """Your controller: moves the elbow to a target through the motor-program service."""

    def __init__(self, **options):
        super().__init__("reach_controller", **options)
        self.angle = None
        self.create_subscription(JointState, "joint_states", self._on_joint_state, 10)
        self.planner = self.create_client(PlanMovement, "motor_program/plan")

    def _on_joint_state(self, message):
        self.angle = message.position[0]

    def reach(self, target, duration=0.3):
        """Ask for a movement from where the joint is to ``target`` [rad]; returns a future."""
        return self.planner.call_async(PlanMovement.Request(
            p0=self.angle, pf=target, p_h=1.0, duration=duration, execute=True))


def test_the_controller_moves_the_elbow_to_its_target(
        ros_context, motor_program_server, spinal_plant, spin):
    controller = ReachController(context=ros_context)
    spin(controller)
    assert wait_for(lambda: controller.angle is not None, timeout=10), "no joint_states"
    assert controller.planner.wait_for_service(timeout_sec=10)

    target = math.radians(110.0)
    answer = controller.reach(target)
    assert wait_for(answer.done, timeout=30), "no answer from the planner"
    assert answer.result().success, answer.result().message
    assert wait_for(lambda: abs(controller.angle - target) < REACH_TOLERANCE, timeout=5)
