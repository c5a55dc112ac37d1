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

#: The longest files run first (measured: `make test` with PYTEST_ADDOPTS=--durations=0 on the
#: 2-core machine, seconds per file: 42, 28, 27, 26, 24, 23, 23, 20, 16; every other file 15 s
#: or less), so that make test's two pytest-xdist workers (whole files each, --dist loadfile)
#: finish together instead of one of them ending the run alone on a long file. Every other file
#: follows in its usual order; the order of the tests within a file is kept.
LONGEST_FIRST = ("test_ros2_tools.py", "test_stopping.py", "test_execute_action.py",
                 "test_entry_points.py", "test_solvers.py", "test_reproduction.py",
                 "test_recorder_node.py", "test_controller_nodes.py", "test_closed_loop.py")


def pytest_collection_modifyitems(config, items):
    if not getattr(config.option, "numprocesses", None):
        return  # a serial run keeps pytest's order
    rank = {name: index for index, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole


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
