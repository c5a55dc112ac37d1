"""A program's planned movement at any instant, for controllers (ROS-free).

The planner's transcription defines the movement between its samples: RK4 of the model with the
controls (beta_dot, N) held on each interval. :func:`program_states` rebuilds the planned states
from the commands alone (what a message carries) by that same transcription, and
:func:`sample_states` continues it to any instant with sub-steps of at most
:data:`MAX_SUBSTEP` from the preceding sample. Accelerations come from the model
(``model.state_derivative`` at each point), never from differences of samples.

:func:`trajectory_points` gives what a ``trajectory_msgs/JointTrajectory`` carries: theta,
theta_dot, theta_ddot and the net joint torque I * theta_ddot (= muscle torque T of eq. (4)
minus the viscous torque B theta_dot) per point.
"""

from dataclasses import dataclass

import numpy as np

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.execution.commands import validate_commands

#: Longest RK4 sub-step when a program is continued between its samples [s].
MAX_SUBSTEP = 0.001
#: Largest number of points of one trajectory (spacing against duration).
MAX_POINTS = 100_000


@dataclass(frozen=True)
class TrajectoryPoints:
    """The planned movement at ``time`` [s from the program's start]; SI units.

    ``states`` is 6 x P in the planner's order (model.STATE_NAMES); ``effort`` = I theta_ddot
    [N*m], the net torque on the joint; ``muscle_torque`` = T of eq. (4) [N*m]."""

    time: np.ndarray
    states: np.ndarray
    theta_ddot: np.ndarray
    effort: np.ndarray
    muscle_torque: np.ndarray
    sigma: np.ndarray

    @property
    def theta(self):
        return self.states[0]

    @property
    def theta_dot(self):
        return self.states[1]

    @property
    def beta(self):
        return self.states[2]


def states_of(program):
    """6 x K planned states of a core ``MotorProgram`` (planner order)."""
    return np.vstack([program.theta, program.theta_dot, program.beta, program.a_f, program.a_e,
                      program.c])


def program_states(commands, params, theta0=None, initial_state=None):
    """6 x K planned states of a 3 x K program (rows t, beta, N): the planner's transcription
    (one RK4 step per interval, controls held) from ``initial_state`` (theta, theta_dot, beta,
    a_f, a_e, c: a program planned from a measured state), else from rest at ``theta0``
    (default beta[0])."""
    t, beta, n = validate_commands(commands)
    if initial_state is not None and len(initial_state):
        x = np.array(initial_state, dtype=float)
        if x.shape != (6,) or not np.isfinite(x).all():
            raise InvalidInputError(f"initial_state has {x.size} values; 6 finite values "
                                    "(theta, theta_dot, beta, a_f, a_e, c) or none are required")
    else:
        x = model.rest_state(float(beta[0]) if theta0 is None else float(theta0), params)
    states = np.empty((6, len(t)))
    states[:, 0] = x
    for k in range(len(t) - 1):
        h = t[k + 1] - t[k]
        u = np.array([(beta[k + 1] - beta[k]) / h, n[k]])
        x, _ = model.rk4_step(x, u, h, params)
        states[:, k + 1] = x
    return states


def controls(commands):
    """(beta_dot, N) on each of the K - 1 intervals of a 3 x K program."""
    t, beta, n = np.asarray(commands, dtype=float)
    return np.diff(beta) / np.diff(t), n[:-1]


def sample_states(commands, states, times, params):
    """6 x P planned states at ``times`` [s, within the program]: from the sample at or before
    each time, RK4 sub-steps of at most :data:`MAX_SUBSTEP` with that interval's controls."""
    t = np.asarray(commands, dtype=float)[0]
    beta_dot, n = controls(commands)
    times = np.asarray(times, dtype=float)
    if times.size and (times.min() < t[0] - 1e-12 or times.max() > t[-1] + 1e-9):
        raise InvalidInputError(
            f"times [{times.min():.6g}, {times.max():.6g}] s lie outside the program "
            f"[{t[0]:.6g}, {t[-1]:.6g}] s")
    out = np.empty((6, times.size))
    previous = (None, None, None)  # (interval, time, state) of the last time sampled
    for j, time in enumerate(times):
        k = min(max(int(np.searchsorted(t, time + 1e-9, side="right")) - 1, 0), len(t) - 2)
        if abs(time - t[k + 1]) < 1e-9:  # a sample: the planned state itself
            out[:, j] = states[:, k + 1]
            continue
        if previous[0] == k and previous[1] <= time:  # ascending times: go on from the last one
            x, remaining = previous[2], time - previous[1]
        else:
            x, remaining = states[:, k].astype(float), time - t[k]
        if remaining > 1e-12:
            steps = int(np.ceil(remaining / MAX_SUBSTEP - 1e-9))
            u = np.array([beta_dot[k], n[k]])
            for _ in range(steps):
                x, _ = model.rk4_step(x, u, remaining / steps, params)
        out[:, j] = x
        previous = (k, time, x)
    return out


def point_times(duration, spacing=None):
    """Point times from 0 to ``duration``: every ``spacing`` [s] and the end (None or 0: the
    caller uses the program's grid)."""
    spacing = check_range("spacing", spacing, 0.0, duration, unit="s", low_open=True)
    count = int(np.floor(duration / spacing + 1e-9)) + 1
    if count > MAX_POINTS:
        raise InvalidInputError(
            f"spacing = {spacing:g} s gives {count} points over {duration:g} s; at most "
            f"{MAX_POINTS} are allowed")
    times = np.arange(count) * spacing
    return times if duration - times[-1] < 1e-9 else np.append(times, duration)


def trajectory_points(commands, states, params, spacing=None):
    """The planned movement as trajectory points: on the program's grid (``spacing`` None or
    0) or every ``spacing`` seconds (and at the end). ``states`` are the planned states on the
    grid (:func:`states_of` or :func:`program_states`)."""
    commands = np.asarray(commands, dtype=float)
    t = commands[0]
    if spacing:
        times = point_times(t[-1] - t[0], spacing) + t[0]
        points = sample_states(commands, states, times, params)
    else:
        times, points = t.copy(), np.asarray(states, dtype=float)
    beta_dot, n = controls(commands)
    index = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    theta_ddot = np.array([
        model.state_derivative(points[:, j], np.array([beta_dot[k], n[k]]), params)[1]
        for j, k in enumerate(index)])
    stiffness_f, stiffness_e = model.muscle_stiffnesses(points[3], points[4], params)
    return TrajectoryPoints(
        time=times - t[0], states=points, theta_ddot=theta_ddot,
        effort=params.inertia * theta_ddot,
        muscle_torque=model.joint_torque(stiffness_f, stiffness_e, params),
        sigma=stiffness_f + stiffness_e)


def program_from_dict(data):
    """(commands 3 x K, states 6 x K, ModelParameters) of a program's ``to_dict()`` (the CLI's
    program.json); raises InvalidInputError naming a missing or malformed field."""
    from elbow_motor_program.core.model.parameters import ModelParameters
    if not isinstance(data, dict):
        raise InvalidInputError("program is not a JSON object (a program.json of 'plan' is "
                                "required)")
    missing = [key for key in ("t", "beta", "N", "theta", "theta_dot", "a_f", "a_e", "c",
                               "parameters") if key not in data]
    if missing:
        raise InvalidInputError(f"program lacks the field(s) {', '.join(missing)} (a program.json "
                                f"of 'plan' is required)")
    try:
        params = ModelParameters(**data["parameters"])
    except TypeError as error:
        raise InvalidInputError(f"program parameters are malformed: {error}") from None
    try:
        commands = np.array([data["t"], data["beta"], data["N"]], dtype=float)
        states = np.array([data[key] for key in model.STATE_NAMES], dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError("program arrays are not numeric arrays of one length") from None
    validate_commands(commands)
    if states.shape != (6, commands.shape[1]) or not np.isfinite(states).all():
        raise InvalidInputError(f"program states have shape {states.shape} or non-finite values; "
                                f"6 x {commands.shape[1]} finite values are required")
    return commands, states, params
