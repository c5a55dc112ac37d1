"""The motor_program service node, launch-free: real rclpy nodes, real DDS on loopback."""

import math
import os
from pathlib import Path
import signal
import subprocess

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from elbow_motor_program import ModelParameters, MotorProgram
from elbow_motor_program import MotorProgramPlanner
from elbow_motor_program import MovementRequest
from elbow_motor_program.core.planning.scaling import scaled_duration
from elbow_motor_program.core.planning.service import planner_for
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.qos import PROGRAM_QOS
from elbow_motor_program.core.arrays import program_commands
from elbow_motor_program.core.names import PLAN_SERVICE, PLANNED_TOPIC, PROGRAM_TOPIC
from elbow_motor_program_interfaces.msg import MotorProgram as MotorProgramMessage
from elbow_motor_program.core.arrays import multiarray_to_matrix
from elbow_motor_program_interfaces.srv import PlanMovement

from ros_helpers import call, spin_until, spinning

D = math.radians
REPO = Path(__file__).resolve().parents[1]


def plan_request(p0=80.0, pf=116.0, p_h=1.0, duration=0.25, **fields):
    request = PlanMovement.Request(p0=D(p0), pf=D(pf), p_h=p_h, duration=duration)
    for name, value in fields.items():
        setattr(request, name, value)
    return request


@pytest.fixture
def server(ros_context):
    """The service node and a client node, spinning on the test's own context."""
    node = MotorProgramNode(context=ros_context)
    client_node = Node("test_client", context=ros_context)
    client = client_node.create_client(PlanMovement, PLAN_SERVICE)
    with spinning(ros_context, node, client_node) as executor:
        yield node, client_node, client, executor


def test_default_request_matches_the_core(server, planner):
    node, _, client, executor = server
    response = call(executor, client, plan_request())
    assert response.success, response.message
    core = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    commands = multiarray_to_matrix(response.commands, rows=3)
    np.testing.assert_allclose(commands, core.commands(), atol=1e-6)
    assert [d.label for d in response.commands.layout.dim] == ["signal", "sample"]
    assert response.commands.layout.dim[0].stride == 3 * 101
    assert response.commands.layout.dim[1].stride == 101
    assert list(response.prediction_names) == list(MotorProgram.PREDICTION_NAMES)
    prediction = multiarray_to_matrix(response.prediction, rows=len(response.prediction_names))
    np.testing.assert_allclose(prediction, core.prediction(), atol=1e-5)
    assert response.cost == pytest.approx(core.cost, rel=1e-6)
    assert response.duration == 0.25 and response.solver_status == "Solve_Succeeded"
    assert response.iterations > 0 and 0 < response.solve_time < 5
    assert response.final_error < D(0.1)
    assert any("N(t) at its upper bound" in text for text in response.active_bounds)


def test_extension_with_the_duration_chosen_by_velocity_scaling(server):
    _, _, client, executor = server
    response = call(executor, client, plan_request(116.0, 80.0, duration=0.0, intervals=60))
    assert response.success, response.message
    core = scaled_duration(MotorProgramPlanner(60), D(116), D(80), 1.0)
    assert response.duration == pytest.approx(core.program.request.duration, abs=1e-9)
    assert response.duration == pytest.approx(0.22, abs=0.01), "P_h = 1: the reference's duration"
    assert "chosen by velocity scaling" in response.message
    commands = multiarray_to_matrix(response.commands, rows=3)
    assert commands.shape == (3, 61)
    theta = multiarray_to_matrix(response.prediction, rows=11)[0]
    assert theta[-1] == pytest.approx(D(80), abs=1e-6) and theta[0] == pytest.approx(D(116), abs=1e-6)


@pytest.mark.parametrize("fields, text", [
    ({"p0": math.nan}, "p0 = nan is not a finite number"),
    ({"pf": D(200)}, "pf = 3.491 rad (200.0 deg) is outside the joint range"),
    ({"p0": D(-10)}, "p0 = -0.1745 rad (-10.0 deg) is outside the joint range"),
    ({"p_h": 0.0}, "p_h = 0 is outside the allowed range (0, 1]"),
    ({"p_h": 1.01}, "p_h = 1.01 is outside the allowed range (0, 1]"),
    ({"p_h": math.inf}, "p_h = inf is not a finite number"),
    ({"duration": -0.2}, "duration = -0.2 s is outside the allowed range (0, 10] s"),
    ({"duration": math.nan}, "duration = nan is not a finite number"),
    ({"intervals": 3}, "intervals = 3 is outside the allowed range [10, 2000]"),
    ({"ri_gain": -1.0}, "ri_gain = -1 1/rad is outside the allowed range [0.05, 20] 1/rad"),
    ({"coactivation_ends": "relaxed"}, "coactivation_ends = 'relaxed' is not one of 'rest', "
                                       "'free_equal', 'relaxed_start'"),
])
def test_bad_requests_are_refused_with_the_reason(server, fields, text):
    node, _, client, executor = server
    request = plan_request()
    for name, value in fields.items():
        setattr(request, name, value)
    response = call(executor, client, request)
    assert not response.success
    assert text in response.message
    assert call(executor, client, plan_request(intervals=40)).success, "the node keeps serving"


def test_a_boundary_preset_is_planned_with_its_ends(server, planner):
    _, _, client, executor = server
    response = call(executor, client, plan_request(coactivation_ends="relaxed_start"))
    assert response.success, response.message
    prediction = multiarray_to_matrix(response.prediction, rows=len(response.prediction_names))
    c = prediction[list(response.prediction_names).index("c")]
    assert c[0] == 0.0 and c[-1] == pytest.approx(0.15)
    core = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25, "relaxed_start"))
    assert response.cost == pytest.approx(core.cost, rel=1e-6)


def test_infeasible_request_explains(server):
    _, _, client, executor = server
    response = call(executor, client, plan_request(p_h=0.2, duration=0.12))
    assert not response.success
    assert "IPOPT ended with" in response.message and response.solver_status != "Solve_Succeeded"


def test_parameter_refusal_gives_a_reason(server):
    node, _, _, _ = server
    results = node.set_parameters([Parameter("inertia", value=-0.1)])
    assert not results[0].successful and "out of range" in results[0].reason
    results = node.set_parameters([Parameter("theta_min", value=2.0), Parameter("theta_max", value=1.0)])
    assert not all(r.successful for r in results)
    assert "theta_min = 2 rad must be below theta_max = 1 rad" in " ".join(r.reason for r in results)
    assert node.get_parameter("inertia").value == 0.1


def test_parameter_change_applies_to_the_next_request(server):
    node, client_node, client, executor = server
    from rclpy.parameter_client import AsyncParameterClient
    parameters = AsyncParameterClient(client_node, "motor_program")
    assert parameters.wait_for_services(timeout_sec=10)
    future = parameters.set_parameters([Parameter("r_f", value=2.0), Parameter("r_e", value=2.0)])
    executor.spin_until_future_complete(future, timeout_sec=10)
    assert all(r.successful for r in future.result().results)
    default = call(executor, client, plan_request())
    per_request = call(executor, client, plan_request(ri_gain=1.0))
    assert default.success and per_request.success
    assert default.cost < 0.5 * per_request.cost, "RI gain 2 lowers J (Sect. 4.2)"


def test_two_concurrent_clients_both_get_their_answers(ros_context):
    node = MotorProgramNode(context=ros_context)
    clients = [Node(f"client_{i}", context=ros_context) for i in range(2)]
    with spinning(ros_context, node, *clients, threads=4) as executor:
        handles = [c.create_client(PlanMovement, PLAN_SERVICE) for c in clients]
        assert all(h.wait_for_service(timeout_sec=10) for h in handles)
        futures = [handles[0].call_async(plan_request(80, 116)),
                   handles[1].call_async(plan_request(100, 60, p_h=0.5, duration=0.4))]
        assert spin_until(executor, lambda: all(f.done() for f in futures), timeout=30)
        first, second = (f.result() for f in futures)
    assert first.success and second.success
    assert multiarray_to_matrix(first.prediction, rows=11)[0][-1] == pytest.approx(D(116), abs=1e-6)
    assert multiarray_to_matrix(second.prediction, rows=11)[0][-1] == pytest.approx(D(60), abs=1e-6)


def test_program_reaches_a_late_subscriber(server):
    node, client_node, client, executor = server
    assert call(executor, client, plan_request(execute=True)).success
    received = []
    client_node.create_subscription(MotorProgramMessage, PROGRAM_TOPIC, received.append, PROGRAM_QOS)
    assert spin_until(executor, lambda: received, timeout=10), "transient-local program not received"
    commands = program_commands(received[-1])
    assert commands[1, -1] == pytest.approx(D(116), abs=1e-6) and commands[0, -1] == pytest.approx(0.25)
    assert received[-1].joint_name == "elbow" and len(received[-1].theta) == commands.shape[1]
    assert received[-1].model_hash == ModelParameters().digest()


def test_not_executed_programs_are_not_sent_to_the_plant(server):
    node, client_node, client, executor = server
    received, planned = [], []
    client_node.create_subscription(MotorProgramMessage, PROGRAM_TOPIC, received.append, PROGRAM_QOS)
    client_node.create_subscription(MotorProgramMessage, PLANNED_TOPIC, planned.append, PROGRAM_QOS)
    assert call(executor, client, plan_request(execute=False)).success
    assert spin_until(executor, lambda: planned, timeout=10), "the plan is on " + PLANNED_TOPIC
    assert not spin_until(executor, lambda: received, timeout=1.0)


def test_solver_parameters_rebuild_the_solver_only_when_changed(server):
    node, _, client, executor = server
    planner = planner_for(100, node._options())
    assert call(executor, client, plan_request()).success
    assert planner_for(100, node._options()) is planner, "same options: no rebuild"
    assert node.set_parameters([Parameter("max_iterations", value=10)])[0].successful
    response = call(executor, client, plan_request())
    assert not response.success and response.solver_status == "Maximum_Iterations_Exceeded"
    assert "raise the iteration limit" in response.message
    node.set_parameters([Parameter("max_iterations", value=1000)])
    assert call(executor, client, plan_request()).success


def test_warm_start_parameter_gives_the_same_answer(server):
    node, _, client, executor = server
    cold = call(executor, client, plan_request(pf=118.0))
    node.set_parameters([Parameter("warm_start", value=True)])
    call(executor, client, plan_request())
    warm = call(executor, client, plan_request(pf=118.0))
    assert cold.success and warm.success
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    assert warm.iterations < cold.iterations


def test_parameter_services_answer_during_a_solve(server):
    """Solves run in their own callback group: a parameter request is answered before a
    velocity-scaled plan (several solves) comes back."""
    node, client_node, client, executor = server
    from rclpy.parameter_client import AsyncParameterClient
    parameters = AsyncParameterClient(client_node, "motor_program")
    assert parameters.wait_for_services(timeout_sec=10) and client.wait_for_service(timeout_sec=10)
    plan = client.call_async(plan_request(duration=0.0))
    assert spin_until(executor, lambda: node._solve_lock.locked(), timeout=10)
    got = parameters.get_parameters(["inertia"])
    assert spin_until(executor, lambda: got.done() or plan.done(), timeout=30)
    assert got.done() and not plan.done(), "the parameter answer came after the solve"
    assert spin_until(executor, plan.done, timeout=30) and plan.result().success


def test_node_serves_when_velocity_scaling_is_unavailable(ros_context):
    """With c_rest = 0.05 the 0.22 s reference movement is infeasible: the node still starts,
    serves fixed durations and refuses duration = 0 with the reason."""
    node = MotorProgramNode(context=ros_context,
                            parameter_overrides=[Parameter("c_rest", value=0.05)])
    client_node = Node("client", context=ros_context)
    with spinning(ros_context, node, client_node) as executor:
        client = client_node.create_client(PlanMovement, PLAN_SERVICE)
        assert call(executor, client, plan_request(duration=0.3)).success
        refused = call(executor, client, plan_request(duration=0.0))
    assert not refused.success and "reference" in refused.message


def test_installed_like_ros2_run(ros_context):
    """What `ros2 run elbow_motor_program motor_program_server` relies on, then a real call
    to the installed executable in its own process, and a clean stop on SIGINT."""
    from ament_index_python.packages import get_package_prefix
    prefix = Path(get_package_prefix("elbow_motor_program"))
    executable = prefix / "lib" / "elbow_motor_program" / "motor_program_server"
    assert executable.is_file() and os.access(executable, os.X_OK)
    assert (prefix / "share" / "elbow_motor_program" / "config" / "motor_program.yaml").is_file()
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id()))
    process = subprocess.Popen(
        [str(executable), "--ros-args", "--params-file",
         str(prefix / "share" / "elbow_motor_program" / "config" / "motor_program.yaml")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    response = None
    try:
        client_node = Node("ros2_run_client", context=ros_context)
        with spinning(ros_context, client_node) as executor:
            client = client_node.create_client(PlanMovement, PLAN_SERVICE)
            assert client.wait_for_service(timeout_sec=60), f"{PLAN_SERVICE} not available"
            # a client asks again when no answer comes: Fast DDS drops a response whose
            # reader the server has not matched within 100 ms (ros2/rmw_fastrtps#390, #467),
            # which happens to a process just started on two busy cores
            for _attempt in range(3):
                future = client.call_async(plan_request())
                executor.spin_until_future_complete(future, timeout_sec=20)
                if future.done():
                    response = future.result()
                    break
                client.remove_pending_request(future)
    finally:
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=20)
    assert response is not None, f"no answer from {PLAN_SERVICE} to 3 calls; the server:\n{output}"
    assert response.success, response.message
    assert process.returncode == 0, output
    assert "plan p0=1.396 rad" in output and "Traceback" not in output


def test_service_introspection_publishes_the_calls_when_asked(ros_context):
    """service_introspection = contents: every call as PlanMovement_Event on
    ~/plan/_service_event (REQUEST_RECEIVED with the request, RESPONSE_SENT with the answer)."""
    from service_msgs.msg import ServiceEventInfo
    node = MotorProgramNode(context=ros_context, parameter_overrides=[
        Parameter("service_introspection", value="contents")])
    client_node = Node("client", context=ros_context)
    events = []
    client_node.create_subscription(PlanMovement.Event, PLAN_SERVICE + "/_service_event",
                                    events.append, 10)
    with spinning(ros_context, node, client_node) as executor:
        assert spin_until(executor, lambda: client_node.count_publishers(
            PLAN_SERVICE + "/_service_event") == 1)
        client = client_node.create_client(PlanMovement, PLAN_SERVICE)
        assert call(executor, client, plan_request()).success
        assert spin_until(executor, lambda: len(events) == 2)
    kinds = [event.info.event_type for event in events]
    assert kinds == [ServiceEventInfo.REQUEST_RECEIVED, ServiceEventInfo.RESPONSE_SENT]
    assert events[0].request[0].pf == pytest.approx(D(116)) and events[1].response[0].success


def test_unknown_service_introspection_state_is_refused(ros_context):
    from elbow_motor_program.core.errors import InvalidInputError
    with pytest.raises(InvalidInputError,
                       match="service_introspection = 'all' is not one of 'off', 'metadata'"):
        MotorProgramNode(context=ros_context, parameter_overrides=[
            Parameter("service_introspection", value="all")])
