"""Shared fixtures. DDS stays on loopback; every ROS test gets its own Context and domain."""

import os

import pytest

from ros_helpers import next_domain

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "42")
os.environ.setdefault("MPLBACKEND", "Agg")

@pytest.fixture
def ros_context():
    """An initialised rclpy Context on a domain of its own; shut down after the test."""
    import rclpy
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=next_domain())
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@pytest.fixture(scope="session")
def planner():
    """One planner (100 intervals) for the whole session: building it costs about 0.4 s."""
    from elbow_motor_program import MotorProgramPlanner
    return MotorProgramPlanner(100)
