"""The impedance schedule of a program, for variable-impedance controllers (ROS-free).

The schedule carries, per sample, beta (the model's equilibrium trajectory), k = sigma = K_f + K_e
(the muscles' own stiffness, eq. (3)), b = B = viscosity_ratio * sigma and a feedforward torque.
A controller renders it on the joint as

    tau = k (beta - theta) - b theta_dot + tau_ff,
    tau_ff = I theta_p_ddot - k (beta - theta_p) + b theta_p_dot,

theta_p(t) the planned movement (theta_p_ddot from the model,
:mod:`elbow_motor_program.core.outputs.trajectory`, not from differences). Substituting tau_ff,
beta cancels:

    tau = I theta_p_ddot - k (theta - theta_p) - b (theta_dot - theta_p_dot).

So what is rendered is a spring-damper about the *planned trajectory* theta_p(t), with stiffness
k = sigma and damping b = B, plus the planned net torque I theta_p_ddot: its equilibrium is
theta_p(t), not beta(t), and on a rigid forearm of inertia I a deviation e = theta - theta_p
obeys I e_ddot = -sigma e - B e_dot. beta enters the published fields only to be cancelled by
tau_ff. k = sigma is not the model's joint stiffness: the model has no intrinsic stiffness (at
fixed activations T does not depend on theta), its restoring torque builds up through the
reflex loop (6) and the activation lag (5), with static stiffness c (m_f kappa_f r_f + m_e kappa_e
r_e) (15 N*m/rad at rest, where sigma = 25). The rendering is a tracking impedance whose gains
follow the planned muscle stiffness and viscosity, not a copy of the model's response to a push.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImpedanceSchedule:
    """Samples at ``time`` [s from the start]: equilibrium [rad], stiffness [N*m/rad],
    damping [N*m*s/rad], feedforward_torque [N*m]; ``inertia`` [kg*m^2] it assumes."""

    time: np.ndarray
    equilibrium: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    feedforward_torque: np.ndarray
    inertia: float

    def at(self, t):
        """(equilibrium, stiffness, damping, feedforward_torque) at ``t``, linear in between
        (held before the first and after the last sample)."""
        return tuple(np.interp(t, self.time, values) for values in (
            self.equilibrium, self.stiffness, self.damping, self.feedforward_torque))

    def torque(self, t, theta, theta_dot):
        """The rendered torque tau = k (beta - theta) - b theta_dot + tau_ff [N*m]."""
        beta, k, b, tau_ff = self.at(t)
        return k * (beta - theta) - b * theta_dot + tau_ff


def impedance_schedule(points, params):
    """The schedule of :class:`~elbow_motor_program.core.outputs.trajectory.TrajectoryPoints`."""
    stiffness = np.asarray(points.sigma, dtype=float)
    damping = params.viscosity_ratio * stiffness
    feedforward = (params.inertia * points.theta_ddot - stiffness * (points.beta - points.theta)
                   + damping * points.theta_dot)
    return ImpedanceSchedule(time=np.asarray(points.time, dtype=float),
                             equilibrium=np.asarray(points.beta, dtype=float), stiffness=stiffness,
                             damping=damping, feedforward_torque=feedforward,
                             inertia=float(params.inertia))
