"""The ``elbow-motor-program plan`` command: files, keys, units, exit codes."""

import json
import math

import pytest

from elbow_motor_program.apps.cli import main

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
    assert "p_h = 1.5 is outside the allowed range (0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "program.json").exists()


def test_failed_plan_exits_1_and_still_writes_the_explanation(tmp_path):
    assert main(["plan", "--ph", "0.2", "--duration", "0.12", "--out", str(tmp_path), "--no-plot"]) == 1
    data = json.loads((tmp_path / "program.json").read_text())
    assert not data["success"] and "IPOPT ended with" in data["message"]
