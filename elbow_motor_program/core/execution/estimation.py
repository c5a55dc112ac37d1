"""What differs from the model, estimated from measurements: flexor and extensor strength
(kappa_f, kappa_e), inertia, viscosity (viscosity_ratio) and an external torque.

Method: output-error least squares on windows (moving-horizon), Gauss-Newton with exact
Jacobians from CasADi. In a window of the measured joint (theta, theta_dot every sample, and the
net muscle torque, joint_states' effort, when available) the activations a_f(t), a_e(t) are known
without the parameters estimated here: eqs. (5)-(7) depend only on the commands and on the
measured theta (:class:`ActivationObserver`). The forearm of eq. (8),

    I theta_ddot = kappa_f a_f (m_f - v theta_dot) - kappa_e a_e (m_e + v theta_dot)
                   + b_f - b_e + tau_ext,

is rolled out over the window from its measured first sample (RK4, 1 ms) for the candidate
parameters, and its theta, theta_dot (and the torque T of eqs. (2)-(4)) are compared with the
measurements. Each window's residual is linearised at the current estimate and its normal
equations accumulated with a Gaussian prior (information form: a sequential moving-horizon
estimate), so every update costs one evaluation of one window. The estimate's uncertainty is
the inverse of the accumulated information, scaled by the residuals' variance.

Identifiability: from theta alone only kappa/I, v and tau/I are determined (scaling kappa_f,
kappa_e, tau and I together leaves the motion unchanged), so without the torque the inertia is
held at its prior; with the torque every parameter is determined. The online loop needs only
the motion, so either way the estimated model predicts the limb.
"""

from dataclasses import dataclass
import functools
import math

import casadi
import numpy as np

from elbow_motor_program.core.model import dynamics

#: The parameters estimated, in the estimate's order ("external_torque" [N*m] is not a model
#: parameter: a constant torque on the joint, flexion positive).
ESTIMATED = ("kappa_f", "kappa_e", "inertia", "viscosity_ratio", "external_torque")
#: Prior standard deviations: relative to the nominal value, except the torque [N*m].
PRIOR_RELATIVE_STD = {"kappa_f": 0.5, "kappa_e": 0.5, "inertia": 0.5, "viscosity_ratio": 1.0}
PRIOR_TORQUE_STD = 3.0
#: How much each parameter may change from one window to the next (a random walk, standard
#: deviation per second): what lets the estimate follow a push that starts or ends (the
#: torque) while the strengths, inertia and viscosity stay nearly constant.
WALK_RELATIVE_STD = {"kappa_f": 0.02, "kappa_e": 0.02, "inertia": 0.01, "viscosity_ratio": 0.05}
WALK_TORQUE_STD = 2.0
#: Measurement noise assumed for the weights: theta [rad], theta_dot [rad/s], torque [N*m].
NOISE = (1e-3, 2e-2, 0.1)
#: Rollout step of the windows [s], and the rollout points of one window: one compiled
#: function serves every window (shorter ones pad with zero-length steps; a longer one, after a
#: gap in the measurements, is not used).
ROLLOUT_STEP = 0.001
WINDOW_STEPS = 64


@dataclass(frozen=True)
class Samples:
    """Measured time series: ``t`` [s], ``theta`` [rad], ``theta_dot`` [rad/s], ``torque``
    [N*m] (the net muscle torque; None if not measured), and the observer's ``a_f``, ``a_e``
    at the same instants; ``known_torque``: an external torque known to act meanwhile (it is
    not estimated)."""

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    a_f: np.ndarray
    a_e: np.ndarray
    torque: np.ndarray = None
    known_torque: float = 0.0  # an external torque known to act (a recorded input) [N*m]


@dataclass(frozen=True)
class Estimate:
    """Estimated values and standard deviations in :data:`ESTIMATED` order, the number of
    samples used and the RMS of the weighted residuals."""

    values: tuple
    std: tuple
    samples: int = 0
    rms: float = math.nan

    def value(self, name):
        return self.values[ESTIMATED.index(name)]

    def params(self, nominal):
        """``nominal`` with the estimated model parameters (the torque is separate)."""
        return nominal.replace(**{name: float(value) for name, value in zip(ESTIMATED, self.values)
                                  if name != "external_torque"})

    @property
    def external_torque(self):
        return float(self.value("external_torque"))

    def planning_params(self, nominal):
        """The model the planner should use: the estimated parameters, and the external torque
        as the offset b_f - b_e it is equivalent to in eq. (4) (a constant torque on the joint
        adds to T)."""
        params = self.params(nominal)
        return params.replace(b_f=params.b_f + self.external_torque)

    def summary(self):
        """One line: every value with its standard deviation, SI units."""
        units = {"kappa_f": "N*m/rad", "kappa_e": "N*m/rad", "inertia": "kg*m^2",
                 "viscosity_ratio": "s", "external_torque": "N*m"}
        return ", ".join(f"{name} = {value:.4g} +- {std:.2g} {units[name]}"
                         for name, value, std in zip(ESTIMATED, self.values, self.std))


def prior(nominal):
    """(mean, standard deviation) of the prior: the nominal model, no external torque."""
    mean = np.array([getattr(nominal, name) for name in ESTIMATED[:-1]] + [0.0])
    std = np.array([PRIOR_RELATIVE_STD[name] * max(getattr(nominal, name), 1e-6)
                    for name in ESTIMATED[:-1]] + [PRIOR_TORQUE_STD])
    return mean, std


@functools.lru_cache(maxsize=32)
def _window_function(steps):
    """CasADi function (x0 = [theta, theta_dot], activations 2 x (steps + 1) at the rollout
    points, q = the estimated parameters, fixed = [m_f, m_e, b_f - b_e, a known external
    torque], h = the steps' lengths)
    -> (theta, theta_dot and torque at every rollout point, their Jacobian wrt q)."""
    x0 = casadi.SX.sym("x0", 2)
    activations = casadi.SX.sym("a", 2, steps + 1)
    q = casadi.SX.sym("q", len(ESTIMATED))
    fixed = casadi.SX.sym("fixed", 4)
    h = casadi.SX.sym("h", steps)
    kappa_f, kappa_e, inertia, viscosity, torque_ext = (q[i] for i in range(5))
    m_f, m_e, offset, known = fixed[0], fixed[1], fixed[2], fixed[3]

    def rates(x, a_f, a_e):
        velocity = x[1]
        muscle = m_f * kappa_f * a_f - m_e * kappa_e * a_e + offset
        viscous = viscosity * (kappa_f * a_f + kappa_e * a_e) * velocity
        return casadi.vertcat(velocity, (muscle - viscous + torque_ext + known) / inertia)

    x, outputs = x0, []
    for k in range(steps + 1):
        a = activations[:, k]
        outputs += [x[0], x[1], m_f * kappa_f * a[0] - m_e * kappa_e * a[1] + offset]
        if k == steps:
            break
        b = activations[:, k + 1]
        middle = 0.5 * (a + b)
        k1 = rates(x, a[0], a[1])
        k2 = rates(x + 0.5 * h[k] * k1, middle[0], middle[1])
        k3 = rates(x + 0.5 * h[k] * k2, middle[0], middle[1])
        k4 = rates(x + h[k] * k3, b[0], b[1])
        x = x + (h[k] / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    y = casadi.vertcat(*outputs)
    with dynamics.BUILD_LOCK:
        return casadi.Function("window", [x0, activations, q, fixed, h], [y, casadi.jacobian(y, q)])


def _rollout_grid(t):
    """The rollout points between the sample instants ``t`` (sub-steps of at most
    ROLLOUT_STEP; samples may be irregular) and the index of each sample among them."""
    pieces, indices = [np.array([t[0]])], [0]
    for a, b in zip(t[:-1], t[1:]):
        count = max(int(math.ceil((b - a) / ROLLOUT_STEP - 1e-9)), 1)
        pieces.append(a + (b - a) * np.arange(1, count + 1) / count)
        indices.append(indices[-1] + count)
    return np.concatenate(pieces), np.array(indices)


class WindowFit:
    """Accumulated normal equations of windows (information form) with the Gaussian prior of
    ``nominal``; ``use_torque`` weighs the measured torque (else inertia stays at its prior:
    its column is dropped, see the module docstring)."""

    def __init__(self, nominal, use_torque=False, walk=True):
        self.nominal = nominal
        self.use_torque = use_torque
        self.walk = walk  # online: the parameters may drift (a push starts); offline: constant
        self.mean, self.std = prior(nominal)
        self.estimate = self.mean.copy()
        self._information = np.diag(1.0 / self.std ** 2)
        self._gradient = self._information @ self.mean
        self._sum_squares, self._count = 0.0, 0
        self._last_time = None

    def _residual(self, samples, q):
        """Weighted residuals and Jacobian of one window at ``q``."""
        t = np.asarray(samples.t, dtype=float)
        fine, indices = _rollout_grid(t)
        steps = np.diff(fine)
        pad = WINDOW_STEPS - len(steps)
        fine = np.append(fine, np.full(pad, fine[-1]))
        steps = np.append(steps, np.zeros(pad))
        activations = np.vstack([np.interp(fine, t, samples.a_f), np.interp(fine, t, samples.a_e)])
        fixed = [self.nominal.m_f, self.nominal.m_e, self.nominal.b_f - self.nominal.b_e,
                 samples.known_torque]
        y, jacobian = _window_function(WINDOW_STEPS)(
            [samples.theta[0], samples.theta_dot[0]], activations, q, fixed, steps)
        rows = (3 * indices[:, None] + np.arange(3)[None, :]).ravel()
        y, jacobian = np.asarray(y).ravel()[rows], np.asarray(jacobian)[rows]
        measured = np.column_stack([samples.theta, samples.theta_dot,
                                    samples.torque if samples.torque is not None
                                    else np.zeros(len(t))]).ravel()
        weights = np.tile(1.0 / np.array(NOISE), len(t))
        if samples.torque is None or not self.use_torque:
            weights[2::3] = 0.0
        weights[:2] = 0.0  # the first sample starts the rollout: no information
        return weights * (y - measured), weights[:, None] * jacobian

    def _walk(self, duration):
        """Let the parameters drift for ``duration`` [s] (the random walk): the information of
        older windows fades, the estimate stays."""
        walk = np.array([WALK_RELATIVE_STD[name] * max(getattr(self.nominal, name), 1e-6)
                         for name in ESTIMATED[:-1]] + [WALK_TORQUE_STD]) ** 2 * max(duration, 0.0)
        covariance = np.linalg.inv(self._information) + np.diag(walk)
        self._information = np.linalg.inv(covariance)
        self._gradient = self._information @ self.estimate

    @staticmethod
    def fits(samples):
        """Whether a window of these sample instants fits the rollout (no long gap)."""
        return len(_rollout_grid(np.asarray(samples.t, dtype=float))[0]) - 1 <= WINDOW_STEPS

    def add(self, samples, iterations=1):
        """Add a window (at least two samples) and update the estimate by ``iterations``
        Gauss-Newton steps on everything added so far (older windows stay linearised where
        they were added, their information fading by the random walk)."""
        if len(samples.t) < 2 or not self.fits(samples):
            return self.estimate
        if self._last_time is not None and self.walk:
            self._walk(samples.t[-1] - self._last_time)
        self._last_time = float(samples.t[-1])
        information, gradient = self._information.copy(), self._gradient.copy()
        for _ in range(max(iterations, 1)):
            residual, jacobian = self._residual(samples, self.estimate)
            if not self.use_torque or samples.torque is None:
                jacobian = jacobian.copy()
                jacobian[:, ESTIMATED.index("inertia")] = 0.0
            total_information = information + jacobian.T @ jacobian
            total_gradient = (gradient + jacobian.T @ (jacobian @ self.estimate - residual))
            estimate = np.linalg.solve(total_information, total_gradient)
            self.estimate = _bounded(estimate, self.nominal)
        residual, jacobian = self._residual(samples, self.estimate)
        if not self.use_torque or samples.torque is None:
            jacobian = jacobian.copy()
            jacobian[:, ESTIMATED.index("inertia")] = 0.0
        self._information = information + jacobian.T @ jacobian
        self._gradient = gradient + jacobian.T @ (jacobian @ self.estimate - residual)
        self._sum_squares += float(residual @ residual)
        self._count += int(np.count_nonzero(residual))
        return self.estimate

    def result(self):
        """The :class:`Estimate` so far."""
        variance = self._sum_squares / self._count if self._count else 1.0
        covariance = np.linalg.inv(self._information) * max(variance, 1e-12)
        return Estimate(tuple(float(v) for v in self.estimate),
                        tuple(float(v) for v in np.sqrt(np.maximum(np.diag(covariance), 0.0))),
                        self._count, math.sqrt(variance))


def _bounded(estimate, nominal):
    """Keep the estimate physical: positive strengths and inertia, non-negative viscosity."""
    estimate = np.array(estimate, dtype=float)
    for i, name in enumerate(ESTIMATED[:-1]):
        floor = 0.05 * getattr(nominal, name) if name != "viscosity_ratio" else 0.0
        estimate[i] = max(estimate[i], floor)
    return estimate
