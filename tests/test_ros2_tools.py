"""The package driven with the tools its users type: Jazzy's `ros2` command line and `ros2
launch` (built from their Jazzy sources in ../shared/ros2-tools, installed beside the venv by
`make test`, never a dependency of the package; a system `ros2` serves as well). Skipped, with
the reason, when neither is there."""

import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import threading
import time

import pytest

from elbow_motor_program.testing import next_domain, wait_for

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / "build" / "ros2-tools" / "setup.bash"
#: The module's domain (the chain and every `ros2` command on it): one of this process's own
#: (testing.next_domain: under pytest-xdist, of this worker's share).
DOMAIN = str(next_domain())
D = 3.141592653589793 / 180.0


def _ros2_setup():
    if TOOLS.is_file():
        return f"source {REPO}/tools/ros_env.sh && source {TOOLS}"
    if shutil.which("ros2"):
        return f"source {REPO}/tools/ros_env.sh"
    return None


SETUP = _ros2_setup()
pytestmark = pytest.mark.skipif(
    SETUP is None, reason="no `ros2` command: neither build/ros2-tools (make test installs it from "
                          "../shared/ros2-tools when that folder exists) nor a system ROS 2")


def ros2(command, timeout=60, check=True):
    """Run a `ros2 ...` command line in a shell set up as a user's; its CompletedProcess."""
    env = {"HOME": os.environ.get("HOME", "/root"), "PATH": "/usr/local/bin:/usr/bin:/bin",
           "LANG": "C.UTF-8", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_DOMAIN_ID": DOMAIN}
    result = subprocess.run(["bash", "-c", f"{SETUP} && {command}"], env=env, capture_output=True,
                            text=True, timeout=timeout, check=False)
    if check:
        assert result.returncode == 0, (command, result.stdout[-2000:], result.stderr[-2000:])
    return result


def background(command):
    env = {"HOME": os.environ.get("HOME", "/root"), "PATH": "/usr/local/bin:/usr/bin:/bin",
           "LANG": "C.UTF-8", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_DOMAIN_ID": DOMAIN, "PYTHONUNBUFFERED": "1"}  # its lines as they come
    return subprocess.Popen(["bash", "-c", f"{SETUP} && exec {command}"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1, start_new_session=True)


#: One joint angle from the plant, as a user reads it.
ECHO_ANGLE = "ros2 topic echo /joint_states sensor_msgs/msg/JointState --once --field position"


def joint_angle():
    out = ros2(ECHO_ANGLE, timeout=30).stdout
    return float(re.findall(r"-?\d+\.\d+(?:e-?\d+)?", out)[0])


class _Output:
    """The lines of a background process, read as they come by a thread: a pipe nobody reads
    fills up and blocks the writer (``ros2 launch``, then its nodes' logging)."""

    def __init__(self, process):
        self.lines = []
        self._thread = threading.Thread(target=self._read, args=(process.stdout,), daemon=True)
        self._thread.start()

    def _read(self, pipe):
        for line in pipe:
            self.lines.append(line)

    def tail(self, count=60):
        return "".join(self.lines[-count:])

    def join(self, timeout):
        self._thread.join(timeout)
        return "".join(self.lines)


@pytest.fixture(scope="module")
def chain():
    """`ros2 launch elbow_motor_program elbow_chain.launch.py` (server and plant, no recorder);
    its output as it comes (``chain.output``)."""
    launch = background("ros2 launch elbow_motor_program elbow_chain.launch.py record:=false")
    launch.output = _Output(launch)
    try:
        assert wait_for(lambda: "/motor_program/plan" in ros2("ros2 service list",
                                                               check=False).stdout, 60), \
            "the chain did not come up"
        assert wait_for(lambda: ros2(ECHO_ANGLE, check=False, timeout=20).returncode == 0, 30)
        yield launch
    finally:
        os.killpg(launch.pid, signal.SIGINT)
        try:
            launch.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(launch.pid, signal.SIGKILL)
            launch.wait()
        output = launch.output.join(10)
        ros2("ros2 daemon stop", check=False)
        assert "process has finished cleanly" in output, output[-3000:]


def test_launch_starts_the_chain_and_a_service_call_executes(chain):
    start = joint_angle()
    result = ros2('ros2 service call /motor_program/plan elbow_motor_program_interfaces/srv/'
                  f'PlanMovement "{{p0: {start}, pf: {start + 20 * D}, p_h: 1.0, duration: 0.3, '
                  'execute: true}"')
    assert "success=True" in result.stdout, result.stdout
    assert wait_for(lambda: abs(joint_angle() - (start + 20 * D)) < 0.5 * D, 20)


def test_send_goal_with_feedback_succeeds(chain):
    start = joint_angle()
    target = start - 15 * D
    result = ros2("ros2 action send_goal --feedback /motor_program/execute "
                  "elbow_motor_program_interfaces/action/ExecuteMovement "
                  f'"{{pf: {target}, p_h: 1.0, duration: 0.3, replan: true}}"', timeout=60)
    assert "Goal finished with status: SUCCEEDED" in result.stdout, result.stdout[-2000:]
    assert result.stdout.count("Feedback:") >= 10, "feedback on the way"
    assert abs(joint_angle() - target) < 0.5 * D


def test_ctrl_c_on_send_goal_cancels_and_the_limb_stops_at_rest(chain):
    """Ctrl-C on the CLI: the goal ends with the limb at rest before the target. ros2cli sends
    a cancel on SIGINT, but not always (seen: "Exception while canceling goal: None", or the
    process gone first); then the server sees its caller leave the graph and stops the goal."""
    start = joint_angle()
    goal = background("ros2 action send_goal --feedback /motor_program/execute "
                      "elbow_motor_program_interfaces/action/ExecuteMovement "
                      f'"{{pf: {start + 40 * D}, p_h: 0.5, duration: 1.5}}"')
    lines, deadline = [], time.monotonic() + 60
    while time.monotonic() < deadline:
        line = goal.stdout.readline()  # as it comes (iterating the pipe reads ahead)
        if not line:
            break
        lines.append(line)
        if "elapsed:" in line and float(line.split(":")[1]) > 0.3:
            break
    os.killpg(goal.pid, signal.SIGINT)
    rest, _ = goal.communicate(timeout=30)
    last = [joint_angle()]

    def still():  # two readings in a row (about a second apart: each is a ros2 process) agree
        angle = joint_angle()
        moved, last[0] = abs(angle - last[0]), angle
        return moved < 0.05 * D
    why = "".join(lines[-5:]) + (rest or "") + "\nthe chain:\n" + chain.output.tail()
    assert wait_for(still, 20), f"at rest\n{why}"
    assert last[0] < start + 40 * D - 2 * D, f"it stopped before the target\n{why}"


def test_a_late_joiner_gets_the_last_plan(chain):
    result = ros2("ros2 topic echo /motor_program/planned "
                  "elbow_motor_program_interfaces/msg/MotorProgram --qos-durability transient_local "
                  "--qos-reliability reliable --once --field program_id", timeout=30)
    assert re.search(r"[0-9a-f]{32}", result.stdout), result.stdout


def test_ros2_param_as_the_readme_shows_it(chain):
    assert "Integer value is: 100" in ros2("ros2 param get /motor_program intervals").stdout
    described = ros2("ros2 param describe /spinal_plant command_timeout").stdout
    assert "[s]" in described and "Min value: 0.001" in described, described
    assert "Set parameter successful" in ros2(
        "ros2 param set /spinal_plant command_timeout 0.2").stdout
    refused = ros2("ros2 param set /spinal_plant command_timeout 100.0", check=False)
    text = refused.stdout + refused.stderr
    assert "Setting parameter failed" in text or "out of range" in text.lower(), text
