"""The pulse schedule of a program: the drives u_f, u_e each pulse must realise, and the channel
values through the inverse recruitment curves.

Pulse k is sent at t_k = k / frequency from the program's start and its drive holds for its period
[t_k, t_k+1). Two designs (``design``, :data:`DRIVE_DESIGNS`):

* ``"matched"`` (default): the period means below, corrected by least squares so that the
  model's stimulated muscles (eqs. (3)-(5), (8) with the drives held per period, as the plant
  with ``muscles = stimulated`` integrates them) follow the planned theta(t) and theta_dot(t)
  through the movement and :data:`DESIGN_LOOKAHEAD` of the final posture; each drive stays
  within [0, 1] and near its period mean (:data:`DESIGN_WEIGHT`). The Jacobian of the movement
  with respect to the drives is CasADi's exact one (automatic differentiation of the RK4
  sub-steps), one Gauss-Newton step per block of :data:`DESIGN_BLOCK` pulses.
* ``"period_mean"``: the mean drive over the period (a sample at the pulse instant would lag the
  plan by half a period; an activation-matched, exponentially weighted mean tracked worse).

After the end the final posture's drives hold (the model's hold: co-contraction c_rest).
"""

import math
import threading
from dataclasses import dataclass, field

import casadi
import numpy as np
from scipy.optimize import lsq_linear

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.outputs.stimulation.calibration import MUSCLES, Calibration
from elbow_motor_program.core.outputs.trajectory import sample_states

#: Midpoints per pulse period for the period-mean drive.
MEAN_POINTS = 5
#: The drive designs of :func:`stimulation_schedule` (see the module docstring).
DRIVE_DESIGNS = ("matched", "period_mean")
#: The matched design: RK4 sub-steps per pulse period; the cost of a drive's departure from its
#: period mean against the movement error [rad per unit drive; 0.1: a drive 0.01 off its mean
#: weighs as much as a 0.001 rad error at one sub-step, chosen so that drives stay within about
#: 0.04 of the means]; the weight of the velocity error [s]; pulses designed together (cost and
#: memory grow with their square); the look-ahead past them and past the end [s].
DESIGN_SUBSTEPS = 5
DESIGN_WEIGHT = 0.1
DESIGN_VELOCITY_WEIGHT = 0.02
DESIGN_BLOCK = 40
DESIGN_LOOKAHEAD = 0.3


# -- the pulse schedule of a program -----------------------------------------------------------
@dataclass(frozen=True)
class StimulationSchedule:
    """Pulses of a program: ``time`` [s from its start] (k / frequency), ``drives`` 2 x P
    (u_f, u_e per pulse, as ``design`` chose them), ``values`` C x P (q per channel, calibration
    order), ``hold`` (q per channel of the final posture, sent for hold_after_end), ``design``
    (one of :data:`DRIVE_DESIGNS`), ``final_theta`` (the planned final angle: the posture the
    stimulated hold keeps)."""

    time: np.ndarray
    drives: np.ndarray
    values: np.ndarray
    calibration: Calibration = field(repr=False)
    hold: np.ndarray = None  # q per channel of the final posture, held after the end
    design: str = "matched"  # how the drives were chosen (DRIVE_DESIGNS)
    final_theta: float = math.nan  # the planned final angle [rad]: the posture held

    def outputs(self, k):
        """(pulse_widths, currents, drives per channel) of pulse k."""
        return pulse_outputs(self.calibration, self.values[:, k])


def pulse_outputs(calibration, values):
    """(pulse_widths [s], currents [A], drives) per channel of modulated ``values``."""
    widths, currents, drives = [], [], []
    for channel, q in zip(calibration.channels, values):
        width, current = channel.pulse(float(q))
        widths.append(width)
        currents.append(current)
        drives.append(float(channel.recruitment(q)) if q > 0.0 else 0.0)
    return widths, currents, drives


def program_drives(commands, states, params, times):
    """[u_f, u_e] of eq. (6) on the planned movement at ``times`` (constraint (10) clamped as
    the plant does; beyond the program's end its final posture)."""
    end = float(np.asarray(commands)[0, -1])
    x = sample_states(commands, states, np.minimum(times, end), params)
    return np.vstack(model.muscle_inputs(x[0], x[2], x[5], params, clamp_offset=True))


def _simulate(x0, drives, params, period):
    """theta and theta_dot (each Q * DESIGN_SUBSTEPS x B) at the sub-step ends of the model
    with stimulated muscles from ``x0``, ``drives`` (2 x Q x B) held per period (numpy: the
    finite-difference reference of the benchmark)."""
    x = np.repeat(np.asarray(x0, dtype=float)[:, None], drives.shape[2], axis=1)
    h = period / DESIGN_SUBSTEPS
    theta, theta_dot = [], []
    for q in range(drives.shape[1]):
        for _ in range(DESIGN_SUBSTEPS):
            x = model.stimulated_rk4_step(x, drives[:, q], h, params)
            theta.append(x[0])
            theta_dot.append(x[1])
    return np.array(theta), np.array(theta_dot), x


#: Jacobians of the drive design: "casadi" (exact, automatic differentiation; the default) or
#: "finite_differences" (the former design: one simulation per drive; the benchmark's reference).
JACOBIANS = ("casadi", "finite_differences")
_DESIGN_EPSILON = 1e-6  # finite-difference step of a drive
_BLOCK_FUNCTIONS = {}  # (params, period) -> casadi.Function of one pulse period
_BLOCK_FUNCTIONS_LOCK = threading.Lock()
_BLOCK_FUNCTIONS_MAX = 16


def pulse_function(params, period):
    """CasADi function of one pulse period of the stimulated model (DESIGN_SUBSTEPS RK4
    sub-steps with the drives held): (x [6], drives [2]) -> (the next state, theta and theta_dot
    at the sub-step ends, and their exact Jacobians with respect to x and the drives, by
    automatic differentiation). Cached per (model, period); building one costs a few ms."""
    key = (params, round(period, 12))
    with _BLOCK_FUNCTIONS_LOCK:
        function = _BLOCK_FUNCTIONS.get(key)
    if function is not None:
        return function
    x0 = casadi.SX.sym("x", 6)
    drives = casadi.SX.sym("drives", 2)
    h = period / DESIGN_SUBSTEPS
    x, theta, theta_dot = x0, [], []
    for _ in range(DESIGN_SUBSTEPS):
        x = model.stimulated_rk4_step(x, drives, h, params)
        theta.append(x[0])
        theta_dot.append(x[1])
    theta, theta_dot = casadi.vertcat(*theta), casadi.vertcat(*theta_dot)
    outputs = [x, theta, theta_dot]
    for value in (x, theta, theta_dot):
        outputs += [casadi.jacobian(value, x0), casadi.jacobian(value, drives)]
    function = casadi.Function("stimulation_pulse", [x0, drives], outputs, {"cse": True})
    with _BLOCK_FUNCTIONS_LOCK:
        if len(_BLOCK_FUNCTIONS) >= _BLOCK_FUNCTIONS_MAX:
            _BLOCK_FUNCTIONS.pop(next(iter(_BLOCK_FUNCTIONS)))
        _BLOCK_FUNCTIONS[key] = function
    return function


def _block_casadi(x, block, params, period, designed):
    """theta, theta_dot over the block's sub-steps, their exact Jacobians with respect to the
    designed pulses' drives (columns: (muscle, pulse) row-major, as numpy ravels 2 x designed),
    and the state after the designed pulses: the pulses' Jacobians chained (forward
    sensitivities, dx_q+1 = A_q dx_q + B_q dd_q)."""
    function = pulse_function(params, period)
    simulated, unknowns = block.shape[1], 2 * designed
    steps = DESIGN_SUBSTEPS
    theta = np.empty(simulated * steps)
    theta_dot = np.empty(simulated * steps)
    d_theta = np.zeros((simulated * steps, unknowns))
    d_theta_dot = np.zeros((simulated * steps, unknowns))
    sensitivity = np.zeros((6, unknowns))
    x = np.asarray(x, dtype=float)
    after = x
    for q in range(simulated):
        out = [np.asarray(value) for value in function(x, block[:, q])]
        x_next, th, thd, a_x, a_d, th_x, th_d, thd_x, thd_d = out
        rows = slice(q * steps, (q + 1) * steps)
        theta[rows], theta_dot[rows] = th.ravel(), thd.ravel()
        d_theta[rows] = th_x @ sensitivity
        d_theta_dot[rows] = thd_x @ sensitivity
        sensitivity = a_x @ sensitivity
        if q < designed:
            columns = [q, designed + q]
            d_theta[rows][:, columns] += th_d
            d_theta_dot[rows][:, columns] += thd_d
            sensitivity[:, columns] += a_d
        x = x_next.ravel()
        if q == designed - 1:
            after = x
    return theta, theta_dot, d_theta, d_theta_dot, after


def _block_finite_differences(x, block, params, period, designed):
    unknowns = 2 * designed
    batch = np.repeat(block[:, :, None], unknowns + 1, axis=2)
    for j in range(unknowns):
        batch[j // designed, j % designed, j + 1] += _DESIGN_EPSILON
    theta, theta_dot, _ = _simulate(x, batch, params, period)
    after = _simulate(x, block[:, :designed, None], params, period)[2][:, 0]
    return (theta[:, 0], theta_dot[:, 0], (theta[:, 1:] - theta[:, :1]) / _DESIGN_EPSILON,
            (theta_dot[:, 1:] - theta_dot[:, :1]) / _DESIGN_EPSILON, after)


def matched_drives(commands, states, params, mean, hold, period, jacobian="casadi"):
    """The ``"matched"`` drives (2 x P, see the module docstring) from the period means
    ``mean`` (2 x P) and the final posture's ``hold`` (2), designed DESIGN_BLOCK pulses at a
    time from the state the previous ones reach: one Gauss-Newton step from the means (the map
    from drives to the movement is nearly linear: a second step changed the round trip by at most
    0.03 deg), the Jacobian exact from CasADi (``jacobian`` = "finite_differences": the former
    81 numpy simulations per block, kept as the benchmark's reference)."""
    if jacobian not in JACOBIANS:
        raise InvalidInputError(f"jacobian = {jacobian!r} is not one of {', '.join(JACOBIANS)}")
    solve_block = _block_casadi if jacobian == "casadi" else _block_finite_differences
    commands = np.asarray(commands, dtype=float)
    start, end = commands[0, 0], commands[0, -1]
    count, look = mean.shape[1], int(math.ceil(DESIGN_LOOKAHEAD / period - 1e-9))
    times = start + (np.arange((count + look) * DESIGN_SUBSTEPS) + 1) * period / DESIGN_SUBSTEPS
    inside = times <= end + 1e-12
    planned = sample_states(commands, states, times[inside], params)
    outside = np.count_nonzero(~inside)
    reference = (np.concatenate([planned[0], np.full(outside, states[0, -1])]),
                 np.concatenate([planned[1], np.zeros(outside)]))
    drives = np.concatenate([mean, np.repeat(np.asarray(hold, dtype=float)[:, None], look, axis=1)],
                            axis=1)
    x = np.asarray(states[:, 0], dtype=float)
    for first in range(0, count, DESIGN_BLOCK):
        last = min(first + DESIGN_BLOCK, count)
        unknowns = 2 * (last - first)
        window = slice(first * DESIGN_SUBSTEPS, (last + look) * DESIGN_SUBSTEPS)
        goal = [r[window] for r in reference]
        theta, theta_dot, d_theta, d_theta_dot, after = solve_block(
            x, drives[:, first:last + look], params, period, last - first)
        matrix = np.vstack([d_theta, DESIGN_VELOCITY_WEIGHT * d_theta_dot,
                            DESIGN_WEIGHT * np.eye(unknowns)])
        mean_block = mean[:, first:last]
        residual = np.concatenate([theta - goal[0], DESIGN_VELOCITY_WEIGHT * (theta_dot - goal[1]),
                                   np.zeros(unknowns)])  # the block starts at its means
        flat = mean_block.ravel()
        step = np.linalg.lstsq(matrix, -residual, rcond=None)[0]
        if not np.all((flat + step >= 0.0) & (flat + step <= 1.0)):  # a drive at 0 or 1
            step = lsq_linear(matrix, -residual, bounds=(-flat, 1.0 - flat), method="bvls").x
        drives[:, first:last] = np.clip(mean_block + step.reshape(mean_block.shape), 0.0, 1.0)
        if last < count:  # the next block starts from the state these drives reach
            x = solve_block(x, drives[:, first:last], params, period, last - first)[4] \
                if jacobian == "casadi" else \
                _simulate(x, drives[:, first:last, None], params, period)[2][:, 0]
    return drives[:, :count]


def stimulation_schedule(commands, states, params, calibration, frequency,
                         previous=None, design="matched", jacobian="casadi"):
    """The pulses of a program (see the module docstring; ``design`` one of
    :data:`DRIVE_DESIGNS`); raises InvalidInputError naming the first pulse a channel cannot
    deliver within its limit or step bound (from ``previous``, the values last delivered,
    default zeros)."""
    if design not in DRIVE_DESIGNS:
        raise InvalidInputError(f"drive design = {design!r} is not one of "
                                f"{', '.join(map(repr, DRIVE_DESIGNS))}")
    commands = np.asarray(commands, dtype=float)
    duration = commands[0, -1] - commands[0, 0]
    period = 1.0 / frequency
    count = int(math.floor(duration * frequency - 1e-9)) + 1  # pulses with t_k < the end
    times = np.arange(count) * period
    offsets = (np.arange(MEAN_POINTS) + 0.5) / MEAN_POINTS * period
    fine = (times[:, None] + offsets[None, :]).ravel() + commands[0, 0]
    drives = program_drives(commands, states, params, fine).reshape(2, count, MEAN_POINTS)
    drives = drives.mean(axis=2)
    end = program_drives(commands, states, params, np.array([commands[0, -1]]))[:, 0]
    if design == "matched":
        drives = matched_drives(commands, states, params, drives, end, period, jacobian)
    values = np.zeros((len(calibration.channels), count))
    hold = np.zeros(len(calibration.channels))
    last = np.zeros(len(calibration.channels)) if previous is None else np.asarray(previous)
    for i, channel in enumerate(calibration.channels):
        drive = drives[MUSCLES.index(channel.muscle)]
        too_high = np.flatnonzero(drive > channel.max_drive + 1e-12)
        if too_high.size:
            k = too_high[0]
            raise InvalidInputError(
                f"the program needs a {channel.muscle} drive of {drive[k]:.3f} at t = "
                f"{times[k]:.3f} s; channel {channel.name!r} reaches at most "
                f"{channel.max_drive:.3f} within max_{channel.modulation} = {channel.limit:g}")
        values[i] = channel.stimulation(drive)
        hold[i] = channel.stimulation(end[MUSCLES.index(channel.muscle)])
        sequence = np.concatenate([[last[i]], values[i], [hold[i]]])
        steps = np.abs(np.diff(sequence))
        k = int(np.argmax(steps))
        if steps[k] > channel.max_step * (1 + 1e-12):
            when = f"t = {times[k]:.3f} s" if k < count else "the final posture"
            raise InvalidInputError(
                f"channel {channel.name!r} would change by {steps[k]:.4g} from pulse {k - 1} to "
                f"{k} ({when}), beyond max_step = {channel.max_step:g}")
        if end[MUSCLES.index(channel.muscle)] > channel.max_drive + 1e-12:
            raise InvalidInputError(
                f"the final posture needs a {channel.muscle} drive of "
                f"{end[MUSCLES.index(channel.muscle)]:.3f}; channel {channel.name!r} reaches at "
                f"most {channel.max_drive:.3f}")
    return StimulationSchedule(times, drives, values, calibration, hold, design,
                               float(np.asarray(states)[0, -1]))


