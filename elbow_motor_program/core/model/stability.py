"""Stability of the rest posture: the reflex loop of eqs. (5), (6) linearised at holding.

Holding means beta = theta0 constant (beta_dot = 0) and N = c_rest. The reciprocal-inhibition
terms r (beta - theta) of eq. (6) close a loop through the activation lag of eq. (5) and the
forearm of eq. (8): a third-order feedback system whose gain grows with r c and whose damping,
B = viscosity_ratio * sigma, grows with c only. Above some r the rest posture oscillates.

Everything here derives from :func:`model.state_derivative` (the one model) by CasADi: the
equilibrium by Newton's method on its residual, the Jacobian by automatic differentiation. beta
is an input held constant, not a dynamic state, so the Jacobian is taken over the other five
states [theta, theta_dot, a_f, a_e, c]. The model depends on theta and beta only through
beta - theta (the end stops are the plant's, outside the model and inactive inside the joint
range), so the offset of the equilibrium and its eigenvalues are the same at every theta0.
"""

import functools
import math
from dataclasses import dataclass
from types import SimpleNamespace

import casadi
import numpy as np
from scipy.optimize import brentq

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS, ModelParameters, symbolic_parameters

#: Indices of the dynamic states in the model's state [theta, theta_dot, beta, a_f, a_e, c].
DYNAMIC_STATES = (0, 1, 3, 4, 5)
#: The ringing time is the time for the slowest mode's envelope to fall to this fraction.
RINGING_FRACTION = 0.05
#: Newton's method on the (affine in theta and a) residual: converged below this [SI rates].
_NEWTON_TOLERANCE = 1e-12
_NEWTON_ITERATIONS = 20
#: Resolution of the r-limit and gain-margin root search (relative).
_ROOT_TOLERANCE = 1e-10
#: Points of the coarse scan that brackets the first loss of stability.
_SCAN_POINTS = 60
_NAMES = ModelParameters.names()
_R_F, _R_E = _NAMES.index("r_f"), _NAMES.index("r_e")
R_RANGE = (PARAMETER_SPECS["r_f"].low, PARAMETER_SPECS["r_f"].high)


@dataclass(frozen=True)
class RestStability:
    """Linear stability of the rest posture (SI units; rates in 1/s).

    Attributes:
        theta, beta: equilibrium joint angle and the held beta [rad].
        eigenvalues: of the Jacobian over [theta, theta_dot, a_f, a_e, c], sorted by real part,
            largest first [1/s].
        growth_rate: the largest real part [1/s]; negative: a push decays, positive: it grows.
        damping_ratio: -Re/|lambda| of the least-damped mode (1 for a decaying real mode,
            negative when unstable).
        frequency: oscillation frequency of the least-damped mode [Hz] (0 if it is real).
        ringing_time: time for that mode's envelope to decay to RINGING_FRACTION (5 %) [s],
            ln(20) / -growth_rate; inf if it does not decay.
        r_limit: the common gain r_f = r_e [1/rad] at which the rest posture loses stability,
            the other parameters held; inf if stable over the whole allowed range of r, 0 if
            unstable over all of it.
        gain_margin: the factor on the present (r_f, r_e) at which stability is lost (> 1:
            stable; inf / 0 as for r_limit over the allowed range).
    """

    theta: float
    beta: float
    eigenvalues: tuple
    growth_rate: float
    damping_ratio: float
    frequency: float
    ringing_time: float
    r_limit: float
    gain_margin: float
    r_f: float
    r_e: float
    c_rest: float

    @property
    def stable(self):
        return self.growth_rate < 0.0

    def summary(self):
        """One sentence with the numbers (for logs and refusal reasons)."""
        verdict = "stable" if self.stable else "UNSTABLE"
        ringing = (f"a push rings {self.ringing_time:.2f} s to 5 %" if self.stable
                   else "a push grows into a sustained oscillation")
        low, high = R_RANGE
        if self.r_limit == math.inf:
            limit = f"stable for every r_f = r_e in [{low:g}, {high:g}] 1/rad"
        elif self.r_limit == 0.0:
            limit = f"unstable for every r_f = r_e in [{low:g}, {high:g}] 1/rad"
        else:
            limit = f"stable only for r_f = r_e < {self.r_limit:.4g} 1/rad"
        return (f"rest posture {verdict} at r_f = {self.r_f:g}, r_e = {self.r_e:g} 1/rad, "
                f"c_rest = {self.c_rest:g}: growth rate {self.growth_rate:+.4g} 1/s, damping ratio "
                f"{self.damping_ratio:.4g} at {self.frequency:.3g} Hz, {ringing}; {limit} "
                f"(gain margin {self.gain_margin:.3g})")

    def key_values(self):
        """{key: value string} for diagnostics."""
        return {"rest_stable": str(self.stable).lower(),
                "rest_growth_rate": f"{self.growth_rate:.6g}",
                "rest_damping_ratio": f"{self.damping_ratio:.6g}",
                "rest_frequency": f"{self.frequency:.6g}",
                "rest_ringing_time": f"{self.ringing_time:.6g}",
                "rest_r_limit": f"{self.r_limit:.6g}",
                "rest_gain_margin": f"{self.gain_margin:.6g}"}


@functools.lru_cache(maxsize=1)
def _residual_and_jacobian():
    """CasADi function (x, parameter vector) -> (dx/dt, d(dx/dt)/dx) of the model while holding
    (beta_dot = 0, N = c_rest)."""
    x = casadi.SX.sym("x", 6)
    vector = casadi.SX.sym("parameters", len(_NAMES))
    p = symbolic_parameters(vector)
    with model.BUILD_LOCK:
        f = model.state_derivative(x, casadi.vertcat(0.0, p.c_rest), p)
        return casadi.Function("rest_linearisation", [x, vector], [f, casadi.jacobian(f, x)])


def _equilibrium(vector, theta0):
    """Rest equilibrium (6-vector) with beta = theta0 held, by Newton's method on the dynamic
    states from model.rest_state; raises InvalidInputError if none lies inside constraint (10)."""
    function = _residual_and_jacobian()
    p = SimpleNamespace(**dict(zip(_NAMES, (float(v) for v in vector))))  # may lie off-range
    x = model.rest_state(theta0, p) if _has_rest(p) else np.array(
        [theta0, 0.0, theta0, 0.5 * p.c_rest, 0.5 * p.c_rest, p.c_rest])
    x[2] = theta0  # beta held at theta0; Newton finds where the joint rests
    index = list(DYNAMIC_STATES)
    for _ in range(_NEWTON_ITERATIONS):
        f, jacobian = (np.array(v) for v in function(x, vector))
        residual = f.ravel()[index]
        if np.max(np.abs(residual)) < _NEWTON_TOLERANCE:
            break
        x[index] -= np.linalg.solve(jacobian[np.ix_(index, index)], residual)
    else:
        raise InvalidInputError(f"no rest posture found at beta = {theta0:g} rad (Newton's method "
                                f"did not converge)")
    low, high = model.offset_bounds(p)
    offset = x[2] - x[0]
    if not low < offset < high:
        raise InvalidInputError(
            f"no rest posture: holding needs beta - theta = {offset:.4g} rad, outside constraint "
            f"(10) [{low:.4g}, {high:.4g}] rad (b_f - b_e = {p.b_f - p.b_e:g} N*m exceeds what "
            f"c_rest = {p.c_rest:g} can hold)")
    return x


def _has_rest(p):
    try:
        model.rest_offset(p)
    except InvalidInputError:
        return False
    return True


def _eigenvalues(vector, theta0):
    x = _equilibrium(vector, theta0)
    jacobian = np.array(_residual_and_jacobian()(x, vector)[1])
    index = list(DYNAMIC_STATES)
    values = np.linalg.eigvals(jacobian[np.ix_(index, index)])
    return x, values[np.argsort(-values.real, kind="stable")]


def _growth_rate(vector, theta0):
    return float(np.max(_eigenvalues(vector, theta0)[1].real))


def _first_loss(vector, theta0, scale_low, scale_high, apply):
    """Smallest s in [scale_low, scale_high] at which ``apply(vector, s)`` loses stability: inf
    if stable throughout, 0 if unstable already at scale_low (coarse geometric scan, then
    Brent's method on the growth rate in the first bracket)."""
    def growth(s):
        return _growth_rate(apply(vector, s), theta0)

    scales = np.geomspace(scale_low, scale_high, _SCAN_POINTS)
    previous = scales[0]
    if growth(previous) >= 0.0:
        return 0.0
    for s in scales[1:]:
        if growth(s) >= 0.0:
            return float(brentq(growth, previous, s, xtol=_ROOT_TOLERANCE * s,
                                rtol=_ROOT_TOLERANCE))
        previous = s
    return math.inf


def _with_gains(vector, r_f, r_e):
    changed = np.array(vector, dtype=float)
    changed[_R_F], changed[_R_E] = r_f, r_e
    return changed


@functools.lru_cache(maxsize=32)
def rest_stability(params=None, theta0=None):
    """:class:`RestStability` of the posture holding beta = ``theta0`` [rad] with N = c_rest
    for ``params`` (default: ModelParameters()); default theta0: the middle of the joint range
    (the result does not depend on it). Cached (about 37 ms each): a node that checks a change
    of its parameters and then applies it computes it once."""
    params = ModelParameters() if params is None else params
    if theta0 is None:
        theta0 = 0.5 * (params.theta_min + params.theta_max)
    vector = np.array(params.as_vector(), dtype=float)
    x, values = _eigenvalues(vector, theta0)
    ratios = -values.real / np.maximum(np.abs(values), np.finfo(float).tiny)
    least = int(np.argmin(ratios))
    growth = float(values.real[0])
    r_low, r_high = R_RANGE
    r_limit = _first_loss(vector, theta0, r_low, r_high, lambda v, r: _with_gains(v, r, r))
    larger = max(params.r_f, params.r_e)
    gain_margin = _first_loss(
        vector, theta0, r_low / larger, r_high / larger,
        lambda v, s: _with_gains(v, s * params.r_f, s * params.r_e))
    return RestStability(
        theta=float(x[0]), beta=float(x[2]), eigenvalues=tuple(complex(v) for v in values),
        growth_rate=growth, damping_ratio=float(ratios[least]),
        frequency=float(abs(values.imag[least]) / (2.0 * math.pi)),
        ringing_time=math.log(1.0 / RINGING_FRACTION) / -growth if growth < 0.0 else math.inf,
        r_limit=r_limit, gain_margin=gain_margin, r_f=params.r_f, r_e=params.r_e,
        c_rest=params.c_rest)
