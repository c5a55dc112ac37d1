"""The impedance schedule of a program, for variable-impedance controllers (ROS-free).

The equilibrium-point model prescribes, at each instant, an equilibrium angle beta, a joint
stiffness sigma = K_f + K_e (eq. (3)) and a joint viscosity B = viscosity_ratio * sigma. A
controller renders it on the joint as

    tau = k (beta - theta) - b theta_dot + tau_ff,

with k = sigma, b = B. Derivation of tau_ff: on a rigid forearm of inertia I, I theta_ddot = tau.
Asking that the planned movement theta_p(t) be a solution gives

    tau_ff = I theta_p_ddot - k (beta - theta_p) + b theta_p_dot,

so on the plan the spring and damper terms cancel against tau_ff and the joint receives exactly
the planned net torque I theta_p_ddot; a deviation e = theta - theta_p meets
I e_ddot = -k e - b e_dot: the planned stiffness and damping. theta_p_ddot comes from the model
(:mod:`elbow_motor_program.core.outputs.trajectory`), not from differences.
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
