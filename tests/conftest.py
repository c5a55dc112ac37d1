"""Shared fixtures. DDS stays on loopback; every ROS test gets its own Context and domain.

``ros_context`` (and ``motor_program_server``, ``spinal_plant``, ``spin``) come from the plugin
the package ships for its users' tests, elbow_motor_program/testing.py, loaded here from the
source tree (pytest.ini blocks the installed copy's entry point, so the tests never run a stale
install's code).
"""

import os

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "42")
os.environ.setdefault("MPLBACKEND", "Agg")

pytest_plugins = ["elbow_motor_program.testing"]


@pytest.fixture(scope="session")
def planner():
    """One planner (100 intervals) for the whole session: building it costs about 0.4 s."""
    from elbow_motor_program import MotorProgramPlanner
    return MotorProgramPlanner(100)
