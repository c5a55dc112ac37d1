"""Every installed executable stops on the first SIGINT or SIGTERM within STOP_LIMIT, every time,
in the states users leave it in: idle, after an execute=true request with the plant and the
recorder attached, in the middle of a velocity-scaled request (several solves), and with
subscribers on its topics. The chains of a batch run side by side (in namespaces and ROS domains
of their own, each with a test client of its own), so the runs overlap in time."""

import os
import signal
import time

from elbow_motor_program_interfaces.msg import MotorProgram, PlantStatus
from elbow_motor_program_interfaces.srv import PlanMovement
from process_helpers import ExecutableProcess
from rclpy.node import Node
from ros_helpers import spin_until
from sensor_msgs.msg import JointState

from elbow_motor_program.core import names
from elbow_motor_program.testing import next_domain

#: The issue's requirement: a node stops on the first SIGINT or SIGTERM within 2 s.
STOP_LIMIT = 2.0  # s
#: Start-up of a chain (Python, CasADi, the planner's warm-up) on a loaded 2-core machine.
START_TIMEOUT = 60.0  # s
EXECUTABLES = {"motor_program_server": "ready: ", "spinal_plant": "started at ",
               "motor_program_recorder": "recording to "}
#: (state the chain is left in, signal) for each chain; the chains of a batch run together,
#: two at a time: three (nine processes, one mid-solve, on two cores of a slow host: load 8)
#: made a recorder's node destruction take 3-4 s, against 0.3 s for the median stop.
BATCHES = [
    [("idle", signal.SIGINT), ("after a request", signal.SIGINT)],
    [("mid-solve", signal.SIGTERM), ("with subscribers", signal.SIGTERM)],
    [("after a request", signal.SIGTERM), ("mid-solve", signal.SIGINT)],
    [("after a request", signal.SIGINT), ("idle", signal.SIGTERM)],
    [("with subscribers", signal.SIGINT)],
]
D = 3.141592653589793 / 180.0


def _start_chain(namespace, tmp_path, domain):
    extra = {"motor_program_recorder": ["-p", f"output_dir:={tmp_path / namespace.strip('/')}",
                                        "-p", "max_chunk_duration:=0.1"]}
    return {exe: ExecutableProcess(exe, ["-r", f"__ns:={namespace}", *extra.get(exe, [])],
                                   log=tmp_path / f"{namespace.strip('/')}_{exe}.log",
                                   env=dict(os.environ, ROS_DOMAIN_ID=str(domain)))
            for exe in EXECUTABLES}


def _stop(chain, signum):
    """Signal every process of a chain at once; {executable: seconds until it exited}."""
    sent = {}
    for exe, process in chain.items():
        process.popen.send_signal(signum)
        sent[exe] = time.monotonic()
        process.signalled = time.time()  # beside the log lines' stamps when it was slow
    return {exe: process.wait_exit(sent[exe], STOP_LIMIT + 3.0) for exe, process in chain.items()}


class _Client:
    """A test client of one chain: a node on the chain's own ROS domain (chains in one domain
    discover each other: with nine processes on two cores, that churn made a recorder's node
    destruction take 4.1 s), with its executor."""

    def __init__(self, domain):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("stop_test_client", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self):
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def test_every_executable_stops_within_two_seconds(ros_context, tmp_path):
    stops = []  # (state, signal, executable, seconds)
    for batch_index, batch in enumerate(BATCHES):
        chains = []
        try:
            for index, (state, signum) in enumerate(batch):
                namespace = f"/stop_{batch_index}_{index}"
                client = _Client(next_domain())
                chains.append((namespace, state, signum, client, _start_chain(
                    namespace, tmp_path, client.context.get_domain_id())))
            for namespace, _, _, _, chain in chains:
                for exe, line in EXECUTABLES.items():
                    assert chain[exe].wait_for_line(line, START_TIMEOUT), chain[exe].describe()
                # started, not only begun: the planner answers its parameter services once
                # its warm-up is over (before, an "idle" chain was signalled while the other
                # chains still warmed up on both cores, and its recorder took 4.2 s to stop)
                recorder = chain["motor_program_recorder"]
                assert recorder.wait_for_line(f"parameters of {namespace}/motor_program:",
                                              START_TIMEOUT), recorder.describe()
            pending = [_prepare(client.executor, client.node, namespace, state)
                       for namespace, state, _, client, _ in chains]
            for (namespace, state, signum, client, chain), ready in zip(chains, pending):
                assert spin_until(client.executor, ready, timeout=30), \
                    f"{namespace} ({state}) not ready"
                for exe, seconds in _stop(chain, signum).items():
                    stops.append((state, signal.Signals(signum).name, exe, seconds, chain[exe]))
        finally:
            for _, _, _, client, chain in chains:
                for process in chain.values():
                    process.kill()
                client.close()
    slow = [f"{exe} {state} {name}: {'no exit' if seconds is None else f'{seconds:.2f} s'} "
            f"(signalled at {process.signalled:.3f}, load average {os.getloadavg()[0]:.1f})\n"
            f"{process.describe()}"
            for state, name, exe, seconds, process in stops
            if seconds is None or seconds > STOP_LIMIT]
    assert not slow, "\n".join(slow)
    assert all(process.popen.returncode == 0 for *_, process in stops), [
        process.describe() for *_, process in stops if process.popen.returncode != 0]
    times = sorted(seconds for _, _, _, seconds, _ in stops)
    print(f"{len(stops)} stops, median {times[len(times) // 2]:.3f} s, worst {times[-1]:.3f} s")


def _prepare(executor, node, namespace, state):
    """Bring a chain into ``state``; returns a predicate that is true once it is there."""
    if state == "idle":
        return lambda: True
    if state == "with subscribers":
        received = []
        for key, message_type in (("joint_states", JointState), ("program", MotorProgram),
                                  ("plant_status", PlantStatus)):
            node.create_subscription(message_type, names.resolved(key, namespace),
                                     received.append, 10)
        return lambda: len(received) >= 20
    client = node.create_client(PlanMovement, names.resolved("plan_service", namespace))
    assert client.wait_for_service(timeout_sec=30), f"{client.srv_name} not available"
    if state == "after a request":
        plant_program = names.resolved("program", namespace)
        assert spin_until(executor, lambda: node.count_subscribers(plant_program) >= 2, timeout=30)
        future = client.call_async(PlanMovement.Request(
            p0=80 * D, pf=116 * D, p_h=1.0, duration=0.25, execute=True))
        return future.done
    # mid-solve: the signal comes once the server has taken the request (it publishes it first);
    # a velocity-scaled request takes several solves.
    taken = []
    echo = node.create_subscription(PlanMovement.Request, names.resolved("plan_request", namespace),
                                    taken.append, 10)
    assert spin_until(executor, lambda: echo.get_publisher_count() >= 1, timeout=30)
    request = PlanMovement.Request(p0=80 * D, pf=116 * D, p_h=1.0, duration=0.0)
    calls = [client.call_async(request)]

    def ready():
        # This reader matching the server's writer comes before the writer matching the reader:
        # an echo published in between is lost (volatile; seen on two busy cores: the server
        # planned, nothing came). Then, once the request is answered, the same request again.
        if not taken and calls[-1].done():
            calls.append(client.call_async(request))
        return bool(taken)
    return ready
