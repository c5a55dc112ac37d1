"""config/elbow.yaml: one parameter file for planner and plant (the model parameters once, under
``/**``), so the programs are planned with the model the plant simulates."""

import json
import subprocess
from pathlib import Path

import pytest
import rclpy
import yaml

from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters
from elbow_motor_program.ros.motor_program_node import MotorProgramNode
from elbow_motor_program.ros.parameters import model_parameters_of
from elbow_motor_program.ros.spinal_plant_node import SpinalPlantNode
from elbow_motor_program.testing import next_domain

CONFIG = Path(__file__).resolve().parents[1] / "config" / "elbow.yaml"


def digests_of_nodes(parameter_file):
    """(planner digest, plant digest) of the two nodes started with ``parameter_file``."""
    context = rclpy.context.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(parameter_file)], context=context,
               domain_id=next_domain())
    try:
        planner = MotorProgramNode(context=context)
        plant = SpinalPlantNode(context=context)
        try:
            return model_parameters_of(planner).digest(), plant.plant.params.digest()
        finally:
            planner.destroy_node()
            plant.destroy_node()
    finally:
        context.try_shutdown()


def test_the_model_parameters_are_in_one_shared_section_only():
    document = yaml.safe_load(CONFIG.read_text())
    shared = document["/**"]["ros__parameters"]
    assert set(PARAMETER_SPECS) <= set(shared)
    for node, section in document.items():
        if node != "/**":
            repeated = set(PARAMETER_SPECS) & set(section["ros__parameters"])
            assert not repeated, f"{node} repeats the shared model parameters {sorted(repeated)}"


def test_the_file_holds_the_documented_defaults():
    shared = yaml.safe_load(CONFIG.read_text())["/**"]["ros__parameters"]
    assert ModelParameters(**{name: shared[name] for name in PARAMETER_SPECS}) == ModelParameters()


@pytest.mark.parametrize("change", [{}, {"r_f": 1.2, "r_e": 1.2, "c_rest": 0.12}],
                         ids=["as shipped", "edited"])
def test_planner_plant_and_cli_read_the_same_model(tmp_path, change):
    document = yaml.safe_load(CONFIG.read_text())
    document["/**"]["ros__parameters"].update(change)
    parameter_file = tmp_path / "elbow.yaml"
    parameter_file.write_text(yaml.safe_dump(document))
    expected = ModelParameters(**change).digest()
    assert digests_of_nodes(parameter_file) == (expected, expected)
    # The CLI's plan reads the same file (its /** section, then motor_program's).
    result = subprocess.run(["elbow-motor-program", "plan", "--params-file", str(parameter_file),
                             "--no-plot", "--out", str(tmp_path / "out")],
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    program = json.loads((tmp_path / "out" / "program.json").read_text())
    assert ModelParameters(**program["parameters"]).digest() == expected


def test_the_parameter_files_and_readme_tables_agree_with_the_nodes_tables():
    """config/*.yaml and the README's parameter tables are generated from the nodes' tables
    (`elbow-motor-program config`): committed and generated must agree."""
    from elbow_motor_program.apps.cli import main
    root = Path(__file__).resolve().parents[1]
    assert main(["config", "--check", "--root", str(root)]) == 0, \
        "run `elbow-motor-program config` after changing a node's parameter table"
