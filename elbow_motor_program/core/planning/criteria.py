"""The optimality criteria the planner can minimise (``SolverOptions.criterion``).

The paper's (``"effort"``, the default) is Hasan's effort functional (1), J = integral of
sigma beta_dot^2 dt. Its rivals, named in the paper's introduction, are planned on the same plant
(eqs. (3)-(8)), the same constraints (9)-(11) and the same boundary conditions (15), so that the
paper's "the minimal effort criterion best characterizes the objective of movement planning" can
be tested rather than assumed:

* ``"jerk"``: minimum jerk (Hogan 1984), J = integral of theta'''^2 dt, theta''' = d/dt of
  eq. (8)'s acceleration along the model's own rates (exact for the model, no differences);
* ``"torque_change"``: minimum torque change (Uno et al. 1989), J = integral of (dT/dt)^2 dt,
  T the net muscle torque of eq. (4);
* ``"muscle_inputs"``: minimum squared muscle inputs, J = integral of (u_f^2 + u_e^2) dt, u of
  eq. (6);
* ``"constant_stiffness"``: Hasan's (1986) original problem, the effort (1) with the joint
  stiffness held constant: N(t) = c at the boundary co-activation, so c, and sigma = kappa c
  with symmetric muscles, stay constant (the best constant stiffness is then a scan over c,
  the ends' co-activation; see the reproduction).

Each integrand is a function (x, u, p) of the planner's state, controls and parameters,
generic over numpy and CasADi like the model, integrated by the transcription's RK4 weights on
the stages of :func:`~elbow_motor_program.core.model.dynamics.rk4_step` (:func:`rk4_cost`).
:data:`SCALES` brings each J of the paper's movements to the effort's order inside the NLP
(like ``objective_scale``; the reported J is unscaled).
"""

from elbow_motor_program.core.model import dynamics as model

#: The criteria, the paper's first.
CRITERIA = ("effort", "jerk", "torque_change", "muscle_inputs", "constant_stiffness")

#: Units of each J.
UNITS = {"effort": "N*m*rad/s", "jerk": "rad^2/s^5", "torque_change": "N^2*m^2/s",
         "muscle_inputs": "s", "constant_stiffness": "N*m*rad/s"}


def _rates(x, p):
    """(theta_ddot, a_f_dot, a_e_dot) at state x (controls do not enter them)."""
    theta, theta_dot, beta, a_f, a_e, c = (x[i] for i in range(6))
    u_f, u_e = model.muscle_inputs(theta, beta, c, p)
    _, theta_ddot, a_f_dot, a_e_dot = model.driven_rates(theta, theta_dot, a_f, a_e, u_f, u_e, p)
    return theta_ddot, a_f_dot, a_e_dot


def torque_rate(x, p):
    """dT/dt of the net muscle torque (4) [N*m/s]: m_f kappa_f a_f_dot - m_e kappa_e a_e_dot."""
    _, a_f_dot, a_e_dot = _rates(x, p)
    return p.m_f * p.kappa_f * a_f_dot - p.m_e * p.kappa_e * a_e_dot


def jerk(x, p):
    """theta''' [rad/s^3]: the time derivative of eq. (8)'s theta_ddot = (T - B theta_dot) / I
    with B = viscosity_ratio sigma, along the model's rates."""
    theta_dot = x[1]
    theta_ddot, a_f_dot, a_e_dot = _rates(x, p)
    sigma = p.kappa_f * x[3] + p.kappa_e * x[4]
    sigma_dot = p.kappa_f * a_f_dot + p.kappa_e * a_e_dot
    return (torque_rate(x, p)
            - p.viscosity_ratio * (sigma_dot * theta_dot + sigma * theta_ddot)) / p.inertia


def _jerk_rate(x, u, p):
    return jerk(x, p) ** 2


def _torque_change_rate(x, u, p):
    return torque_rate(x, p) ** 2


def _muscle_input_rate(x, u, p):
    u_f, u_e = model.muscle_inputs(x[0], x[2], x[5], p)
    return u_f ** 2 + u_e ** 2


#: criterion -> integrand (x, u, p).
RATES = {"effort": model.effort_rate, "jerk": _jerk_rate, "torque_change": _torque_change_rate,
         "muscle_inputs": _muscle_input_rate, "constant_stiffness": model.effort_rate}

#: criterion -> factor on J inside the NLP (Fig. 2's J times it is of the effort's order).
SCALES = {"effort": 1.0, "jerk": 1e-4, "torque_change": 1e-2, "muscle_inputs": 1e3,
          "constant_stiffness": 1.0}


def rk4_cost(x, u, h, p, criterion):
    """The integral of ``criterion``'s integrand over one RK4 step of length h from x with u
    held, by the RK4 weights on the stages of :func:`model.rk4_step` (for "effort" exactly the
    effort that rk4_step returns)."""
    rate = RATES[criterion]
    k1 = model.state_derivative(x, u, p)
    x2 = x + 0.5 * h * k1
    k2 = model.state_derivative(x2, u, p)
    x3 = x + 0.5 * h * k2
    x4 = x + h * model.state_derivative(x3, u, p)
    return (h / 6.0) * (rate(x, u, p) + 2.0 * rate(x2, u, p) + 2.0 * rate(x3, u, p)
                        + rate(x4, u, p))


def holds_stiffness(criterion):
    """True for the criterion that holds N(t) at the boundary co-activation."""
    return criterion == "constant_stiffness"
