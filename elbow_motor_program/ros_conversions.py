"""numpy arrays <-> the row-major std_msgs/Float64MultiArray layout of programs and predictions.

Reading works on any object with ``data`` and ``layout`` (a decoded bag message too), so the
core's replay and export tools use it without ROS; std_msgs is imported only to build a message.
"""

import numpy as np

from .errors import InvalidInputError


def matrix_to_multiarray(matrix, labels=("signal", "sample")):
    """A row-major Float64MultiArray of a 2-D array, dims and strides as std_msgs defines them."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    matrix = np.ascontiguousarray(matrix, dtype=float)
    rows, columns = matrix.shape
    message = Float64MultiArray()
    message.layout.dim = [
        MultiArrayDimension(label=labels[0], size=rows, stride=rows * columns),
        MultiArrayDimension(label=labels[1], size=columns, stride=columns),
    ]
    message.layout.data_offset = 0
    message.data = matrix.ravel().tolist()
    return message


def multiarray_to_matrix(message, rows=None):
    """The 2-D array of a row-major Float64MultiArray; raises InvalidInputError if the layout
    does not match the data (or, with ``rows``, if the row count differs)."""
    data = np.asarray(message.data, dtype=float)
    dims = message.layout.dim
    if len(dims) != 2:
        raise InvalidInputError(
            f"layout has {len(dims)} dimensions; a 2-D array (rows x samples) is required")
    n_rows, n_columns = int(dims[0].size), int(dims[1].size)
    offset = int(message.layout.data_offset)
    if n_rows * n_columns + offset != data.size:
        raise InvalidInputError(
            f"layout says {n_rows} x {n_columns} (+{offset} offset) but data has {data.size} values")
    if rows is not None and n_rows != rows:
        raise InvalidInputError(f"array has {n_rows} rows; {rows} are required")
    return data[offset:].reshape(n_rows, n_columns)
