"""numpy arrays -> row-major std_msgs/Float64MultiArray messages (reading: core.arrays)."""

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension



def matrix_to_multiarray(matrix, labels=("signal", "sample")):
    """A row-major Float64MultiArray of a 2-D array, dims and strides as std_msgs defines them."""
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
