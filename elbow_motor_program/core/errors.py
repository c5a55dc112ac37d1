"""The package's exception hierarchy: one root, messages that name the value and the reason."""


class ElbowMotorProgramError(Exception):
    """Root of every error raised by elbow_motor_program."""


class InvalidInputError(ElbowMotorProgramError, ValueError):
    """A request, parameter or message value is outside its allowed range."""


class LogError(ElbowMotorProgramError):
    """A bag cannot be written or read."""


def check_range(name, value, low, high, *, unit="", low_open=False, high_open=False):
    """Return ``float(value)`` if it lies in the interval, else raise :class:`InvalidInputError`.

    The message names the value and the allowed range, e.g.
    ``p_h = 1.5 is outside the allowed range (0, 1]``.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} = {value!r} is not a number") from None
    if number != number or number in (float("inf"), float("-inf")):
        raise InvalidInputError(f"{name} = {number} is not a finite number")
    below = number <= low if low_open else number < low
    above = number >= high if high_open else number > high
    if below or above:
        suffix = f" {unit}" if unit else ""
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise InvalidInputError(
            f"{name} = {number:g}{suffix} is outside the allowed range {interval}{suffix}")
    return number
