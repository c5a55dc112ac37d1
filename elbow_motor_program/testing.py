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
* ``spin``: spin nodes of your own in the background until the test ends (``spin(node)``);
* ``fes_chain``: the stimulation chain (:class:`FesChain`): the plant with stimulated muscles
  (``muscles: stimulated``: programs reach the limb only as pulses) and ``fes_stimulation``
  (armed, ``publish_lead`` 0.02 s), each in a background SingleThreadedExecutor, one calibration
  (the installed example); with ``fes_chain_device`` true also ``fes_device`` on the P24
  emulator (a pseudo-terminal speaking ScienceMode 4; ``chain.emulator.pulses`` is what reached
  the wire);
* ``fes_chain_parameters`` (dict: node name -> parameter overrides, for ``spinal_plant``,
  ``fes_stimulation`` and ``fes_device``) and ``fes_chain_device`` (False): override them.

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


def _share():
    """(offset, size) of this process's share of the MAX_DOMAIN ids: all of them, or under
    pytest-xdist (PYTEST_XDIST_WORKER gwN of PYTEST_XDIST_WORKER_COUNT workers) a disjoint
    slice per worker, so that the workers of one run never meet on a domain."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    if workers <= 1 or not worker.startswith("gw") or not worker[2:].isdigit():
        return 0, MAX_DOMAIN
    size = max(1, MAX_DOMAIN // workers)
    return (int(worker[2:]) % workers) * size, size  # a restarted worker takes its slot's ids


def next_domain():
    """A ROS domain id of its own for each context: cycles through 1..MAX_DOMAIN starting from
    the run's ROS_DOMAIN_ID (default 42), so parallel runs with different ids do not meet; each
    pytest-xdist worker cycles through a slice of its own (MAX_DOMAIN // workers ids)."""
    offset, size = _share()
    return 1 + (int(os.environ.get("ROS_DOMAIN_ID", "42")) + offset + next(_domains) % size) \
        % MAX_DOMAIN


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


#: What the fes_chain fixture's nodes share: fes_stimulation sends each pulse this long before
#: its stamp; the stimulated plant and fes_device act at the stamp [s].
FES_PUBLISH_LEAD = 0.02


class FesChain:
    """The nodes of the ``fes_chain`` fixture: ``plant`` (SpinalPlantNode, stimulated muscles),
    ``stimulation`` (FesStimulationNode), ``device`` (FesDeviceNode or None) and ``emulator``
    (the P24Emulator behind it, or None), ``calibration_file``."""

    def __init__(self, plant, stimulation, device=None, emulator=None, calibration_file=""):
        self.plant, self.stimulation = plant, stimulation
        self.device, self.emulator = device, emulator
        self.calibration_file = calibration_file


@pytest.fixture
def fes_chain_parameters():
    """Parameter overrides of the ``fes_chain`` fixture's nodes (override this fixture):
    {"spinal_plant": [...], "fes_stimulation": [...], "fes_device": [...]}."""
    return {}


@pytest.fixture
def fes_chain_device():
    """Whether ``fes_chain`` includes fes_device on the P24 emulator (override this fixture)."""
    return False


@pytest.fixture
def fes_chain(ros_context, tmp_path, fes_chain_parameters, fes_chain_device):
    """The stimulation chain (see :class:`FesChain`), spinning until the test ends; then the
    nodes are destroyed, the device's first (the emulator closes last)."""
    from rclpy.parameter import Parameter

    from elbow_motor_program.ros.fes_stimulation_node import FesStimulationNode
    from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode
    from elbow_motor_program.ros.stimulation_common import example_calibration
    overrides = {name: list(values) for name, values in fes_chain_parameters.items()}
    unknown = set(overrides) - {"spinal_plant", "fes_stimulation", "fes_device"}
    assert not unknown, f"fes_chain_parameters: no node {', '.join(sorted(unknown))} in the chain"
    given = {p.name: p.value for p in overrides.get("fes_stimulation", [])}
    calibration = given.get("calibration_file") or str(example_calibration())

    def with_defaults(name, defaults):
        names = {p.name for p in overrides.get(name, [])}
        return [Parameter(key, value=value) for key, value in defaults.items()
                if key not in names] + overrides.get(name, [])

    with contextlib.ExitStack() as stack:
        emulator = device = None
        if fes_chain_device:
            from elbow_motor_program.devices.emulator import P24Emulator
            emulator = stack.enter_context(P24Emulator(link=str(tmp_path / "p24")))
        plant = SpinalPlantNode(context=ros_context, parameter_overrides=with_defaults(
            "spinal_plant", {"muscles": "stimulated", "calibration_file": calibration}))
        stack.enter_context(spinning_in_background(ros_context, plant))
        stimulation = FesStimulationNode(context=ros_context, parameter_overrides=with_defaults(
            "fes_stimulation", {"calibration_file": calibration, "armed": True,
                                "publish_lead": FES_PUBLISH_LEAD}))
        stack.enter_context(spinning_in_background(ros_context, stimulation))
        if fes_chain_device:
            from elbow_motor_program.ros.fes_device_node import FesDeviceNode
            device = FesDeviceNode(context=ros_context, parameter_overrides=with_defaults(
                "fes_device", {"port": emulator.port, "calibration_file": calibration}))
            stack.enter_context(spinning_in_background(ros_context, device))
        yield FesChain(plant, stimulation, device, emulator, calibration)
