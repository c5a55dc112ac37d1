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

from bisect import insort
from dataclasses import dataclass, fields
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.execution.commands import (KNOT_TOLERANCE, MAX_PROGRAM_DURATION,
                                                         CommandProgram, CommandSchedule,
                                                         validate_commands)
from elbow_motor_program.core.execution.integrator import (MUSCLE_SOURCES, Integrator,
                                                           end_stop_torque, push_torque)
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.model.parameters import ModelParameters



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
        self._integrator = Integrator(params, muscles)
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
        self._integrator.params = params
        if getattr(self, "_schedule", None) is not None:
            self._schedule.c_rest = params.c_rest

    @property
    def options(self):
        return self._options

    @options.setter
    def options(self, options):
        """New options take effect from the next step (a new step size keeps the time)."""
        if self._options is not None:
            self._origin, self._steps = self.t, 0
        self._options = options
        self._integrator.stops = (options.stop_stiffness, options.stop_damping)

    # -- state ---------------------------------------------------------------------------------
    def reset(self, theta, t=0.0):
        """Rest posture at ``theta`` [rad] (boundary conditions (15)) at time ``t`` [s], holding
        beta = theta, N = c_rest, no external torque."""
        p = self._params
        theta = check_range("theta", theta, p.theta_min, p.theta_max, unit="rad")
        self._x = model.rest_state(theta, p)
        self._origin, self._steps = float(t), 0
        self._n_applied = p.c_rest
        self._torque = 0.0
        self._pushes = []  # (start, end, torque) [s, s, N*m]
        self._schedule = CommandSchedule(self._x[2], None, p.c_rest)  # beta: the rest offset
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
        return self._torque + self._push_torque(self.t, self.t + 2.0 * KNOT_TOLERANCE)

    def _push_torque(self, start, end):
        return push_torque(self._pushes, start, end)

    @property
    def schedule(self):
        """The :class:`~elbow_motor_program.core.execution.commands.CommandSchedule` executed."""
        return self._schedule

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
    def _reject(self, message):
        self.rejected_commands += 1
        raise InvalidInputError(message + "; the last valid command holds")

    # -- stimulated muscles ------------------------------------------------------------------
    @property
    def drives(self):
        """The muscle inputs [u_f, u_e] in force (stimulated muscles)."""
        if self.t >= self._drives_until - KNOT_TOLERANCE:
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
        if at is not None and at > self.t + KNOT_TOLERANCE:
            if at > self.t + MAX_DRIVE_LEAD:
                self._reject(f"muscle drives for t = {at:.4f} s lie {at - self.t:.3f} s ahead, "
                             f"beyond {MAX_DRIVE_LEAD:g} s")
            if len(self._queued) >= MAX_QUEUED_DRIVES:
                self._reject(f"{len(self._queued)} muscle drives wait already (at most "
                             f"{MAX_QUEUED_DRIVES})")
            insort(self._queued, (float(at), drives, timeout), key=lambda item: item[0])
            return False
        self._drives, self._drives_until = drives, self.t + timeout
        return at is not None and at < self.t - KNOT_TOLERANCE

    def load_program(self, commands, start_time=None, program_id="", supersedes=None):
        """Execute a 3 x K program (rows t [s], beta [rad], N [-]) with its times counted from
        ``start_time`` [s] (default: now); returns the
        :class:`~elbow_motor_program.core.execution.commands.CommandProgram` spliced in. Until
        then the current command holds; after its last sample the final posture holds (beta =
        last beta, N = c_rest). Raises InvalidInputError (and counts it) for a malformed program
        (:func:`validate_commands`), one outside the envelope (:func:`check_envelope`) and one
        whose beta[0] is more than ``options.program_start_tolerance`` from the beta command in
        force at its start: a stale program, planned from another posture, would step the
        equilibrium (a replanned program that continues the command is not stale). A program
        that starts later splices: what is in force (a running program) goes on until its
        start. With ``supersedes`` (a program id) it is refused unless that program is the one
        loaded last: another source's program came in between (the closed loop's hold updates
        must not override a service's program published meanwhile)."""
        if self.muscles == "stimulated":
            self._reject("the muscles are stimulated (muscles = 'stimulated'): programs of beta, "
                         "N are not executed")
        try:
            t, beta, n = validate_commands(commands)
            check_envelope(t, beta, n[:-1], self._params, self._options.max_beta_rate)
        except InvalidInputError as error:
            self._reject(str(error))
        latest = self._schedule.latest_id or ""
        if supersedes is not None and supersedes != latest:
            self._reject(f"program continues program {supersedes or '(none)'!r}, but "
                         f"{'program ' + repr(latest) if latest else 'a command stream or the hold'}"
                         " came in between (another source's): not executed")
        start = self.t if start_time is None else float(start_time)
        if not math.isfinite(start):
            self._reject(f"start_time = {start_time} is not finite")
        tolerance = self._options.program_start_tolerance
        spliced = self._schedule.command_at(start + t[0])[0]  # the beta command in force then
        if abs(beta[0] - spliced) > tolerance:
            self._reject(
                f"program starts at beta[0] = {math.degrees(beta[0]):.2f} deg, "
                f"{math.degrees(abs(beta[0] - spliced)):.2f} deg from the beta command in force "
                f"at its start ({math.degrees(spliced):.2f} deg; the joint is at "
                f"{math.degrees(float(self._x[0])):.2f} deg; program_start_tolerance = "
                f"{math.degrees(tolerance):.2f} deg): it would step the equilibrium (planned from "
                f"another posture), not executed")
        self._schedule.forget_before(self.t)
        return self._schedule.splice(CommandProgram.of(start, np.vstack([t, beta, n]), program_id))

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
        if timeout is not None:
            timeout = check_range("timeout", timeout, 0.0, math.inf, unit="s", low_open=True)
        self._schedule.forget_before(self.t)
        self._schedule.splice(CommandProgram.stream(self.t, beta, n,
                                                    math.inf if timeout is None else timeout))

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
        """Integrate one fixed step (split at command samples and push edges inside it)."""
        start = self.t
        end = self._origin + (self._steps + 1) * self._options.step
        if self.muscles == "stimulated":
            self._step_stimulated(start, end)
            return
        schedule = self._schedule
        if schedule.deadline_in(start, end):
            self.watchdog_timeouts += 1
        self._integrator.step(self._x, schedule, start, end, self._torque, self._pushes)
        # N of the last substep, taken where the integrator took it (its middle; a program
        # starting at the step's end within KNOT_TOLERANCE is not in force during it)
        knots = schedule.knots_inside(start, end)
        self._n_applied = schedule.piece(knots[-1] if knots else start, end)[2]
        self._steps += 1

    def _step_stimulated(self, start, end):
        """One fixed step with the drives held, switched at the instants of queued drives and
        cut to zero at their timeout."""
        a = start
        while True:
            while self._queued and self._queued[0][0] <= a + KNOT_TOLERANCE:
                at, drives, timeout = self._queued.pop(0)
                self._drives, self._drives_until = drives, at + timeout
            edges = [edge for edge in (self._drives_until, self._queued[0][0] if self._queued
                                       else math.inf) if a + KNOT_TOLERANCE < edge < end - KNOT_TOLERANCE]
            b = min(edges, default=end)
            drives = self._drives if a < self._drives_until - KNOT_TOLERANCE else (0.0, 0.0)
            self._integrator.substep(self._x, b - a, drives, self._torque)
            if b >= end:
                break
            a = b
        self._steps += 1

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
