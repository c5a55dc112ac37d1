"""The equations (3)-(8) against hand-computed values, for numpy and CasADi alike."""

import math

import casadi
import numpy as np
import pytest

from elbow_motor_program import InvalidInputError
from elbow_motor_program import ModelParameters
from elbow_motor_program.core.model import dynamics as model

P = ModelParameters()


def hand_derivative(x, u):
    """Eqs. (3)-(8) with Table 1 values, written out by hand."""
    theta, theta_dot, beta, a_f, a_e, c = x
    beta_dot, n = u
    u_f = c * (0.5 + 1.0 * (beta - theta))
    u_e = c * (0.5 - 1.0 * (beta - theta))
    k_f, k_e = 250.0 * a_f, 250.0 * a_e
    torque = 0.3 * k_f - 0.3 * k_e
    theta_ddot = (torque - 0.03 * (k_f + k_e) * theta_dot) / 0.1
    return [theta_dot, theta_ddot, beta_dot, (u_f - a_f) / 0.05, (u_e - a_e) / 0.05, (n - c) / 0.029]


#: Every flexor/extensor pair different, so a swapped index or sign shows.
ASYMMETRIC = ModelParameters(m_f=0.25, m_e=0.4, tau_f=0.04, tau_e=0.06, tau_n=0.03, kappa_f=200.0,
                             kappa_e=300.0, inertia=0.12, viscosity_ratio=0.02, r_f=0.8, r_e=1.5,
                             b_f=1.0, b_e=0.25)


def hand_derivative_asymmetric(x, u):
    theta, theta_dot, beta, a_f, a_e, c = x
    beta_dot, n = u
    u_f = c * (0.5 + 0.8 * (beta - theta))
    u_e = c * (0.5 - 1.5 * (beta - theta))
    k_f, k_e = 200.0 * a_f, 300.0 * a_e
    torque = (0.25 * k_f + 1.0) - (0.4 * k_e + 0.25)
    theta_ddot = (torque - 0.02 * (k_f + k_e) * theta_dot) / 0.12
    return [theta_dot, theta_ddot, beta_dot, (u_f - a_f) / 0.04, (u_e - a_e) / 0.06, (n - c) / 0.03]


STATES = [
    ([1.4, 0.0, 1.4, 0.05, 0.05, 0.1], [0.0, 0.1]),
    ([1.5, 3.0, 1.9, 0.4, 0.1, 0.8], [12.0, 1.0]),
    ([2.0, -2.0, 1.7, 0.1, 0.3, 0.5], [-5.0, 0.0]),
]


@pytest.mark.parametrize("x, u", STATES)
def test_state_derivative_matches_hand_computation(x, u):
    np.testing.assert_allclose(model.state_derivative(np.array(x), u, P), hand_derivative(x, u),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("x, u", STATES)
def test_asymmetric_parameters_match_hand_computation(x, u):
    np.testing.assert_allclose(model.state_derivative(np.array(x), u, ASYMMETRIC),
                               hand_derivative_asymmetric(x, u), rtol=1e-12, atol=1e-12)


def test_static_stiffness_with_asymmetric_parameters():
    assert model.static_joint_stiffness(0.5, ASYMMETRIC) == pytest.approx(
        0.5 * (0.25 * 200 * 0.8 + 0.4 * 300 * 1.5))


@pytest.mark.parametrize("x, u", STATES)
def test_casadi_and_numpy_give_the_same_derivative(x, u):
    xs, us = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2)
    function = casadi.Function("f", [xs, us], [model.state_derivative(xs, us, P)])
    np.testing.assert_allclose(np.asarray(function(x, u)).ravel(),
                               model.state_derivative(np.array(x), u, P), rtol=1e-12)


def test_hand_computed_example_values():
    # x = [1.5, 3, 1.9, 0.4, 0.1, 0.8]: K_f = 100, K_e = 25, T = 22.5 N*m,
    # B = 0.03 * 125 = 3.75, theta_ddot = (22.5 - 3.75 * 3) / 0.1 = 112.5 rad/s^2,
    # u_f = 0.8 * 0.9 = 0.72, u_e = 0.8 * 0.1 = 0.08.
    derivative = model.state_derivative(np.array(STATES[1][0]), STATES[1][1], P)
    assert derivative[1] == pytest.approx(112.5)
    assert derivative[3] == pytest.approx((0.72 - 0.4) / 0.05)
    assert derivative[4] == pytest.approx((0.08 - 0.1) / 0.05)


def test_rest_state_is_an_equilibrium():
    x = model.rest_state(math.radians(80), P)
    np.testing.assert_allclose(model.state_derivative(x, [0.0, P.c_rest], P), np.zeros(6), atol=1e-14)


def test_external_torque_accelerates_the_joint():
    x = model.rest_state(1.0, P)
    assert model.state_derivative(x, [0.0, P.c_rest], P, external_torque=2.0)[1] == pytest.approx(20.0)


def test_rk4_step_converges_with_fourth_order():
    x0, u = np.array(STATES[1][0]), STATES[1][1]

    def integrate(steps):
        x = x0
        for _ in range(steps):
            x, _ = model.rk4_step(x, u, 0.02 / steps, P)
        return x

    reference = integrate(256)
    errors = [np.max(np.abs(integrate(n) - reference)) for n in (4, 8)]
    assert 12 < errors[0] / errors[1] < 20


def test_static_joint_stiffness_is_the_reflex_loop_gain():
    assert model.static_joint_stiffness(0.1, P) == pytest.approx(2 * 0.3 * 250 * 0.1)


def test_defaults_are_table_1_and_documented_choices():
    assert (P.m_f, P.m_e, P.tau_f, P.tau_e, P.tau_n) == (0.3, 0.3, 0.05, 0.05, 0.029)
    assert (P.kappa_f, P.kappa_e, P.inertia, P.viscosity_ratio) == (250, 250, 0.1, 0.03)
    assert (P.r_f, P.r_e, P.b_f - P.b_e, P.c_rest) == (1.0, 1.0, 0.0, 0.1)
    assert P.theta_max == pytest.approx(math.radians(160))


@pytest.mark.parametrize("change, text", [
    ({"inertia": -1.0}, "inertia = -1"),
    ({"r_f": math.nan}, "r_f = nan is not a finite number"),
    ({"c_rest": 2.0}, "c_rest = 2 is outside the allowed range [0.001, 1]"),
    ({"theta_min": 2.0, "theta_max": 1.0}, "theta_min = 2 rad must be below"),
])
def test_invalid_parameters_are_named(change, text):
    with pytest.raises(InvalidInputError, match=text.replace("[", r"\[").replace("]", r"\]")):
        ModelParameters(**change)
