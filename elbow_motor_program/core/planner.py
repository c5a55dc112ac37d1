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
parameter, the duration t_f and the objective scale are NLP parameters; P0, Pf and P_h enter as
bounds passed at solve time. A solve therefore never rebuilds symbolics, whatever the request or
the parameters.

Stage-wise layout (what Fatrop's structure detection needs; IPOPT does not mind): the decision
vector is x_0, u_0, x_1, u_1, ..., x_N and the constraints, stage by stage, the dynamics defect
x_k+1 - F(x_k, u_k) then the path constraint (10) on x_k, and (10) on x_N last.
:attr:`MotorProgram.decision` holds that vector (:func:`split_decision` unpacks it).

Solvers (``SolverOptions.solver``): "ipopt" (default) or "fatrop" (CasADi's structure-exploiting
interior-point OCP solver). Measured (``benchmarks/bench_planner.py``, Fig. 2, cold and warm):
Fatrop's solve takes about 0.5-0.65 x IPOPT's cold and about the same warm (same J). IPOPT stays
the default because with Fatrop five reproduction claims flipped (tests/test_reproduction.py,
tests/test_analysis.py): on the P_h = 0.3 movements Fatrop settles in a neighbouring local
optimum (J +0.035 %, an excitation pulse moved), and it has no restoration phase, no wall-time
limit and no bound-relaxation switch (J < 0 on a 3 s movement). A failed Fatrop solve is
repeated with IPOPT (``SolverOptions.fallback``).
"""

from dataclasses import asdict, dataclass, field
import hashlib
import math
import os
from pathlib import Path
import subprocess
import tempfile
import time

import casadi
import numpy as np

from elbow_motor_program.core import model
from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError, check_range
from elbow_motor_program.core.parameters import ModelParameters, symbolic_parameters
from elbow_motor_program.core.verification import Verification, resimulate, warm_up_verification

MIN_INTERVALS = 10
MAX_INTERVALS = 2000
MAX_DURATION = 10.0  # s; far slower than any movement the model is meant for
#: -O1: the probes' choice (about as fast at run time as -O2/-O3, far quicker to compile).
COMPILE_FLAGS = ("-O1", "-fPIC")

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
        initial_state: None (rest at P0, the boundary conditions (15)) or a full measured
            state (theta, theta_dot, beta, a_f, a_e, c) in SI units to plan from; its theta
            must equal ``p0`` (:meth:`from_state` builds such a request).
    """

    p0: float
    pf: float
    p_h: float = 1.0
    duration: float = 0.25
    coactivation_ends: str = "rest"
    initial_state: tuple = None

    @classmethod
    def from_state(cls, state, pf, p_h=1.0, duration=0.25):
        """A request from the measured ``state`` (theta, theta_dot, beta, a_f, a_e, c)."""
        state = tuple(float(v) for v in np.ravel(state))
        return cls(state[0] if state else math.nan, pf, p_h, duration, initial_state=state)

    def start_state(self, params):
        """The state x(0) the movement starts from: the initial state, or rest at P0."""
        if self.initial_state is None:
            return model.rest_state(self.p0, params)
        return np.array(self.initial_state, dtype=float)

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
        initial_state = None
        if self.initial_state is not None:
            initial_state = check_initial_state(self.initial_state, params)
            if not math.isclose(float(self.p0), initial_state[0], rel_tol=0.0, abs_tol=1e-9):
                raise InvalidInputError(
                    f"p0 = {float(self.p0):.6g} rad differs from the initial state's theta = "
                    f"{initial_state[0]:.6g} rad; they must agree (or give no initial state)")
        if initial_state is not None and self.coactivation_ends != "rest":
            raise InvalidInputError(
                f"coactivation_ends = {self.coactivation_ends!r} chooses the start posture; a "
                "request from a measured initial state starts from that state: give one or the other")
        return MovementRequest(
            p0=_check_angle("p0", self.p0, low, high),
            pf=_check_angle("pf", self.pf, low, high),
            p_h=check_range("p_h", self.p_h, 0.0, 1.0, low_open=True),
            duration=duration,
            coactivation_ends=self.coactivation_ends,
            initial_state=initial_state,
        )


def check_initial_state(state, params):
    """The initial state (theta, theta_dot, beta, a_f, a_e, c) as a tuple of floats; raises
    InvalidInputError, naming the value and the allowed range, unless it has six finite values,
    theta lies in the joint range (9), beta - theta within (10), a_f, a_e and c in [0, 1]."""
    try:
        values = [float(v) for v in np.ravel(np.asarray(state, dtype=float))]
    except (TypeError, ValueError):
        raise InvalidInputError(f"initial_state = {state!r} is not a list of numbers") from None
    if len(values) != len(model.STATE_NAMES):
        raise InvalidInputError(
            f"initial_state has {len(values)} values; 6 are required "
            f"({', '.join(model.STATE_NAMES)}), or none for rest at p0")
    for name, value in zip(model.STATE_NAMES, values):
        if not math.isfinite(value):
            raise InvalidInputError(f"initial_state {name} = {value} is not a finite number")
    theta, _, beta, *activations = values
    _check_angle("initial_state theta", theta, params.theta_min, params.theta_max)
    low, high = model.offset_bounds(params)
    offset = beta - theta
    if not low <= offset <= high:
        raise InvalidInputError(
            f"initial_state beta - theta = {offset:.4g} rad ({math.degrees(offset):.2f} deg) "
            f"violates constraint (10): it must lie in [{low:.4g}, {high:.4g}] rad "
            "(both muscle inputs non-negative)")
    for name, value in zip(model.STATE_NAMES[3:], activations):
        check_range(f"initial_state {name}", value, 0.0, 1.0)
    return tuple(values)


def _check_angle(name, value, low, high):
    angle = check_range(name, value, -math.inf, math.inf, unit="rad")
    if not low <= angle <= high:
        raise InvalidInputError(
            f"{name} = {angle:.4g} rad ({math.degrees(angle):.1f} deg) is outside the joint range "
            f"[{low:.4g}, {high:.4g}] rad ([{math.degrees(low):.0f}, {math.degrees(high):.0f}] deg) "
            "of constraint (9)")
    return angle


SOLVERS = ("ipopt", "fatrop")
#: ``SolverOptions.compiled``: "auto" (the cache if it holds the NLP), True (compile on a miss),
#: False (CasADi's virtual machine only).
COMPILED_CHOICES = ("auto", True, False)
SOLVER_NAMES = {"ipopt": "IPOPT", "fatrop": "Fatrop"}


@dataclass(frozen=True)
class SolverOptions:
    """NLP solver settings (invalid values raise InvalidInputError). ``tolerance`` is the
    solver's ``tol``; ``max_iterations`` its ``max_iter``; ``solver`` "ipopt" or "fatrop".

    ``objective_scale`` multiplies the cost (1) inside the NLP (an NLP parameter, so changing it
    rebuilds nothing); the reported J is unscaled. Measured on Fig. 2: 0.01 cuts IPOPT from 26 to
    20 iterations and Fatrop from 28-64 to 20-24 (J of the paper's movements is 40-1500).

    ``max_wall_time`` bounds IPOPT's solve. It does not cover the build of a new grid (about
    0.3 s per solver, done once in :class:`MotorProgramPlanner`), nor the verification (about
    1 ms); Fatrop has no wall-time limit, only ``max_iterations``, and an IPOPT fallback solve
    gets its own ``max_wall_time``.

    IPOPT runs with ``bound_relax_factor = 0``: its default relaxes every bound by 1e-8, and on
    slow movements (sigma near its bound 0) the optimiser turned that relaxation into a negative
    sigma and a negative J (3 s movement: J = -0.00086). Fatrop has no such switch; its result is
    clipped to the bounds when the violation is within ``tolerance`` (``_clip_to_bounds``), and a
    larger violation is reported as a failed solve.
    """

    tolerance: float = 1e-8
    acceptable_tolerance: float = 1e-6
    max_iterations: int = 1000
    max_wall_time: float = 30.0  # s
    print_level: int = 0
    linear_solver: str = "mumps"
    mu_strategy: str = "adaptive"  # measured: 26 iterations instead of 63 ("monotone") on Fig. 2
    solver: str = "ipopt"
    objective_scale: float = 0.01
    #: Evaluation of the NLP functions: from C compiled with gcc -O1, cached in ``cache_dir``
    #: (default $ELBOW_MOTOR_PROGRAM_CACHE or ~/.cache/elbow_motor_program) and keyed by a hash
    #: of the NLP's structure, the solver, CasADi's version and the flags; or by CasADi's virtual
    #: machine. "auto" (default): compiled if the cache holds this NLP (``make build`` compiles the
    #: default grid: :func:`precompile`), else the virtual machine, never compiling on request;
    #: True: compile on a cache miss (about 30 s on 2 cores at 100 intervals); False: never.
    compiled: object = "auto"
    cache_dir: str = ""
    #: With solver "fatrop": a solve that does not converge (or ends with J < 0) is repeated
    #: with IPOPT, whose status and result are then reported (wall_s counts both solves).
    fallback: bool = True

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise InvalidInputError(
                f"solver = {self.solver!r} is not one of {', '.join(map(repr, SOLVERS))}")
        check_range("objective_scale", self.objective_scale, 0.0, math.inf, low_open=True)
        if self.compiled not in COMPILED_CHOICES:
            raise InvalidInputError(f"compiled = {self.compiled!r} is not one of "
                                    f"{', '.join(map(repr, COMPILED_CHOICES))}")

    def ipopt(self, warm):
        options = {
            "tol": self.tolerance,
            "acceptable_tol": self.acceptable_tolerance,
            "max_iter": int(self.max_iterations),
            "max_wall_time": float(self.max_wall_time),
            "print_level": int(self.print_level),
            "linear_solver": self.linear_solver,
            "mu_strategy": self.mu_strategy,
            "bound_relax_factor": 0.0,
            "sb": "yes",
        }
        if warm:
            # Measured on neighbouring Fig. 2 requests: about half the iterations of a cold solve.
            options.update({"warm_start_init_point": "yes", "mu_init": 1e-3,
                            "warm_start_bound_push": 1e-3, "warm_start_mult_bound_push": 1e-3,
                            "warm_start_slack_bound_push": 1e-3})
        return options

    def fatrop(self, warm):
        # mu_init measured on Fig. 2, an extension, P_h = 0.3 and t_f = 0.22 s (objective scale
        # 0.01): cold 3.0 gave 19-23 iterations (0.1, Fatrop's default: 24-28); from a
        # neighbouring solution 1e-3 gave 12 (1e-2: 14, 0.1: 22). This Fatrop has no
        # warm_start_init_point option and CasADi does not hand it multipliers: its warm start
        # is the previous primal solution.
        return {
            "tol": self.tolerance,  # this Fatrop refuses acceptable_tol
            "max_iter": int(self.max_iterations),
            "print_level": int(self.print_level),
            "mu_init": 1e-3 if warm else 3.0,
        }


@dataclass
class SolverReport:
    """Diagnostics of one solve. ``status``: IPOPT's return status; for Fatrop "Solve_Succeeded"
    or "Fatrop_<its status>"; "Bounds_Violated" if a converged result left a bound by more than
    the tolerance."""

    status: str
    converged: bool
    iterations: int
    wall_s: float
    warm_started: bool
    solver: str = "ipopt"
    fallback_from: str = ""  # "fatrop" if this is IPOPT's result after a failed Fatrop solve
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
        """JSON-ready dictionary in SI units (arrays as lists); non-finite numbers (the NaN of
        a verification that did not run, a diverged iterate) become None, i.e. JSON null, so
        strict parsers accept the file."""
        def finite(value):
            if isinstance(value, dict):
                return {key: finite(item) for key, item in value.items()}
            if isinstance(value, (list, tuple)):
                return [finite(item) for item in value]
            if isinstance(value, float) and not math.isfinite(value):
                return None
            return value

        data = {name: np.asarray(getattr(self, name), dtype=float).tolist() for name in self.SIGNALS}
        data.update({
            "cost": float(self.cost),
            "success": bool(self.success),
            "message": self.message,
            "inputs": {key: value for key, value in asdict(self.request).items()
                       if value is not None or key != "initial_state"},
            "parameters": self.parameters.as_dict(),
            "solver": {key: value for key, value in asdict(self.solver).items()},
            "verification": {
                "final_error_deg": float(self.verification.final_error_deg),
                "max_deviation_deg": float(self.verification.max_deviation_deg),
                "method": self.verification.method,
            },
        })
        return finite(data)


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
        with model.BUILD_LOCK:
            self._nlps = {"rest": self._build_nlp(self.intervals)}
        self._solvers = {}
        self.compiled_solvers = set()  # keys of the solvers on compiled NLP functions
        self._solver(False)
        warm_up_verification(self.intervals)
        self.build_time = time.perf_counter() - start

    @staticmethod
    def _build_nlp(n, free_ends=False):
        stages = casadi.SX.sym("w", 8, n)  # column k: [x_k; u_k]
        last = casadi.SX.sym("x_N", 6)
        duration = casadi.SX.sym("t_f")
        scale = casadi.SX.sym("objective_scale")
        parameter_vector = casadi.SX.sym("model", len(ModelParameters.names()))
        p = symbolic_parameters(parameter_vector)
        x, u = casadi.SX.sym("x1", 6), casadi.SX.sym("u1", 2)
        h = casadi.SX.sym("h")
        x_next, effort = model.rk4_step(x, u, h, p)
        step = casadi.Function("rk4_step", [x, u, h, parameter_vector], [x_next, effort])
        states = stages[:6, :]
        next_states, efforts = step.map(n)(states, stages[6:, :], duration / n, parameter_vector)
        defects = casadi.horzcat(states[:, 1:], last) - next_states
        offsets = states[2, :] - states[0, :]
        constraints = [casadi.vec(casadi.vertcat(defects, offsets)), last[2] - last[0]]
        if free_ends:  # five linear equalities after the stage-wise ones (couple stages 0, N)
            first = states[:, 0]
            constraints.append(casadi.vertcat(first[5] - last[5], *(
                end[i] - 0.5 * end[5] for end in (first, last) for i in (3, 4))))
        return {
            "x": casadi.vertcat(casadi.vec(stages), last),
            "p": casadi.vertcat(duration, parameter_vector, scale),
            "f": scale * casadi.sum2(efforts),
            "g": casadi.vertcat(*constraints),
        }

    def _solver(self, warm, solver=None, ends="rest"):
        solver_name = solver or self.options.solver
        key = (solver_name, warm, ends)
        if key in self._solvers:
            return self._solvers[key]
        with model.BUILD_LOCK:
            return self._build_solver(key)

    def _build_solver(self, key):
        solver_name, warm, ends = key
        if key not in self._solvers:
            if ends not in self._nlps:
                self._nlps[ends] = self._build_nlp(self.intervals, free_ends=ends == "free_equal")
            nlp = self._nlps[ends]
            name = f"motor_program_{solver_name}{'_warm' if warm else ''}"
            if solver_name == "fatrop":
                equality = ([True] * 6 + [False]) * self.intervals + [False]
                options = {"structure_detection": "auto", "equality": equality, "expand": True,
                           "fatrop": self.options.fatrop(warm), "print_time": False}
            else:
                options = {"ipopt": self.options.ipopt(warm), "print_time": False}
            solver = casadi.nlpsol(name, solver_name, nlp, options)
            library = self._library(solver_name, nlp)
            if self.options.compiled is True and not library.exists():
                _compile(solver, library)
            if self.options.compiled and library.exists():
                options.pop("expand", None)
                for attempt in range(2):
                    try:
                        solver = casadi.nlpsol(name, solver_name, str(library), options)
                        self.compiled_solvers.add(key)
                        break
                    except RuntimeError:  # a library that does not load (a damaged cache entry)
                        if self.options.compiled is not True or attempt:
                            break  # "auto": the virtual machine's solver built above
                        _compile(casadi.nlpsol(name, solver_name, nlp, options), library)
            self._solvers[key] = solver
        return self._solvers[key]

    def _library(self, solver_name, nlp):
        """Cache path of the compiled NLP functions (whether or not they exist yet)."""
        structure = casadi.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).serialize()
        digest = hashlib.sha256("|".join(
            [structure, solver_name, casadi.__version__, *COMPILE_FLAGS]).encode()).hexdigest()
        folder = Path(self.options.cache_dir or os.environ.get("ELBOW_MOTOR_PROGRAM_CACHE")
                      or Path.home() / ".cache" / "elbow_motor_program")
        return folder / f"nlp_{solver_name}_{self.intervals}_{digest[:20]}.so"

    @property
    def evaluation(self):
        """How the default solver's NLP functions are evaluated: "compiled" or "virtual machine"."""
        return ("compiled" if (self.options.solver, False, "rest") in self.compiled_solvers
                else "virtual machine")

    def bounds(self, request, params):
        """(lbx, ubx, lbg, ubg) of the stage-wise NLP for a validated ``request``."""
        n = self.intervals
        state_low = np.tile([[params.theta_min], [-np.inf], [-np.inf], [0.0], [0.0], [0.0]], n + 1)
        state_high = np.tile([[params.theta_max], [np.inf], [np.inf], [1.0], [1.0], [1.0]], n + 1)
        state_low[:, 0] = state_high[:, 0] = request.start_state(params)
        state_low[:, -1] = state_high[:, -1] = model.rest_state(request.pf, params)
        free_ends = request.coactivation_ends == "free_equal"
        if free_ends:
            # Rest postures at a co-activation the optimisation chooses (equal at both ends,
            # tied to a_f and a_e by the extra equalities); a rest at c needs N = c <= P_h.
            for node in (0, -1):
                state_low[3:, node] = 0.0
                state_high[3:, node] = [0.5 * request.p_h, 0.5 * request.p_h, request.p_h]
        control_low = np.tile([[-np.inf], [0.0]], n)
        control_high = np.tile([[np.inf], [request.p_h]], n)
        lbx = join_decision(state_low, control_low)
        ubx = join_decision(state_high, control_high)
        stage_low = np.append(np.zeros(6), params.beta_offset_min)
        stage_high = np.append(np.zeros(6), params.beta_offset_max)
        extra = np.zeros(5 if free_ends else 0)
        lbg = np.concatenate([np.tile(stage_low, n), [params.beta_offset_min], extra])
        ubg = np.concatenate([np.tile(stage_high, n), [params.beta_offset_max], extra])
        return lbx, ubx, lbg, ubg

    def plan(self, request, params=ModelParameters(), warm_start=None, verify=True):
        """Solve the OCP for ``request``; returns a :class:`MotorProgram` (never raises on a
        failed solve, only on invalid input). ``warm_start`` is a previous MotorProgram on the
        same grid (primal and dual solution, whichever solver produced it). A converged program
        is ``success`` if its independent re-simulation ends within 0.5 deg of Pf and never
        deviates more than that from the plan; with ``verify=False`` (sweeps, benchmarks) the
        re-simulation is skipped and success means the solver converged."""
        request = request.validated(params)
        n = self.intervals
        lbx, ubx, lbg, ubg = self.bounds(request, params)
        parameter_values = np.concatenate(
            [[request.duration], params.as_vector(), [self.options.objective_scale]])

        warm = warm_start is not None and warm_start.decision is not None
        if warm and warm_start.intervals != n:
            raise InvalidInputError(
                f"warm start has {warm_start.intervals} intervals, the planner {n}")
        arguments = {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": parameter_values}
        if warm:
            arguments["x0"] = warm_start.decision
            if warm_start.multipliers is not None:
                lam_x, lam_g = warm_start.multipliers
                # From the other boundary choice: its extra multipliers are 0 / dropped.
                arguments["lam_x0"] = lam_x
                arguments["lam_g0"] = np.resize(np.append(lam_g, np.zeros(len(lbg))), len(lbg))
        else:
            arguments["x0"] = initial_guess(request, params, n)
        ends = request.coactivation_ends
        solver = self.options.solver
        if ends != "rest" and solver == "fatrop":
            if not self.options.fallback:
                raise InvalidInputError(
                    f"coactivation_ends = {ends!r} couples the first and the last stage, which "
                    "Fatrop's stage structure cannot take: use solver = 'ipopt'")
            solver = "ipopt"
        outcome = self._run(solver, warm, arguments, ends)
        if not outcome["converged"] and solver == "fatrop" and self.options.fallback:
            spent = outcome["wall"]
            outcome = self._run("ipopt", warm, arguments, ends)
            outcome["wall"] += spent
            outcome["fallback_from"] = "fatrop"
        report = SolverReport(status=outcome["status"], converged=outcome["converged"],
                              iterations=outcome["iterations"], wall_s=outcome["wall"],
                              warm_started=warm, solver=outcome["solver"],
                              fallback_from=outcome.get("fallback_from", ""))
        program = _assemble(request, params, n, outcome["decision"], outcome["cost"], report, verify)
        program.multipliers = outcome["multipliers"]
        return program

    def _run(self, name, warm, arguments, ends="rest"):
        """One solve with solver ``name``; its result checked against the bounds and J >= 0."""
        solver = self._solver(warm, name, ends)
        start = time.perf_counter()
        solution = solver(**arguments)
        wall = time.perf_counter() - start
        stats = solver.stats()
        decision = np.asarray(solution["x"]).ravel()
        converged = bool(stats["success"])
        status = str(stats["return_status"])
        if name == "fatrop":
            status = "Solve_Succeeded" if converged else f"Fatrop_{status}"
        cost = float(solution["f"]) / self.options.objective_scale
        if converged:
            decision, clipped = _clip_to_bounds(decision, arguments["lbx"], arguments["ubx"],
                                                self.options.tolerance)
            if not clipped:
                converged, status = False, "Bounds_Violated"
            elif cost < -self.options.tolerance:
                # J >= 0 holds for every feasible state; a negative J means the solver drove the
                # RK4 stage values of a_f, a_e below 0 (seen with Fatrop on a 3 s movement).
                converged, status = False, "Negative_Cost"
        return {"solver": name, "decision": decision, "cost": cost, "status": status,
                "converged": converged, "iterations": int(stats["iter_count"]), "wall": wall,
                "multipliers": (np.asarray(solution["lam_x"]).ravel(),
                                np.asarray(solution["lam_g"]).ravel())}


def _compile(solver, library):
    """Generate C for ``solver``'s NLP functions, one file per function, compile them in parallel
    (one gcc per core; the functions differ tenfold in size) and link ``library`` atomically."""
    from concurrent.futures import ThreadPoolExecutor
    library.parent.mkdir(parents=True, exist_ok=True)
    functions = [solver.oracle()] + [solver.get_function(name) for name in solver.get_function()]
    with tempfile.TemporaryDirectory(dir=library.parent) as scratch:
        sources = []
        for function in functions:
            generator = casadi.CodeGenerator(f"{function.name()}_code", {"with_header": False})
            generator.add(function)
            sources.append(Path(generator.generate(scratch + os.sep)))
        sources.sort(key=lambda path: -path.stat().st_size)  # the largest first

        def gcc(*arguments):
            try:
                subprocess.run(["gcc", *arguments], check=True, capture_output=True)
            except (OSError, subprocess.CalledProcessError) as error:
                detail = (error.stderr.decode(errors="replace").strip().splitlines() or [""])[-1] \
                    if isinstance(error, subprocess.CalledProcessError) else str(error)
                raise ElbowMotorProgramError(
                    f"cannot compile the NLP functions into {library} ({detail}); without them "
                    "the planner evaluates on CasADi's virtual machine (compiled = 'auto' or "
                    "False)") from None

        def build(source):
            gcc(*COMPILE_FLAGS, "-c", str(source), "-o", str(source.with_suffix(".o")))
            return str(source.with_suffix(".o"))
        with ThreadPoolExecutor(max(1, min(len(sources), os.cpu_count() or 1))) as pool:
            objects = list(pool.map(build, sources))
        linked = Path(scratch) / "nlp.so"
        gcc("-shared", *objects, "-o", str(linked))
        os.replace(linked, library)  # atomic: no half-written cache entry


def precompile(intervals=100, solvers=("ipopt",), cache_dir=""):
    """Compile and cache the NLP functions of ``solvers`` on ``intervals`` (what ``make build``
    runs for the default grid); returns [(solver, library path, seconds, "compiled" or
    "cached")]."""
    done = []
    for solver_name in solvers:
        start = time.perf_counter()
        planner = MotorProgramPlanner(intervals, SolverOptions(solver=solver_name, compiled=False,
                                                               cache_dir=cache_dir))
        library = planner._library(solver_name, planner._nlps["rest"])
        state = "cached" if library.exists() else "compiled"
        if state == "compiled":
            _compile(planner._solver(False), library)
        done.append((solver_name, library, time.perf_counter() - start, state))
    return done

def join_decision(states, controls):
    """The stage-wise decision vector from 6 x (N+1) states and 2 x N controls."""
    return np.concatenate([np.vstack([states[:, :-1], controls]).ravel(order="F"), states[:, -1]])


def split_decision(decision, n):
    """(6 x (N+1) states, 2 x N controls) from the stage-wise decision vector."""
    stages = np.asarray(decision)[:8 * n].reshape((8, n), order="F")
    return np.hstack([stages[:6], np.asarray(decision)[8 * n:].reshape(6, 1)]), stages[6:]


def _clip_to_bounds(decision, lbx, ubx, tolerance):
    """The decision clipped to [lbx, ubx], and whether no bound was violated by more than
    ``tolerance`` (a solver-tolerance violation is clipped; a larger one is not a solution)."""
    violation = np.maximum(lbx - decision, decision - ubx)
    return np.clip(decision, lbx, ubx), bool(np.all(violation <= tolerance))


def initial_guess(request, params, n):
    """A minimum-jerk movement with beta on theta and co-activation at rest (from a measured
    initial state: the first node is that state, the rest as from rest at its theta)."""
    s = np.linspace(0.0, 1.0, n + 1)
    amplitude = request.pf - request.p0
    theta = request.p0 + amplitude * (10 * s**3 - 15 * s**4 + 6 * s**5)
    theta_dot = amplitude * (30 * s**2 - 60 * s**3 + 30 * s**4) / request.duration
    c = np.full(n + 1, params.c_rest)
    states = np.vstack([theta, theta_dot, theta, 0.5 * c, 0.5 * c, c])
    states[:, 0] = request.start_state(params)
    controls = np.vstack([np.diff(theta) / (request.duration / n), np.full(n, params.c_rest)])
    return join_decision(states, controls)


def program_from_decision(request, params, n, decision, cost, report, verify=True):
    """The :class:`MotorProgram` of a stage-wise decision vector (a solve's, or a program
    library's entry), judged like a solve's result; re-simulated if ``verify`` and converged."""
    return _assemble(request, params, n, np.asarray(decision, dtype=float), cost, report, verify)


def _assemble(request, params, n, decision, cost, report, verify):
    states, controls = split_decision(decision, n)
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
        reason = (f"not run ({SOLVER_NAMES[report.solver]} did not converge)" if verify
                  else "not run (verify=False)")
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
            "Negative_Cost": "the result exploits the transcription (negative sigma inside a "
                             "step): use the IPOPT solver or more intervals",
        }.get(report.status, "try a longer duration, a larger P_h or more intervals")
        return False, (f"No motor program for {movement}: {SOLVER_NAMES[report.solver]} ended with "
                       f"{report.status}; {hint}.")
    verification = program.verification
    if max(verification.final_error_deg, verification.max_deviation_deg) > _REACH_TOLERANCE_DEG:
        return False, (f"The program for {movement} converged, but the independent re-simulation "
                       f"ends {verification.final_error_deg:.2f} deg from Pf and deviates up to "
                       f"{verification.max_deviation_deg:.2f} deg from the plan (allowed "
                       f"{_REACH_TOLERANCE_DEG} deg): use more intervals.")
    return True, (f"Planned {movement}: J = {program.cost:.4g}, {report.iterations} "
                  f"{SOLVER_NAMES[report.solver]} "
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
