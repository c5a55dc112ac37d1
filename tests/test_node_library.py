"""The motor_program node with a program library and with a pool of solver processes, on real
nodes and real DDS (loopback)."""

import math

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from elbow_motor_program import MovementRequest
from elbow_motor_program.core.names import PLAN_SERVICE
from elbow_motor_program.cluster.library_build import build_library
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program_interfaces.srv import PlanMovement

from ros_helpers import call, spin_until, spinning

D = math.radians
DURATIONS = (0.21, 0.22, 0.23, 0.25)
#: Answers against direct solves of the same movement (see tests/test_library.py: J_RTOL).
J_RTOL = 1e-5


@pytest.fixture(scope="module")
def library_file(tmp_path_factory):
    from distributed import Client, LocalCluster
    path = tmp_path_factory.mktemp("node_library") / "library.h5"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        build_library(path, [D(36)], [1.0], DURATIONS, client=client, progress=None)
    return path


def request(p0, pf, duration, p_h=1.0, ri_gain=0.0):
    return PlanMovement.Request(p0=D(p0), pf=D(pf), p_h=p_h, duration=duration, ri_gain=ri_gain)


def test_node_answers_from_the_library(ros_context, library_file, planner):
    node = MotorProgramNode(context=ros_context,
                            parameter_overrides=[Parameter("library", value=str(library_file))])
    client_node = Node("test_library_client", context=ros_context)
    client = client_node.create_client(PlanMovement, PLAN_SERVICE)
    with spinning(ros_context, node, client_node) as executor:
        exact = call(executor, client, request(50, 86, 0.25))
        assert exact.success and exact.source == "library", exact.message
        assert exact.iterations == 0 and "from the program library" in exact.message
        direct = planner.plan(MovementRequest(D(50), D(86), 1.0, 0.25))
        assert exact.cost == pytest.approx(direct.cost, rel=J_RTOL)
        extension = call(executor, client, request(120, 84, 0.22))
        assert extension.success and extension.source == "library", extension.message
        assert "mirrored" in extension.message
        near = call(executor, client, request(80, 110, 0.24))
        assert near.success and near.source == "library_warm_start", near.message
        scaled = call(executor, client, request(60, 96, 0.0))
        assert scaled.success and scaled.source.startswith("library"), scaled.message
        assert "library entries" in scaled.message
        assert scaled.duration == pytest.approx(0.22, abs=0.01)  # the reference: 36 deg, P_h = 1
        # Other model parameters (ri_gain): the library does not apply, the node solves.
        other = call(executor, client, request(50, 86, 0.25, ri_gain=2.0))
        assert other.success and other.source == "solve", other.message


def test_bad_library_is_refused_and_the_node_keeps_serving(ros_context, library_file, tmp_path):
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(library_file.read_bytes()[:4096])
    node = MotorProgramNode(context=ros_context,
                            parameter_overrides=[Parameter("library", value=str(truncated))])
    client_node = Node("test_bad_library_client", context=ros_context)
    client = client_node.create_client(PlanMovement, PLAN_SERVICE)
    with spinning(ros_context, node, client_node) as executor:
        response = call(executor, client, request(50, 86, 0.25))
        assert response.success and response.source == "solve", response.message


def test_pool_answers_concurrent_clients_correctly(ros_context, planner):
    node = MotorProgramNode(context=ros_context,
                            parameter_overrides=[Parameter("solver_pool", value=2)])
    client_node = Node("test_pool_client", context=ros_context)
    clients = [client_node.create_client(PlanMovement, PLAN_SERVICE) for _ in range(4)]
    movements = [(80, 116, 0.25), (40, 90, 0.3), (116, 80, 0.25), (30, 60, 0.28)]
    with spinning(ros_context, node, client_node, threads=6) as executor:
        assert all(c.wait_for_service(timeout_sec=20.0) for c in clients)
        futures = [c.call_async(request(*movement)) for c, movement in zip(clients, movements)]
        assert spin_until(executor, lambda: all(f.done() for f in futures), timeout=60.0)
        for future, (p0, pf, duration) in zip(futures, movements):
            response = future.result()
            direct = planner.plan(MovementRequest(D(p0), D(pf), 1.0, duration))
            assert response.success and response.source == "solve", response.message
            assert response.cost == pytest.approx(direct.cost, rel=J_RTOL)
            assert response.duration == duration
