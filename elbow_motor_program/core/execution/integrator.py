"""The one integrator of a command program: classical RK4 of eqs. (3)-(8), compiled once by
CasADi, called through preallocated buffers, split at every instant where the commands change
their law (:meth:`~elbow_motor_program.core.execution.commands.CommandSchedule.knots_inside`).

The plant simulator steps with it; the closed loop predicts the plant with it (same step, same
grid, same splits: on the nominal model the prediction is the plant's motion to rounding); the
planned movement between its samples (joint trajectories, stimulation drives) is continued with
it. The planner's own transcription (one RK4 step per interval) and the independent verification
(Dormand-Prince with step doubling) stay apart on purpose: the verification must not share a
method with what it checks.

Inside every RK4 stage: beta - theta clamped to constraint (10) (the spinal circuit's outputs
cannot go negative; a program on the bound is executed unaltered) and the end stops of the
joint range, a spring-damper that only pushes out of a stop. With stimulated muscles the inputs
u_f, u_e are given (the spinal circuit bypassed).
"""

import functools
import math

import casadi
import numpy as np

from elbow_motor_program.core.execution.commands import KNOT_TOLERANCE
from elbow_motor_program.core.model import dynamics
from elbow_motor_program.core.model.parameters import ModelParameters, symbolic_parameters

#: Where the muscle inputs come from: the spinal circuit of eq. (6) (beta, N), or electrical
#: stimulation (u_f, u_e given).
MUSCLE_SOURCES = ("spinal", "stimulated")


def end_stop_torque(theta, theta_dot, p, stiffness, damping):
    """End-stop torque [N*m] (floats or CasADi symbols): a spring-damper beyond a joint limit
    of constraint (9), pushing out of the stop only, never pulling."""
    below, above = p.theta_min - theta, theta - p.theta_max
    lower = casadi.fmax(stiffness * below - damping * theta_dot, 0.0) * (below > 0)
    upper = casadi.fmin(-stiffness * above - damping * theta_dot, 0.0) * (above > 0)
    return lower + upper


@functools.lru_cache(maxsize=None)
def step_function(muscles="spinal"):
    """CasADi function (x, u, h, parameter vector, external torque, [stop stiffness, stop
    damping]) -> next state: one RK4 step with the end stops at every stage. Spinal muscles:
    u = [beta_dot, N], constraint (10) clamped at every stage (x[2] = beta is the command, never
    clamped). Stimulated muscles: u = the drives [u_f, u_e]."""
    x, u = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    h, torque = casadi.SX.sym("h"), casadi.SX.sym("external_torque")
    vector = casadi.SX.sym("parameters", len(ModelParameters.names()))
    stops = casadi.SX.sym("stops", 2)
    p = symbolic_parameters(vector)

    def stage_torque(stage):
        return torque + end_stop_torque(stage[0], stage[1], p, stops[0], stops[1])

    with dynamics.BUILD_LOCK:
        if muscles == "stimulated":
            x_next = dynamics.stimulated_rk4_step(x, u, h, p, stage_torque)
        else:
            x_next, _ = dynamics.rk4_step(x, u, h, p, stage_torque, clamp_offset=True)
        return casadi.Function(f"{muscles}_step", [x, u, h, vector, torque, stops], [x_next],
                               ["x", "u", "h", "parameters", "external_torque", "stops"],
                               ["x_next"])


class Integrator:
    """RK4 sub-steps of the model (``muscles`` "spinal" or "stimulated") with ``params`` and
    end stops ``stops`` = (stiffness [N*m/rad], damping [N*m*s/rad]); (0, 0): none."""

    def __init__(self, params=ModelParameters(), muscles="spinal", stops=(0.0, 0.0)):
        function = step_function(muscles)
        self.muscles = muscles
        self._x_in, self._u_in, self._h_in = np.zeros(6), np.zeros(2), np.zeros(1)
        self._p_in, self._tau_in = np.zeros(len(ModelParameters.names())), np.zeros(1)
        self._stops_in, self._x_out = np.zeros(2), np.zeros(6)
        buffer, self._evaluate = function.buffer()
        for index, array in enumerate((self._x_in, self._u_in, self._h_in, self._p_in,
                                       self._tau_in, self._stops_in)):
            buffer.set_arg(index, memoryview(array))
        buffer.set_res(0, memoryview(self._x_out))
        self._buffer = buffer  # the evaluator needs it alive
        self.params = params
        self.stops = stops

    @property
    def params(self):
        return self._params

    @params.setter
    def params(self, params):
        self._params = params
        self._p_in[:] = params.as_vector()

    @property
    def stops(self):
        return tuple(self._stops_in)

    @stops.setter
    def stops(self, stops):
        self._stops_in[:] = stops

    def substep(self, x, h, u, torque=0.0):
        """Advance ``x`` (a 6-array, in place) by ``h`` [s] with the inputs ``u`` held."""
        self._x_in[:] = x
        self._u_in[:] = u
        self._h_in[0] = h
        self._tau_in[0] = torque
        self._evaluate()
        x[:] = self._x_out

    def commanded_substep(self, x, a, b, beta_a, beta_b, n, torque=0.0):
        """Advance ``x`` in place from a to b [s] under beta linear from beta_a to beta_b and N
        held (spinal muscles); beta ends exactly at the command."""
        h = b - a
        self._x_in[:] = x
        self._x_in[2] = beta_a
        self._u_in[0] = (beta_b - beta_a) / h
        self._u_in[1] = n
        self._h_in[0] = h
        self._tau_in[0] = torque
        self._evaluate()
        x[:] = self._x_out
        x[2] = beta_b

    def step(self, x, schedule, a, b, torque=0.0, pushes=()):
        """One integration step of ``x`` (in place) from a to b [s] under ``schedule``, split at
        its knots and at the edges of ``pushes`` ((start, end, torque) on top of ``torque``)."""
        knots = schedule.knots_inside(a, b)
        if pushes:
            edges = [edge for start, end, _ in pushes for edge in (start, end)
                     if a + KNOT_TOLERANCE < edge < b - KNOT_TOLERANCE]
            knots = sorted(set(knots) | set(edges))
        for start, end in zip([a, *knots], [*knots, b]):
            tau = torque + (push_torque(pushes, start, end) if pushes else 0.0)
            self.commanded_substep(x, start, end, *schedule.piece(start, end), tau)

    def advance(self, x, schedule, t0, t1, step, torque=0.0, pushes=()):
        """The state at t1 of ``x`` at t0 under ``schedule``: fixed steps of ``step`` [s] from
        t0 (the last one shorter), each split as :meth:`step` splits it; returns a new array."""
        x = np.array(x, dtype=float)
        count = max(int(math.floor((t1 - t0) / step + 1e-9)), 0)
        for k in range(count):
            self.step(x, schedule, t0 + k * step, t0 + (k + 1) * step, torque, pushes)
        if t1 - (t0 + count * step) > KNOT_TOLERANCE:
            self.step(x, schedule, t0 + count * step, t1, torque, pushes)
        x[2] = schedule.command_at(t1)[0]
        return x


def push_torque(pushes, a, b):
    """The torque of the ``pushes`` ((start, end, torque)) acting on [a, b] [N*m]."""
    middle = 0.5 * (a + b)
    return sum(torque for start, end, torque in pushes if start <= middle < end)
