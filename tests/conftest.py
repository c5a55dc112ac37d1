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


@pytest.fixture(autouse=True)
def _collect_garbage_between_tests():
    """Collect the previous tests' garbage (their nodes, executors, messages) and freeze what
    lives on (the session's planners and modules) before a test starts: a full collection then
    scans only the test's own objects. Measured: 50-80 ms pauses of the whole process (its
    real-time nodes included) in the ROS tests without it."""
    import gc
    gc.collect()
    gc.freeze()
    yield
