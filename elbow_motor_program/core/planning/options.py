"""How the OCP is solved: the solver's settings (:class:`SolverOptions`) and the diagnostics of
one solve (:class:`SolverReport`)."""

from dataclasses import dataclass, field
import math

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.planning.criteria import CRITERIA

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
    #: The criterion minimised (:mod:`elbow_motor_program.core.planning.criteria`): "effort",
    #: the paper's J = integral of sigma beta_dot^2 (default), or a rival on the same plant.
    criterion: str = "effort"
    #: A cold solve whose theta leaves [P0, Pf] by more than this [rad] is solved again from a
    #: second start, a soft window this wide around [P0, Pf] (``MotorProgramPlanner.plan``); the
    #: lower J is kept. 0: off (the first local optimum IPOPT finds, as before 2026-12-25).
    second_start: float = math.radians(0.5)

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise InvalidInputError(
                f"solver = {self.solver!r} is not one of {', '.join(map(repr, SOLVERS))}")
        check_range("objective_scale", self.objective_scale, 0.0, math.inf, low_open=True)
        check_range("second_start", self.second_start, 0.0, math.pi, unit="rad")
        if self.criterion not in CRITERIA:
            raise InvalidInputError(
                f"criterion = {self.criterion!r} is not one of {', '.join(map(repr, CRITERIA))}")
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
    criterion: str = "effort"  # what J is (SolverOptions.criterion)
