"""The layer rules of docs/architecture.md, enforced on the source (an AST scan, every import
statement, module-level or inside a function)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "elbow_motor_program"
ROOT = "elbow_motor_program"

#: layer -> the layers of this package it may import (itself always allowed).
ALLOWED = {
    "core": set(),
    "plotting": {"core"},
    "recording": {"core", "plotting"},
    "reproduction": {"core", "plotting"},
    "cluster": {"core"},  # work on Dask: the program-library build (format and look-up: core)
    "devices": {"core"},  # the stimulation-device bridge and its emulator (science_mode_4)
    "ros": {"core", "recording", "devices"},
    "apps": {"core", "cluster", "plotting", "recording", "reproduction", "ros", "devices"},
    "testing": {"core", "ros", "devices"},
    "": {"core"},  # the package's __init__ re-exports the planner API
}
#: Top-level packages that mean "ROS": forbidden in the ROS-free layers.
ROS_PACKAGES = {"rclpy", "std_msgs", "sensor_msgs", "diagnostic_msgs", "rcl_interfaces",
                "builtin_interfaces", "trajectory_msgs", "action_msgs", "ament_index_python",
                "std_srvs", "launch", "launch_ros", "unique_identifier_msgs",
                "elbow_motor_program_interfaces"}
ROS_FREE = {"core", "cluster", "recording", "reproduction", "plotting", "devices"}
#: The core's rooms, in floor order: a room may import the rooms before it (and the top
#: modules names, arrays, errors, which import no room).
CORE_ROOMS = ("model", "planning", "execution", "outputs")
#: Exceptions to ROS_FREE, each with its reason.
ROS_FREE_EXCEPTIONS = {
    # Locating the installed message definitions for a bag's schema records (a file look-up in
    # the ament index, not ROS communication); imported lazily inside the function.
    ("recording.bag.definitions", "ament_index_python"),
}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE).with_suffix("")
        parts = [p for p in relative.parts if p != "__init__"]
        yield ".".join(parts), path


def _layer(module):
    first = module.split(".")[0] if module else ""
    return first if first in ALLOWED else ""


def _imports(module, path):
    """(imported module, line) for every import in ``path``, relative imports resolved."""
    tree = ast.parse(path.read_text(), str(path))
    package = module.split(".")[:-1] if path.name != "__init__.py" else module.split(".")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1] if node.level > 1 else package
                name = ".".join([ROOT, *base, *(node.module.split(".") if node.module else [])])
            else:
                name = node.module
            yield name, node.lineno
            for alias in node.names:  # "from elbow_motor_program.core.model import dynamics as model"
                yield f"{name}.{alias.name}", node.lineno


MODULES = dict(_modules())


def _room(module):
    """The floor of a core module: -1 for the top modules, else its room's index."""
    parts = module.split(".")
    return CORE_ROOMS.index(parts[1]) if len(parts) > 2 and parts[1] in CORE_ROOMS else -1


def violations(module, path):
    """Sentences naming each import of ``path`` (module ``module``) that breaks the rules."""
    layer, found = _layer(module), []
    for name, line in _imports(module, path):
        top = name.split(".")[0]
        if top == ROOT:
            inner = name[len(ROOT) + 1:]
            target = _layer(inner) if inner.split(".")[0] in ALLOWED else None
            if target is not None and target != layer and target not in ALLOWED[layer]:
                found.append(f"line {line}: {layer or 'package root'} imports {name}")
            elif layer == target == "core" and module.split(".")[1:2] != ["__init__"]:
                parts = inner.split(".")
                target_room = CORE_ROOMS.index(parts[1]) if len(parts) > 1 and \
                    parts[1] in CORE_ROOMS else -1
                if target_room > _room(module):
                    found.append(f"line {line}: {module} (floor {_room(module)}) imports {name}, "
                                 f"a room above it")
        elif top in ROS_PACKAGES and layer in ROS_FREE and (module, top) not in ROS_FREE_EXCEPTIONS:
            found.append(f"line {line}: ROS-free layer {layer} imports {name}")
    return found


@pytest.mark.parametrize("module", sorted(MODULES))
def test_layer_imports_follow_the_rules(module):
    found = violations(module, MODULES[module])
    assert not found, f"{module}: " + "; ".join(found)


def test_no_import_cycles_between_modules():
    graph = {module: set() for module in MODULES}
    for module, path in MODULES.items():
        for name, _ in _imports(module, path):
            inner = name[len(ROOT) + 1:] if name.startswith(ROOT + ".") else None
            if inner in MODULES and inner != module and MODULES[inner].name != "__init__.py":
                graph[module].add(inner)
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for child in sorted(graph[node]):
            if state.get(child) == "open":
                cycles.append(" -> ".join(stack[stack.index(child):] + [child]))
            elif child not in state:
                visit(child, stack + [child])
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, "import cycles: " + "; ".join(cycles)


def test_the_scan_sees_a_violation(tmp_path):
    """The checker itself: a core module importing rclpy, ros or apps is reported, lazily too."""
    bad = tmp_path / "bad.py"
    bad.write_text("import rclpy\nfrom elbow_motor_program.ros import main\n\n\n"
                   "def f():\n    from elbow_motor_program.apps.cli import main\n")
    found = violations("core.bad", bad)
    assert {sentence.split(":")[0] for sentence in found} == {"line 1", "line 2", "line 6"}
    assert violations("apps.bad", bad) == []


def test_the_scan_sees_a_room_imported_from_below(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from elbow_motor_program.core.execution.plant import PlantSimulator\n"
                   "from elbow_motor_program.core.model import dynamics\n")
    found = violations("core.planning.bad", bad)
    assert {sentence.split(":")[0] for sentence in found} == {"line 1"}
    assert violations("core.outputs.bad", bad) == []


def test_every_subpackage_states_its_rules():
    for sub in ("core", *(f"core/{room}" for room in CORE_ROOMS), "cluster", "recording", "ros",
                "reproduction", "apps", "devices"):
        doc = ast.get_docstring(ast.parse((PACKAGE / sub / "__init__.py").read_text()))
        assert doc and "May import" in doc, f"{sub}/__init__.py must say what it may import"
