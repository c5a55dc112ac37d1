"""The paper's equations (3)-(8), written once, generic over numpy and CasADi types.

Every function here uses only arithmetic, so it accepts floats, numpy arrays or CasADi
``SX``/``MX`` expressions, and a parameter object that is either a
:class:`~elbow_motor_program.core.model.parameters.ModelParameters` or anything with the same attribute
names holding symbols (the planner passes CasADi symbols so that one NLP serves every parameter
set). The planner, the plant simulator and the analysis code all call these functions.

``clamp_offset`` (off by default, so the planner's NLP is unchanged): with it the muscle inputs
use beta - theta clamped to constraint (10), [-1/(2 r_f), 1/(2 r_e)], wherever they are
evaluated, so u_f, u_e stay in [0, c]. The plant integrates with it on: the clamp then acts on
the theta of every RK4 stage, not on the theta at the start of a step.
"""

import threading

import casadi
import numpy as np

from elbow_motor_program.core.errors import InvalidInputError

#: Held while CasADi functions or solvers are built from the model: building is not thread-safe
#: (two threads building planners at once aborted the process: Dask workers on threads);
#: evaluating and solving separate instances in parallel is.
BUILD_LOCK = threading.RLock()

#: Planner state order: x = [theta, theta_dot, beta, a_f, a_e, c] (controls: [beta_dot, N]).
STATE_NAMES = ("theta", "theta_dot", "beta", "a_f", "a_e", "c")
CONTROL_NAMES = ("beta_dot", "N")


def offset_bounds(p):
    """Bounds of beta - theta in constraint (10): (-1 / (2 r_f), 1 / (2 r_e)) [rad]."""
    return -0.5 / p.r_f, 0.5 / p.r_e


def clamped_offset(offset, p):
    """``offset`` = beta - theta clamped to constraint (10) (floats, numpy arrays or CasADi)."""
    low, high = offset_bounds(p)
    if _is_symbolic(offset, low, high):
        return casadi.fmin(casadi.fmax(offset, low), high)
    return np.minimum(np.maximum(offset, low), high)


def muscle_inputs(theta, beta, c, p, clamp_offset=False):
    """Motoneuron-pool outputs u_f, u_e of eqs. (6a), (6b) with reciprocal inhibition; with
    ``clamp_offset`` beta - theta is first clamped to constraint (10)."""
    offset = beta - theta
    if clamp_offset:
        offset = clamped_offset(offset, p)
    return c * (0.5 + p.r_f * offset), c * (0.5 - p.r_e * offset)


def muscle_stiffnesses(a_f, a_e, p):
    """Muscle stiffnesses K_f, K_e of eq. (3) [N*m/rad]."""
    return p.kappa_f * a_f, p.kappa_e * a_e


def joint_torque(stiffness_f, stiffness_e, p):
    """Net muscle torque T = T_f - T_e of eqs. (2), (4) [N*m]."""
    return p.m_f * stiffness_f - p.m_e * stiffness_e + (p.b_f - p.b_e)


def rates(theta, theta_dot, a_f, a_e, c, beta, n, p, external_torque=0.0, clamp_offset=False):
    """Time derivatives of (theta, theta_dot, a_f, a_e, c): eqs. (3)-(8).

    ``beta`` is the equilibrium angle [rad] and ``n`` the descending excitation N [-] at this
    instant; ``external_torque`` [N*m] acts on the joint in the flexion direction;
    ``clamp_offset``: see :func:`muscle_inputs`.
    """
    u_f, u_e = muscle_inputs(theta, beta, c, p, clamp_offset)
    d_theta, d_theta_dot, d_a_f, d_a_e = driven_rates(theta, theta_dot, a_f, a_e, u_f, u_e, p,
                                                      external_torque)
    return d_theta, d_theta_dot, d_a_f, d_a_e, (n - c) / p.tau_n


def driven_rates(theta, theta_dot, a_f, a_e, u_f, u_e, p, external_torque=0.0):
    """Time derivatives of (theta, theta_dot, a_f, a_e) for given muscle inputs u_f, u_e:
    eqs. (3)-(5), (7), (8) without the spinal circuit (6), as when the muscles are stimulated."""
    stiffness_f, stiffness_e = muscle_stiffnesses(a_f, a_e, p)
    sigma = stiffness_f + stiffness_e
    torque = joint_torque(stiffness_f, stiffness_e, p)
    theta_ddot = (torque + external_torque - p.viscosity_ratio * sigma * theta_dot) / p.inertia
    return theta_dot, theta_ddot, (u_f - a_f) / p.tau_f, (u_e - a_e) / p.tau_e


def stimulated_state_derivative(x, drives, p, external_torque=0.0):
    """dx/dt of the planner state x with the muscle inputs given (``drives`` = [u_f, u_e], e.g.
    from electrical stimulation) instead of eq. (6): beta and c are not used and stay constant.
    ``external_torque``: a value or a function of x, as in :func:`state_derivative`."""
    if callable(external_torque):
        external_torque = external_torque(x)
    theta, theta_dot, _, a_f, a_e, _ = (x[i] for i in range(6))
    d_theta, d_theta_dot, d_a_f, d_a_e = driven_rates(
        theta, theta_dot, a_f, a_e, drives[0], drives[1], p, external_torque)
    return stack((d_theta, d_theta_dot, 0.0 * d_theta, d_a_f, d_a_e, 0.0 * d_theta))


def stimulated_rk4_step(x, drives, h, p, external_torque=0.0):
    """One classical RK4 step of :func:`stimulated_state_derivative` with the drives held."""
    k1 = stimulated_state_derivative(x, drives, p, external_torque)
    k2 = stimulated_state_derivative(x + 0.5 * h * k1, drives, p, external_torque)
    k3 = stimulated_state_derivative(x + 0.5 * h * k2, drives, p, external_torque)
    k4 = stimulated_state_derivative(x + h * k3, drives, p, external_torque)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def state_derivative(x, u, p, external_torque=0.0, clamp_offset=False):
    """dx/dt of the planner state x = [theta, theta_dot, beta, a_f, a_e, c], u = [beta_dot, N].

    ``external_torque`` [N*m] is a value or a function of x (then evaluated at every RK4 stage,
    as the plant's end stops need). With ``clamp_offset`` the muscle inputs use beta - theta
    clamped to constraint (10); beta itself (the command, x[2]) is not altered.
    """
    if callable(external_torque):
        external_torque = external_torque(x)
    theta, theta_dot, beta, a_f, a_e, c = (x[i] for i in range(6))
    beta_dot, n = u[0], u[1]
    d_theta, d_theta_dot, d_a_f, d_a_e, d_c = rates(
        theta, theta_dot, a_f, a_e, c, beta, n, p, external_torque, clamp_offset)
    return stack((d_theta, d_theta_dot, beta_dot, d_a_f, d_a_e, d_c))


def rk4_step(x, u, h, p, external_torque=0.0, clamp_offset=False):
    """One classical Runge-Kutta step of length h with u (and the torque) held constant.

    Returns the next state and the effort integral over the step, by the same RK4 weights.
    With u = [beta_dot, N] constant, beta is exactly linear over the step. With
    ``clamp_offset`` constraint (10) is applied at every stage, on that stage's theta.
    """
    k1 = state_derivative(x, u, p, external_torque, clamp_offset)
    x2 = x + 0.5 * h * k1
    k2 = state_derivative(x2, u, p, external_torque, clamp_offset)
    x3 = x + 0.5 * h * k2
    k3 = state_derivative(x3, u, p, external_torque, clamp_offset)
    x4 = x + h * k3
    k4 = state_derivative(x4, u, p, external_torque, clamp_offset)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    effort = (h / 6.0) * (effort_rate(x, u, p) + 2.0 * effort_rate(x2, u, p)
                          + 2.0 * effort_rate(x3, u, p) + effort_rate(x4, u, p))
    return x_next, effort


def effort_rate(x, u, p):
    """Integrand of the cost (1): sigma * beta_dot^2 [N*m*rad/s^2]."""
    stiffness_f, stiffness_e = muscle_stiffnesses(x[3], x[4], p)
    return (stiffness_f + stiffness_e) * u[0] ** 2


def derived_signals(theta, beta, a_f, a_e, c, p, clamp_offset=False):
    """The signals users plot: u_f, u_e, K_f, K_e, sigma, torque (arrays in, arrays out)."""
    u_f, u_e = muscle_inputs(theta, beta, c, p, clamp_offset)
    stiffness_f, stiffness_e = muscle_stiffnesses(a_f, a_e, p)
    return {
        "u_f": u_f,
        "u_e": u_e,
        "K_f": stiffness_f,
        "K_e": stiffness_e,
        "sigma": stiffness_f + stiffness_e,
        "torque": joint_torque(stiffness_f, stiffness_e, p),
    }


def rest_offset(p, c=None):
    """beta - theta [rad] of the rest posture at co-activation ``c`` (default c_rest): where
    the net torque of eqs. (2)-(6) vanishes with a_i = u_i, theta_dot = 0,
    d = -((b_f - b_e) / c + (m_f kappa_f - m_e kappa_e) / 2) / (m_f kappa_f r_f + m_e kappa_e r_e).
    0 for symmetric muscles with b_f = b_e (Table 1, the paper's case); otherwise the offset that
    makes the posture an equilibrium (e.g. a weaker flexor needs beta ahead of theta). Raises
    InvalidInputError if it violates constraint (10): no rest posture at that co-activation."""
    c = p.c_rest if c is None else c
    offset = -((p.b_f - p.b_e) / c + 0.5 * (p.m_f * p.kappa_f - p.m_e * p.kappa_e)) / (
        p.m_f * p.kappa_f * p.r_f + p.m_e * p.kappa_e * p.r_e)
    low, high = offset_bounds(p)
    if not low <= offset <= high:
        raise InvalidInputError(
            f"no rest posture: holding needs beta - theta = {offset:.4g} rad, outside constraint "
            f"(10) [{low:.4g}, {high:.4g}] rad (the muscles' imbalance or b_f - b_e = "
            f"{p.b_f - p.b_e:g} N*m exceeds what c = {c:g} can hold)")
    return offset


def rest_state(theta, p):
    """Posture at rest at ``theta`` (the boundary conditions (15)): theta_dot = 0, c = c_rest,
    beta = theta + :func:`rest_offset`, a_i = u_i of eq. (6). With the paper's symmetric
    muscles beta = theta and a_f = a_e = c_rest / 2."""
    offset = rest_offset(p)
    c = p.c_rest
    return np.array([theta, 0.0, theta + offset, c * (0.5 + p.r_f * offset),
                     c * (0.5 - p.r_e * offset), c])


def static_joint_stiffness(c, p):
    """Steady-state stiffness -dT/dtheta [N*m/rad] at co-activation c, spinal circuit included.

    At steady state a_i = u_i, so T = c (m_f kappa_f (0.5 + r_f d) - m_e kappa_e (0.5 - r_e d)) + b_f - b_e
    with d = beta - theta, and -dT/dtheta = c (m_f kappa_f r_f + m_e kappa_e r_e). It is not sigma:
    the reflex loop, not the muscles' own stiffness, makes the restoring torque (valid while both
    muscle inputs stay positive, i.e. within constraint (10)).
    """
    return c * (p.m_f * p.kappa_f * p.r_f + p.m_e * p.kappa_e * p.r_e)


def _is_symbolic(*values):
    return any(isinstance(v, (casadi.SX, casadi.MX, casadi.DM)) for v in values)


def stack(values):
    """A column from scalars: a CasADi column if any value is symbolic, else a numpy array."""
    if _is_symbolic(*values):
        return casadi.vertcat(*values)
    return np.array(values, dtype=float)
