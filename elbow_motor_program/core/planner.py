"""The minimal-effort optimal control problem of Sect. 3, solved by direct transcription.

Transcription: multiple shooting on a uniform grid of ``intervals`` intervals, one classical RK4
step per interval (:func:`elbow_motor_program.core.model.rk4_step`), controls [beta_dot, N] held
constant on each interval, so beta is linear between samples and N holds N[k] on [t_k, t_k+1),
which is how the plant and every controller execute a program. The cost (1) is integrated with the
same RK4 weights. Constraint (10) is imposed at every grid node, (9) and (11) as variable bounds,
the boundary conditions (15) by fixing the first and last node states.

Boundary co-activation. Eq. (15) fixes X(0) and X(t_f), but the paper states neither posture's
co-activation. ``MovementRequest.coactivation_ends`` chooses (:data:`COACTIVATION_ENDS`):
``"rest"`` (default) fixes both ends at rest with c = c_rest; ``"free_equal"`` leaves the
co-activation free in [0, P_h] but equal at both ends, each end still a rest posture
(theta_dot = 0, beta = theta, a_f = a_e = c / 2). The second has an NLP of its own (five more
linear equalities, appended after those of the first), built on first use.

The NLP is built once per number of intervals (:class:`MotorProgramPlanner`). Every model
parameter and the duration t_f are NLP parameters; P0, Pf and P_h enter as bounds passed at
solve time. A solve therefore never rebuilds symbolics, whatever the request or the parameters.
"""

from dataclasses import asdict, dataclass, field
import math
import time

import casadi
import numpy as np

from elbow_motor_program.core import model
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.parameters import ModelParameters, symbolic_parameters
from elbow_motor_program.core.verification import Verification, resimulate

MIN_INTERVALS = 10
MAX_INTERVALS = 2000
MAX_DURATION = 10.0  # s; far slower than any movement the model is meant for

#: The boundary co-activations a request may choose (see the module docstring).
COACTIVATION_ENDS = ("rest", "free_equal")


@dataclass(frozen=True)
class MovementRequest:
    """What the higher centre asks for (SI units).

    Attributes:
        p0: initial joint angle P0 [rad] (0 = full extension, flexion positive).
        pf: final joint angle Pf [rad].
        p_h: pulse height, the upper bound of N(t) in (11) [-], 0 < p_h <= 1.
        duration: movement window t_f [s], > 0; None: chosen by velocity scaling
            (only through :func:`elbow_motor_program.core.planning.plan`).
        coactivation_ends: the co-activation of the start and end postures, one of
            :data:`COACTIVATION_ENDS`: "rest" (c = c_rest at both ends) or "free_equal"
            (c(0) = c(t_f), chosen by the optimisation within [0, P_h]).
    """

    p0: float
    pf: float
    p_h: float = 1.0
    duration: float = 0.25
    coactivation_ends: str = "rest"

    def validated(self, params, auto_duration=False):
        """The request with every field checked against ``params``; raises InvalidInputError.
        With ``auto_duration`` a duration of None (chosen by velocity scaling) is accepted."""
        low, high = params.theta_min, params.theta_max
        duration = self.duration
        if duration is not None or not auto_duration:
            if duration is None:
                raise InvalidInputError(
                    "duration = None (chosen by velocity scaling) is planned by "
                    "elbow_motor_program.core.planning.plan, not by the planner itself")
            duration = check_range("duration", duration, 0.0, MAX_DURATION, unit="s",
                                   low_open=True)
        if self.coactivation_ends not in COACTIVATION_ENDS:
            raise InvalidInputError(
                f"coactivation_ends = {self.coactivation_ends!r} is not one of "
                f"{', '.join(repr(c) for c in COACTIVATION_ENDS)}")
        return MovementRequest(
            p0=_check_angle("p0", self.p0, low, high),
            pf=_check_angle("pf", self.pf, low, high),
            p_h=check_range("p_h", self.p_h, 0.0, 1.0, low_open=True),
            duration=duration,
            coactivation_ends=self.coactivation_ends,
        )


def _check_angle(name, value, low, high):
    angle = check_range(name, value, -math.inf, math.inf, unit="rad")
    if not low <= angle <= high:
        raise InvalidInputError(
            f"{name} = {angle:.4g} rad ({math.degrees(angle):.1f} deg) is outside the joint range "
            f"[{low:.4g}, {high:.4g}] rad ([{math.degrees(low):.0f}, {math.degrees(high):.0f}] deg) "
            "of constraint (9)")
    return angle


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT settings. ``tolerance`` is IPOPT's ``tol``; ``max_iterations`` its ``max_iter``."""

    tolerance: float = 1e-8
    acceptable_tolerance: float = 1e-6
    max_iterations: int = 1000
    max_wall_time: float = 30.0  # s
    print_level: int = 0
    linear_solver: str = "mumps"
    mu_strategy: str = "adaptive"  # measured: 26 iterations instead of 63 ("monotone") on Fig. 2

    def ipopt(self, warm):
        options = {
            "tol": self.tolerance,
            "acceptable_tol": self.acceptable_tolerance,
            "max_iter": int(self.max_iterations),
            "max_wall_time": float(self.max_wall_time),
            "print_level": int(self.print_level),
            "linear_solver": self.linear_solver,
            "mu_strategy": self.mu_strategy,
            # IPOPT relaxes bounds by up to 1e-8 internally; the result must lie within the
            # original ones (N >= 0, activations >= 0: a plant refuses N = -1e-8).
            "honor_original_bounds": "yes",
            "sb": "yes",
        }
        if warm:
            # Measured on neighbouring Fig. 2 requests: about half the iterations of a cold solve.
            options.update({"warm_start_init_point": "yes", "mu_init": 1e-3,
                            "warm_start_bound_push": 1e-3, "warm_start_mult_bound_push": 1e-3,
                            "warm_start_slack_bound_push": 1e-3})
        return options


@dataclass
class SolverReport:
    """Diagnostics of one solve."""

    status: str
    converged: bool
    iterations: int
    wall_s: float
    warm_started: bool
    active_bounds: list = field(default_factory=list)


@dataclass
class MotorProgram:
    """A planned movement: descending commands, predicted movement, cost and diagnostics.

    All arrays share the time grid ``t`` (K = intervals + 1 samples). ``beta`` is linear between
    samples; ``N[k]`` holds on [t_k, t_k+1) and its last sample repeats the last interval's value.
    """

    request: MovementRequest
    parameters: ModelParameters
    t: np.ndarray
    beta: np.ndarray
    N: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    a_f: np.ndarray
    a_e: np.ndarray
    c: np.ndarray
    u_f: np.ndarray
    u_e: np.ndarray
    K_f: np.ndarray
    K_e: np.ndarray
    sigma: np.ndarray
    torque: np.ndarray
    cost: float
    solver: SolverReport
    verification: Verification
    success: bool
    message: str
    decision: np.ndarray = field(repr=False, default=None)
    multipliers: tuple = field(repr=False, default=None)

    SIGNALS = ("t", "beta", "N", "theta", "theta_dot", "u_f", "u_e", "K_f", "K_e", "sigma",
               "torque", "c", "a_f", "a_e")
    #: Rows of :meth:`prediction`: the predicted movement and muscle signals (SI units).
    PREDICTION_NAMES = ("theta", "theta_dot", "u_f", "u_e", "K_f", "K_e", "sigma", "torque", "c",
                        "a_f", "a_e")

    @property
    def intervals(self):
        return len(self.t) - 1

    @property
    def beta_dot(self):
        """beta_dot on each interval [rad/s] (length K - 1)."""
        return np.diff(self.beta) / np.diff(self.t)

    def commands(self):
        """3 x K array: rows t [s], beta [rad], N [-]."""
        return np.vstack([self.t, self.beta, self.N])

    def prediction(self):
        """len(PREDICTION_NAMES) x K array of the predicted signals, rows in that order."""
        return np.vstack([getattr(self, name) for name in self.PREDICTION_NAMES])

    def to_dict(self):
        """JSON-ready dictionary in SI units (arrays as lists)."""
        data = {name: np.asarray(getattr(self, name)).tolist() for name in self.SIGNALS}
        data.update({
            "cost": float(self.cost),
            "success": bool(self.success),
            "message": self.message,
            "inputs": asdict(self.request),
            "parameters": self.parameters.as_dict(),
            "solver": {key: value for key, value in asdict(self.solver).items()},
            "verification": {
                "final_error_deg": float(self.verification.final_error_deg),
                "max_deviation_deg": float(self.verification.max_deviation_deg),
                "method": self.verification.method,
            },
        })
        return data


class MotorProgramPlanner:
    """Builds the NLP once for a grid of ``intervals`` intervals and solves requests on it.

    >>> planner = MotorProgramPlanner()
    >>> program = planner.plan(MovementRequest(math.radians(80), math.radians(116), 1.0, 0.25))
    >>> program.success
    True
    """

    def __init__(self, intervals=100, options=SolverOptions()):
        self.intervals = int(check_range("intervals", intervals, MIN_INTERVALS, MAX_INTERVALS))
        self.options = options
        start = time.perf_counter()
        self._nlps = {"rest": self._build_nlp(self.intervals)}
        self._solvers = {(False, "rest"): casadi.nlpsol(
            "motor_program", "ipopt", self._nlps["rest"],
            {"ipopt": options.ipopt(False), "print_time": False})}
        self.build_time = time.perf_counter() - start

    @staticmethod
    def _build_nlp(n, free_ends=False):
        states = casadi.SX.sym("x", 6, n + 1)
        controls = casadi.SX.sym("u", 2, n)
        duration = casadi.SX.sym("t_f")
        parameter_vector = casadi.SX.sym("model", len(ModelParameters.names()))
        p = symbolic_parameters(parameter_vector)
        x, u = casadi.SX.sym("x1", 6), casadi.SX.sym("u1", 2)
        h = casadi.SX.sym("h")
        x_next, effort = model.rk4_step(x, u, h, p)
        step = casadi.Function("rk4_step", [x, u, h, parameter_vector], [x_next, effort])
        next_states, efforts = step.map(n)(states[:, :-1], controls, duration / n, parameter_vector)
        defects = casadi.vec(states[:, 1:] - next_states)
        beta_offsets = (states[2, :] - states[0, :]).T
        constraints = [defects, beta_offsets]
        if free_ends:
            first, last = states[:, 0], states[:, -1]
            constraints.append(casadi.vertcat(first[5] - last[5], *(
                end[i] - 0.5 * end[5] for end in (first, last) for i in (3, 4))))
        return {
            "x": casadi.vertcat(casadi.vec(states), casadi.vec(controls)),
            "p": casadi.vertcat(duration, parameter_vector),
            "f": casadi.sum2(efforts),
            "g": casadi.vertcat(*constraints),
        }

    def _solver(self, warm, ends="rest"):
        if (warm, ends) not in self._solvers:
            if ends not in self._nlps:
                self._nlps[ends] = self._build_nlp(self.intervals, free_ends=ends == "free_equal")
            self._solvers[warm, ends] = casadi.nlpsol(
                "motor_program_warm" if warm else "motor_program", "ipopt", self._nlps[ends],
                {"ipopt": self.options.ipopt(warm), "print_time": False})
        return self._solvers[warm, ends]

    def plan(self, request, params=ModelParameters(), warm_start=None, verify=True):
        """Solve the OCP for ``request``; returns a :class:`MotorProgram` (never raises on a
        failed solve, only on invalid input). ``warm_start`` is a previous MotorProgram on the
        same grid. A converged program is ``success`` if its independent re-simulation ends
        within 0.5 deg of Pf and never deviates more than that from the plan; with
        ``verify=False`` (sweeps, benchmarks) the re-simulation is skipped and success means
        IPOPT converged."""
        request = request.validated(params)
        n = self.intervals
        start_state = model.rest_state(request.p0, params)
        final_state = model.rest_state(request.pf, params)

        state_low = np.tile([[params.theta_min], [-np.inf], [-np.inf], [0.0], [0.0], [0.0]], n + 1)
        state_high = np.tile([[params.theta_max], [np.inf], [np.inf], [1.0], [1.0], [1.0]], n + 1)
        state_low[:, 0] = state_high[:, 0] = start_state
        state_low[:, -1] = state_high[:, -1] = final_state
        free_ends = request.coactivation_ends == "free_equal"
        if free_ends:
            # Rest postures at a co-activation the optimisation chooses (equal at both ends,
            # tied to a_f and a_e by the extra equalities); a rest at c needs N = c <= P_h.
            for node in (0, -1):
                state_low[3:, node] = 0.0
                state_high[3:, node] = [0.5 * request.p_h, 0.5 * request.p_h, request.p_h]
        control_low = np.tile([[-np.inf], [0.0]], n)
        control_high = np.tile([[np.inf], [request.p_h]], n)
        lbx = np.concatenate([state_low.ravel(order="F"), control_low.ravel(order="F")])
        ubx = np.concatenate([state_high.ravel(order="F"), control_high.ravel(order="F")])
        extra = np.zeros(5 if free_ends else 0)
        lbg = np.concatenate([np.zeros(6 * n), np.full(n + 1, params.beta_offset_min), extra])
        ubg = np.concatenate([np.zeros(6 * n), np.full(n + 1, params.beta_offset_max), extra])
        parameter_values = np.concatenate([[request.duration], params.as_vector()])

        warm = warm_start is not None and warm_start.decision is not None
        if warm and warm_start.intervals != n:
            raise InvalidInputError(
                f"warm start has {warm_start.intervals} intervals, the planner {n}")
        arguments = {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": parameter_values}
        if warm:
            arguments["x0"] = warm_start.decision
            lam_x, lam_g = warm_start.multipliers
            # A warm start from the other boundary choice: its extra multipliers are 0 / dropped.
            arguments["lam_x0"] = lam_x
            arguments["lam_g0"] = np.resize(np.append(lam_g, np.zeros(len(lbg))), len(lbg))
        else:
            arguments["x0"] = initial_guess(request, params, n)
        solver = self._solver(warm, request.coactivation_ends)
        start = time.perf_counter()
        solution = solver(**arguments)
        wall = time.perf_counter() - start
        stats = solver.stats()
        decision = np.asarray(solution["x"]).ravel()
        program = _assemble(request, params, n, decision, float(solution["f"]), SolverReport(
            status=stats["return_status"],
            converged=bool(stats["success"]),
            iterations=int(stats["iter_count"]),
            wall_s=wall,
            warm_started=warm,
        ), verify)
        program.multipliers = (np.asarray(solution["lam_x"]).ravel(),
                               np.asarray(solution["lam_g"]).ravel())
        return program


def initial_guess(request, params, n):
    """A minimum-jerk movement with beta on theta and co-activation at rest."""
    s = np.linspace(0.0, 1.0, n + 1)
    amplitude = request.pf - request.p0
    theta = request.p0 + amplitude * (10 * s**3 - 15 * s**4 + 6 * s**5)
    theta_dot = amplitude * (30 * s**2 - 60 * s**3 + 30 * s**4) / request.duration
    c = np.full(n + 1, params.c_rest)
    states = np.vstack([theta, theta_dot, theta, 0.5 * c, 0.5 * c, c])
    controls = np.vstack([np.diff(theta) / (request.duration / n), np.full(n, params.c_rest)])
    return np.concatenate([states.ravel(order="F"), controls.ravel(order="F")])


def _assemble(request, params, n, decision, cost, report, verify):
    states = decision[:6 * (n + 1)].reshape((6, n + 1), order="F")
    controls = decision[6 * (n + 1):].reshape((2, n), order="F")
    theta, theta_dot, beta, a_f, a_e, c = states
    excitation = np.append(controls[1], controls[1, -1])
    t = np.linspace(0.0, request.duration, n + 1)
    signals = model.derived_signals(theta, beta, a_f, a_e, c, params)
    program = MotorProgram(
        request=request, parameters=params, t=t, beta=beta, N=excitation, theta=theta,
        theta_dot=theta_dot, a_f=a_f, a_e=a_e, c=c, cost=cost, solver=report,
        verification=None, success=False, message="", decision=decision, **signals)
    report.active_bounds = describe_active_bounds(program)
    if verify and report.converged:
        program.verification = resimulate(program)
    else:
        reason = "not run (IPOPT did not converge)" if verify else "not run (verify=False)"
        program.verification = Verification(math.nan, math.nan, reason)
    program.success, program.message = _judge(program)
    return program


_REACH_TOLERANCE_DEG = 0.5


def _judge(program):
    request, report = program.request, program.solver
    movement = (f"{math.degrees(request.p0):.1f} deg -> {math.degrees(request.pf):.1f} deg in "
                f"{request.duration:.3f} s with P_h = {request.p_h:.2f}")
    if not report.converged:
        hint = {
            "Infeasible_Problem_Detected": "the movement is probably too fast for this pulse "
                                           "height: allow a longer duration or a larger P_h",
            "Maximum_Iterations_Exceeded": "raise the iteration limit, or allow a longer "
                                           "duration or a larger P_h",
            "Maximum_WallTime_Exceeded": "raise the wall-time limit or use fewer intervals",
        }.get(report.status, "try a longer duration, a larger P_h or more intervals")
        return False, f"No motor program for {movement}: IPOPT ended with {report.status}; {hint}."
    verification = program.verification
    if max(verification.final_error_deg, verification.max_deviation_deg) > _REACH_TOLERANCE_DEG:
        return False, (f"The program for {movement} converged, but the independent re-simulation "
                       f"ends {verification.final_error_deg:.2f} deg from Pf and deviates up to "
                       f"{verification.max_deviation_deg:.2f} deg from the plan (allowed "
                       f"{_REACH_TOLERANCE_DEG} deg): use more intervals.")
    return True, (f"Planned {movement}: J = {program.cost:.4g}, {report.iterations} IPOPT "
                  f"iterations in {1000 * report.wall_s:.0f} ms.")


_ACTIVE_TOLERANCE = 1e-4


def describe_active_bounds(program):
    """Which bounds are active and where, as sentences (time windows in ms)."""
    p, t = program.parameters, program.t
    offset = program.beta - program.theta
    checks = [
        (program.N[:-1] >= program.request.p_h - _ACTIVE_TOLERANCE,
         f"N(t) at its upper bound P_h = {program.request.p_h:g} (11)"),
        (program.N[:-1] <= _ACTIVE_TOLERANCE, "N(t) at its lower bound 0 (11)"),
        (offset >= p.beta_offset_max - _ACTIVE_TOLERANCE,
         f"beta leads theta by the maximum 1/(2 r_e) = {p.beta_offset_max:.3g} rad (10): "
         "extensor input u_e at zero"),
        (offset <= p.beta_offset_min + _ACTIVE_TOLERANCE,
         f"beta lags theta by the maximum 1/(2 r_f) = {-p.beta_offset_min:.3g} rad (10): "
         "flexor input u_f at zero"),
        (_interior(program.theta <= p.theta_min + _ACTIVE_TOLERANCE),
         "theta at its lower joint limit (9)"),
        (_interior(program.theta >= p.theta_max - _ACTIVE_TOLERANCE),
         "theta at its upper joint limit (9)"),
    ]
    sentences = []
    for mask, what in checks:
        windows = active_windows(mask, t)
        if windows:
            spans = ", ".join(f"{1000 * a:.0f}-{1000 * b:.0f} ms" if b > a else f"{1000 * a:.0f} ms"
                              for a, b in windows)
            sentences.append(f"{what} during {spans}")
    return sentences


def _interior(mask):
    """The mask without its first and last node (the fixed boundary postures)."""
    mask = mask.copy()
    mask[[0, -1]] = False
    return mask


def active_windows(mask, t):
    """Maximal runs of True in ``mask`` as (start, end) times. ``mask`` has one entry per node
    (len(t)) or per interval (len(t) - 1); an interval run i..j spans [t_i, t_j+1]."""
    per_interval = len(mask) == len(t) - 1
    windows, start = [], None
    for index, flag in enumerate(np.append(mask, False)):
        if flag and start is None:
            start = index
        elif not flag and start is not None:
            windows.append((t[start], t[index] if per_interval else t[index - 1]))
            start = None
    return windows
