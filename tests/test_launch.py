"""launch/elbow_chain.launch.py under the real `ros2 launch` (Jazzy's, from ../shared/ros2-tools
installed beside the venv in build/ros2-tools, or a ROS installation's): the stimulation chain
with the device on the P24 emulator starts, a movement asked of the service moves the plant's
joint through stimulation, the emulator receives the pulses, and SIGINT stops everything."""

import math
import os
import shutil
import signal
import subprocess
import threading
from pathlib import Path

import pytest
from elbow_motor_program_interfaces.msg import StimulationCommand
from elbow_motor_program_interfaces.srv import PlanMovement
from rclpy.node import Node
from sensor_msgs.msg import JointState

from elbow_motor_program.core import names
from elbow_motor_program.testing import call_service, spinning_in_background, wait_for

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / "build" / "ros2-tools"
#: Starting six processes on two busy cores [s].
START_TIMEOUT = 90.0
STOP_TIMEOUT = 15.0
D = math.radians


def _ros2_setup():
    """The shell lines that put a `ros2` with `launch` on the PATH, or None."""
    if (TOOLS / "setup.bash").is_file():
        return f"source {REPO}/tools/ros_env.sh && source {TOOLS}/setup.bash"
    if shutil.which("ros2"):
        return f"source {REPO}/tools/ros_env.sh"
    return None


SETUP = _ros2_setup()
pytestmark = pytest.mark.skipif(
    SETUP is None, reason="no `ros2` command: install Jazzy's CLI and launch beside the venv "
                          "(../shared/ros2-tools/install.sh .venv build/ros2-tools, see its "
                          "README, or `make ros2-tools`) or source a ROS 2 Jazzy installation")


class Launch:
    """`ros2 launch ...` in a process group of its own, its output collected by a thread."""

    def __init__(self, arguments, domain):
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        self.popen = subprocess.Popen(
            ["bash", "-c", f"{SETUP} && exec ros2 launch elbow_motor_program "
                           f"elbow_chain.launch.py {arguments}"],
            env=env, cwd=REPO, start_new_session=True, text=True, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT)
        self.lines = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.popen.stdout:
            self.lines.append(line)

    def seen(self, text):
        return any(text in line for line in self.lines)

    def stop(self):
        """SIGINT to the group (Ctrl-C); the exit status (SIGKILL after STOP_TIMEOUT: None)."""
        if self.popen.poll() is None:
            os.killpg(self.popen.pid, signal.SIGINT)
        try:
            return self.popen.wait(timeout=STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait()
            return None
        finally:
            self._reader.join(timeout=5)

    @property
    def output(self):
        return "".join(self.lines)

    def tail(self, characters=4000):
        """The output's end without the plant's late-tick warnings (for assertion messages)."""
        return "".join(line for line in self.lines if "late tick" not in line)[-characters:]


def test_the_stimulation_chain_launches_and_moves_the_limb(ros_context, tmp_path):
    link = tmp_path / "p24"
    launch = Launch(f"stimulation:=true device:=true armed:=true record:=false "
                    f"emulator_link:={link}", ros_context.get_domain_id())
    states, sent = [], []
    try:
        probe = Node("launch_probe", context=ros_context)
        probe.create_subscription(JointState, names.JOINT_STATES_TOPIC, states.append, 100)
        probe.create_subscription(StimulationCommand, names.DEVICE_SENT_TOPIC, sent.append, 100)
        client = probe.create_client(PlanMovement, names.PLAN_SERVICE)
        with spinning_in_background(ros_context, probe):
            assert wait_for(lambda: launch.seen("P24 emulator on") and launch.seen(
                "fes_device]: ready") and launch.seen("fes_stimulation]: ready") and states
                and probe.count_subscribers(names.STIMULATION_TOPIC) >= 2, START_TIMEOUT), \
                launch.tail()
            assert wait_for(lambda: launch.seen("connected to"), 10.0) or launch.seen(
                "ready: low_level on"), launch.tail()
            theta0 = states[-1].position[0]
            # a second movement (back) only if the first one's pulses never reached the wire
            # because the machine stalled the nodes: fes_stimulation then ramps on a late
            # pulse and fes_device refuses late commands, both logged (the safety at work)
            for target in (D(116), D(90)):
                answer = call_service(client, PlanMovement.Request(
                    p0=states[-1].position[0], pf=target, p_h=1.0, duration=0.25, execute=True),
                    timeout=60)
                assert answer.success, answer.message
                assert wait_for(lambda target=target: abs(states[-1].position[0] - target)
                                < D(2), 10.0), f"joint at {math.degrees(states[-1].position[0]):.1f}"
                if wait_for(lambda: sent and launch.seen(" pulses; last: channel"), 10.0):
                    break
                assert launch.seen("late (max_lateness") or launch.seen("after its stamp"), \
                    launch.tail()
            assert sent and launch.seen(" pulses; last: channel"), launch.tail()
    finally:
        status = launch.stop()
    output = launch.output
    moved = math.degrees(max(abs(s.position[0] - theta0) for s in states))
    print(f"joint moved {moved:.1f} deg through stimulation; {len(sent)} pulses written")
    assert moved > 30.0
    assert status == 0, launch.tail()
    assert "Traceback" not in output, launch.tail()
    # the emulator saw the stops of the shutdown: fes_device's acknowledged device stop
    assert "device stop acknowledged, port closed" in output, launch.tail()
