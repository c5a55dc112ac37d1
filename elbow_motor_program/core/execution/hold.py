"""The damped hold: damping added to the rest posture through the equilibrium command beta.

The paper's rest posture rings (damping ratio 0.063 at 1.7 Hz with Table 1, core/model/stability.py):
the model has no intrinsic muscle viscosity beyond B = 0.03 sigma and no reflex on velocity, so a
step of the equilibrium or a push rings for seconds. The hold law, applied by the closed loop
after every movement,

    beta = beta_eq(Pf) + z - damping_gain * theta_dot_predicted,   dz/dt = integral_gain (Pf - theta),

adds damping through beta (feedback on the joint velocity the model predicts for the instant the
command acts, so the loop's transport lead does not eat the phase) and integral action for
what the estimate leaves; beta_eq is the rest posture's beta at Pf for the estimated model
(:func:`~elbow_motor_program.core.model.dynamics.rest_offset`). The gains are designed on the
model linearised at rest (:func:`margins`): with the defaults the least damped mode has a damping
ratio of about 0.3 even with the velocity 30 ms old, across the mismatches of the closed-loop
matrix (flexor or extensor -30 %, inertia +50 %, viscosity x2).
"""

from dataclasses import dataclass
import math

import casadi
import numpy as np

from elbow_motor_program.core.model import dynamics
from elbow_motor_program.core.model.parameters import ModelParameters

#: Rest-posture states of the linearisation (beta is the input).
_STATES = (0, 1, 3, 4, 5)


@dataclass(frozen=True)
class HoldGains:
    """``damping_gain`` [s] (rad of beta per rad/s), ``integral_gain`` [1/s],
    ``max_offset`` [rad]: the largest |beta - beta_eq| the law commands (its integrator is held
    there: anti-windup of the controller's own state, never a clip of a command it was given)."""

    damping_gain: float = 0.1
    integral_gain: float = 2.0
    max_offset: float = 0.3


def linearised(params):
    """(A, B) of the rest posture: d[theta, theta_dot, a_f, a_e, c]/dt = A x + B beta."""
    x = casadi.SX.sym("x", 6)
    with dynamics.BUILD_LOCK:
        f = dynamics.state_derivative(x, casadi.vertcat(0.0, params.c_rest), params)
        function = casadi.Function("rest", [x], [casadi.jacobian(f, x)])
    jacobian = np.array(function(dynamics.rest_state(0.5 * (params.theta_min + params.theta_max),
                                                     params)))
    return jacobian[np.ix_(_STATES, _STATES)], jacobian[list(_STATES), 2:3]


def closed_loop_eigenvalues(params, gains, delay=0.0):
    """Eigenvalues of the rest posture under the hold law, the velocity ``delay`` [s] old
    (second-order Pade approximation)."""
    a, b = linearised(params)
    n = a.shape[0]
    k = np.zeros((1, n))
    k[0, 1] = -gains.damping_gain
    size = n + 1 + (2 if delay > 0 else 0)
    m = np.zeros((size, size))
    # state [x, z, pade]; the law's output u = k x + z, delayed into beta
    if delay > 0:
        a1, a2 = delay / 2.0, delay * delay / 12.0
        pade_a = np.array([[0.0, 1.0], [-1.0 / a2, -a1 / a2]])
        pade_b = np.array([[0.0], [1.0]])
        pade_c = np.array([[0.0, -2.0 * a1 / a2]])
        m[:n, :n] = a + b @ k
        m[:n, n] = b.ravel()
        m[:n, n + 1:] = b @ pade_c
        m[n + 1:, :n] = pade_b @ k
        m[n + 1:, n] = pade_b.ravel()
        m[n + 1:, n + 1:] = pade_a
    else:
        m[:n, :n] = a + b @ k
        m[:n, n] = b.ravel()
    m[n, 0] = -gains.integral_gain
    return np.linalg.eigvals(m)


@dataclass(frozen=True)
class HoldMargins:
    """The hold's margins on the linearised model: ``damping_ratio`` of the least damped mode
    (the open posture's for comparison: ``open_damping_ratio``), ``gain_margin`` (the factor on
    both gains at which it loses stability), ``delay_margin`` [s] (the velocity's age at which
    it does)."""

    damping_ratio: float
    open_damping_ratio: float
    gain_margin: float
    delay_margin: float

    def summary(self):
        return (f"damped hold: damping ratio {self.damping_ratio:.3f} (the paper's posture "
                f"{self.open_damping_ratio:.3f}), gain margin {self.gain_margin:.2f}, delay margin "
                f"{1000 * self.delay_margin:.0f} ms")


def damping_ratio(eigenvalues):
    values = [v for v in eigenvalues if abs(v) > 1e-9]
    return float(min(-v.real / abs(v) for v in values))


def margins(params=ModelParameters(), gains=HoldGains(), delay=0.0):
    """:class:`HoldMargins` of ``gains`` on ``params`` with the velocity ``delay`` [s] old."""
    def stable(scale=1.0, lag=delay):
        scaled = HoldGains(gains.damping_gain * scale, gains.integral_gain * scale,
                           gains.max_offset)
        return max(closed_loop_eigenvalues(params, scaled, lag).real) < 0.0

    gain_margin = math.inf
    for scale in np.geomspace(1.0, 100.0, 200):
        if not stable(scale):
            gain_margin = float(scale)
            break
    delay_margin = math.inf
    for lag in np.linspace(delay, 0.5, 500):
        if lag > 0 and not stable(1.0, lag):
            delay_margin = float(lag)
            break
    open_ratio = damping_ratio(closed_loop_eigenvalues(params, HoldGains(0.0, 0.0), 0.0)[:-1])
    return HoldMargins(damping_ratio(closed_loop_eigenvalues(params, gains, delay)), open_ratio,
                       gain_margin, delay_margin)


class HoldLaw:
    """The law's state (its integrator) for one held posture ``pf`` with equilibrium command
    ``beta_eq`` [rad]."""

    def __init__(self, pf, beta_eq, gains=HoldGains()):
        self.pf, self.beta_eq, self.gains = float(pf), float(beta_eq), gains
        self.integral = 0.0
        self._last = None

    def command(self, t, theta, theta_dot_predicted):
        """beta for measurement (t, theta) and the predicted velocity at the command's
        instant."""
        g = self.gains
        if self._last is not None:
            dt = min(max(t - self._last, 0.0), 0.05)
            self.integral = min(max(self.integral + g.integral_gain * (self.pf - theta) * dt,
                                    -g.max_offset), g.max_offset)
        self._last = t
        offset = self.integral - g.damping_gain * theta_dot_predicted
        return self.beta_eq + min(max(offset, -g.max_offset), g.max_offset)
