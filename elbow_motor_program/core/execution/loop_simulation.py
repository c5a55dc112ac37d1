"""The closed loop against the core plant, ROS-free and deterministic: the same loop code the
``~/execute`` action runs (:mod:`~elbow_motor_program.core.execution.closed_loop`), the plant
simulator with its own (possibly mismatched) parameters, measurements every ``sample_period``
and each plan taking ``latency`` seconds of plant time (the plant runs on meanwhile)."""

from dataclasses import dataclass, field
import itertools
import math

import numpy as np

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.execution.closed_loop import ClosedLoopExecutor, ClosedLoopSettings
from elbow_motor_program.core.execution.plant import PlantSimulator
from elbow_motor_program.core.execution.tracker import LimbTracker
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.service import plan as plan_movement

#: Plant time a plan takes in the simulation [s]: about a warm solve on the small grid here.
LATENCY = 0.02


def mismatched_plants(nominal=ModelParameters()):
    """The plants of the closed-loop matrix (issue 19) against the planner's ``nominal`` model:
    {name: (plant parameters, push)}, push = (torque [N*m], delay after the first program's
    start [s], duration [s]) or None (``simulate``'s ``push``)."""
    return {
        "nominal": (nominal, None),
        "flexor -30 %": (nominal.replace(kappa_f=round(0.7 * nominal.kappa_f, 9)), None),
        "extensor -30 %": (nominal.replace(kappa_e=round(0.7 * nominal.kappa_e, 9)), None),
        "inertia +50 %": (nominal.replace(inertia=round(1.5 * nominal.inertia, 9)), None),
        "viscosity x2": (nominal.replace(viscosity_ratio=round(2 * nominal.viscosity_ratio, 9)),
                         None),
        "push +2 N*m sustained": (nominal, (2.0, 0.1, 30.0)),
        "push -2 N*m sustained": (nominal, (-2.0, 0.1, 30.0)),
        "push 2 N*m for 100 ms": (nominal, (2.0, 0.1, 0.1)),
    }


@dataclass
class Run:
    """One simulated goal: the outcome, theta(t) measured every sample (t from the plant's
    start), the first program's start and plan, the loop's events, the programs sent (start,
    purpose, program id) and the executor (for its lead, latencies, estimate)."""

    outcome: object
    t: np.ndarray
    theta: np.ndarray
    start: float
    program: object
    events: list
    sent: list = field(default_factory=list)
    executor: object = None
    cancel_time: float = math.nan

    def theta_at(self, t):
        return float(np.interp(t, self.t, self.theta))

    def window(self, a, b):
        mask = (self.t >= a) & (self.t <= b)
        return self.t[mask], self.theta[mask]


def simulate(goal, params, plant_params, settings=ClosedLoopSettings(), theta0=None, push=None,
             torque=0.0, latency=LATENCY, sample_period=0.005, extra_time=1.5, cancel_after=None,
             estimate=True, options=None, refusal_delay=0.0, transport_delay=0.0,
             max_start_delay=0.05):
    """Run one goal against a :class:`PlantSimulator` with ``plant_params`` (the loop plans with
    ``params``), from rest at ``theta0`` (default: Pf): ``push`` = (torque [N*m], delay after
    the first program's start [s], duration [s]), ``torque`` a constant external torque from
    the start, ``cancel_after`` [s after the first program's start]: a cancel then. Runs
    ``extra_time`` beyond the planned end (the hold goes on after the goal's outcome); each
    plan takes ``latency`` [s] of plant time (or ``latency(request)``). Programs reach the
    plant ``transport_delay`` [s] after the send (or ``transport_delay(purpose)``), where the
    plant node's rule applies: refused when stale (t = 0 more than ``max_start_delay`` past),
    a little late from its arrival; the plant's refusals and late starts reach the loop
    ``refusal_delay`` [s] after (over ROS: the status topic), so that programs sent meanwhile
    continue a refused one."""
    from elbow_motor_program.core.planning.options import SolverOptions
    options = options or SolverOptions()
    goal = goal.validated(params)
    plant = PlantSimulator(plant_params, theta=goal.pf if theta0 is None else theta0)
    plant.set_external_torque(torque)
    tracker = LimbTracker(params, plant.options.step, estimate=estimate)
    state = plant.state
    tracker.start(state.t, state.theta, state.theta_dot, state.beta_command, state.c)
    first, sent = {}, []
    ids = (f"{k:032x}" for k in itertools.count(1))

    executor, reports, deliveries = None, [], []
    # reports: (plant time due, program id, reason or None, start): the plant's refusals and
    # late starts as the loop hears of them; deliveries: (arrival, program) on their way

    def advance(t1):
        """The plant to ``t1``, the programs on their way loaded at their arrival."""
        while deliveries and deliveries[0][0] <= t1 + 1e-12:
            arrival, program = deliveries.pop(0)
            plant.advance_to(max(arrival, plant.t))
            load(program)
        plant.advance_to(t1)

    def plan(request, model, intervals):
        program = plan_movement(request, model, intervals, options)
        advance(plant.t + (latency(request) if callable(latency) else latency))
        return program

    def deliver(t):
        while reports and reports[0][0] <= t + 1e-12:
            _, program_id, reason, start = reports.pop(0)
            if reason is None:
                executor.plant_started(program_id, start)
                continue
            refused = executor.plant_refused(program_id, reason)
            if refused is not None and executor.outcome is None:
                executor.outcome = refused

    def load(program):
        """What the plant node does with a program on arrival: refused when stale (its t = 0
        more than max_start_delay past), a little late from its arrival."""
        commands = np.vstack([np.asarray(program.times), np.asarray(program.beta),
                              np.append(program.n, program.n[-1])])
        start = max(program.start, plant.t)
        try:
            if plant.t - program.start > max_start_delay:
                raise InvalidInputError(
                    f"program is stale: its t = 0 was {plant.t - program.start:.3f} s ago at its "
                    f"arrival, beyond max_start_delay = {max_start_delay:g} s")
            plant.load_program(commands, start_time=start, program_id=program.program_id,
                               supersedes=program.supersedes)
        except InvalidInputError as error:
            reports.append((plant.t + refusal_delay, program.program_id, str(error), None))
            if refusal_delay <= 0.0:
                deliver(plant.t)
            return
        if start > program.start + 1e-9:
            reports.append((plant.t + refusal_delay, program.program_id, None, start))

    def send(program, states, purpose, motor_program):
        sent.append((program.start, purpose, program.program_id))
        if purpose == "movement":  # the first plan (again, if the plant refused it)
            if push is not None and not first:
                plant.add_push(push[0], program.start + push[1], push[2])
            first.update(start=program.start, program=motor_program)
        delay = transport_delay(purpose) if callable(transport_delay) else transport_delay
        if delay > 0.0:
            deliveries.append((plant.t + delay, program))
            deliveries.sort(key=lambda item: item[0])
        else:
            load(program)

    def measure():
        s = plant.state
        tracker.measure(s.t, s.theta, s.theta_dot, s.torque)
        return s.t

    executor = ClosedLoopExecutor(goal, tracker, plan, lambda: plant.t, send, settings,
                                  new_id=lambda: next(ids))
    times, thetas = [plant.t], [plant.state.theta]
    outcome = executor.start(measure()) or executor.outcome
    cancel_at = math.nan
    if outcome is None:
        start = first.get("start", plant.t)
        cancel_at = start + cancel_after if cancel_after is not None else math.nan
        end = start + first["program"].request.duration + extra_time
        while plant.t < end - 1e-9:
            advance(plant.t + sample_period)
            t = measure()
            deliver(t)
            times.append(t)
            thetas.append(plant.state.theta)
            if t >= cancel_at and executor._stop is None and executor.outcome is None:
                executor.stop(t, "cancelled")
            result = executor.update(t)
            outcome = outcome or result or executor.outcome
    return Run(outcome, np.array(times), np.array(thetas), first.get("start", math.nan),
               first.get("program"), executor.events, sent, executor, cancel_at)
