"""Closed-loop execution of a movement, ROS-free: deviation check, replanning from the measured
state, splicing without a jump, integral action on the holding posture, cancel to a hold.

Time is the plant's (seconds on its clock, e.g. from the joint-state stamps), never wall time,
so the logic works against a plant that runs faster or slower than real time.

What the plant executes is known exactly (:class:`CommandTrack`: the programs sent and when
their t = 0 executes; after the last one the plant holds beta = last beta, N = c_rest). A new
program is stamped to start ``lead`` seconds ahead, at ts; its start state is the measured state
propagated to ts with the nominal model under the commands in force (:func:`predict`), so its
beta[0] is exactly the command at ts: the splice has no step in beta. The lead adapts to the
measured planning time (in plant time); a plan that comes back too late for its splice is
dropped (and counted), never started late.

The measured state: theta, theta_dot from the joint states; c from the plant's state; the
activations a_f = K_f / kappa_f and a_e = K_e / kappa_e from the measured muscle stiffnesses and
the planner's (nominal) kappa, i.e. the activations with which the nominal model produces the
stiffnesses and torque the plant shows (with a 30 % weaker flexor a_f is estimated 30 % low,
which is what predicts its torque right); beta is the command in force (the plant publishes the
command after the clamp of (10), which differs from it only when (10) saturates).

Replanning (``replan`` set): when |theta - theta_planned| exceeds ``deviation_threshold`` within
the first plan's window, at most once per ``min_replan_interval`` and ``max_replans`` times, the
movement is replanned from the measured state to the same Pf over the remaining time (at least
``min_window``). A steady mismatch (a weaker flexor) leaves a static offset under beta = Pf that
no replan with the nominal model removes; after the movement the loop therefore holds with
integral action and damping on the equilibrium command, beta_hold = Pf + integral_gain * integral
(Pf - theta) dt - damping_gain * theta_dot,
sent as short ramps (never a step), bounded by ``max_hold_offset`` (anti-windup).

Cancel: a ramp of ``cancel_ramp`` seconds from the command at ts (beta and N) to a hold at the
joint angle predicted for ts (beta = theta, N = c_rest), beta smooth (smoothstep), N in 1 ms
steps: no step in beta or N.
"""

import math
from dataclasses import dataclass, replace

import numpy as np

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.planning.request import MAX_DURATION, MovementRequest, check_initial_state

#: Default goal tolerance [rad]: the planner's own verdict on reaching Pf (0.5 deg).
DEFAULT_TOLERANCE = math.radians(0.5)
PHASES = ("planning", "executing", "replanning", "holding")


@dataclass(frozen=True)
class ClosedLoopSettings:
    """How the loop decides (SI units, plant time).

    Attributes:
        deviation_threshold: |theta - theta_planned| that triggers a replan [rad] (2 deg).
        min_replan_interval: rate limit: plant time between two replans [s].
        max_replans: replans per goal at most.
        min_window: shortest duration of a replanned movement [s].
        lead: initial splice lead [s]; adapted to the measured planning time (x lead_factor).
        min_lead, max_lead: bounds of the adapted lead [s].
        lead_factor: lead = this times the planning time last measured, in plant time.
        integral_gain: rate of the integral term of beta_hold per rad of error [1/s].
        damping_gain: beta_hold = Pf + integral - damping_gain * theta_dot [s]: the rest
            posture of the model rings (damping ratio 0.06 at 1.7 Hz, docs/plant.md), a pure
            integrator on it oscillates; this term damps it.
        hold_update_period: period of the hold updates [s].
        max_hold_offset: largest |beta_hold - Pf| the integrator may reach [rad].
        settle_window: time within tolerance (and below settle_velocity) that ends a goal [s].
        settle_velocity: |theta_dot| below which the joint counts as still [rad/s].
        max_hold_time: after the movement's end a goal ends within this time at the latest [s].
        cancel_ramp: duration of the ramp to a hold on cancel [s].
        ramp_step: sample spacing of the hold and cancel ramps [s] (1 ms: N changes in 1 ms
            steps, no jump).
        prediction_step: RK4 step of the nominal prediction to the splice time [s].
    """

    deviation_threshold: float = math.radians(2.0)
    min_replan_interval: float = 0.05
    max_replans: int = 20
    min_window: float = 0.2
    lead: float = 0.05
    min_lead: float = 0.01
    max_lead: float = 0.5
    lead_factor: float = 2.0
    integral_gain: float = 3.0
    damping_gain: float = 0.07
    hold_update_period: float = 0.01
    max_hold_offset: float = 0.3
    settle_window: float = 0.2
    settle_velocity: float = 0.02
    max_hold_time: float = 3.0
    cancel_ramp: float = 0.1
    ramp_step: float = 0.001
    prediction_step: float = 0.001


@dataclass(frozen=True)
class Goal:
    """An ExecuteMovement goal in SI units: ``duration`` None = by velocity scaling;
    ``tolerance`` 0 = :data:`DEFAULT_TOLERANCE`."""

    pf: float
    p_h: float = 1.0
    duration: float = None
    replan: bool = False
    tolerance: float = 0.0

    def validated(self, params):
        """The goal with every field checked (InvalidInputError with a sentence otherwise)."""
        request = MovementRequest(params.theta_min, self.pf, self.p_h,
                                  0.25 if self.duration is None else self.duration)
        request = request.validated(params)
        tolerance = check_range("tolerance", self.tolerance, 0.0, math.radians(30.0), unit="rad")
        return replace(self, pf=request.pf, p_h=request.p_h,
                       duration=None if self.duration is None else request.duration,
                       replan=bool(self.replan), tolerance=tolerance or DEFAULT_TOLERANCE)


def measured_state(theta, theta_dot, beta, stiffness_f, stiffness_e, c, params):
    """The planner state (theta, theta_dot, beta, a_f, a_e, c) of a measurement: a_i = K_i /
    kappa_i with the planner's (nominal) kappa (see the module docstring)."""
    return np.array([theta, theta_dot, beta, stiffness_f / params.kappa_f,
                     stiffness_e / params.kappa_e, c], dtype=float)


class CommandTrack:
    """The commands the plant executes, on the plant clock: programs (start [s], 3 x K) and the
    hold after the last one (beta = last beta, N = c_rest), as the plant executes them."""

    def __init__(self, beta, n, c_rest):
        self._programs = []
        self._before = (float(beta), float(n))
        self.c_rest = float(c_rest)

    def add(self, start, commands):
        """A program whose t = 0 executes at ``start``; it replaces what was to come after."""
        commands = np.asarray(commands, dtype=float)
        self._before = self.command_at(start)
        # what started after it is superseded; what ended a second before is history
        self._programs = [(a, c) for a, c in self._programs
                          if a < start and a + c[0, -1] > start - 1.0]
        self._programs.append((float(start), commands))

    def moved(self, old_start, new_start):
        """The plant started the program of ``old_start`` at ``new_start`` (it came late)."""
        self._programs = [(new_start if a == old_start else a, c) for a, c in self._programs]

    def command_at(self, t):
        """(beta, N) in force just after ``t``."""
        program = None
        for start, commands in self._programs:
            if start <= t + 1e-12:
                program = (start, commands)
        if program is None:
            return self._before
        start, (times, beta, n) = program[0], program[1]
        s = t - start
        if s >= times[-1]:
            return float(beta[-1]), self.c_rest
        k = max(int(np.searchsorted(times, s, side="right")) - 1, 0)
        slope = (beta[k + 1] - beta[k]) / (times[k + 1] - times[k])
        return float(beta[k] + slope * (s - times[k])), float(n[k])

    @property
    def end(self):
        """Plant time at which the last program ends (-inf: none)."""
        if not self._programs:
            return -math.inf
        start, commands = self._programs[-1]
        return start + float(commands[0, -1])


def predict(state, t0, t1, track, params, step=0.001):
    """The state at ``t1`` of the nominal model from ``state`` at ``t0`` under the commands of
    ``track`` (RK4, constraint (10) clamped as the plant does; beta is the command)."""
    x = np.array(state, dtype=float)
    x[2] = track.command_at(t0)[0]
    t = t0
    while t < t1 - 1e-12:
        h = min(step, t1 - t)
        beta_start, n = track.command_at(t)
        beta_end = track.command_at(t + h - 1e-9)[0]
        x[2] = beta_start
        x, _ = model.rk4_step(x, np.array([(beta_end - beta_start) / h, n]), h, params,
                              clamp_offset=True)
        t += h
    x[2] = track.command_at(t1)[0]
    return x


def ramp_commands(beta0, beta1, n0, n1, duration, step):
    """3 x K commands over ``duration``: beta smoothstep beta0 -> beta1, N linear n0 -> n1 in
    ``step`` steps (its last sample n1, which the plant's hold continues)."""
    k = max(math.ceil(duration / step), 1)
    t = np.linspace(0.0, duration, k + 1)
    s = t / duration
    beta = beta0 + (beta1 - beta0) * s * s * (3.0 - 2.0 * s)
    n = n0 + (n1 - n0) * np.minimum((np.arange(k + 1) + 1) / k, 1.0)
    return np.vstack([t, beta, n])


@dataclass
class Report:
    """What the loop is doing now (the action's feedback)."""

    phase: str
    elapsed: float
    theta: float
    planned_theta: float
    error: float
    replans: int
    event: str


@dataclass
class Outcome:
    """How a goal ended (the action's result)."""

    success: bool
    final_error: float
    replans: int
    cost: float
    message: str


class ClosedLoopExecutor:
    """One goal's execution against a plant. The driver calls :meth:`start` once, then
    :meth:`update` on each measurement until it returns an :class:`Outcome` (or :meth:`cancel`).

    ``plan(request) -> MotorProgram`` plans; ``now() -> float`` is the plant time now (after a
    plan: how long it took); ``send(start, commands, program, state)`` hands a program to the
    plant, t = 0 at plant time ``start`` (``program``: the MotorProgram, or None for a ramp or hold
    of commands, whose ``state`` is the state predicted at ``start``); ``log(sentence)`` reports
    events.
    """

    def __init__(self, goal, params, track, plan, now, send, settings=ClosedLoopSettings(),
                 log=None, lead=None):
        self.goal, self.params, self.track, self.settings = goal, params, track, settings
        self._plan, self._now, self._send = plan, now, send
        self._log = log or (lambda sentence: None)
        self.lead = settings.lead if lead is None else lead
        self.replans = 0
        self.late_plans = 0
        self.events = []
        self.cost = math.nan
        self.phase = "planning"
        self._program = None  # the latest plan: (start, MotorProgram)
        self._end = math.nan  # plant time of the (latest planned) movement's end
        self._deadline = math.nan  # the first plan's end: no replans after it
        self._last_replan = -math.inf
        self._last_hold = -math.inf
        self._beta_hold = goal.pf
        self._integral = 0.0
        self._settled_since = None
        self._event = ""
        self.history = []  # (t, theta) measured, for figures

    # -- planning and splicing -----------------------------------------------------------------
    def _event_log(self, sentence):
        self._event = sentence
        self.events.append(sentence)
        self._log(sentence)

    def _spliced_plan(self, t, x_measured, duration, attempts=3):
        """Plan from the state predicted at t + lead, hand it over stamped for then; returns the
        program, or None (infeasible or always too late)."""
        base = t
        for _ in range(attempts):
            splice = base + self.lead
            x = predict(x_measured, t, splice, self.track, self.params,
                        self.settings.prediction_step)
            try:
                check_initial_state(x, self.params)
            except InvalidInputError as error:
                self._event_log(f"no plan from t = {splice:.3f} s: predicted state invalid ({error})")
                return None
            request = MovementRequest.from_state(x, self.goal.pf, self.goal.p_h, duration)
            program = self._plan(request)
            now = self._now()
            used = now - base
            self.lead = min(max(self.settings.lead_factor * used, self.settings.min_lead),
                            self.settings.max_lead)
            if not program.success:
                self._event_log(f"plan from t = {splice:.3f} s failed: {program.message}")
                return None
            if now > splice - 0.25 * self.settings.min_lead:
                self.late_plans += 1
                self._event_log(f"plan for t = {splice:.3f} s took {used:.3f} s of plant time, "
                                f"too late for its splice: dropped, lead now {self.lead:.3f} s")
                base = now
                continue
            commands = program.commands()
            self.track.add(splice, commands)
            self._send(splice, commands, program)
            self._program = (splice, program)
            return program
        return None

    def start(self, t, x_measured):
        """Plan from the measured state and hand the program over; an Outcome if impossible."""
        duration = self.goal.duration
        if duration is None:
            scaled = self._plan(MovementRequest(float(x_measured[0]), self.goal.pf, self.goal.p_h,
                                                None))
            if not scaled.success:
                return self._finish(False, x_measured[0], f"no duration by velocity scaling: "
                                    f"{scaled.message}")
            duration = scaled.request.duration
        program = self._spliced_plan(t, x_measured, duration)
        if program is None:
            return self._finish(False, x_measured[0], "no program could be planned: "
                                + (self.events[-1] if self.events else "unknown reason"))
        self.cost = program.cost
        self._end = self._program[0] + program.request.duration
        self._deadline = self._end  # replans only within the movement's window
        self.phase = "executing"
        self._event_log(f"planned {math.degrees(x_measured[0]):.1f} -> "
                        f"{math.degrees(self.goal.pf):.1f} deg in {duration:.3f} s, J = "
                        f"{program.cost:.4g}, starts at t = {self._program[0]:.3f} s")
        return None

    def planned_theta(self, t):
        """The latest plan's theta at plant time ``t`` (its start before, Pf after)."""
        if self._program is None:
            return math.nan
        start, program = self._program
        return float(np.interp(t - start, program.t, program.theta))

    # -- the loop ------------------------------------------------------------------------------
    def update(self, t, x_measured):
        """One measurement at plant time ``t``: replan, hold update, or finish (an Outcome)."""
        theta, theta_dot = float(x_measured[0]), float(x_measured[1])
        self.history.append((t, theta))
        s = self.settings
        if self.goal.replan and t < self._end and t < self._deadline:
            error = theta - self.planned_theta(t)
            if (abs(error) > s.deviation_threshold and t - self._last_replan >= s.min_replan_interval
                    and self.replans < s.max_replans):
                self._replan(t, x_measured, error)
        elif t >= self._end:
            self.phase = "holding"
            if self.goal.replan and t - self._last_hold >= s.hold_update_period:
                self._hold_update(t, x_measured)
        return self._check_done(t, theta, theta_dot)

    def _replan(self, t, x_measured, error):
        self.phase = "replanning"
        self._last_replan = t
        s_min = self.settings.min_window
        window = max(self._end - (t + self.lead), s_min)
        program = self._spliced_plan(t, x_measured, min(window, MAX_DURATION))
        if program is not None:
            self.replans += 1
            self._end = self._program[0] + program.request.duration
            self._event_log(
                f"replan {self.replans} at t = {t:.3f} s: theta off the plan by "
                f"{math.degrees(error):+.2f} deg; from the measured state to "
                f"{math.degrees(self.goal.pf):.1f} deg in {program.request.duration:.3f} s"
                f"{' (minimum window)' if window <= s_min else ''}, spliced at "
                f"t = {self._program[0]:.3f} s")
        self.phase = "executing"

    def _hold_update(self, t, x_measured):
        s = self.settings
        theta, theta_dot = float(x_measured[0]), float(x_measured[1])
        dt = min(t - self._last_hold, 2.0 * s.hold_update_period) if math.isfinite(
            self._last_hold) else s.hold_update_period
        self._last_hold = t
        low, high = -s.max_hold_offset, s.max_hold_offset
        # anti-windup of the controller's own state (not a clip of a command)
        self._integral = min(max(self._integral + s.integral_gain * (self.goal.pf - theta) * dt,
                                 low), high)
        offset = self._integral - s.damping_gain * theta_dot
        self._beta_hold = self.goal.pf + min(max(offset, low), high)
        start = max(t + s.min_lead, self.track.end)
        beta0, n0 = self.track.command_at(start)
        commands = ramp_commands(beta0, self._beta_hold, n0, self.params.c_rest,
                                 s.hold_update_period, s.ramp_step)
        x = predict(x_measured, t, start, self.track, self.params, s.prediction_step)
        self.track.add(start, commands)
        self._send(start, commands, None, x)
        self._event = (f"holding: beta_hold = {math.degrees(self._beta_hold):.2f} deg "
                       f"({math.degrees(self._beta_hold - self.goal.pf):+.2f} deg from Pf)")

    def _check_done(self, t, theta, theta_dot):
        s, error = self.settings, abs(theta - self.goal.pf)
        if t < self._end:
            return None
        still = abs(theta_dot) <= s.settle_velocity and (error <= self.goal.tolerance
                                                         or not self.goal.replan)
        if still:
            self._settled_since = t if self._settled_since is None else self._settled_since
            if t - self._settled_since >= s.settle_window:
                reached = error <= self.goal.tolerance
                return self._finish(reached, theta, "reached" if reached else "settled")
        else:
            self._settled_since = None
        if t - self._end >= s.max_hold_time:
            return self._finish(error <= self.goal.tolerance, theta,
                                f"still moving or off target after {s.max_hold_time:g} s")

    def _finish(self, success, theta, how):
        error = abs(float(theta) - self.goal.pf)
        message = (f"{how}: {math.degrees(error):.3f} deg from Pf = "
                   f"{math.degrees(self.goal.pf):.1f} deg (tolerance "
                   f"{math.degrees(self.goal.tolerance):.2f} deg), {self.replans} replans"
                   f"{f', {self.late_plans} late plans dropped' if self.late_plans else ''}")
        return Outcome(bool(success), error, self.replans, float(self.cost), message)

    def report(self, t, theta):
        """The feedback now."""
        planned = self.planned_theta(t) if t < self._end else self.goal.pf
        start = self._program[0] if self._program else t
        return Report(self.phase, t - start, float(theta), planned, float(theta) - planned,
                      self.replans, self._event)

    def cancel(self, t, x_measured):
        """Hand over a ramp to a hold at the joint angle predicted for the splice (no step in
        beta or N); returns the plant time at which the hold is reached."""
        s = self.settings
        start = t + max(self.lead, s.min_lead)
        x = predict(x_measured, t, start, self.track, self.params, s.prediction_step)
        beta0, n0 = self.track.command_at(start)
        commands = ramp_commands(beta0, float(x[0]), n0, self.params.c_rest, s.cancel_ramp,
                                 s.ramp_step)
        self.track.add(start, commands)
        self._send(start, commands, None, x)
        self.phase = "holding"
        self._event_log(f"cancelled at t = {t:.3f} s: ramp to a hold at "
                        f"{math.degrees(x[0]):.1f} deg from t = {start:.3f} s")
        return start + s.cancel_ramp


def simulate(goal, params, plant_params, planner, settings=ClosedLoopSettings(), theta0=None,
             push=None, latency=0.04, sample_period=0.005, extra_time=0.0):
    """Run one goal against :class:`~elbow_motor_program.core.execution.plant.PlantSimulator` with
    ``plant_params`` (the loop plans with ``params``), from rest at ``theta0``: measurements
    every ``sample_period``, each plan taking ``latency`` seconds of plant time (the plant runs
    on meanwhile), ``push`` = (torque [N*m], delay after the first program's start [s],
    duration [s]). Runs ``extra_time`` beyond the goal's end. Returns a dict: outcome, t,
    theta (every sample), first program and its start, events, late plans, and the ramps and
    holds sent as (start, predicted state)."""
    from elbow_motor_program.core.planning.service import plan as plan_movement
    from elbow_motor_program.core.execution.plant import PlantSimulator

    goal = goal.validated(params)
    plant = PlantSimulator(plant_params, theta=goal.pf if theta0 is None else theta0)
    state = plant.state
    track = CommandTrack(state.beta_command, state.N, params.c_rest)
    first, ramps = {}, []

    def plan(request):
        program = plan_movement(request, params, planner=planner)
        plant.advance_to(plant.t + latency)
        return program

    def send(start, commands, program, state=None):
        if program is None:
            ramps.append((start, state))
        if program is not None and not first:
            first.update(start=start, program=program)
            if push is not None:
                plant.add_push(push[0], start + push[1], push[2])
        plant.load_program(commands, start_time=max(start, plant.t))

    def measure():
        s = plant.state
        beta = track.command_at(s.t)[0]
        return s.t, measured_state(s.theta, s.theta_dot, beta, s.K_f, s.K_e, s.c, params)

    executor = ClosedLoopExecutor(goal, params, track, plan, lambda: plant.t, send, settings)
    times, thetas = [], []
    outcome = executor.start(*measure())
    while outcome is None:
        plant.advance_to(plant.t + sample_period)
        t, x = measure()
        times.append(t)
        thetas.append(x[0])
        outcome = executor.update(t, x)
    end = plant.t
    while plant.t < end + extra_time - 1e-9:
        plant.advance_to(plant.t + sample_period)
        times.append(plant.t)
        thetas.append(plant.state.theta)
    return {"outcome": outcome, "t": np.array(times), "theta": np.array(thetas),
            "program": first.get("program"), "start": first.get("start", math.nan),
            "events": executor.events, "late_plans": executor.late_plans, "ramps": ramps}
