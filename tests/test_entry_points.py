"""What a user meets after the documented set-up (`source tools/ros_env.sh`): the CLI and the
executables on the PATH, --help instead of a second server, one default domain, the package
importable from anywhere in the venv, the launch file installed, `make nodes`, the pytest plugin."""

import ast
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from elbow_motor_program_interfaces.msg import StimulationCommand
from elbow_motor_program_interfaces.srv import PlanMovement
from process_helpers import installed_executable
from rclpy.node import Node
from sensor_msgs.msg import JointState

from elbow_motor_program.core import names
from elbow_motor_program.testing import call_service, next_domain, spinning_in_background, wait_for

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ("elbow-motor-program", "motor_program_server", "spinal_plant",
               "motor_program_recorder")
#: --help of a node only parses arguments: far below a node's start-up (1-4 s here).
HELP_TIMEOUT = 30.0  # s, generous for a loaded machine
#: The issue's requirement for every stop.
STOP_LIMIT = 2.0  # s


def sourced(command, cwd=REPO, **env):
    """Run ``command`` in a new bash that only sourced tools/ros_env.sh (a clean environment:
    what a user's new terminal has)."""
    clean = {"HOME": os.environ.get("HOME", "/root"), "PATH": "/usr/local/bin:/usr/bin:/bin",
             "LANG": "C.UTF-8", **env}
    return subprocess.run(["bash", "-c", f"source {REPO}/tools/ros_env.sh && {command}"],
                          cwd=cwd, env=clean, capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.parametrize("executable", EXECUTABLES)
def test_on_the_path_with_help_after_the_set_up(executable, tmp_path):
    result = sourced(f"command -v {executable} && {executable} --help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    path, *usage = result.stdout.splitlines()
    assert Path(path) == installed_executable(executable)
    assert usage[0].startswith(f"usage: {executable}"), result.stdout


@pytest.mark.parametrize("executable", EXECUTABLES[1:])
def test_a_node_refuses_unknown_arguments_without_starting(executable):
    result = subprocess.run([str(installed_executable(executable)), "--frobnicate"],
                            capture_output=True, text=True, timeout=HELP_TIMEOUT, check=False)
    assert result.returncode == 2
    assert "unrecognized arguments: --frobnicate" in result.stderr


def test_one_default_domain():
    readme = re.search(r"ROS_DOMAIN_ID` of its own \(default (\d+)",
                       (REPO / "README.md").read_text()).group(1)
    makefile = re.search(r"^ROS_DOMAIN_ID \?= (\d+)$", (REPO / "Makefile").read_text(), re.MULTILINE).group(1)
    env = sourced("echo $ROS_DOMAIN_ID").stdout.strip()
    assert readme == makefile == env == "42"


def test_the_venv_pth_makes_the_install_importable_from_anywhere(tmp_path):
    """tools/link_venv.py (make link) in a throwaway venv: the installed packages resolve from
    any folder, with no PYTHONPATH."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    python = venv / "bin" / "python"
    clean = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    subprocess.run([str(python), str(REPO / "tools" / "link_venv.py")], check=True, env=clean,
                   timeout=60)
    probe = ("import importlib.util as u; print(u.find_spec('elbow_motor_program').origin); "
             "print(u.find_spec('elbow_motor_program_interfaces').origin)")
    result = subprocess.run([str(python), "-c", probe], cwd=tmp_path, env=clean,
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    package, interfaces = map(Path, result.stdout.split())
    assert package.is_relative_to(REPO / "install" / "elbow_motor_program")
    assert interfaces.is_relative_to(REPO / "install" / "elbow_motor_program_interfaces")


def test_the_launch_file_is_installed_and_names_what_is_installed():
    """`launch` is not on PyPI: what can be checked without it."""
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory("elbow_motor_program"))
    launch_file = share / "launch" / "elbow_chain.launch.py"
    assert launch_file.read_text() == (REPO / "launch" / "elbow_chain.launch.py").read_text()
    tree = ast.parse(launch_file.read_text(), str(launch_file))
    compile(tree, str(launch_file), "exec")
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               for n in tree.body)
    constants = {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
                 for t in n.targets if isinstance(n.value, ast.Constant)}
    executables = [k.value.value for n in ast.walk(tree) if isinstance(n, ast.Call)
                   for k in n.keywords if k.arg == "executable"]
    # the stimulation chain's, and the emulator (a process, not a node: its installed path)
    processes = [n.args[-1].value for n in ast.walk(tree) if isinstance(n, ast.Call)
                 and getattr(n.func, "attr", None) == "join" and n.args
                 and isinstance(n.args[-1], ast.Constant) and n.args[-1].value.startswith("fes_")]
    assert sorted(executables) == sorted(EXECUTABLES[1:] + ("fes_stimulation", "fes_device"))
    assert processes == ["fes_device_emulator"]
    executables += processes
    for executable in executables:
        assert os.access(installed_executable(executable), os.X_OK), executable
    assert constants["PACKAGE"] == "elbow_motor_program"
    assert (share / "config" / constants["PARAMETER_FILE"]).is_file()


def test_make_nodes_starts_the_chain_and_ctrl_c_stops_it(ros_context, tmp_path):
    """tools/run_nodes.sh (what `make nodes` runs) in a process group of its own, as a terminal
    runs it; Ctrl-C reaches the whole group (the script forwards it too)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id()))
    process = subprocess.Popen([str(REPO / "tools" / "run_nodes.sh")], env=env, cwd=tmp_path,
                               start_new_session=True, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    try:
        client_node = Node("make_nodes_client", context=ros_context)
        with spinning_in_background(ros_context, client_node):
            client = client_node.create_client(PlanMovement, names.PLAN_SERVICE)
            answer = call_service(client, PlanMovement.Request(
                p0=1.3962634015954636, pf=2.0, p_h=1.0, duration=0.3, execute=True), timeout=60)
        assert answer.success, answer.message
        assert "the plant: executing a program" in answer.message, answer.message
        assert "other model parameters" not in answer.message  # one parameter file for both
    finally:
        os.killpg(process.pid, signal.SIGINT)
        try:
            output, _ = process.communicate(timeout=STOP_LIMIT + 1.0)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            output, _ = process.communicate()
            raise
    assert process.returncode == 0, output
    assert "closed " in output and "Traceback" not in output, output


def test_make_nodes_starts_the_stimulation_chain(ros_context, tmp_path):
    """tools/run_nodes.sh --stimulation --armed --device (make nodes STIMULATION=1 ARMED=1
    DEVICE=1): a movement asked of the service moves the joint through stimulation, the pulses
    reach the emulator, Ctrl-C stops every process (the device's stop acknowledged)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_context.get_domain_id()),
               EMULATOR_LINK=str(tmp_path / "p24"))
    process = subprocess.Popen([str(REPO / "tools" / "run_nodes.sh"), "--stimulation", "--armed",
                                "--device"], env=env, cwd=tmp_path, start_new_session=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    states, sent = [], []
    try:
        client_node = Node("make_nodes_client", context=ros_context)
        client_node.create_subscription(JointState, names.JOINT_STATES_TOPIC, states.append, 100)
        device_sent = client_node.create_subscription(StimulationCommand, names.DEVICE_SENT_TOPIC,
                                                      sent.append, 100)
        with spinning_in_background(ros_context, client_node):
            client = client_node.create_client(PlanMovement, names.PLAN_SERVICE)
            # the pulses' topic matched by DDS, not only seen in the graph: what the device
            # sent before the match is not delivered (volatile)
            assert wait_for(lambda: states and client_node.count_subscribers(
                names.STIMULATION_TOPIC) >= 2 and device_sent.get_publisher_count() >= 1, 60.0)
            answer = call_service(client, PlanMovement.Request(
                p0=states[-1].position[0], pf=2.0, p_h=1.0, duration=0.3, execute=True),
                timeout=60)
            assert answer.success, answer.message
            assert wait_for(lambda: abs(states[-1].position[0] - 2.0) < 0.03, 10.0), \
                states[-1].position[0]
            # the reader's match comes before the writer's: pulses written in between are not
            # delivered (seen on two busy cores: the joint there, nothing on device_sent). Then
            # a second movement, back, whose pulses must come.
            if not wait_for(lambda: sent, 2.0):
                answer = call_service(client, PlanMovement.Request(
                    p0=states[-1].position[0], pf=1.6, p_h=1.0, duration=0.3, execute=True),
                    timeout=60)
                assert answer.success, answer.message
                assert wait_for(lambda: sent, 10.0), "no pulse on the device's sent topic"
    finally:
        os.killpg(process.pid, signal.SIGINT)
        try:
            output, _ = process.communicate(timeout=STOP_LIMIT + 3.0)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            output, _ = process.communicate()
            raise
    assert process.returncode == 0, output
    assert "Traceback" not in output and "device stop acknowledged, port closed" in output, output


def test_the_plugin_works_in_a_users_project(tmp_path):
    """The pytest11 entry point: a test in a folder of its own (not this repository) gets the
    fixtures from the installed package."""
    (tmp_path / "test_mine.py").write_text(textwrap.dedent('''
        from rclpy.node import Node
        from elbow_motor_program.testing import wait_for

        def test_plant_publishes(ros_context, spinal_plant, spin):
            from sensor_msgs.msg import JointState
            seen = []
            node = Node("mine", context=ros_context)
            node.create_subscription(JointState, "joint_states", seen.append, 10)
            spin(node)
            assert wait_for(lambda: len(seen) >= 5, timeout=20)
    '''))
    # a user's pytest loads the installed plugins (make test turns autoloading off for itself);
    # its one context on a domain taken here (the user's first: ROS_DOMAIN_ID + 1), not as a
    # worker of this run's pytest-xdist
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_DISABLE_PLUGIN_AUTOLOAD"
           and not k.startswith("PYTEST_XDIST_")}
    env["ROS_DOMAIN_ID"] = str(next_domain() - 1)
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                             "test_mine.py"], cwd=tmp_path, capture_output=True, text=True,
                            timeout=120, check=False, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "1 passed" in result.stdout


@pytest.mark.parametrize("arguments, words", [
    ("spinal_plant --ros-args -p initial_position:=80.0",
     "initial_position = 80 rad is outside the allowed range [0, 3.14159] rad"),
    ("spinal_plant --ros-args -p kapa_f:=250.0", "has no parameter 'kapa_f'; did you mean 'kappa_f'?"),
    ("motor_program_server --ros-args --params-file /nonexistent.yaml", "cannot start:"),
    ("spinal_plant --ros-args --params-file {tmp}/int.yaml",
     "theta_max = 160 rad is outside the allowed range"),
    ("motor_program_recorder --ros-args -p compression:=gzip", "compression = 'gzip' is not one of"),
    ("fes_stimulation --ros-args -p frequncy:=40.0",
     "has no parameter 'frequncy'; did you mean 'frequency'?"),
    ("fes_stimulation --ros-args -p frequency:=400.0",
     "frequency = 400 Hz is outside the allowed range [1, 100] Hz"),
    ("fes_device --ros-args -p port:=/dev/null -p layer:=high_level",
     "layer = 'high_level' is not one of 'low_level', 'mid_level'"),
])
def test_a_bad_parameter_at_start_is_one_sentence_and_exit_2(arguments, words, tmp_path):
    """What a new user types wrong: a value out of range, a misspelt name, a missing file, an
    integer where a float is expected (accepted as the float: here out of range)."""
    (tmp_path / "int.yaml").write_text("spinal_plant:\n  ros__parameters:\n    theta_max: 160\n")
    result = sourced(arguments.format(tmp=tmp_path), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                     ROS_DOMAIN_ID=str(next_domain()))
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = [line for line in (result.stdout + result.stderr).splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0], lines

