"""Closed-loop execution of a movement, ROS-free: the logic of the ``~/execute`` action.

Time is the plant's (seconds on its clock, the joint-state stamps), never wall time, so the
logic works against a plant that runs faster or slower than real time.

What the loop knows of the limb is a :class:`~elbow_motor_program.core.execution.tracker.LimbTracker`:
the commands sent (a mirror of the plant's schedule), the observed state (theta, theta_dot
measured; activations and co-activation from eqs. (5)-(7) under the commands) and the estimate
of the mismatch (strengths, inertia, viscosity, external torque). Every program the loop hands
over starts at a splice instant ahead of the measurement, planned from the state predicted for
that instant, so its beta[0] is the command in force there: no step.

* The movement: planned from the observed state to Pf (the first program, lead adapted to the
  measured planning time); with ``replan``, replanned from the predicted state on the estimated
  model when theta leaves the plan by ``deviation_threshold`` or the estimated model predicts the
  running program to miss Pf by ``predicted_error_threshold`` (at most one per
  ``min_replan_interval``), on ``replan_intervals`` intervals (fast: a small grid, warm-started).
* The stop (cancel, preemption by a stop, any stop path): a planned stop, from the state
  predicted at the splice to rest, minimal effort, the final posture free within the joint range
  and theta(t) kept within ``stop_overshoot`` past where the movement would have been at the
  splice wherever the limb can keep it (a soft window: at peak velocity the model's activation
  lags (5), (7) need more), on ``stop_intervals`` intervals. A plan not ready before its splice
  is made again once from a lead grown to its latency (at most ``max_stop_lead``); if that
  misses too, or the lead would be longer, the damped hold takes over at once (logged): damping
  only about where the limb is while it moves, then held where it slowed. A replan that cannot
  start (the predicted state outside constraints (9), (10)) hands the limb to the damped hold.
* Late starts: a program the plant starts after its stamp (it arrived late) moves in the mirror
  to where the plant runs it (:meth:`ClosedLoopExecutor.plant_started`).
* Refusals: a program the plant refuses is withdrawn from the mirror with the programs that
  continued it (and gets back what its splice dropped); refused hold updates are made again
  (``max_refused_holds``), a refused first program is planned again (``max_refused_starts``),
  a refused replan leaves the loop on the program before it (``max_refused_replans``); any
  other refusal ends the goal.
* The hold, after every movement and stop: the damped hold law of
  :mod:`~elbow_motor_program.core.execution.hold` (damping always; integral action and the
  estimated equilibrium with ``replan``), sent as short ramps (never a step) every
  ``hold_update_period``.

A goal ends (an :class:`Outcome`) when the limb is still within tolerance of Pf (reached), when
it is at rest after a stop (cancelled, stopped), or after ``max_hold_time`` past the movement's
end.
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.execution.commands import CommandProgram
from elbow_motor_program.core.execution.hold import HoldGains, HoldLaw
from elbow_motor_program.core.model import dynamics
from elbow_motor_program.core.planning.request import MAX_DURATION, MovementRequest, check_initial_state

#: Default goal tolerance [rad]: the planner's own verdict on reaching Pf (0.5 deg).
DEFAULT_TOLERANCE = math.radians(0.5)
PHASES = ("planning", "executing", "replanning", "holding", "stopping")
#: What a program handed to the plant is (MotorProgram.msg's purpose constants).
PURPOSES = ("movement", "replan", "stop", "hold")


@dataclass(frozen=True)
class ClosedLoopSettings:
    """How the loop decides (SI units, plant time).

    Attributes:
        deviation_threshold: |theta - theta_planned| that triggers a replan [rad] (2 deg).
        predicted_error_threshold: |theta(end) - Pf| predicted by the estimated model for the
            running program that triggers a replan [rad] (0.5 deg, the matrix's target on the
            final error: on benchmarks/bench_closed_loop.py 1 deg left 23 of 54 cases missing
            a target, 0.5 deg 19); confirm_prediction: only when two successive estimates
            predict it (off: on the matrix it meets 42 of 54 cases against 37 but raises the
            overshoot of a 100 ms push on 20 deg from 2.8 to 9.5 deg).
        min_replan_interval: plant time between two replans at least [s].
        max_replans: replans per goal at most.
        min_window: shortest duration of a replanned movement [s].
        lead: splice lead of replans and preempting plans [s]; stop_lead: of planned stops
            (a cold solve: a little longer) [s].
        start_lead: lead of a program planned from rest, after its plan is ready [s].
        first_lead_factor: a goal's first program is spliced this many times the latency of
            the last goal's first plan ahead of the measurement it is planned from, but not more
            than max_first_lead [s] (1 s: a slow movement's first plan with the planner's
            second start takes 0.3-0.9 s; the limb rests meanwhile, and a fast goal right after
            such a goal starts as late, its own first plan then sets the next lead).
        replan_intervals, stop_intervals: grids of replans and stops (precompiled by
            ``make build``); windows longer than ``small_grid_limit`` use the default grid.
        small_grid_limit: longest window planned on the small grids [s].
        stop_duration: duration of a planned stop [s].
        max_stop_lead: a planned stop that missed its splice is planned again from a lead of
            1.5 times the latency it took, but not from more than this [s]: then the damped
            hold takes over at once (seen on an overloaded host: a stop planned again 1.4 s
            after a cancel, when the 1.5 s movement had already reached its end).
        stop_overshoot: how far past where the movement would have been at the splice the
            stop may go [rad] (a soft bound); stop_backlash: and back [rad].
        hold: the hold law's gains (core.execution.hold).
        hold_update_period: period of the hold's ramps [s].
        max_refused_holds: hold updates the plant may refuse in a goal (each withdrawn with
            those sent after it; the next made from what the plant runs) before the goal
            ends: on a busy host an update can arrive later than the plant's max_start_delay.
        max_refused_starts: how often a refused first program (stale on arrival, say: the
            limb has not moved) is planned again, from a doubled lead, before the goal ends.
        max_refused_replans: replans the plant may refuse in a goal (each withdrawn with those
            sent after it; the plant runs the program before it, and the next replan starts
            from there) before the goal ends.
        settle_window: time within tolerance and still that ends a goal [s].
        settle_velocity: |theta_dot| below which the joint counts as still [rad/s].
        rest_velocity, rest_window: a stop ends when |theta_dot| stays below rest_velocity
            for rest_window [s].
        dormant_after: the hold stops sending once the limb has been still this long [s]; it
            wakes when |theta_dot| exceeds rest_velocity.
        max_hold_time: after the movement's end a goal ends within this time at the latest [s].
        ramp_step: sample spacing of the hold ramps [s] (N changes in these steps, no jump).
        prediction_step: the plant's integration step, the predictions' grid [s].
    """

    deviation_threshold: float = math.radians(2.0)
    predicted_error_threshold: float = math.radians(0.5)
    confirm_prediction: bool = False
    min_replan_interval: float = 0.05
    max_replans: int = 20
    min_window: float = 0.2
    lead: float = 0.04
    stop_lead: float = 0.06
    start_lead: float = 0.02
    first_lead_factor: float = 2.0
    max_first_lead: float = 1.0
    replan_intervals: int = 40
    stop_intervals: int = 40
    small_grid_limit: float = 0.4
    stop_duration: float = 0.35
    max_stop_lead: float = 0.4
    stop_overshoot: float = math.radians(5.0)
    stop_backlash: float = math.radians(2.0)
    hold: HoldGains = field(default_factory=HoldGains)
    hold_update_period: float = 0.01
    max_refused_holds: int = 5
    max_refused_starts: int = 2
    max_refused_replans: int = 3
    settle_window: float = 0.2
    settle_velocity: float = 0.02
    rest_velocity: float = 0.05
    rest_window: float = 0.1
    dormant_after: float = 1.0
    max_hold_time: float = 3.0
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
    estimate: object = None


@dataclass
class Outcome:
    """How a goal ended (the action's result): ``status`` "succeeded", "aborted" or
    "canceled"; ``final_theta`` where the limb is [rad]."""

    success: bool
    final_error: float
    replans: int
    cost: float
    message: str
    status: str = "aborted"
    final_theta: float = math.nan
    estimate: object = None


def ramp_commands(beta0, beta1, n0, n1, duration, step):
    """3 x K commands over ``duration``: beta smoothstep beta0 -> beta1, N linear n0 -> n1 in
    ``step`` steps (its last sample n1, which the plant's hold continues)."""
    k = max(math.ceil(duration / step), 1)
    t = np.linspace(0.0, duration, k + 1)
    s = t / duration
    beta = beta0 + (beta1 - beta0) * s * s * (3.0 - 2.0 * s)
    n = n0 + (n1 - n0) * np.minimum((np.arange(k + 1) + 1) / k, 1.0)
    return np.vstack([t, beta, n])


def program_states(program):
    """6 x K planned states of a core MotorProgram (planner order)."""
    return np.vstack([program.theta, program.theta_dot, program.beta, program.a_f, program.a_e,
                      program.c])


class ClosedLoopExecutor:
    """One goal's execution. The driver feeds every measurement to ``tracker``
    (:meth:`LimbTracker.measure`) and then calls :meth:`update`; :meth:`start` once first.

    ``plan(request, params, intervals) -> MotorProgram`` plans (through the planning service);
    ``now() -> float`` is the plant time now (after a plan: how long it took);
    ``send(program, states, purpose, motor_program)`` hands a
    :class:`~elbow_motor_program.core.execution.commands.CommandProgram` to the plant with its
    6 x K planned or predicted states, ``purpose`` one of :data:`PURPOSES`, ``motor_program``
    the core MotorProgram it came from (None for a hold); ``log(sentence)`` reports events."""

    def __init__(self, goal, tracker, plan, now, send, settings=ClosedLoopSettings(), log=None,
                 start_lead=None, new_id=None):
        self.goal, self.tracker, self.settings = goal, tracker, settings
        self.params = tracker.nominal
        self._plan, self._now, self._send = plan, now, send
        self._log = log or (lambda sentence: None)
        self._new_id = new_id or (lambda: "")
        self.first_lead = 0.1 if start_lead is None else start_lead
        self.replans = 0
        self.late_plans = 0
        self.events = []
        self.cost = math.nan
        self.phase = "planning"
        self._movement = None  # (start, MotorProgram) of the latest plan
        self._movement_id = None  # the id of its program
        self._end = math.nan  # plant time of the (latest planned) movement's end
        self._deadline = math.nan  # the first plan's end: no replans after it
        self._last_replan = -math.inf
        self._last_prediction_check = -math.inf
        self._estimates_seen = 0
        self._predicted_miss = 0.0
        self._hold = None  # HoldLaw
        self._hold_until = math.inf  # holds start after the schedule's end, or from here
        self._last_hold = -math.inf
        self._braking = False  # a stop's fallback hold, the limb not yet slow
        self._settled_since = None
        self._stop = None  # (reason, status) once stopping
        self._stop_reference = math.nan
        self._event = ""
        self.plan_latencies = []  # plant time from a measurement to a replan's or stop's plan [s]
        self.sent = {}  # program id -> purpose
        self.refused_holds = 0
        self.refused_starts = 0
        self.refused_replans = 0
        self.outcome = None
        self._still_since = None  # the hold's dormancy
        self._last_measurement = -math.inf

    # -- helpers -------------------------------------------------------------------------------
    def _event_log(self, sentence):
        self._event = sentence
        self.events.append(sentence)
        self._log(sentence)

    def _hand_over(self, start, commands, states, purpose, program=None):
        # it continues what the loop believes the plant runs (refused if another came between)
        command_program = CommandProgram.of(start, commands, self._new_id(),
                                            supersedes=self.tracker.schedule.latest_id)
        self.tracker.sent(command_program)
        self.sent[command_program.program_id] = purpose
        if program is not None:
            self._movement_id = command_program.program_id
        self._send(command_program, states, purpose, program)
        return command_program

    def plant_started(self, program_id, start):
        """The plant accepted a program this goal sent and starts it at ``start`` [s]: later
        than its stamp if it arrived late (within the plant's max_start_delay it runs from its
        arrival). The mirror of the plant's commands, and the plan's timeline if it is the
        latest plan, follow, so that a replan continues what the plant really runs."""
        program = next((p for p in self.tracker.schedule.programs
                        if p.program_id == program_id), None)
        if program is None or abs(start - program.start) < 1e-4:
            return
        delay = start - program.start
        if not self.tracker.shifted(program_id, start, self.sent.get(program_id) != "hold"):
            return
        if program_id == self._movement_id and self._movement is not None:
            self._movement = (self._movement[0] + delay, self._movement[1])
            self._end += delay
            if self.sent.get(program_id) == "movement":
                self._deadline += delay
        if self.sent.get(program_id) != "hold":  # (holds: up to a hundred a second)
            self._event_log(f"the plant started the {self.sent.get(program_id)} program "
                            f"{1000 * delay:.1f} ms after its stamp (it arrived late): the "
                            "loop's mirror follows")

    def _grid(self, window):
        return (self.settings.replan_intervals if window <= self.settings.small_grid_limit
                else 100)

    def _planned(self, request, intervals):
        """The plan, and its latency in plant time; None if the request is invalid."""
        try:
            return self._plan(request, self.tracker.planning_params() if self.goal.replan
                              else self.params, intervals)
        except InvalidInputError as error:
            self._event_log(f"no plan: {error}")
            return None

    # -- the first plan ------------------------------------------------------------------------
    def _start_again(self):
        """The first program (and what continued it) was refused, so the limb rests under the
        commands before it: forget the movement, resynchronise the observed state (its
        activations were propagated under the withdrawn commands), restart the estimate (its
        samples were fitted against them) and plan again from a doubled lead."""
        self.refused_starts += 1
        t, x = self.tracker.state
        self.tracker.resync(t, float(x[0]), float(x[1]))
        self.tracker.restart_estimate()
        self.first_lead = min(max(2.0 * self.first_lead, self.settings.start_lead),
                              self.settings.max_first_lead)
        self._event_log(f"planning the movement again from t = {t:.3f} s with a lead of "
                        f"{self.first_lead:.3f} s")
        self.phase, self.replans, self.cost = "planning", 0, math.nan
        self._movement, self._end, self._deadline = None, math.nan, math.nan
        self._hold, self._hold_until, self._last_hold = None, math.inf, -math.inf
        self._last_replan, self._last_prediction_check = -math.inf, -math.inf
        self._estimates_seen, self._predicted_miss, self._settled_since = 0, 0.0, None
        return self.start(t)

    def start(self, t):
        """Plan from the observed state and hand the program over; an Outcome if impossible."""
        duration = self.goal.duration
        _, x = self.tracker.state
        if duration is None:
            scaled = self._planned(MovementRequest(float(x[0]), self.goal.pf, self.goal.p_h,
                                                   None), 100)
            if scaled is None or not scaled.success:
                return self._finish(False, x[0], "no duration by velocity scaling: "
                                    + (scaled.message if scaled else self._event))
            duration = scaled.request.duration
        base = t
        for _ in range(3):
            splice = base + self.first_lead
            x = self.tracker.predict(splice)
            try:
                check_initial_state(x, self.params)
            except InvalidInputError as error:
                return self._finish(False, x[0], f"no program: predicted state invalid ({error})")
            program = self._planned(MovementRequest.from_state(x, self.goal.pf, self.goal.p_h,
                                                               duration), 100)
            if program is None:
                return self._finish(False, x[0], f"no program could be planned: {self._event}")
            now = self._now()
            self.first_lead = min(max(self.settings.first_lead_factor * (now - base),
                                      self.settings.start_lead), self.settings.max_first_lead)
            if not program.success:
                return self._finish(False, x[0], f"no program could be planned: {program.message}")
            if now > splice - 0.25 * self.settings.start_lead:
                self.late_plans += 1
                self._event_log(f"the first plan for t = {splice:.3f} s took {now - base:.3f} s "
                                f"of plant time, too late for its splice: planned again")
                base = now
                continue
            self._movement = (splice, program)
            self.cost = program.cost
            self._end = self._deadline = splice + program.request.duration
            self.phase = "executing"
            self._event_log(f"planned {math.degrees(x[0]):.1f} -> {math.degrees(self.goal.pf):.1f} "
                            f"deg in {duration:.3f} s, J = {program.cost:.4g}, starts at "
                            f"t = {splice:.3f} s")
            # last: a plant that refuses it at once plans again from here (_start_again)
            self._hand_over(splice, program.commands(), program_states(program), "movement",
                            program)
            return self.outcome  # None, unless a refusal at once ended the goal
        return self._finish(False, x[0], "no program could be planned in time: " + self._event)

    def planned_theta(self, t):
        """The latest plan's theta at plant time ``t`` (its start before, its end after)."""
        if self._movement is None:
            return math.nan
        start, program = self._movement
        return float(np.interp(t - start, program.t, program.theta))

    # -- the loop ------------------------------------------------------------------------------
    def update(self, t):
        """The tracker holds a new measurement at plant time ``t``: replan, hold, or finish
        (the Outcome, once); after the Outcome the hold goes on (until the next goal)."""
        _, x = self.tracker.state
        theta, theta_dot = float(x[0]), float(x[1])
        s = self.settings
        self._last_measurement = t
        if self.outcome is None and self._stop is None and self.goal.replan \
                and self.phase in ("executing", "replanning") and t < self._deadline:
            self._check_replan(t, theta)
        if t >= self._end:
            if self.phase != "holding":
                self._begin_hold(self._hold_target())
            if self._awake(t, theta_dot) and t - self._last_hold >= s.hold_update_period - 1e-9:
                self._hold_update(t, theta)
        if self.outcome is not None:
            return None
        self.outcome = self._check_done(t, theta, theta_dot)
        return self.outcome

    @property
    def dormant(self):
        """The hold has stopped sending (the limb has been still for dormant_after)."""
        return (self.phase == "holding" and self._still_since is not None
                and self._last_measurement - self._still_since >= self.settings.dormant_after)

    def _awake(self, t, theta_dot):
        """Whether the hold sends: not once the limb has been still for dormant_after."""
        s = self.settings
        if abs(theta_dot) > s.rest_velocity:
            self._still_since = None
            return True
        if abs(theta_dot) <= s.settle_velocity:
            self._still_since = t if self._still_since is None else self._still_since
        return self._still_since is None or t - self._still_since < s.dormant_after

    def _check_replan(self, t, theta):
        s = self.settings
        if t - self._last_replan < s.min_replan_interval or self.replans >= s.max_replans:
            return
        error = theta - self.planned_theta(t)
        if abs(error) > s.deviation_threshold:
            self._replan(t, f"theta off the plan by {math.degrees(error):+.2f} deg")
            return
        count = self.tracker.estimate.samples
        if count != self._estimates_seen and t - self._last_prediction_check >= s.min_replan_interval:
            self._estimates_seen, self._last_prediction_check = count, t
            end = self.tracker.predict(self._end)
            miss = float(end[0]) - self.goal.pf
            previous, self._predicted_miss = self._predicted_miss, miss
            # with confirm_prediction two successive estimates must agree
            confirmed = not s.confirm_prediction or (
                previous * miss > 0 and abs(previous) > s.predicted_error_threshold)
            if abs(miss) > s.predicted_error_threshold and confirmed:
                self._predicted_miss = 0.0
                self._replan(t, f"the estimated model predicts Pf missed by "
                                f"{math.degrees(miss):+.2f} deg")

    def _replan(self, t, why):
        s = self.settings
        self.phase = "replanning"
        self._last_replan = t
        splice = t + s.lead
        window = min(max(self._end - splice, s.min_window), MAX_DURATION)
        x = self.tracker.predict(splice)
        try:
            check_initial_state(x, self.params)
        except InvalidInputError as error:
            # no program can start from there (the limb pushed beyond what eqs. (6), (9), (10)
            # allow): the running program no longer fits the limb, the damped hold takes over
            self._event_log(f"no replan from t = {splice:.3f} s: predicted state invalid "
                            f"({error}): the damped hold towards Pf takes over at once")
            self._end = t
            self._movement = None
            self._hold_until = t
            self._begin_hold(self.goal.pf)
            self._last_hold = -math.inf
            self._hold_update(t, float(self.tracker.state[1][0]))
            return
        program = self._planned(MovementRequest.from_state(x, self.goal.pf, self.goal.p_h, window),
                                self._grid(window))
        now = self._now()
        self.plan_latencies.append(now - t)
        if program is None or not program.success:
            self._event_log(f"replan from t = {splice:.3f} s failed: "
                            f"{program.message if program else self._event}")
        elif now > splice - 0.25 * s.start_lead:
            self.late_plans += 1
            self._event_log(f"replan for t = {splice:.3f} s took {now - t:.3f} s of plant time, "
                            "too late for its splice: dropped")
        else:
            self.replans += 1
            self._hand_over(splice, program.commands(), program_states(program), "replan", program)
            self._movement = (splice, program)
            self._end = splice + program.request.duration
            self._event_log(f"replan {self.replans} at t = {t:.3f} s: {why}; from the predicted "
                            f"state to {math.degrees(self.goal.pf):.1f} deg in "
                            f"{program.request.duration:.3f} s, spliced at t = {splice:.3f} s "
                            f"(planned in {1000 * (now - t):.1f} ms)")
        self.phase = "executing"

    # -- the hold ------------------------------------------------------------------------------
    def _hold_target(self):
        """Pf of a movement; after a stop the posture it planned to rest at."""
        if self._stop is not None and self._movement is not None:
            return float(self._movement[1].theta[-1])
        return self.goal.pf

    def _begin_hold(self, pf, params=None):
        params = params or (self.tracker.planning_params() if self.goal.replan else self.params)
        beta_eq = pf + dynamics.rest_offset(params)
        gains = self.settings.hold
        if not self.goal.replan or self._stop is not None:
            # open loop: damping only, the paper's equilibrium; after a stop: damping only
            # too, the limb rests where the stop brought it (no creep towards a posture)
            gains = replace(gains, integral_gain=0.0)
        self._hold = HoldLaw(pf, beta_eq, gains)
        self.phase = "holding"

    def _hold_update(self, t, theta):
        s = self.settings
        self._last_hold = t
        # after the program's end (a movement, a stop); after a fallback at once; never before
        # start_lead from now (the measurement at t may be old by the time the hold is made)
        start = max(max(t, self._now()) + s.start_lead,
                    min(self.tracker.schedule.end, self._hold_until))
        middle = start + 0.5 * s.hold_update_period
        velocity = float(self.tracker.predict(middle)[1])
        if self._braking and abs(velocity) > s.rest_velocity:
            # the fallback of a stop, the limb still moving: damping only about where it is
            # (held at a fixed posture, the limb swung past it and was pulled back)
            self._hold.beta_eq += theta - self._hold.pf
            self._hold.pf = theta
        else:
            self._braking = False
        beta = self._hold.command(t, theta, velocity)
        beta0, n0 = self.tracker.schedule.command_at(start)
        commands = ramp_commands(beta0, beta, n0, self.params.c_rest, s.hold_update_period,
                                 s.ramp_step)
        states = self._ramp_states(start, commands)
        self._hand_over(start, commands, states, "hold")
        self._event = (f"holding at {math.degrees(self._hold.pf):.2f} deg: beta = "
                       f"{math.degrees(beta):.2f} deg")

    def _ramp_states(self, start, commands):
        """The states the model predicts along a ramp starting at ``start``."""
        return self.tracker.predict_along(CommandProgram.of(start, commands))

    # -- stops ---------------------------------------------------------------------------------
    def stop(self, t, reason, status="canceled"):
        """Plan a stop (cancel, preemption by a stop, any stop path); the goal then ends when
        the limb is at rest (``status`` "canceled" or "aborted"). A plan that misses its splice
        is made again once, from a lead grown to the latency it took (at most
        ``max_stop_lead``; the running program, a
        planned movement to rest, goes on meanwhile); only then does a damped hold take over."""
        if self._stop is not None:
            return
        s = self.settings
        self._stop = (reason, status)
        self.phase = "stopping"
        begin, lead, took = t, s.stop_lead, []
        for _ in range(2):
            program, splice, now = self._plan_stop(begin, begin + lead)
            took.append(now - begin)
            if program is not None and program.success and now <= splice - 0.25 * s.start_lead:
                reference, direction = self._stop_window
                self._hand_over(splice, program.commands(), program_states(program), "stop",
                                program)
                self._movement = (splice, program)
                self._end = splice + program.request.duration
                late = (f"; the first plan took {took[0]:.3f} s of plant time, too late for its "
                        f"splice, planned again" if len(took) > 1 else "")
                self._event_log(
                    f"{reason} at t = {t:.3f} s: planned stop (planned in {1000 * took[-1]:.1f} "
                    f"ms{late}) from t = {splice:.3f} s to rest at "
                    f"{math.degrees(program.theta[-1]):.1f} deg in "
                    f"{program.request.duration:.2f} s (excursion to "
                    f"{math.degrees(max(program.theta, key=lambda v: direction * v)):.1f} deg; the "
                    f"movement would have been at {math.degrees(reference):.1f} deg)")
                return
            if program is None or not program.success:
                break
            self.late_plans += 1
            begin, lead = now, max(s.stop_lead, 1.5 * (now - begin) + s.start_lead)
            if lead > s.max_stop_lead:
                break  # a stop that late would let the movement run on: hold at once
        why = ("not ready in time" if program is not None and program.success
               else f"failed ({program.message if program else self._event})")
        # the running program goes on until the hold's first ramp can start: hold where the
        # limb is predicted then (the posture at the cancel has been left meanwhile)
        held = float(self.tracker.predict(max(t, now) + s.start_lead)[0])
        self._event_log(f"{reason} at t = {t:.3f} s: the planned stop {why} after "
                        f"{' and '.join(f'{v:.3f}' for v in took)} s of plant time: damped hold "
                        f"at the posture predicted for its start, {math.degrees(held):.1f} deg, "
                        "instead")
        self._end = t
        self._movement = None
        self._hold_until = t  # the hold supersedes the running program at once
        self._begin_hold(held)
        self._braking = True
        self._last_hold = -math.inf
        self._hold_update(t, float(self.tracker.state[1][0]))

    def _plan_stop(self, t, splice):
        """(the planned stop from the state predicted at ``splice`` or None, splice, plant time
        after planning); sets the stop's reference (where the movement would have been) and
        direction in ``_stop_window``."""
        s = self.settings
        x = self.tracker.predict(splice)
        moving = self._movement is not None and t < self._end
        reference = self.planned_theta(splice) if moving else float(x[0])
        self._stop_reference = reference
        direction = math.copysign(1.0, x[1]) if abs(x[1]) > 1e-3 else (
            math.copysign(1.0, self.goal.pf - reference) if moving else 1.0)
        self._stop_window = (reference, direction)
        ahead, back = reference + direction * s.stop_overshoot, reference - direction * s.stop_backlash
        p = self.params
        request = MovementRequest.stop(
            x, s.stop_duration, (p.theta_min, p.theta_max),
            (min(ahead, back), max(ahead, back)), p_h=1.0)
        try:
            check_initial_state(x, p)
            program = self._planned(request, s.stop_intervals)
        except InvalidInputError as error:
            program = None
            self._event_log(f"no stop plan: predicted state invalid ({error})")
        now = self._now()
        self.plan_latencies.append(now - t)
        return program, splice, now

    # -- the end -------------------------------------------------------------------------------
    def _check_done(self, t, theta, theta_dot):
        s = self.settings
        if t < self._end:
            return None
        if self._stop is not None:
            if abs(theta_dot) <= s.rest_velocity:
                self._settled_since = t if self._settled_since is None else self._settled_since
                if t - self._settled_since >= s.rest_window:
                    reason, status = self._stop
                    return self._finish(False, theta, f"{reason}: at rest at "
                                        f"{math.degrees(theta):.2f} deg ("
                                        f"{math.degrees(theta - self._stop_reference):+.2f} deg "
                                        f"from where the movement would have been at the stop's "
                                        f"splice)", status)
            else:
                self._settled_since = None
            if t - self._end >= s.max_hold_time:
                reason, status = self._stop
                return self._finish(False, theta, f"{reason}: still moving {s.max_hold_time:g} s "
                                    "after the stop", status)
            return None
        error = abs(theta - self.goal.pf)
        still = abs(theta_dot) <= s.settle_velocity and (error <= self.goal.tolerance
                                                         or not self.goal.replan)
        if still:
            self._settled_since = t if self._settled_since is None else self._settled_since
            if t - self._settled_since >= s.settle_window:
                reached = error <= self.goal.tolerance
                return self._finish(reached, theta, "reached" if reached else "settled",
                                    "succeeded" if reached else "aborted")
        else:
            self._settled_since = None
        if t - self._end >= s.max_hold_time:
            reached = error <= self.goal.tolerance
            return self._finish(reached, theta, f"still moving or off target after "
                                f"{s.max_hold_time:g} s", "succeeded" if reached else "aborted")
        return None

    def _finish(self, success, theta, how, status="aborted"):
        error = abs(float(theta) - self.goal.pf)
        message = (f"{how}: {math.degrees(error):.3f} deg from Pf = "
                   f"{math.degrees(self.goal.pf):.1f} deg (tolerance "
                   f"{math.degrees(self.goal.tolerance):.2f} deg), {self.replans} replans"
                   f"{f', {self.late_plans} late plans dropped' if self.late_plans else ''}")
        return Outcome(bool(success), error, self.replans, float(self.cost), message, status,
                       float(theta), self.tracker.estimate)

    def report(self, t):
        """The feedback now."""
        theta = self.tracker.state[1][0]
        planned = self.planned_theta(t) if t < self._end else self._hold_target()
        start = self._movement[0] if self._movement else t
        return Report(self.phase, t - start, float(theta), planned, float(theta) - planned,
                      self.replans, self._event, self.tracker.estimate)

    def plant_refused(self, program_id, reason):
        """The plant refused a program this goal sent: it never ran, nor did those sent after
        it (they continue it). A refused hold update (late on a busy host, say) is withdrawn
        and the hold goes on from what the plant runs, up to ``max_refused_holds`` times; a
        refused first program (the limb never left its rest) is planned again from a doubled
        lead, up to ``max_refused_starts`` times; a refused replan leaves the plant on the
        program before it, which the loop follows on, up to ``max_refused_replans`` times; any
        other refusal ends the goal (the plant does not execute what the loop believes)."""
        purpose = self.sent.get(program_id)
        if purpose is None:
            return None
        withdrawn = self.tracker.withdraw(program_id)
        if not withdrawn:
            return None  # it followed a refused program: withdrawn with it already
        self._event_log(f"the plant refused a {purpose} program: {reason}")
        if purpose == "hold" and all(self.sent.get(i) == "hold" for i in withdrawn):
            self.refused_holds += 1
            if self.refused_holds <= self.settings.max_refused_holds:
                self._last_hold = -math.inf  # the next measurement makes the next update
                return None
        if purpose == "movement" and self._stop is None and self.outcome is None \
                and self.refused_starts < self.settings.max_refused_starts:
            return self._start_again()
        if purpose == "replan" and self._stop is None and self.outcome is None \
                and self.refused_replans < self.settings.max_refused_replans:
            self.refused_replans += 1
            return None  # the plant runs what came before it; the next replan starts there
        _, x = self.tracker.state
        return self._finish(False, x[0], f"the plant refused the {purpose}: {reason}")


class Supervisor:
    """One limb under the loop: the :class:`LimbTracker`, the goal running (a
    :class:`ClosedLoopExecutor`) and, after it, its hold (until the next goal, or until a
    program the loop did not send takes over). One thread drives it: measurements in order
    (:meth:`measure`), goals (:meth:`begin`), stops (:meth:`stop`), the plant's refusals.

    ``plan``, ``now``, ``send``, ``log``, ``new_id``: as for :class:`ClosedLoopExecutor`."""

    def __init__(self, params, plan, now, send, settings=ClosedLoopSettings(), log=None,
                 new_id=None, step=0.001, estimate=True):
        from elbow_motor_program.core.execution.tracker import LimbTracker
        self.params, self.settings = params, settings
        self._plan, self._now, self._send, self._log, self._new_id = plan, now, send, log, new_id
        self._step, self._estimate = step, estimate
        self.tracker = LimbTracker(params, step, estimate)
        self.executor = None
        self._first_lead = None
        self._resync = False

    @property
    def idle(self):
        """No goal runs and the hold (if any) is dormant: measurements need not be processed
        one by one (:meth:`measure` with ``idle_ok``)."""
        executor = self.executor
        return executor is None or (executor.outcome is not None and executor.dormant)

    def observe(self, t, theta, theta_dot, torque=None, beta=None, c=None):
        """A measurement into the tracker (no decision: see :meth:`decide`)."""
        if not self.tracker.started:
            self.tracker.start(t, theta, theta_dot, beta, c)
        elif self._resync:
            self.tracker.resync(t, theta, theta_dot)
        self._resync = False
        self.tracker.measure(t, theta, theta_dot, torque)

    def decide(self):
        """The loop's decision on the latest measurement (replan, hold, finish); the running
        goal's Outcome when it ends. Measurements that queued up (during a plan) go to
        :meth:`observe` one by one and are decided on once, at the latest."""
        if self.executor is None or not self.tracker.started:
            return None
        return self.executor.update(self.tracker.state[0])

    def measure(self, t, theta, theta_dot, torque=None, beta=None, c=None):
        """:meth:`observe`, then :meth:`decide`."""
        self.observe(t, theta, theta_dot, torque, beta, c)
        return self.decide()

    def skip(self):
        """Measurements were skipped while idle: the next one resynchronises the observer (at
        rest under the commands in force)."""
        self._resync = True

    def begin(self, goal, t):
        """Start ``goal`` (a validated :class:`Goal`); returns (the Outcome of the goal it
        preempted or None, the new goal's Outcome if it could not start or None)."""
        preempted = None
        old = self.executor
        if old is not None and old.outcome is None:
            _, x = self.tracker.state
            preempted = old._finish(False, x[0], "preempted by a newer goal")
            old.outcome = preempted
        self.executor = ClosedLoopExecutor(goal, self.tracker, self._plan, self._now, self._send,
                                           self.settings, self._log, self._first_lead,
                                           self._new_id)
        outcome = self.executor.start(t)
        self._first_lead = self.executor.first_lead
        if outcome is not None:
            self.executor.outcome = outcome
        return preempted, outcome

    @property
    def running(self):
        return self.executor is not None and self.executor.outcome is None

    def stop(self, t, reason, status="canceled"):
        """A planned stop of the running goal (see :meth:`ClosedLoopExecutor.stop`)."""
        if self.running:
            self.executor.stop(t, reason, status)

    def refused(self, program_id, reason):
        """The plant refused a program: the running goal's Outcome if that ends it. The loop's
        mirror of the plant's commands was wrong then: the hold stands down and the mirror is
        rebuilt from the next measurement. A tolerated refused hold update ends nothing
        (:meth:`ClosedLoopExecutor.plant_refused`)."""
        if self.executor is None:
            return None
        outcome = self.executor.plant_refused(program_id, reason)
        if outcome is None:
            return None
        if self.executor.outcome is None:
            self.executor.outcome = outcome
        self.taken_over(reason)
        return outcome

    def started(self, program_id, start):
        """The plant starts ``program_id`` (one the loop sent) at ``start`` [s]
        (:meth:`ClosedLoopExecutor.plant_started`)."""
        if self.executor is not None and program_id in self.executor.sent:
            self.executor.plant_started(program_id, start)

    def taken_over(self, reason, program=None):
        """A program the loop did not send was accepted by the plant: the goal ends, the hold
        stands down; ``program`` (a CommandProgram at its start) goes into the mirror of the
        plant's commands, which stays right; without it the mirror is rebuilt from the next
        measurement (the plant's reported command)."""
        outcome = None
        if self.running:
            _, x = self.tracker.state
            outcome = self.executor._finish(False, x[0], reason)
            self.executor.outcome = outcome
        self.executor = None
        if program is not None and self.tracker.started:
            self.tracker.sent(program)
            return outcome
        from elbow_motor_program.core.execution.tracker import LimbTracker
        estimate_fit = self.tracker.fit
        self.tracker = LimbTracker(self.params, self._step, self._estimate)
        self.tracker.fit = estimate_fit  # what was learnt of the limb stays
        return outcome

    def owns(self, program_id):
        return self.executor is not None and program_id in self.executor.sent

    def report(self, t):
        return self.executor.report(t) if self.executor is not None else None
