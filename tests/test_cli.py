"""The ``elbow-motor-program plan`` command: files, keys, units, parameters, messages, exit codes."""

import json
import math
from pathlib import Path

import pytest

from elbow_motor_program.apps.cli import main
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.ocp import MotorProgramPlanner
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.plotting import program_figure

KEYS = {"t", "beta", "N", "theta", "theta_dot", "u_f", "u_e", "K_f", "K_e", "sigma", "torque", "c",
        "cost", "success", "message", "inputs", "parameters", "solver", "verification"}


def test_plan_writes_json_and_figure(tmp_path, capsys):
    assert main(["plan", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "program.json").read_text())
    assert KEYS <= set(data)
    assert len({len(data[name]) for name in ("t", "beta", "N", "theta", "sigma", "c")}) == 1
    assert data["inputs"] == {"p0": math.radians(80), "pf": math.radians(116), "p_h": 1.0,
                              "duration": 0.25, "coactivation_ends": "rest"}
    assert data["success"] and data["solver"]["status"] == "Solve_Succeeded"
    assert data["verification"]["final_error_deg"] < 0.1
    assert data["theta"][-1] == pytest.approx(math.radians(116), abs=1e-6)
    assert (tmp_path / "program.png").stat().st_size > 10_000
    assert "Planned 80.0 deg -> 116.0 deg" in capsys.readouterr().out


def test_plan_extension_in_degrees(tmp_path):
    assert main(["plan", "--p0", "100", "--pf", "60", "--ph", "0.5", "--duration", "0.4",
                 "--out", str(tmp_path), "--no-plot"]) == 0
    data = json.loads((tmp_path / "program.json").read_text())
    assert data["theta"][-1] < data["theta"][0]
    assert max(data["N"]) <= 0.5 + 1e-7


def test_bad_input_exits_2_with_the_reason(tmp_path, capsys):
    assert main(["plan", "--ph", "1.5", "--out", str(tmp_path)]) == 2
    assert "--ph = 1.5 is outside the allowed range (0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "program.json").exists()


def test_failed_plan_exits_1_and_still_writes_the_explanation(tmp_path):
    assert main(["plan", "--ph", "0.2", "--duration", "0.12", "--out", str(tmp_path), "--no-plot"]) == 1
    data = json.loads((tmp_path / "program.json").read_text())
    assert not data["success"] and "IPOPT ended with" in data["message"]


# --- model parameters from the command line ---------------------------------------------------

def _strict_json(text):
    """json.loads that refuses NaN and Infinity, as strict parsers (JavaScript, jq) do."""
    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")
    return json.loads(text, parse_constant=refuse)


def _write(path, text):
    path.write_text(text)
    return str(path)


def test_parameters_from_file_param_and_flag_in_that_order(tmp_path, capsys):
    params_file = _write(tmp_path / "params.yaml", (
        "/**:\n  ros__parameters:\n    kappa_f: 280.0\n    inertia: 0.09\n"
        "motor_program:\n  ros__parameters:\n    inertia: 0.11\n    r_f: 3.0\n    intervals: 40\n"
        "    tolerance: 1.0e-06\n    warm_start: false\n"))
    out = tmp_path / "out"
    assert main(["plan", "--params-file", params_file, "--param", "kappa_f=300",
                 "--param", "r_e=2", "--ri-gain", "1.5", "--out", str(out), "--no-plot"]) == 0
    data = _strict_json((out / "program.json").read_text())
    assert data["parameters"]["kappa_f"] == 300.0        # --param over the file
    assert data["parameters"]["inertia"] == 0.11         # the node's section over /**
    assert data["parameters"]["r_f"] == data["parameters"]["r_e"] == 1.5  # --ri-gain over all
    assert data["intervals"] == 40 and len(data["t"]) == 41
    assert data["parameter_sources"] == {
        "kappa_f": "--param kappa_f=300", "inertia": f"--params-file {params_file}",
        "r_f": "--ri-gain 1.5", "r_e": "--ri-gain 1.5"}
    err = capsys.readouterr().err
    assert "ignored tolerance = 1e-06" in err and "warm_start" not in err  # false is what we do


def test_the_nodes_own_parameter_file_plans_the_defaults(tmp_path, capsys):
    config = Path(__file__).resolve().parents[1] / "config" / "motor_program.yaml"
    assert main(["plan", "--params-file", str(config), "--out", str(tmp_path), "--no-plot"]) == 0
    data = _strict_json((tmp_path / "program.json").read_text())
    assert data["parameters"] == ModelParameters().as_dict() and data["parameter_sources"] == {}
    assert capsys.readouterr().err == ""  # its solver settings are the defaults: nothing ignored


@pytest.mark.parametrize("argv, text", [
    (["--param", "kappa_f=-1"],
     "--param kappa_f=-1: kappa_f = -1 N*m/rad is outside the allowed range [1, 5000] N*m/rad"),
    (["--param", "tau_n=fast"], "--param tau_n=fast: tau_n = 'fast' is not a number"),
    (["--param", "theta_min=2.9"], "--param theta_min=2.9: theta_min = 2.9 rad must be below"),
    (["--ri-gain", "100"], "--ri-gain = 100 1/rad is outside the allowed range [0.05, 20] 1/rad"),
    (["--ph", "1.5"], "--ph = 1.5 is outside the allowed range (0, 1]"),
    (["--p0", "170"], "--p0 = 170 deg is outside the joint range [0, 160] deg"),
    (["--pf", "-5"], "--pf = -5 deg is outside the joint range [0, 160] deg"),
    (["--duration", "0"], ("--duration = 0 s is outside the allowed range (0, 10] s; give the "
                           "movement window in seconds, or 'auto'")),
    (["--intervals", "5"], "--intervals = 5 is outside the allowed range [10, 2000]"),
])
def test_bad_values_are_refused_naming_the_flag(tmp_path, capsys, argv, text):
    assert main(["plan", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, text", [
    (["--param", "kapa_f=1"], ("argument --param: 'kapa_f' is not a model parameter; the model "
                               "parameters are m_f, m_e, tau_f")),
    (["--param", "kappa_f"], "argument --param: expected NAME=VALUE, got 'kappa_f'"),
])
def test_malformed_param_is_an_argparse_error(capsys, argv, text):
    with pytest.raises(SystemExit) as exit:
        main(["plan", *argv])
    assert exit.value.code == 2 and text in capsys.readouterr().err


@pytest.mark.parametrize("content, text", [
    (None, "cannot read it: No such file or directory"),
    ("motor_program:\n  ros__parameters:\n    m_f: [0.3\n", "not a ROS 2 parameter file"),
    ("planner:\n  ros__parameters:\n    m_f: 0.3\n", "no parameters for 'motor_program'"),
    ("motor_program:\n  m_f: 0.3\n", "Cannot have a value before ros__parameters"),
    ("/**:\n  ros__parameters:\n    kapa_f: 250\n",
     "motor_program has no parameter 'kapa_f'; did you mean 'kappa_f'?"),
    ("/**:\n  ros__parameters:\n    m_f: true\n", "m_f = True is not a number"),
    ("/**:\n  ros__parameters:\n    m_f: 5.0\n", "m_f = 5 rad is outside the allowed range [0.01, 2] rad"),
    ("/**:\n  ros__parameters:\n    intervals: 3\n", ": intervals = 3 is outside the allowed range"),
])
def test_bad_params_file_is_one_sentence_naming_it(tmp_path, capsys, content, text):
    path = tmp_path / "params.yaml"
    if content is not None:
        path.write_text(content)
    assert main(["plan", "--params-file", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"--params-file {path}" in err and text in err and err.count("\n") == 1


# --- output and exit status --------------------------------------------------------------------

def test_out_pointing_at_a_file_is_refused_before_solving(tmp_path, capsys):
    existing = tmp_path / "program.json"
    existing.write_text("keep me")
    for out in (existing, existing / "below"):
        assert main(["plan", "--out", str(out)]) == 2
        captured = capsys.readouterr()
        assert captured.out == ""  # no solve reported
        assert f"--out {out}: {existing} is an existing file, not a folder" in captured.err
    assert existing.read_text() == "keep me"


def test_infeasible_auto_duration_exits_1_not_2(tmp_path, capsys):
    """c_rest = 0.05 with inertia = 0.2 makes the scaling reference infeasible (core.scaling)."""
    assert main(["plan", "--duration", "auto", "--param", "inertia=0.2", "--param", "c_rest=0.05",
                 "--no-plot", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "no program could be planned with --duration auto" in err
    assert "(duration = 0)" not in err


def test_a_failed_plan_is_strict_json_with_null_and_a_marked_figure(tmp_path):
    assert main(["plan", "--ph", "0.2", "--duration", "0.12", "--intervals", "40",
                 "--out", str(tmp_path)]) == 1
    text = (tmp_path / "program.json").read_text()
    data = _strict_json(text)
    assert not data["success"]
    assert data["verification"]["final_error_deg"] is None
    assert (tmp_path / "program.png").stat().st_size > 10_000


def test_failed_program_figure_is_marked_and_dashed():
    planner = MotorProgramPlanner(40)
    failed = planner.plan(MovementRequest(math.radians(80), math.radians(116), 0.2, 0.12))
    good = planner.plan(MovementRequest(math.radians(80), math.radians(116), 1.0, 0.25))
    assert not failed.success and good.success
    figure = program_figure(failed)
    title = figure._suptitle
    assert title.get_text().startswith("FAILED: IPOPT ended with Infeasible_Problem_Detected")
    assert title.get_color() == "red"
    assert all(line.get_linestyle() != "-" for axis in figure.axes for line in axis.lines)
    ok = program_figure(good)
    assert ok._suptitle.get_color() != "red" and "FAILED" not in ok._suptitle.get_text()
    assert "J = " in ok._suptitle.get_text() and "N·m·rad/s" in ok._suptitle.get_text()
    assert json.dumps(failed.to_dict(), allow_nan=False)  # nothing non-finite left


def test_the_params_file_reader_knows_the_node_from_its_table(tmp_path, capsys):
    """A --params-file written for the motor_program node plans: its parameters are the node's
    table (SCHEMA), read as the node reads them (an integer for a float is the float); what the
    CLI has no option for is reported as ignored where it differs from the node's default."""
    params_file = _write(tmp_path / "params.yaml", (
        "motor_program:\n  ros__parameters:\n    theta_max: 3\n    execute_lead: 0.2\n"
        "    library: ''\n"))
    assert main(["plan", "--params-file", params_file, "--out", str(tmp_path / "o"),
                 "--no-plot"]) == 0
    data = _strict_json((tmp_path / "o" / "program.json").read_text())
    assert data["parameters"]["theta_max"] == 3.0
    err = capsys.readouterr().err
    assert "ignored execute_lead = 0.2" in err and "library" not in err
