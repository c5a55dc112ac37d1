"""The plant simulator: the elbow model of eqs. (3)-(8) driven by descending commands.

The simulator integrates the very equations the planner optimises (:func:`model.rk4_step`,
compiled once per plant into one CasADi function called through a preallocated buffer) with a
fixed step, 1 ms by default. Commands follow the planner's convention: beta is linear between
samples, N[k] holds on [t_k, t_k+1). A fixed step that contains a command sample (or the start or
end of a program, or a watchdog deadline) is integrated as sub-steps split at those instants, so
the piecewise commands are followed exactly whatever the step.

Safety:

* The safety envelope (:func:`check_envelope`): a program or streamed command that asks for
  beta outside the joint range widened by the largest offset (10) allows
  ([theta_min - 1/(2 r_f), theta_max + 1/(2 r_e)]), N outside [0, 1], or a beta rate beyond
  ``PlantOptions.max_beta_rate`` is refused whole with a sentence (never clipped); the current
  command holds.
* beta - theta is clamped to constraint (10), [-1/(2 r_f), 1/(2 r_e)], inside the compiled step
  at every RK4 stage, on that stage's theta (``model.rk4_step(..., clamp_offset=True)``): the
  muscle inputs u_f, u_e stay in [0, c], and a program that lies on the bound (as optimal
  programs do) is executed unaltered. beta itself stays the command.
* The joint range [theta_min, theta_max] (0 to 160 deg, constraint (9)) is enforced by end stops:
  a spring-damper (``stop_stiffness`` times the penetration, ``stop_damping`` times the
  velocity) that only pushes out of the stop (never pulls), evaluated at every RK4 stage.
* Non-finite commands and torques are rejected (the last valid command holds) and counted.
* Programs are rejected (and counted) when malformed (:func:`validate_commands`: shape,
  non-finite values, times not increasing, more than :data:`MAX_PROGRAM_SAMPLES` samples, longer
  than :data:`MAX_PROGRAM_DURATION` or starting later than that) and when stale: a program whose
  start posture beta[0] is more than ``PlantOptions.program_start_tolerance`` from the joint angle
  when it is loaded and from the beta command in force at its start (a planned program starts
  at rest at P0, beta[0] = theta = P0; a replanned one continues the command it splices into),
  for instance the last program of a transient-local topic replayed to a restarted plant.
* Pushes (:meth:`PlantSimulator.add_push`): a torque pulse on top of the external torque, with
  the integration step split at its start and end.

Static joint stiffness. At steady state (theta_dot = 0, a_i = u_i, c = N) the net torque is
``T = c [m_f kappa_f (0.5 + r_f d) - m_e kappa_e (0.5 - r_e d)] + b_f - b_e`` with
``d = beta - theta``, so the posture resists a push with ``-dT/dtheta = c (m_f kappa_f r_f +
m_e kappa_e r_e)`` (:func:`model.static_joint_stiffness`): 15 N*m/rad at rest with the defaults,
not sigma = K_f + K_e = 25 N*m/rad. A constant external torque tau deflects the joint by
tau / stiffness from beta, as long as |d| stays within (10); the largest torque the posture
resists is therefore c m kappa (7.5 N*m at rest), beyond it the joint goes to its end stop.

Command sources (the latest one wins): :meth:`PlantSimulator.load_program` (a planned program,
then the final posture), :meth:`PlantSimulator.set_command` (streamed commands with an optional
watchdog timeout, then the holding posture). The holding posture is beta = the last beta command,
N = c_rest. The core never imports rclpy.
"""

from bisect import bisect_right, insort
from dataclasses import dataclass, fields
import math

import casadi
import numpy as np

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model.parameters import ModelParameters, symbolic_parameters

_KNOT_TOLERANCE = 1e-9  # s: command samples closer than this to a step boundary fall on it


#: (unit, low, high) of every :class:`PlantOptions` field: the one place the node takes its
#: parameter ranges from.
OPTION_RANGES = {
    "step": ("s", 1e-5, 0.01),
    "stop_stiffness": ("N*m/rad", 10.0, 1e6),
    "stop_damping": ("N*m*s/rad", 0.0, 1e4),
    "program_start_tolerance": ("rad", 0.0, math.pi),
    "max_beta_rate": ("rad/s", 0.1, 1e4),
}
#: The spinal_plant node's parameters that set PlantOptions fields.
OPTION_PARAMETERS = {"integration_step": "step", "end_stop_stiffness": "stop_stiffness",
                     "end_stop_damping": "stop_damping",
                     "program_start_tolerance": "program_start_tolerance",
                     "max_beta_rate": "max_beta_rate"}
#: Default watchdog on streamed commands [s]: the plant holds after this silence.
COMMAND_TIMEOUT = 0.1
#: Largest program accepted: samples, and seconds (of its span, and of the delay of its start).
MAX_PROGRAM_SAMPLES = 100_000
MAX_PROGRAM_DURATION = 60.0


@dataclass(frozen=True)
class PlantOptions:
    """Numerical and safety settings of the plant (SI units; ranges in :data:`OPTION_RANGES`).

    Attributes:
        step: fixed integration step [s] (RK4); 1 ms by default.
        stop_stiffness: end-stop stiffness [N*m/rad]; 5000 holds the largest muscle torque
            (c m kappa = 75 N*m at c = 1) within 0.9 deg of the limit.
        stop_damping: end-stop damping [N*m*s/rad]; 40 is about 0.9 of critical damping with
            the default inertia (2 sqrt(stiffness * I) = 45).
        program_start_tolerance: largest |beta[0] - theta| [rad] of a program loaded with the
            joint at theta (5 deg): a program planned from another posture is refused.
        max_beta_rate: largest |d beta / dt| [rad/s] accepted in a program or between streamed
            commands. 300 rad/s admits every feasible program on the planner's default grid (the
            fastest 36 deg movement, 0.203 s on 100 intervals, peaks at 246 rad/s; Fig. 2 at
            0.22 s at 49 rad/s) and refuses a step of beta (a jump of 0.3 rad within 1 ms).
    """

    step: float = 0.001
    stop_stiffness: float = 5000.0
    stop_damping: float = 40.0
    program_start_tolerance: float = math.radians(5.0)
    max_beta_rate: float = 300.0

    def __post_init__(self):
        for name, (unit, low, high) in OPTION_RANGES.items():
            value = check_range(name, getattr(self, name), low, high, unit=unit)
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class PlantState:
    """Snapshot of the plant at time ``t`` [s] (angles in rad, torques in N*m).

    ``beta`` and ``N`` are the commands applied after the safety clamps (beta = theta + the
    clamped beta_command - theta), ``beta_command`` the equilibrium angle asked for;
    ``torque`` is the net muscle torque T of eq. (4) and ``stop_torque`` the end stops' torque;
    ``mode`` is "hold", "waiting" (a program not yet started), "program" or "stream".
    """

    t: float
    theta: float
    theta_dot: float
    beta: float
    beta_command: float
    N: float
    c: float
    a_f: float
    a_e: float
    u_f: float
    u_e: float
    K_f: float
    K_e: float
    sigma: float
    torque: float
    external_torque: float
    stop_torque: float
    mode: str


#: Numeric fields of :class:`PlantState`, the keys of :func:`execute_program`'s trajectory.
SIGNALS = tuple(f.name for f in fields(PlantState) if f.name != "mode")


class _Schedule:
    """Commands over time: beta linear between the K knots, n[k] held on [t_k, t_k+1) (K - 1
    values); the constant (beta, N) commands ``before`` the first knot and ``after`` the last
    one, where N = None stands for the current c_rest. ``modes`` names the three spans (the
    first one also until ``begins``, when the knots start with what was in force before a
    program); with ``watchdog`` the last knot is a watchdog deadline."""

    def __init__(self, times, beta, n, before, after, modes, watchdog=False, begins=None):
        self.times, self.beta, self.n = ([float(v) for v in values] for values in (times, beta, n))
        self.before, self.after, self.modes, self.watchdog = before, after, modes, watchdog
        self.begins = self.times[0] if begins is None else float(begins)

    def knots_inside(self, start, end):
        """Knot times strictly inside (start, end), beyond the knot tolerance."""
        times = self.times
        return times[bisect_right(times, start + _KNOT_TOLERANCE):
                     bisect_right(times, end - _KNOT_TOLERANCE)]

    def piece(self, start, end):
        """(beta just after start, beta just before end, N) on [start, end], which holds no
        knot inside."""
        middle = 0.5 * (start + end)
        times = self.times
        if middle < times[0]:
            return self.before[0], self.before[0], self.before[1]
        if middle >= times[-1]:
            return self.after[0], self.after[0], self.after[1]
        k = bisect_right(times, middle) - 1
        slope = (self.beta[k + 1] - self.beta[k]) / (times[k + 1] - times[k])
        return (self.beta[k] + slope * (start - times[k]),
                self.beta[k] + slope * (end - times[k]), self.n[k])

    def command_at(self, t):
        """The (beta, N) command in force just after ``t``."""
        beta, _, n = self.piece(t, t + 2.0 * _KNOT_TOLERANCE)
        return beta, n

    def mode_at(self, t):
        if t < self.begins - _KNOT_TOLERANCE:
            return self.modes[0]
        if t >= self.times[-1] - _KNOT_TOLERANCE:
            return self.modes[2]
        return self.modes[1]

    def deadline_in(self, start, end):
        """Whether the watchdog deadline falls in the step [start, end)."""
        return self.watchdog and start - _KNOT_TOLERANCE < self.times[-1] <= end - _KNOT_TOLERANCE


def validate_commands(commands, max_samples=MAX_PROGRAM_SAMPLES, max_duration=MAX_PROGRAM_DURATION):
    """(t, beta, N) float arrays of a 3 x K command array; raises InvalidInputError unless it
    has 3 rows, 2 <= K <= ``max_samples`` finite samples, strictly increasing times, lasts at
    most ``max_duration`` [s] (t[-1] - t[0]) and starts at most that late (t[0])."""
    try:
        array = np.asarray(commands, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError("commands are not a numeric array") from None
    if array.ndim != 2 or array.shape[0] != 3 or array.shape[1] < 2:
        raise InvalidInputError(
            f"commands have shape {array.shape}; 3 x K (rows t, beta, N) with K >= 2 is required")
    if array.shape[1] > max_samples:
        raise InvalidInputError(
            f"commands have {array.shape[1]} samples; at most {max_samples} are accepted")
    bad = np.flatnonzero(~np.isfinite(array).all(axis=0))
    if bad.size:
        raise InvalidInputError(f"commands hold non-finite values (first at sample {bad[0]})")
    steps = np.diff(array[0])
    if np.any(steps <= 0.0):
        raise InvalidInputError(
            f"command times must increase strictly (sample {int(np.argmax(steps <= 0.0)) + 1})")
    span = array[0, -1] - array[0, 0]
    if span > max_duration:
        raise InvalidInputError(
            f"commands last {span:.6g} s (t[-1] - t[0]); at most {max_duration:g} s are accepted")
    if array[0, 0] > max_duration:
        raise InvalidInputError(
            f"commands start at t[0] = {array[0, 0]:.6g} s; at most {max_duration:g} s after "
            f"their start time are accepted")
    return array[0].copy(), array[1].copy(), array[2].copy()


def beta_range(p):
    """The beta the plant accepts [rad]: the joint range (9) widened by the largest offset
    (10) allows, [theta_min - 1/(2 r_f), theta_max + 1/(2 r_e)]."""
    low, high = model.offset_bounds(p)
    return p.theta_min + low, p.theta_max + high


def check_envelope(t, beta, n, p, max_beta_rate, what="program"):
    """Raise InvalidInputError, naming the first offending sample, unless every beta lies in
    :func:`beta_range`, every N in [0, 1] and every |d beta / dt| within ``max_beta_rate``."""
    beta, n = np.atleast_1d(np.asarray(beta, dtype=float)), np.atleast_1d(np.asarray(n, dtype=float))
    low, high = beta_range(p)
    outside = np.flatnonzero((beta < low) | (beta > high))
    if outside.size:
        k = outside[0]
        raise InvalidInputError(
            f"{what} asks for beta = {beta[k]:.4g} rad ({math.degrees(beta[k]):.1f} deg) at sample "
            f"{k}, outside the allowed [{low:.4g}, {high:.4g}] rad ([{math.degrees(low):.1f}, "
            f"{math.degrees(high):.1f}] deg: the joint range widened by constraint (10))")
    outside = np.flatnonzero((n < 0.0) | (n > 1.0))
    if outside.size:
        k = outside[0]
        raise InvalidInputError(
            f"{what} asks for N = {n[k]:.4g} at sample {k}, outside the allowed [0, 1]")
    if len(beta) > 1:
        rates = np.abs(np.diff(beta) / np.diff(np.asarray(t, dtype=float)))
        k = int(np.argmax(rates))
        if rates[k] > max_beta_rate:
            raise InvalidInputError(
                f"{what} asks for a beta rate of {rates[k]:.4g} rad/s (samples {k}-{k + 1}), "
                f"beyond max_beta_rate = {max_beta_rate:g} rad/s")


def end_stop_torque(theta, theta_dot, p, stiffness, damping):
    """End-stop torque [N*m] (floats or CasADi symbols): a spring-damper beyond a joint limit
    of constraint (9), pushing out of the stop only, never pulling."""
    below, above = p.theta_min - theta, theta - p.theta_max
    lower = casadi.fmax(stiffness * below - damping * theta_dot, 0.0) * (below > 0)
    upper = casadi.fmin(-stiffness * above - damping * theta_dot, 0.0) * (above > 0)
    return lower + upper


def _build_step_function(stimulated=False):
    """One CasADi function: the RK4 step of the model with end stops at every stage, inputs (x,
    u, h, parameter vector, external torque, [stop stiffness, stop damping]), output the next
    state. Spinal muscles: u = [beta_dot, N], constraint (10) clamped at every stage (x[2] =
    beta is the command, never clamped). Stimulated muscles: u = the drives [u_f, u_e], no
    spinal circuit."""
    x, u = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    h, torque = casadi.SX.sym("h"), casadi.SX.sym("external_torque")
    vector = casadi.SX.sym("parameters", len(ModelParameters.names()))
    stops = casadi.SX.sym("stops", 2)
    p = symbolic_parameters(vector)

    def stage_torque(stage):
        return torque + end_stop_torque(stage[0], stage[1], p, stops[0], stops[1])

    if stimulated:
        x_next = model.stimulated_rk4_step(x, u, h, p, stage_torque)
    else:
        x_next, _ = model.rk4_step(x, u, h, p, stage_torque, clamp_offset=True)
    return casadi.Function("plant_stimulated_step" if stimulated else "plant_step",
                           [x, u, h, vector, torque, stops], [x_next],
                           ["x", "u", "h", "parameters", "external_torque", "stops"], ["x_next"])


#: Where the muscle inputs u_f, u_e come from: the spinal circuit of eq. (6) (beta, N), or
#: electrical stimulation (:meth:`PlantSimulator.set_drives`, through the recruitment curves).
MUSCLE_SOURCES = ("spinal", "stimulated")
#: How far ahead of the simulated time drives may be set for a later instant [s], and how many
#: may wait (a second of pulses at 1 kHz).
MAX_DRIVE_LEAD = 1.0
MAX_QUEUED_DRIVES = 1000


class PlantSimulator:
    """The elbow plant with a fixed-step RK4 integrator and the safety measures of the module.

    >>> plant = PlantSimulator(theta=math.radians(80))
    >>> plant.set_external_torque(1.0)
    >>> plant.advance_to(3.0)
    3000
    """

    def __init__(self, params=ModelParameters(), options=PlantOptions(), theta=math.radians(90.0),
                 muscles="spinal"):
        if muscles not in MUSCLE_SOURCES:
            raise InvalidInputError(f"muscles = {muscles!r} is unknown; one of "
                                    f"{', '.join(MUSCLE_SOURCES)} is required")
        self.muscles = muscles
        with model.BUILD_LOCK:
            self._function = _build_step_function(stimulated=muscles == "stimulated")
        buffer, self._evaluate = self._function.buffer()
        self._x_in, self._u_in, self._h_in = np.zeros(6), np.zeros(2), np.zeros(1)
        self._p_in, self._tau_in = np.zeros(len(ModelParameters.names())), np.zeros(1)
        self._stops_in, self._x_out = np.zeros(2), np.zeros(6)
        for index, array in enumerate((self._x_in, self._u_in, self._h_in, self._p_in,
                                       self._tau_in, self._stops_in)):
            buffer.set_arg(index, memoryview(array))
        buffer.set_res(0, memoryview(self._x_out))
        self._buffer = buffer  # the evaluator needs it alive
        self.rejected_commands = 0
        self.watchdog_timeouts = 0
        self._options = None
        self.params = params
        self.options = options
        self.reset(theta)

    # -- configuration -------------------------------------------------------------------------
    @property
    def params(self):
        return self._params

    @params.setter
    def params(self, params):
        """New model parameters take effect from the next step."""
        self._params = params
        self._p_in[:] = params.as_vector()

    @property
    def options(self):
        return self._options

    @options.setter
    def options(self, options):
        """New options take effect from the next step (a new step size keeps the time)."""
        if self._options is not None:
            self._origin, self._steps = self.t, 0
        self._options = options
        self._stops_in[:] = (options.stop_stiffness, options.stop_damping)

    # -- state ---------------------------------------------------------------------------------
    def reset(self, theta, t=0.0):
        """Rest posture at ``theta`` [rad] (boundary conditions (15)) at time ``t`` [s], holding
        beta = theta, N = c_rest, no external torque."""
        p = self._params
        theta = check_range("theta", theta, p.theta_min, p.theta_max, unit="rad")
        self._x = model.rest_state(theta, p)
        self._origin, self._steps = float(t), 0
        self._n_applied = p.c_rest
        self._tau_in[0] = self._torque = 0.0
        self._pushes = []  # (start, end, torque) [s, s, N*m]
        self._schedule = self._hold(theta)
        self._commanded_at = float(t)  # when the last streamed command was given
        # stimulated muscles: the drives held, and until when (then no stimulation: zero)
        self._drives, self._drives_until = np.array([0.5 * p.c_rest, 0.5 * p.c_rest]), math.inf
        self._queued = []  # (instant, drives, timeout) of drives set for later, in time order

    @property
    def t(self):
        """Simulated time [s]."""
        return self._origin + self._steps * self._options.step

    @property
    def external_torque(self):
        """The external torque acting now [N*m]: the set torque plus any push in progress."""
        return self._torque + self._push_torque(self.t, self.t + 2.0 * _KNOT_TOLERANCE)

    def _push_torque(self, start, end):
        middle = 0.5 * (start + end)
        return sum(torque for a, b, torque in self._pushes if a <= middle < b)

    @property
    def mode(self):
        if self.muscles == "stimulated":
            return "stimulated"
        return self._schedule.mode_at(self.t)

    @property
    def state(self):
        """A :class:`PlantState` snapshot."""
        p = self._params
        theta, theta_dot, beta_command, a_f, a_e, c = (float(v) for v in self._x)
        low, high = model.offset_bounds(p)  # (10), as the compiled step clamps it
        beta = theta + min(max(beta_command - theta, low), high)
        signals = model.derived_signals(theta, beta, a_f, a_e, c, p)
        if self.muscles == "stimulated":
            signals["u_f"], signals["u_e"] = self.drives
        return PlantState(
            t=self.t, theta=theta, theta_dot=theta_dot, beta=beta, beta_command=beta_command,
            N=self._n_applied, c=c, a_f=a_f, a_e=a_e,
            **{name: float(value) for name, value in signals.items()},
            external_torque=self.external_torque,
            stop_torque=float(end_stop_torque(theta, theta_dot, p, self._options.stop_stiffness,
                                              self._options.stop_damping)),
            mode=self.mode)

    # -- inputs --------------------------------------------------------------------------------
    def _hold(self, beta):
        return _Schedule([self.t], [beta], [], (beta, None), (beta, None), ("hold",) * 3)

    def _reject(self, message):
        self.rejected_commands += 1
        raise InvalidInputError(message + "; the last valid command holds")

    # -- stimulated muscles ------------------------------------------------------------------
    @property
    def drives(self):
        """The muscle inputs [u_f, u_e] in force (stimulated muscles)."""
        if self.t >= self._drives_until - _KNOT_TOLERANCE:
            return np.zeros(2)
        return self._drives.copy()

    def set_drives(self, u_f, u_e, timeout=None, at=None):
        """Stimulated muscles: the inputs u_f, u_e of eq. (5) (in [0, 1]) from ``at`` [s,
        simulated time; None or past: now] on, for at most ``timeout`` [s] (then 0: no more
        pulses, the muscles relax). Drives for a later instant wait for it (at most
        MAX_DRIVE_LEAD ahead); returns whether they came late (``at`` already past)."""
        if self.muscles != "stimulated":
            self._reject("muscle drives are only accepted with muscles = 'stimulated'")
        drives = np.array([float(u_f), float(u_e)])
        if not np.isfinite(drives).all() or drives.min() < 0.0 or drives.max() > 1.0:
            self._reject(f"muscle drives (u_f = {drives[0]:.4g}, u_e = {drives[1]:.4g}) must lie "
                         f"in [0, 1]")
        timeout = math.inf if timeout is None else float(timeout)
        if at is not None and at > self.t + _KNOT_TOLERANCE:
            if at > self.t + MAX_DRIVE_LEAD:
                self._reject(f"muscle drives for t = {at:.4f} s lie {at - self.t:.3f} s ahead, "
                             f"beyond {MAX_DRIVE_LEAD:g} s")
            if len(self._queued) >= MAX_QUEUED_DRIVES:
                self._reject(f"{len(self._queued)} muscle drives wait already (at most "
                             f"{MAX_QUEUED_DRIVES})")
            insort(self._queued, (float(at), drives, timeout), key=lambda item: item[0])
            return False
        self._drives, self._drives_until = drives, self.t + timeout
        return at is not None and at < self.t - _KNOT_TOLERANCE

    def load_program(self, commands, start_time=None):
        """Execute a 3 x K program (rows t [s], beta [rad], N [-]) with its times counted from
        ``start_time`` [s] (default: now). Until then the current command holds; after its last
        sample the final posture holds (beta = last beta, N = c_rest). Raises InvalidInputError
        (and counts it) for a malformed program (:func:`validate_commands`), one outside the
        envelope (:func:`check_envelope`) and one whose beta[0] is more than
        ``options.program_start_tolerance`` from the beta command in force at its start: a stale
        program, planned from another posture, would step the equilibrium (a replanned program
        that continues the command is not stale). A program that starts later splices: what is
        in force (a running program) goes on until its start."""
        if self.muscles == "stimulated":
            self._reject("the muscles are stimulated (muscles = 'stimulated'): programs of beta, "
                         "N are not executed")
        try:
            t, beta, n = validate_commands(commands)
            check_envelope(t, beta, n[:-1], self._params, self._options.max_beta_rate)
        except InvalidInputError as error:
            self._reject(str(error))
        start = self.t if start_time is None else float(start_time)
        if not math.isfinite(start):
            self._reject(f"start_time = {start_time} is not finite")
        tolerance = self._options.program_start_tolerance
        spliced = self._schedule.command_at(start)[0]  # the beta command in force at its start
        if abs(beta[0] - spliced) > tolerance:
            self._reject(
                f"program starts at beta[0] = {math.degrees(beta[0]):.2f} deg, "
                f"{math.degrees(abs(beta[0] - spliced)):.2f} deg from the beta command in force "
                f"at its start ({math.degrees(spliced):.2f} deg; the joint is at "
                f"{math.degrees(float(self._x[0])):.2f} deg; program_start_tolerance = "
                f"{math.degrees(tolerance):.2f} deg): it would step the equilibrium (planned from "
                f"another posture), not executed")
        self._schedule = self._spliced(start, start + t, beta, n[:-1])

    def _spliced(self, start, times, beta, n):
        """The schedule that follows the commands in force until ``start`` (a running program
        goes on, knot by knot), then the new program's knots: beta never steps, whatever the
        lead of a stamped program."""
        old, now = self._schedule, self.t
        head_times, head_beta, head_n = [], [], []
        if start > now + _KNOT_TOLERANCE:
            head_times = [now] + [k for k in old.times
                                  if now + _KNOT_TOLERANCE < k < start - _KNOT_TOLERANCE]
            head_beta = [old.command_at(k)[0] for k in head_times]
            head_n = [self._params.c_rest if n_k is None else n_k  # a hold's N: c_rest
                      for n_k in (old.command_at(k)[1] for k in head_times)]
        return _Schedule([*head_times, *times], [*head_beta, *beta], [*head_n, *n],
                         old.command_at(now), (float(beta[-1]), None),
                         ("waiting", "program", "hold"), begins=times[0])

    def set_command(self, beta, n, timeout=None):
        """Stream one command (beta [rad], N [-]) from now on. With ``timeout`` [s] it is a
        watchdog: if no new command comes within ``timeout`` of simulated time, the plant holds
        beta with N = c_rest (and counts a watchdog timeout). Non-finite values and commands
        outside the envelope (:func:`check_envelope`) are rejected. The rate is taken from the
        command in force: over the time since the previous sample while a stream runs, over one
        integration step when a stream starts (a step of beta from a hold or a program)."""
        if self.muscles == "stimulated":
            self._reject("the muscles are stimulated (muscles = 'stimulated'): descending "
                         "commands are not executed")
        beta, n = float(beta), float(n)
        if not (math.isfinite(beta) and math.isfinite(n)):
            self._reject(f"command (beta = {beta}, N = {n}) is not finite")
        previous = self._schedule.command_at(self.t)[0]
        streaming = self.mode == "stream"
        elapsed = max(self.t - self._commanded_at if streaming else 0.0, self._options.step)
        try:
            check_envelope([0.0, elapsed], [previous, beta], [n], self._params,
                           self._options.max_beta_rate, "descending command")
        except InvalidInputError as error:
            self._reject(str(error))
        self._commanded_at = self.t
        if timeout is None:
            self._schedule = _Schedule([self.t], [beta], [], (beta, n), (beta, n),
                                       ("stream",) * 3)
            return
        timeout = check_range("timeout", timeout, 0.0, math.inf, unit="s", low_open=True)
        self._schedule = _Schedule([self.t, self.t + timeout], [beta, beta], [n], (beta, n),
                                   (beta, None), ("stream", "stream", "hold"), watchdog=True)

    def set_external_torque(self, torque):
        """External torque on the joint [N*m], flexion positive, from the next step on."""
        torque = float(torque)
        if not math.isfinite(torque):
            self._reject(f"external torque = {torque} N*m is not finite")
        self._torque = torque

    def add_push(self, torque, start, duration):
        """A push: ``torque`` [N*m] (flexion positive) on top of the external torque from
        simulated time ``start`` [s] for ``duration`` [s]; the step is split at its edges, so it
        acts exactly that long. Pushes that ended are forgotten."""
        torque = check_range("push torque", torque, -1e3, 1e3, unit="N*m")
        start = check_range("push start", start, -math.inf, math.inf, unit="s")
        duration = check_range("push duration", duration, 0.0, MAX_PROGRAM_DURATION, unit="s")
        self._pushes = [push for push in self._pushes if push[1] > self.t]
        self._pushes.append((start, start + duration, torque))

    # -- integration ---------------------------------------------------------------------------
    def step(self):
        """Integrate one fixed step (split at command samples inside it)."""
        start = self.t
        end = self._origin + (self._steps + 1) * self._options.step
        if self.muscles == "stimulated":
            self._step_stimulated(start, end)
            return
        schedule = self._schedule
        knots = schedule.knots_inside(start, end)
        if self._pushes:
            edges = [edge for a, b, _ in self._pushes for edge in (a, b)
                     if start + _KNOT_TOLERANCE < edge < end - _KNOT_TOLERANCE]
            knots = sorted(set(knots) | set(edges))
        if schedule.deadline_in(start, end):
            self.watchdog_timeouts += 1
        for a, b in zip([start, *knots], [*knots, end]):
            self._tau_in[0] = self._torque + (self._push_torque(a, b) if self._pushes else 0.0)
            self._integrate(a, b, *schedule.piece(a, b))
        self._steps += 1

    def _step_stimulated(self, start, end):
        """One fixed step with the drives held, switched at the instants of queued drives and
        cut to zero at their timeout."""
        a = start
        while True:
            while self._queued and self._queued[0][0] <= a + _KNOT_TOLERANCE:
                at, drives, timeout = self._queued.pop(0)
                self._drives, self._drives_until = drives, at + timeout
            edges = [edge for edge in (self._drives_until, self._queued[0][0] if self._queued
                                       else math.inf) if a + _KNOT_TOLERANCE < edge < end - _KNOT_TOLERANCE]
            b = min(edges, default=end)
            self._x_in[:] = self._x
            self._u_in[:] = self._drives if a < self._drives_until - _KNOT_TOLERANCE else 0.0
            self._h_in[0] = b - a
            self._evaluate()
            self._x[:] = self._x_out
            if b >= end:
                break
            a = b
        self._steps += 1

    def _integrate(self, start, end, beta_start, beta_end, n):
        """One RK4 (sub-)step from start to end with beta linear from beta_start to beta_end
        (commands; constraint (10) is clamped inside the compiled step) and N held."""
        x = self._x
        n_applied = self._params.c_rest if n is None else n  # in [0, 1]: checked on arrival
        duration = end - start
        x_in = self._x_in
        x_in[:] = x
        x_in[2] = beta_start
        self._u_in[0] = (beta_end - beta_start) / duration
        self._u_in[1] = n_applied
        self._h_in[0] = duration
        self._evaluate()
        x[:] = self._x_out
        x[2] = beta_end  # exactly the command (RK4 of a constant rate, up to rounding)
        self._n_applied = n_applied

    def advance_to(self, t):
        """Integrate whole fixed steps up to time ``t`` [s] (never past it); returns how many."""
        count = int(math.floor((t - self.t) / self._options.step + 1e-9))
        for _ in range(count):
            self.step()
        return max(count, 0)


def execute_program(commands, params=ModelParameters(), options=PlantOptions(), theta0=None,
                    duration=None, external_torque=0.0):
    """Run a 3 x K program open loop from rest at ``theta0`` (default: its first beta) for
    ``duration`` [s] (default: the program's last time); returns {signal: array} for every name
    in :data:`SIGNALS`, sampled at every step from t = 0."""
    t, beta, _ = validate_commands(commands)
    plant = PlantSimulator(params, options, float(beta[0]) if theta0 is None else theta0)
    plant.set_external_torque(external_torque)
    plant.load_program(commands, start_time=0.0)
    steps = int(round((t[-1] if duration is None else duration) / options.step))
    samples = [plant.state]
    for _ in range(steps):
        plant.step()
        samples.append(plant.state)
    return {name: np.array([getattr(s, name) for s in samples]) for name in SIGNALS}
