"""What the closed loop knows of the limb: the commands it sent (a mirror of the plant's
:class:`~elbow_motor_program.core.execution.commands.CommandSchedule`), the observed state and
the estimate of what differs from the model.

Observed state. theta and theta_dot are measured (joint_states); the activations and the
co-activation are not, and need not be: eqs. (5)-(7) make them a function of the commands and of
theta alone, so between two measurements the model is integrated under the mirrored commands
(:class:`~elbow_motor_program.core.execution.integrator.Integrator`) and at each measurement theta
and theta_dot are set to the measured values. At the start the posture is taken to be at rest
(a_i = u_i of eq. (6), exact at rest whatever the muscles' strength) with the commanded beta and
c the plant reports, else the model's rest at the measured angle.

Estimate. Every ``window`` of samples goes to the moving-horizon estimator
(:class:`~elbow_motor_program.core.execution.estimation.WindowFit`) once enough samples have
arrived; predictions and plans then use the estimated model (and the estimated external torque).
"""

import collections

import numpy as np

from elbow_motor_program.core.execution.commands import CommandSchedule
from elbow_motor_program.core.execution.estimation import ESTIMATED, Samples, WindowFit
from elbow_motor_program.core.execution.integrator import Integrator
from elbow_motor_program.core.model import dynamics

#: Samples (measurements) per estimation window.
WINDOW_SAMPLES = 5
#: An estimate is used (for predictions and plans) only where it differs from the nominal
#: model by more than this (relative; the torque: absolute, N*m) and by three standard
#: deviations: on a limb like the model the loop plans with the model, not with its noise.
RELEVANCE = {"kappa_f": 0.03, "kappa_e": 0.03, "inertia": 0.03, "viscosity_ratio": 0.1,
             "external_torque": 0.1}


class LimbTracker:
    """The limb as the loop sees it. ``params``: the nominal model; ``step``: the plant's
    integration step [s] (the predictions use its grid); ``estimate``: estimate the mismatch."""

    def __init__(self, params, step=0.001, estimate=True, window=None):
        self.nominal = params
        self.step = step
        self.estimating = estimate
        self.window = WINDOW_SAMPLES if window is None else window
        self.schedule = None
        self.fit = WindowFit(params)
        self._integrator = Integrator(params)
        self._x = None
        self._t = None
        self._buffer = []  # (t, theta, theta_dot, a_f, a_e, torque) not yet in a window
        self.history = []  # (t, theta) of every measurement, for reports
        # (t, x) before each of the last measurements and the measurement (t, theta, theta_dot):
        # to propagate again when the plant started a program later than the mirror has it
        self._recent = collections.deque(maxlen=100)
        self._estimated = params
        self._torque = 0.0

    # -- the model in use ---------------------------------------------------------------------
    @property
    def params(self):
        """The model predictions use: the estimate's, or the nominal one."""
        return self._estimated

    @property
    def external_torque(self):
        return self._torque

    @property
    def estimate(self):
        return self.fit.result()

    def planning_params(self):
        """The model to plan with: the estimated one, its external torque as b_f - b_e."""
        return self.params.replace(b_f=self.params.b_f + self._torque)

    # -- measurements -------------------------------------------------------------------------
    @property
    def started(self):
        return self._x is not None

    def start(self, t, theta, theta_dot, beta=None, c=None):
        """Initialise at the first measurement: at rest with the commanded ``beta`` and ``c``
        if known (the plant reports them), else the model's rest at ``theta``."""
        p = self.nominal
        x = dynamics.rest_state(theta, p)
        if beta is not None:
            x[2] = beta
        if c is not None:
            x[5] = c
        x[3], x[4] = dynamics.muscle_inputs(theta, x[2], x[5], p, clamp_offset=True)
        x[1] = theta_dot
        self._x, self._t = x, float(t)
        if self.schedule is None:
            self.schedule = CommandSchedule(x[2], x[5], p.c_rest)

    def resync(self, t, theta, theta_dot):
        """After measurements were skipped (the limb idle): the observed state at rest under
        the commands in force at ``t``, the estimator's buffer restarted."""
        beta, n = self.schedule.command_at(t)
        x = self._x
        x[0], x[1], x[2], x[5] = theta, theta_dot, beta, n
        x[3], x[4] = dynamics.muscle_inputs(theta, beta, n, self.nominal, clamp_offset=True)
        self._t = float(t)
        self._buffer = []

    def restart_estimate(self):
        """Forget the estimate (its samples were fitted against commands the plant refused):
        the nominal model again until the next windows."""
        self.fit = WindowFit(self.nominal)
        self._buffer, self._torque = [], 0.0
        self._estimated = self._integrator.params = self.nominal

    def _propagate(self, t, theta, theta_dot):
        if t > self._t:
            self._x = self._integrator.advance(self._x, self.schedule, self._t, t, self.step,
                                               self._torque)
        self._x[0], self._x[1] = theta, theta_dot
        self._t = float(t)

    def measure(self, t, theta, theta_dot, torque=None):
        """A measurement at plant time ``t``: propagate the observed state, set the measured
        theta and theta_dot, feed the estimator."""
        if self._x is None:
            self.start(t, theta, theta_dot)
        self._recent.append((self._t, self._x.copy(), float(t), float(theta), float(theta_dot)))
        self._propagate(t, theta, theta_dot)
        self.history.append((float(t), float(theta)))
        if self.estimating:
            self._buffer.append((float(t), float(theta), float(theta_dot), self._x[3], self._x[4],
                                 torque))
            if len(self._buffer) > self.window:
                self._fit_window()

    def _fit_window(self):
        rows = np.array([row[:5] for row in self._buffer], dtype=float)
        torques = [row[5] for row in self._buffer]
        torque = None if any(v is None for v in torques) else np.array(torques, dtype=float)
        self.fit.use_torque = torque is not None
        self.fit.add(Samples(*rows.T, torque=torque), iterations=2)
        self._buffer = self._buffer[-1:]  # the next window starts where this one ended
        result = self.fit.result()
        relevant = {}
        for name, value, std in zip(ESTIMATED, result.values, result.std):
            reference = 0.0 if name == "external_torque" else getattr(self.nominal, name)
            threshold = RELEVANCE[name] * (1.0 if name == "external_torque" else reference)
            if abs(value - reference) > max(threshold, 3.0 * std):
                relevant[name] = value
        self._torque = relevant.pop("external_torque", 0.0)
        self._estimated = self.nominal.replace(**relevant) if relevant else self.nominal
        self._integrator.params = self._estimated

    @property
    def state(self):
        """(t, observed state) of the last measurement."""
        return self._t, self._x.copy()

    def predict(self, t1):
        """The observed state propagated to plant time ``t1`` with the model in use."""
        return self._integrator.advance(self._x, self.schedule, self._t, t1, self.step,
                                        self._torque)

    def predict_along(self, program):
        """The states (6 x K) the model in use predicts at the samples of ``program`` (a
        CommandProgram not yet sent), had it been spliced in."""
        schedule = self.schedule.copy()
        schedule.splice(program)
        x, t = self._x.copy(), self._t
        out = np.empty((6, len(program.knots)))
        for j, s in enumerate(program.knots):
            x = self._integrator.advance(x, schedule, t, s, self.step, self._torque)
            t = s
            out[:, j] = x
        return out

    # -- commands -----------------------------------------------------------------------------
    def sent(self, program):
        """A :class:`CommandProgram` handed to the plant (spliced into the mirror)."""
        self.schedule.forget_before(self._t if self._t is not None else program.start)
        self.schedule.splice(program)

    def shifted(self, program_id, start, replay=True):
        """The plant started ``program_id`` at ``start`` [s], not at its stamp (it arrived
        late): the mirror follows; with ``replay`` (a movement: not a 10 ms hold ramp) the
        observed state is also propagated again from before the program's stamp under the
        corrected mirror (through the measurements since) and the estimate restarts (its
        samples since were fitted against the wrong commands). Whether the mirror could
        follow."""
        program = next((p for p in self.schedule.programs if p.program_id == program_id), None)
        if program is None or not self.schedule.shift(program_id, start):
            return False
        if not replay:
            return True
        since = min(program.start, start)
        replay = [m for m in self._recent if m[2] > since]
        if replay and replay[0][0] <= since + 1e-12:
            self._x, self._t = replay[0][1].copy(), replay[0][0]
            for _, _, t, theta, theta_dot in replay:
                self._propagate(t, theta, theta_dot)
        self.restart_estimate()
        return True

    def withdraw(self, program_id):
        """The plant refused ``program_id``: it was never executed, nor were those sent after
        it (their ids are returned)."""
        return self.schedule.withdraw(program_id)
