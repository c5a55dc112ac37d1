"""pytest plugin for launch-free integration tests against the chain (registered as ``pytest11``
entry point ``elbow_motor_program``: installed, it is active in every pytest run).

Fixtures:

* ``ros_context``: an initialised rclpy Context on a ROS domain of its own (DDS on loopback),
  shut down after the test;
* ``motor_program_server``: the planning service node (``MotorProgramNode``) in that context,
  spinning in a background MultiThreadedExecutor (the execute=true answer waits for the plant's
  report while the status subscription is served) until the test ends;
* ``spinal_plant``: the plant node (``SpinalPlantNode``), spinning in a background
  SingleThreadedExecutor (it keeps the plant's 200 Hz: a MultiThreadedExecutor in a background
  thread delivered 36-43 Hz to a subscriber here);
* ``motor_program_server_parameters`` / ``spinal_plant_parameters``: the parameter overrides
  (lists of rclpy ``Parameter``) of those nodes, empty by default: override them in a test
  module or conftest.py;
* ``spin``: spin nodes of your own in the background until the test ends (``spin(node)``).

Helpers: :func:`wait_for` (a predicate becomes true, bounded), :func:`call_service` (a service
call answered within a timeout), :func:`spinning_in_background`, :func:`next_domain`.
"""

import contextlib
import itertools
import os
import threading
import time

import pytest

#: Domain ids cycle through 1..MAX_DOMAIN (above 101 Fast DDS's ports reach Linux's ephemeral range).
MAX_DOMAIN = 101
#: How often wait_for looks at its predicate [s].
POLL = 0.01
_domains = itertools.count()


def next_domain():
    """A ROS domain id of its own for each context: cycles through 1..MAX_DOMAIN starting from
    the run's ROS_DOMAIN_ID (default 42), so parallel runs with different ids do not meet."""
    return 1 + (int(os.environ.get("ROS_DOMAIN_ID", "42")) + next(_domains)) % MAX_DOMAIN


def wait_for(predicate, timeout=10.0):
    """Wait until ``predicate()`` is true (the nodes spin in background executors meanwhile);
    returns its last value, falsy if ``timeout`` [s] passed first."""
    deadline = time.monotonic() + timeout
    pause = threading.Event()
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return value
        pause.wait(POLL)


def call_service(client, request, timeout=20.0):
    """Call a service whose node spins in the background; the response, or AssertionError
    naming the service after ``timeout`` [s]."""
    assert client.wait_for_service(timeout_sec=timeout), f"{client.srv_name} not available"
    future = client.call_async(request)
    assert wait_for(future.done, timeout), f"no answer from {client.srv_name} within {timeout} s"
    return future.result()


@contextlib.contextmanager
def spinning_in_background(context, *nodes, threads=1):
    """Spin ``nodes`` in a thread (SingleThreadedExecutor, or multi-threaded with ``threads``
    > 1) until the block ends; then the executor is shut down and the nodes destroyed."""
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
    executor = (MultiThreadedExecutor(num_threads=threads, context=context) if threads > 1
                else SingleThreadedExecutor(context=context))
    for node in nodes:
        executor.add_node(node)
    stopped = threading.Event()

    def spin():
        try:
            while context.ok() and not stopped.is_set():
                executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    thread = threading.Thread(target=spin, daemon=True, name="spinning_in_background")
    thread.start()
    try:
        yield executor
    finally:
        stopped.set()
        executor.wake()
        thread.join(timeout=5.0)
        executor.shutdown(timeout_sec=5.0)
        for node in nodes:
            node.destroy_node()


@pytest.fixture
def ros_context(monkeypatch):
    """An initialised rclpy Context on a domain of its own (loopback only: the environment is
    set for the test and restored after it); shut down after."""
    import rclpy
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=next_domain())
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def spin(ros_context):
    """``spin(*nodes, threads=1)``: spin nodes of the test in the background until it ends."""
    with contextlib.ExitStack() as stack:
        yield lambda *nodes, threads=1: stack.enter_context(
            spinning_in_background(ros_context, *nodes, threads=threads))


@pytest.fixture
def motor_program_server_parameters():
    """Parameter overrides of the ``motor_program_server`` fixture (override this fixture)."""
    return []


@pytest.fixture
def spinal_plant_parameters():
    """Parameter overrides of the ``spinal_plant`` fixture (override this fixture)."""
    return []


@pytest.fixture
def motor_program_server(ros_context, spin, motor_program_server_parameters):
    """The planning service (``~/plan``), spinning until the test ends."""
    from elbow_motor_program.ros.motor_program_node import MotorProgramNode
    node = MotorProgramNode(context=ros_context,
                            parameter_overrides=list(motor_program_server_parameters))
    spin(node, threads=2)
    return node


@pytest.fixture
def spinal_plant(ros_context, spin, spinal_plant_parameters):
    """The simulated elbow, spinning until the test ends."""
    from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode
    node = SpinalPlantNode(context=ros_context, parameter_overrides=list(spinal_plant_parameters))
    spin(node)
    return node
