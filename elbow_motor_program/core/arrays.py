"""2-D arrays in the row-major std_msgs/Float64MultiArray layout, read without ROS.

Works on any object with ``data`` and ``layout`` (a live message or one decoded from a bag), so
the recording tools and the nodes share it; building such a message is the ROS layer's job
(:func:`elbow_motor_program.ros.conversions.matrix_to_multiarray`).
"""

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError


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


def program_commands(message):
    """The 3 x K command array (rows t, beta, N) of a MotorProgram message (live or decoded from
    a bag); raises InvalidInputError unless t, beta and n have one common length."""
    lengths = {len(message.t), len(message.beta), len(message.n)}
    if len(lengths) != 1:
        raise InvalidInputError(
            f"program arrays differ in length (t {len(message.t)}, beta {len(message.beta)}, "
            f"n {len(message.n)}); one length is required")
    return np.vstack([np.asarray(message.t, dtype=float), np.asarray(message.beta, dtype=float),
                      np.asarray(message.n, dtype=float)])


def program_states(message):
    """The 6 x K planned states (theta, theta_dot, beta, a_f, a_e, c) a MotorProgram message
    carries (live or decoded from a bag); raises InvalidInputError unless every state array has
    the commands' length and finite values."""
    count = len(message.t)
    rows = [np.asarray(getattr(message, name), dtype=float)
            for name in ("theta", "theta_dot", "beta", "a_f", "a_e", "c")]
    short = [name for name, row in zip(("theta", "theta_dot", "beta", "a_f", "a_e", "c"), rows)
             if row.size != count]
    if short:
        raise InvalidInputError(
            f"program carries no full planned state ({', '.join(short)} "
            f"{'has' if len(short) == 1 else 'have'} not the {count} samples of t); a program "
            "for execution carries theta, theta_dot, beta, a_f, a_e and c at every sample")
    states = np.vstack(rows)
    if not np.isfinite(states).all():
        raise InvalidInputError("program's planned state holds non-finite values")
    return states


def stamp_seconds(stamp):
    """A builtin_interfaces/Time (live or decoded) as seconds."""
    return stamp.sec + stamp.nanosec * 1e-9
