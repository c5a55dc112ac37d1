"""The minimal-effort optimal control problem of Sect. 3, solved by direct transcription.

Transcription: multiple shooting on a uniform grid of ``intervals`` intervals, one classical RK4
step per interval (:func:`elbow_motor_program.core.model.dynamics.rk4_step`), controls [beta_dot, N] held
constant on each interval, so beta is linear between samples and N holds N[k] on [t_k, t_k+1),
which is how the plant and every controller execute a program. The cost (1) is integrated with the
same RK4 weights. Constraint (10) is imposed at every grid node, (9) and (11) as variable bounds,
the boundary conditions (15) by fixing the first and last node states.

Boundary co-activation. Eq. (15) fixes X(0) and X(t_f), but the paper states neither posture's
co-activation. ``MovementRequest.coactivation_ends`` chooses (:data:`COACTIVATION_ENDS`):
``"rest"`` (default) fixes both ends at rest with c = c_rest; ``"free_equal"`` leaves the
co-activation free in [0, P_h] but equal at both ends, each end still a rest posture
(theta_dot = 0, beta = theta, a_f = a_e = c / 2). The second has an NLP of its own (five more
linear equalities, appended after those of the first), built on first use. A pair (c(0), c(t_f))
or a preset name (``COACTIVATION_PRESETS``) fixes each end at its own co-activation (the first
NLP, other bounds); a pair (None, c(t_f)) lets the optimisation choose c(0) (the second NLP with
its coupling c(0) = c(t_f) released).

Criterion (``SolverOptions.criterion``, :mod:`~elbow_motor_program.core.planning.criteria`):
the paper's J = integral of sigma beta_dot^2 by default; a rival replaces the integrand of the
same transcription (same plant, constraints and boundary conditions), and "constant_stiffness"
also holds N at the ends' co-activation by its bounds.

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

from dataclasses import replace
import math
import time

import casadi
import numpy as np

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.model.parameters import ModelParameters, symbolic_parameters
from elbow_motor_program.core.planning import criteria
from elbow_motor_program.core.planning.compiled import cache_path, compile_solver
from elbow_motor_program.core.planning.options import SOLVER_NAMES, SolverOptions, SolverReport
from elbow_motor_program.core.planning.program import MotorProgram, describe_active_bounds, judge
from elbow_motor_program.core.planning.verification import Verification, resimulate, warm_up_verification

MIN_INTERVALS = 10
MAX_INTERVALS = 2000
#: A planned stop's weight on the slack of its soft excursion window [J per rad^2]: 1e5 makes
#: a 0.01 rad (0.6 deg) excursion beyond the window cost as much as J = 10, the effort of a
#: gentle stop, so the window is kept wherever the limb can keep it and left by as little as it
#: must (at peak velocity the model cannot stop within a few degrees: eqs. (5), (7) lag).
STOP_EXCURSION_WEIGHT = 1e5
#: A movement from a measured state at most this fast [rad/s] starts at rest for the second
#: start (``SolverOptions.second_start``); from a moving state a swing past [P0, Pf] is expected.
SECOND_START_REST_VELOCITY = 0.05
#: The second start's plan is kept if its J is lower than the first's by this fraction at least
#: (not the same optimum found again).
SECOND_START_GAIN = 1e-6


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
            self._nlps = {"rest": self._build_nlp(self.intervals, criterion=options.criterion)}
        self._solvers = {}
        self.compiled_solvers = set()  # keys of the solvers on compiled NLP functions
        self._solver(False)
        warm_up_verification(self.intervals)
        self.build_time = time.perf_counter() - start

    @staticmethod
    def _build_nlp(n, variant="rest", criterion="effort"):
        stages = casadi.SX.sym("w", 8, n)  # column k: [x_k; u_k]
        last = casadi.SX.sym("x_N", 6)
        duration = casadi.SX.sym("t_f")
        scale = casadi.SX.sym("objective_scale")
        parameter_vector = casadi.SX.sym("model", len(ModelParameters.names()))
        p = symbolic_parameters(parameter_vector)
        x, u = casadi.SX.sym("x1", 6), casadi.SX.sym("u1", 2)
        h = casadi.SX.sym("h")
        x_next, effort = model.rk4_step(x, u, h, p)
        if criterion != "effort" and criteria.RATES[criterion] is not model.effort_rate:
            effort = criteria.rk4_cost(x, u, h, p, criterion)
        step = casadi.Function("rk4_step", [x, u, h, parameter_vector], [x_next, effort])
        states = stages[:6, :]
        next_states, efforts = step.map(n)(states, stages[6:, :], duration / n, parameter_vector)
        defects = casadi.horzcat(states[:, 1:], last) - next_states
        offsets = states[2, :] - states[0, :]
        constraints = [casadi.vec(casadi.vertcat(defects, offsets)), last[2] - last[0]]
        weight_of = criteria.SCALES[criterion]  # the criterion's J to the effort's order
        decision, parameters, cost = (casadi.vertcat(casadi.vec(stages), last),
                                      casadi.vertcat(duration, parameter_vector, scale),
                                      casadi.sum2(efforts) if weight_of == 1.0
                                      else weight_of * casadi.sum2(efforts))
        if variant == "free_equal":  # five linear equalities after the stage-wise ones
            first = states[:, 0]
            constraints.append(casadi.vertcat(first[5] - last[5], *(
                end[i] - 0.5 * end[5] for end in (first, last) for i in (3, 4))))
        elif variant == "stop":
            # a soft window on theta at nodes 1..N: theta_k - s_high <= high, theta_k + s_low >=
            # low, with slacks s_low, s_high >= 0 (the last two decisions) weighed by w
            slack, weight = casadi.SX.sym("s", 2), casadi.SX.sym("w")
            thetas = casadi.horzcat(states[0, 1:], last[0]).T
            constraints += [thetas - slack[1], thetas + slack[0]]
            decision = casadi.vertcat(decision, slack)
            parameters = casadi.vertcat(parameters, weight)
            cost = cost + weight * casadi.sumsqr(slack)
        return {"x": decision, "p": parameters, "f": scale * cost, "g": casadi.vertcat(*constraints)}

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
                self._nlps[ends] = self._build_nlp(self.intervals, ends, self.options.criterion)
            nlp = self._nlps[ends]
            name = f"motor_program_{solver_name}{'_warm' if warm else ''}"
            if solver_name == "fatrop":
                equality = ([True] * 6 + [False]) * self.intervals + [False]
                options = {"structure_detection": "auto", "equality": equality, "expand": True,
                           "fatrop": self.options.fatrop(warm), "print_time": False}
            else:
                options = {"ipopt": self.options.ipopt(warm), "print_time": False}
            solver = casadi.nlpsol(name, solver_name, nlp, options)
            compiled = self._compiled_path(solver_name, nlp)
            if self.options.compiled is True and not compiled.exists():
                compile_solver(solver, compiled)
            if self.options.compiled and compiled.exists():
                options.pop("expand", None)
                for attempt in range(2):
                    try:
                        solver = casadi.nlpsol(name, solver_name, str(compiled), options)
                        self.compiled_solvers.add(key)
                        break
                    except RuntimeError:  # a compiled file that does not load (a damaged cache entry)
                        if self.options.compiled is not True or attempt:
                            break  # "auto": the virtual machine's solver built above
                        compile_solver(casadi.nlpsol(name, solver_name, nlp, options), compiled)
            self._solvers[key] = solver
        return self._solvers[key]

    def _compiled_path(self, solver_name, nlp):
        """Cache path of the compiled NLP functions (whether or not they exist yet)."""
        return cache_path(self.options.cache_dir, solver_name, self.intervals, nlp)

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
        state_low[:, -1] = state_high[:, -1] = request.end_state(params)
        if request.final_window is not None:  # a stop: rest anywhere in the window
            state_low[[0, 2], -1] = request.final_window[0], -np.inf
            state_high[[0, 2], -1] = request.final_window[1], np.inf
        free_ends = request.variant == "free_equal"
        chosen = request.end_coactivations(params) if request.initial_state is None else (0, 0)
        if free_ends:
            # Rest postures at a co-activation the optimisation chooses (equal at both ends, or
            # the start's alone, tied to a_f and a_e by the extra equalities); a rest at c
            # needs N = c <= P_h.
            for node, c in zip((0, -1), chosen):
                if c is None:
                    state_low[3:, node] = 0.0
                    state_high[3:, node] = [0.5 * request.p_h, 0.5 * request.p_h, request.p_h]
        control_low = np.tile([[-np.inf], [0.0]], n)
        control_high = np.tile([[np.inf], [request.p_h]], n)
        if criteria.holds_stiffness(self.options.criterion):
            # Constant stiffness: N held at the ends' co-activation (c and sigma constant).
            start, end = request.end_coactivations(params)
            if request.initial_state is not None or start is None or start != end:
                raise InvalidInputError(
                    "criterion = 'constant_stiffness' holds N(t) at the boundary co-activation: "
                    f"it needs equal, fixed co-activations at both ends (coactivation_ends = "
                    f"{request.coactivation_ends!r}{', an initial state' if request.initial_state else ''})")
            if start > request.p_h:
                raise InvalidInputError(
                    f"criterion = 'constant_stiffness' holds N(t) = c = {start:g}, above P_h = "
                    f"{request.p_h:g}: raise P_h to at least {start:g}")
            control_low[1, :] = control_high[1, :] = start
        lbx = join_decision(state_low, control_low)
        ubx = join_decision(state_high, control_high)
        stage_low = np.append(np.zeros(6), params.beta_offset_min)
        stage_high = np.append(np.zeros(6), params.beta_offset_max)
        extra_low, extra_high = np.zeros(5 if free_ends else 0), np.zeros(5 if free_ends else 0)
        if free_ends and chosen[1] is not None:  # the start's alone: c(0) = c(t_f) released
            extra_low[0], extra_high[0] = -np.inf, np.inf
        # x_N's constraint (10); a stop's free final posture is at rest: beta - theta = the rest
        # offset there (0 for symmetric muscles)
        end = ((model.rest_offset(params),) * 2 if request.final_window is not None
               else (params.beta_offset_min, params.beta_offset_max))
        if request.excursion_window is not None:  # the stop's soft window and its slack >= 0
            low, high = request.excursion_window
            extra_low = np.concatenate([np.full(n, -np.inf), np.full(n, low)])
            extra_high = np.concatenate([np.full(n, high), np.full(n, np.inf)])
            lbx, ubx = np.append(lbx, [0.0, 0.0]), np.append(ubx, [np.inf, np.inf])
        lbg = np.concatenate([np.tile(stage_low, n), [end[0]], extra_low])
        ubg = np.concatenate([np.tile(stage_high, n), [end[1]], extra_high])
        return lbx, ubx, lbg, ubg

    def plan(self, request, params=ModelParameters(), warm_start=None, verify=True):
        """Solve the OCP for ``request``; returns a :class:`MotorProgram` (never raises on a
        failed solve, only on invalid input). ``warm_start`` is a previous MotorProgram on the
        same grid (primal and dual solution, whichever solver produced it). A converged program
        is ``success`` if its independent re-simulation ends within 0.5 deg of Pf and never
        deviates more than that from the plan; with ``verify=False`` (sweeps, benchmarks) the
        re-simulation is skipped and success means the solver converged. A cold solve of a
        movement from rest whose theta leaves [P0, Pf] by more than
        ``SolverOptions.second_start`` is solved again from a second start
        (:meth:`_second_start`); the lower J of the two is returned."""
        request = request.validated(params)
        program = self._solve(request, params, warm_start, verify)
        if (warm_start is None and self.options.second_start > 0.0
                and request.variant == "rest" and request.final_window is None
                and (request.initial_state is None
                     or abs(request.initial_state[1]) <= SECOND_START_REST_VELOCITY)
                and program.solver.converged
                and (self.options.solver != "fatrop" or self.options.fallback)
                and _excursion(program) > self.options.second_start):
            program = self._second_start(request, params, program, verify)
        return program

    def _second_start(self, request, params, first, verify):
        """The OCP has local optima: from the minimum-jerk guess IPOPT can settle in one that
        swings past Pf (40 deg in 0.8 s: J = 10.6, 4.1 deg past Pf), where the same problem has
        a lower J without (1.97). The second start solves the OCP with a soft window of
        ``second_start`` around [P0, Pf] (the planned stop's variant) from the same guess, then
        the OCP itself warm-started from that solution: a solution of the paper's problem,
        kept if its J is lower than the first's."""
        low, high = sorted((request.p0, request.pf))
        margin = self.options.second_start
        windowed = self._solve(replace(request, excursion_window=(low - margin, high + margin)),
                               params, None, verify=False)
        if not windowed.solver.converged:
            first.solver.wall_s += windowed.solver.wall_s
            first.message += (" A second start within a window around [P0, Pf] did not converge "
                              f"({windowed.solver.status}): this plan swings "
                              f"{math.degrees(_excursion(first)):.1f} deg past it.")
            return first
        second = self._solve(request, params, windowed, verify)
        wall = first.solver.wall_s + windowed.solver.wall_s
        lower = second.cost < first.cost - SECOND_START_GAIN * max(abs(first.cost), 1e-12)
        if second.solver.converged and lower and (second.success or not first.success):
            second.solver.wall_s += wall
            second.message += (f" Second start (the first, J = {first.cost:.4g}, swung "
                               f"{math.degrees(_excursion(first)):.1f} deg past [P0, Pf]).")
            return second
        first.solver.wall_s += wall + second.solver.wall_s
        found = (f"did not converge ({second.solver.status})" if not second.solver.converged
                 else f"found no lower J ({second.cost:.4g})" if not lower
                 else f"found J = {second.cost:.4g}, but not verified ({second.message})")
        first.message += f" A second start within a window around [P0, Pf] {found}."
        return first

    def _solve(self, request, params, warm_start, verify):
        """One solve of the validated ``request``."""
        n = self.intervals
        lbx, ubx, lbg, ubg = self.bounds(request, params)
        ends = request.variant
        parameter_values = np.concatenate(
            [[request.duration], params.as_vector(), [self.options.objective_scale]]
            + ([[STOP_EXCURSION_WEIGHT]] if ends == "stop" else []))

        warm = warm_start is not None and warm_start.decision is not None
        if warm and warm_start.intervals != n:
            raise InvalidInputError(
                f"warm start has {warm_start.intervals} intervals, the planner {n}")
        arguments = {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg, "p": parameter_values}
        if warm:
            arguments["x0"] = np.resize(warm_start.decision, len(lbx))  # a stop's slacks: 0
            if ends == "stop" and len(warm_start.decision) != len(lbx):
                arguments["x0"][-2:] = 0.0
            if warm_start.multipliers is not None and len(warm_start.decision) == len(lbx):
                lam_x, lam_g = warm_start.multipliers
                # From the other boundary choice: its extra multipliers are 0 / dropped.
                arguments["lam_x0"] = lam_x
                arguments["lam_g0"] = np.resize(np.append(lam_g, np.zeros(len(lbg))), len(lbg))
        else:
            arguments["x0"] = initial_guess(request, params, n)
            if ends == "stop":
                arguments["x0"] = np.append(arguments["x0"], [0.0, 0.0])
        solver = self.options.solver
        if ends != "rest" and solver == "fatrop":
            if not self.options.fallback:
                raise InvalidInputError(
                    f"the OCP variant {ends!r} couples stages beyond the stage structure, which "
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
                              fallback_from=outcome.get("fallback_from", ""),
                              criterion=self.options.criterion)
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
        if ends == "stop":  # J is the effort; the slack's penalty is reported as the excursion
            cost -= STOP_EXCURSION_WEIGHT * float(np.sum(decision[-2:] ** 2))
        cost /= criteria.SCALES[self.options.criterion]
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


#: The OCP's variants (request.variant): a movement between rest postures, equal free end
#: co-activations, a soft excursion window (a planned stop; the second start of a plan).
VARIANTS = ("rest", "free_equal", "stop")


def precompile(intervals=100, solvers=("ipopt",), cache_dir="", variants=("rest",)):
    """Compile and cache the NLP functions of ``solvers`` and ``variants`` on ``intervals``
    (what ``make build`` runs for the default grid and the closed loop's); returns [(solver,
    variant, compiled file path, seconds, "compiled" or "cached")]."""
    done = []
    for solver_name in solvers:
        planner = MotorProgramPlanner(intervals, SolverOptions(solver=solver_name, compiled=False,
                                                               cache_dir=cache_dir))
        for variant in variants:
            if variant not in VARIANTS:
                raise InvalidInputError(f"variant {variant!r} is not one of {', '.join(VARIANTS)}")
            start = time.perf_counter()
            solver = planner._solver(False, solver_name, variant)
            compiled = planner._compiled_path(solver_name, planner._nlps[variant])
            state = "cached" if compiled.exists() else "compiled"
            if state == "compiled":
                compile_solver(solver, compiled)
            done.append((solver_name, variant, compiled, time.perf_counter() - start, state))
    return done




def join_decision(states, controls):
    """The stage-wise decision vector from 6 x (N+1) states and 2 x N controls."""
    return np.concatenate([np.vstack([states[:, :-1], controls]).ravel(order="F"), states[:, -1]])


def split_decision(decision, n):
    """(6 x (N+1) states, 2 x N controls) from the stage-wise decision vector."""
    stages = np.asarray(decision)[:8 * n].reshape((8, n), order="F")
    return np.hstack([stages[:6], np.asarray(decision)[8 * n:8 * n + 6].reshape(6, 1)]), stages[6:]


def _clip_to_bounds(decision, lbx, ubx, tolerance):
    """The decision clipped to [lbx, ubx], and whether no bound was violated by more than
    ``tolerance`` (a solver-tolerance violation is clipped; a larger one is not a solution)."""
    violation = np.maximum(lbx - decision, decision - ubx)
    return np.clip(decision, lbx, ubx), bool(np.all(violation <= tolerance))


def _excursion(program):
    """How far theta leaves [P0, Pf] [rad] (0 inside)."""
    low, high = sorted((program.request.p0, program.request.pf))
    return max(0.0, float(np.max(program.theta)) - high, low - float(np.min(program.theta)))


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
    program.success, program.message = judge(program)
    return program
