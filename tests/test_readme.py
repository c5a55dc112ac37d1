"""The README against what the commands print: its example test is tests/test_user_example.py
verbatim, and the README's own `plan` command reproduces the numbers the README quotes."""

import json
import math
import re
import shlex
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def quoted(pattern):
    """The groups of the one place in the README that matches ``pattern``."""
    found = re.findall(pattern, README, re.DOTALL)
    assert len(found) == 1, f"the README should quote {pattern!r} once, found {len(found)}"
    return found[0]


def test_the_example_test_is_the_shipped_file_verbatim():
    example = (REPO / "tests" / "test_user_example.py").read_text()
    assert f"```python\n{example}```" in README


@pytest.fixture(scope="module")
def plan_command():
    """The README's `elbow-motor-program plan ...` command line (Command line section)."""
    (line,) = re.findall(r"^elbow-motor-program plan [^\n]*--out DIR$", README, re.MULTILINE)
    return shlex.split(line)


def run_plan(command, out, *extra):
    result = subprocess.run([*command[:-1], str(out), *extra], capture_output=True, text=True,
                            timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    return json.loads((out / "program.json").read_text())


def test_the_quoted_grid_convergence_and_iterations(plan_command, tmp_path):
    costs = quoted(r"J converges as the grid is refined \(Fig\. 2 movement, 0\.25 s\): "
                   r"([\d.]+) \(50 intervals\),\s+([\d.]+) \(100\), ([\d.]+) \(200\)")
    (iterations,) = [quoted(r"\((\d+) instead of \d+ iterations on Fig\. 2\)")]
    assert "--duration 0.25" in " ".join(plan_command)
    as_quoted = run_plan(plan_command, tmp_path / "readme")  # exactly the README's command
    assert f"{as_quoted['cost']:.2f}" == costs[1]
    assert as_quoted["solver"]["iterations"] == int(iterations)
    for intervals, cost in (("50", costs[0]), ("200", costs[2])):
        program = run_plan(plan_command, tmp_path / intervals, "--intervals", intervals, "--no-plot")
        assert f"{program['cost']:.2f}" == cost, f"{intervals} intervals"


def test_the_service_call_example_is_the_fig_2_movement():
    p0, pf = quoted(r'"\{p0: ([\d.]+), pf: ([\d.]+), p_h: 1\.0, duration: 0\.25, execute: true\}"')
    assert (p0, pf) == (f"{math.radians(80):.3f}", f"{math.radians(116):.3f}")
