"""ROS parameter declarations for the model parameters, taken from PARAMETER_SPECS."""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters


def float_descriptor(description, unit, low, high):
    """A descriptor with the unit in the description and a floating-point range."""
    return ParameterDescriptor(
        description=f"{description} [{unit}]",
        floating_point_range=[FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)])


def integer_descriptor(description, low, high):
    return ParameterDescriptor(
        description=description,
        integer_range=[IntegerRange(from_value=int(low), to_value=int(high), step=1)])


def declare_model_parameters(node, defaults=ModelParameters()):
    """Declare every model parameter on ``node`` with its unit, range and source."""
    for name, spec in PARAMETER_SPECS.items():
        node.declare_parameter(name, float(getattr(defaults, name)), float_descriptor(
            f"{spec.description} ({spec.source})", spec.unit, spec.low, spec.high))


def model_parameters_from(values):
    """ModelParameters from a {name: value} mapping of (at least) every model parameter."""
    return ModelParameters(**{name: values[name] for name in PARAMETER_SPECS})


def model_parameters_of(node, changes=None):
    """The node's ModelParameters, with pending ``changes`` ({name: value}) applied."""
    values = {name: node.get_parameter(name).value for name in PARAMETER_SPECS}
    values.update(changes or {})
    return model_parameters_from(values)


def check_model_parameter_change(node, changes):
    """Reason why ``changes`` ({name: value}) make an invalid ModelParameters, or None."""
    try:
        model_parameters_of(node, changes)
    except InvalidInputError as error:
        return str(error)
    return None
