"""``elbow-motor-program identify BAG``: the closed loop's estimator, offline, recovers the
parameters of plants with known mismatched parameters from bags of their runs (written with the
real BagWriter and the real message types, as the recorder writes them), within 5 %."""

import math

import numpy as np
import pytest
from elbow_motor_program_interfaces.msg import PlantStatus
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from elbow_motor_program.apps.cli import main
from elbow_motor_program.core.execution.plant import PlantSimulator
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.names import JOINT_NAME, JOINT_STATES_TOPIC, PROGRAM_TOPIC, STATUS_TOPIC
from elbow_motor_program.recording.bag import BagWriter
from elbow_motor_program.recording.identify import identify_bag
from elbow_motor_program.ros.conversions import program_message, time_message

D = math.radians
NOMINAL = ModelParameters()
START_NS = 1_700_000_000_000_000_000
#: The issue's criterion: each mismatched parameter recovered within 5 %.
WITHIN = 0.05


def record(path, plant_params, programs, torque=0.0, noise=0.0, seed=0):
    """Run ``programs`` ((start [s], MotorProgram), one after the other) on a plant with
    ``plant_params`` and write its joint states at 200 Hz, the programs and the plant's
    status reports (their t = 0) into a bag at ``path``."""
    rng = np.random.default_rng(seed)
    plant = PlantSimulator(plant_params, theta=float(programs[0][1].theta[0]))
    plant.set_external_torque(torque)
    end = programs[-1][0] + programs[-1][1].request.duration + 0.6
    with BagWriter(path) as writer:
        joints = writer.add_topic(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState")
        program_channel = writer.add_topic(PROGRAM_TOPIC,
                                           "elbow_motor_program_interfaces/msg/MotorProgram")
        status = writer.add_topic(STATUS_TOPIC, "elbow_motor_program_interfaces/msg/PlantStatus")
        pending = list(programs)
        executed = 0
        for k in range(int(end / 0.005) + 1):
            t = k * 0.005
            while pending and pending[0][0] - 0.05 <= t:
                start, program = pending.pop(0)
                commands = program.commands()
                commands[1] += plant.schedule.command_at(start)[0] - commands[1, 0]
                plant.load_program(commands, start_time=start)
                stamp = START_NS + round(start * 1e9)
                message = program_message(program, JOINT_NAME, stamp)
                message.beta = commands[1]
                writer.write(program_channel, serialize_message(message), START_NS + round(t * 1e9))
                executed += 1
                writer.write(status, serialize_message(PlantStatus(
                    event=PlantStatus.ACCEPTED, program_id=message.program_id,
                    start_stamp=time_message(stamp), programs_executed=executed,
                    start_time=start)), START_NS + round(t * 1e9) + 1000)
            plant.advance_to(t)
            state = plant.state
            joint = JointState(name=[JOINT_NAME], position=[state.theta + noise * rng.normal()],
                               velocity=[state.theta_dot + 10 * noise * rng.normal()],
                               effort=[state.torque + 100 * noise * rng.normal()])
            joint.header.stamp = time_message(START_NS + round(t * 1e9))
            writer.write(joints, serialize_message(joint), START_NS + round(t * 1e9) + 500_000)
    return path


@pytest.fixture(scope="module")
def movements(planner):
    """Two movements, a flexion and an extension, one after the other."""
    from elbow_motor_program import MovementRequest
    out = planner.plan(MovementRequest(D(80), D(116), 1.0, 0.25))
    back = planner.plan(MovementRequest(D(116), D(80), 0.8, 0.3))
    return [(0.5, out), (1.5, back)]


CASES = {
    "flexor -30 %": NOMINAL.replace(kappa_f=175.0),
    "extensor -30 %": NOMINAL.replace(kappa_e=175.0),
    "inertia +50 %": NOMINAL.replace(inertia=0.15),
    "viscosity x2": NOMINAL.replace(viscosity_ratio=0.06),
}


@pytest.mark.parametrize("case", CASES, ids=CASES)
def test_identify_recovers_the_mismatched_plant(case, movements, tmp_path):
    truth = CASES[case]
    bag = record(tmp_path / "run", truth, movements, noise=2e-4)
    estimate = identify_bag(bag).estimate
    for name in ("kappa_f", "kappa_e", "inertia", "viscosity_ratio"):
        assert estimate.value(name) == pytest.approx(getattr(truth, name), rel=WITHIN), (
            name, estimate.summary())
    assert abs(estimate.external_torque) < 0.1, estimate.summary()


def test_identify_finds_a_sustained_push_and_prints_it(movements, tmp_path, capsys):
    bag = record(tmp_path / "pushed", NOMINAL, movements, torque=1.5, noise=2e-4)
    assert main(["identify", str(bag)]) == 0
    out = capsys.readouterr().out
    line = next(row for row in out.splitlines() if "external_torque" in row)
    value = float(line.split()[1])
    assert value == pytest.approx(1.5, rel=WITHIN) and "+-" in line and "N*m" in line
