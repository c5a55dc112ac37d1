"""One declarative parameter table per node (in the manner of generate_parameter_library): name,
type (from the default), default, unit, range or choices, description, read-only. From it come
the ROS descriptors, the validation at start and on every change, the README's parameter
tables and the defaults in ``config/*.yaml`` (``elbow-motor-program config``; a test checks that
the committed files agree).

At start (:meth:`Schema.declare`) the node's overrides (``-p``, ``--params-file``) are read
first: an integer given for a float is taken as the float (``theta_max: 160`` in a YAML file is
not a type error), a key the node does not have is refused with the nearest known name, a value
out of range is refused with a sentence naming it and the range. The model parameters come from
the one table of the model (:data:`~elbow_motor_program.core.model.parameters.PARAMETER_SPECS`,
defaults from :class:`~elbow_motor_program.core.model.parameters.ModelParameters`).
"""

from dataclasses import dataclass, field
import difflib

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.parameter import Parameter as RosParameter

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters

#: Overrides every node has besides its own parameters.
STANDARD = ("use_sim_time", "start_type_description_service")
#: Where the chain's nodes keep their tables (module: attribute): a parameter file's ``/**``
#: section reaches every node, so a key another node of the chain has is that node's, not a
#: typo; a key no node has is refused.
NODE_TABLES = (("elbow_motor_program.ros.motor_program_node", "SCHEMA"),
               ("elbow_motor_program.ros.spinal_plant_node", "SCHEMA"),
               ("elbow_motor_program.ros.recorder_node", "SCHEMA"),
               ("elbow_motor_program.ros.fes_stimulation_node", "SCHEMA"),
               ("elbow_motor_program.ros.fes_device_node", "SCHEMA"))


def chain_parameter_names():
    """Every parameter name of the chain's nodes (their tables, imported on demand)."""
    import importlib
    found = set(PARAMETER_SPECS)
    for module, attribute in NODE_TABLES:
        found |= set(getattr(importlib.import_module(module), attribute).by_name)
    return found


@dataclass(frozen=True)
class Entry:
    """One parameter. ``choices``: the allowed strings; ``low``, ``high``: the range of a
    number; ``unit`` in the description."""

    name: str
    default: object
    description: str
    unit: str = ""
    low: float = None
    high: float = None
    read_only: bool = False
    choices: tuple = None
    group: str = ""

    @property
    def kind(self):
        return type(self.default)

    def descriptor(self):
        unit = f" [{self.unit}]" if self.unit else ""
        choices = f" (one of {', '.join(self.choices)})" if self.choices else ""
        descriptor = ParameterDescriptor(description=f"{self.description}{unit}{choices}",
                                         read_only=self.read_only)
        if self.choices:
            descriptor.additional_constraints = "one of: " + ", ".join(self.choices)
        if self.kind is float and self.low is not None:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(self.low), to_value=float(self.high), step=0.0)]
        elif self.kind is int and not isinstance(self.default, bool) and self.low is not None:
            descriptor.integer_range = [IntegerRange(from_value=int(self.low),
                                                     to_value=int(self.high), step=1)]
        return descriptor

    def check(self, value):
        """``value`` as this parameter's type; InvalidInputError with a sentence otherwise."""
        kind = self.kind
        if kind is bool:
            if not isinstance(value, bool):
                raise InvalidInputError(f"{self.name} = {value!r} is not true or false")
            return value
        if kind is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise InvalidInputError(f"{self.name} = {value!r} is not a list of strings")
            return list(value)
        if kind is str:
            if not isinstance(value, str):
                raise InvalidInputError(f"{self.name} = {value!r} is not a string")
            if self.choices and value not in self.choices:
                raise InvalidInputError(f"{self.name} = {value!r} is not one of "
                                        f"{', '.join(repr(c) for c in self.choices)}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InvalidInputError(f"{self.name} = {value!r} is not a number")
        if kind is int and int(value) != value:
            raise InvalidInputError(f"{self.name} = {value!r} is not a whole number")
        if self.low is not None:
            check_range(self.name, value, self.low, self.high, unit=self.unit)
        return kind(value)


def model_entries(defaults=ModelParameters()):
    """The model parameters' entries (the model's one table, its defaults)."""
    return [Entry(name, float(getattr(defaults, name)), f"{spec.description} ({spec.source})",
                  spec.unit, spec.low, spec.high, group="model") for name, spec in PARAMETER_SPECS.items()]


@dataclass
class Schema:
    """A node's parameters: ``entries`` in declaration order; ``open_prefixes``: overrides
    under these prefixes are the node's own to check (e.g. ``calibration.``)."""

    node: str
    entries: list
    open_prefixes: tuple = field(default_factory=tuple)

    def __post_init__(self):
        self.by_name = {entry.name: entry for entry in self.entries}

    def declare(self, node):
        """Declare every entry on ``node``; returns {name: value}. Raises InvalidInputError
        (one sentence) for an unknown override, a wrong type or a value out of range."""
        overrides = getattr(node, "_parameter_overrides", {})
        unknown = [name for name in overrides if name not in self.by_name
                   and name not in STANDARD and not name.startswith("qos_overrides.")
                   and not name.startswith(self.open_prefixes or ("\0",))]
        if unknown:
            known = chain_parameter_names()
            unknown = [name for name in unknown if name not in known]
        if unknown:
            name = sorted(unknown)[0]
            near = difflib.get_close_matches(name, self.by_name, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise InvalidInputError(f"{self.node} has no parameter {name!r}{hint} (its parameters: "
                                    f"ros2 param list, or the README's table)")
        values = {}
        for entry in self.entries:
            given = overrides.get(entry.name)
            if given is not None:
                value = entry.check(given.value)
                if entry.kind is not list and (value != given.value
                                               or type(value) is not type(given.value)):
                    overrides[entry.name] = RosParameter(entry.name, value=value)
            values[entry.name] = node.declare_parameter(entry.name, entry.default,
                                                        entry.descriptor()).value
        return values

    def validate(self, parameters):
        """An on-set callback's result for ``parameters`` (rclpy Parameters)."""
        for parameter in parameters:
            entry = self.by_name.get(parameter.name)
            if entry is None:
                continue
            try:
                entry.check(parameter.value)
            except InvalidInputError as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def markdown(self):
        """The README's table of these parameters."""
        rows = ["| parameter | default | unit | range | read-only | what |", "|---|---|---|---|---|---|"]
        for entry in self.entries:
            if entry.group == "model":
                continue
            span = (", ".join(entry.choices) if entry.choices else
                    f"[{entry.low:g}, {entry.high:g}]" if entry.low is not None else "")
            rows.append(f"| `{entry.name}` | `{entry.default!r}` | {entry.unit or '-'} | {span} | "
                        f"{'yes' if entry.read_only else ''} | {entry.description} |")
        return "\n".join(rows)

    def yaml_defaults(self, include_model=False):
        """{name: default} of the node's own parameters (and the model's with ``include_model``)."""
        return {entry.name: entry.default for entry in self.entries
                if include_model or entry.group != "model"}


def _yaml_value(value):
    import json
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # quoted: 'off' must stay a string
    if isinstance(value, list):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    return repr(value)


def _yaml_lines(entries, indent="    "):
    lines = []
    for entry in entries:
        unit = f" [{entry.unit}]" if entry.unit else ""
        notes = (" (read-only)" if entry.read_only else "")
        lines.append(f"{indent}{entry.name}: {_yaml_value(entry.default)}  # "
                     f"{entry.description}{unit}{notes}")
    return lines


GENERATED = ("# Generated by `elbow-motor-program config` from the nodes' parameter tables (edit the "
             "tables,\n# not this file; tests/test_parameter_file.py checks that they agree). "
             "SI units.\n")


def node_file(schema, executable):
    """The text of ``config/<node>.yaml``: every parameter of the node with its default."""
    return (GENERATED + f"#   ros2 run elbow_motor_program {executable} --ros-args --params-file "
            f"config/{schema.node}.yaml\n{schema.node}:\n  ros__parameters:\n"
            + "\n".join(_yaml_lines(schema.entries)) + "\n")


def chain_file(schemas):
    """The text of ``config/elbow.yaml``: the model parameters and the joint name once, under
    ``/**`` (every node reads them: the planner plans with the model the plant simulates), then
    each node's own parameters."""
    shared = [e for e in schemas[0].entries if e.group == "model" or e.name == "joint_name"]
    text = (GENERATED + "# One file for the whole chain: the model parameters that the planner "
            "and the plant must share\n# live once, under /**. Pass it to every node "
            "(--ros-args --params-file config/elbow.yaml).\n/**:\n  ros__parameters:\n"
            + "\n".join(_yaml_lines(shared)) + "\n")
    for schema in schemas:
        own = [e for e in schema.entries if e.group != "model" and e.name != "joint_name"]
        text += f"\n{schema.node}:\n  ros__parameters:\n" + "\n".join(_yaml_lines(own)) + "\n"
    return text
