"""Decoding recorded messages into plain Python values (no ROS)."""

import numpy as np

_PARAMETER_FIELDS = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value",
                     5: "byte_array_value", 6: "bool_array_value", 7: "integer_array_value",
                     8: "double_array_value", 9: "string_array_value"}



def parameter_value(value):
    """The Python value of a decoded rcl_interfaces/ParameterValue (None if not set)."""
    field = _PARAMETER_FIELDS.get(value.type)
    result = getattr(value, field) if field else None
    return result.tolist() if isinstance(result, np.ndarray) else result
