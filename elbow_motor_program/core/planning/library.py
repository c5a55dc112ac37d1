"""A program library: optimal programs over (amplitude, P_h, duration), stored in one HDF5 file,
and the look-up that turns an entry into the program of any (P0, Pf).

Symmetries (eqs. (3)-(8)). The dynamics depend on theta and beta only through beta - theta and
theta_dot, so shifting theta and beta of a program by the same angle gives the optimal program
of the shifted movement, with the same N(t) and the same J; only the joint range (9) breaks
this, so an entry is used exactly only if (9) was inactive on it and the shifted theta(t) stays
in the range. With symmetric muscles (m, kappa, tau, r and b equal for flexor and extensor)
mirroring (theta, beta -> -theta, -beta, a_f <-> a_e) maps a flexion onto an extension: an
entry of amplitude +d answers -d too. Entries are planned at the centre of the joint range
(P0 = (theta_min + theta_max - d) / 2), cold, with verification.

Answers (:meth:`ProgramLibrary.answer`): "library" when an entry matches the request within
:data:`MATCH_TOLERANCES` (the entry shifted, mirrored if needed, and re-verified independently;
no solve); otherwise the nearest entry, transformed and scaled to the request, is a warm start
for a solve ("library_warm_start"). Velocity-scaled requests (duration None) pick the duration
from the entries of the same (|amplitude|, P_h): the scaling error (eqs. 16-17) of every entry,
a parabola through the best three, one warm-started solve at its minimum.

File layout (format :data:`FORMAT`, version :data:`FORMAT_VERSION`): datasets ``amplitudes``,
``pulse_heights``, ``durations`` (the inputs, SI), ``p0`` (the start angle of each amplitude),
per entry (amplitude, P_h, duration) ``done``, ``success``, ``cost``, ``iterations``,
``status``, ``decision`` (the stage-wise NLP vector), ``lam_x``, ``lam_g`` (multipliers);
attributes ``format``, ``format_version``, ``model_version``, ``intervals``, ``parameters``
(JSON, SI), ``parameters_digest``, ``solver_options`` (JSON), ``versions`` (JSON: package,
CasADi, IPOPT, numpy, h5py, the build engine).
"""

from dataclasses import asdict, dataclass
import hashlib
import json
import math
from pathlib import Path

import h5py
import numpy as np

from elbow_motor_program.core.model import dynamics as model
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.ocp import program_from_decision
from elbow_motor_program.core.planning.options import SolverOptions, SolverReport
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import reference_movement, scaling_error

FORMAT = "elbow_motor_program.library"
FORMAT_VERSION = 1
#: The model version a library was built with: a digest of the equations' source (core/model.py),
#: so a library of other equations is refused.
def _model_version():
    """A digest of the model's equations as CasADi sees them (the serialised RK4 step of eqs.
    (3)-(8) over symbolic parameters): a change of the equations changes it, a comment or a
    renamed variable does not."""
    import casadi
    from elbow_motor_program.core.model.parameters import symbolic_parameters
    x, u, h = casadi.SX.sym("x", 6), casadi.SX.sym("u", 2), casadi.SX.sym("h")
    vector = casadi.SX.sym("p", len(ModelParameters.names()))
    with model.BUILD_LOCK:
        step = casadi.Function("step", [x, u, h, vector],
                               list(model.rk4_step(x, u, h, symbolic_parameters(vector))))
        return hashlib.sha256(step.serialize().encode()).hexdigest()[:16]


MODEL_VERSION = _model_version()
#: How close a request must be to an entry for an exact answer (amplitude [rad], P_h [-],
#: duration [s]): far below any grid step a library is built with, far above float round-off of a
#: request that a client computed from degrees.
MATCH_TOLERANCES = (1e-6, 1e-9, 1e-9)
#: Parameters that must be equal for the mirror symmetry (flexor vs extensor).
MIRROR_PAIRS = (("m_f", "m_e"), ("tau_f", "tau_e"), ("kappa_f", "kappa_e"), ("r_f", "r_e"),
                ("b_f", "b_e"))
#: Margin [rad] by which theta must stay inside the joint range (9) for (9) to count as inactive.
RANGE_MARGIN = 1e-6
ENTRY_FIELDS = ("done", "success", "cost", "iterations", "status", "decision", "lam_x", "lam_g")


def entry_start(amplitude, params):
    """P0 [rad] at which the entry of ``amplitude`` [rad] is planned: centred in the range (9)."""
    return 0.5 * (params.theta_min + params.theta_max - amplitude)


def mirror_symmetric(params):
    """True if flexor and extensor are the same muscle (the mirror symmetry holds)."""
    return all(getattr(params, a) == getattr(params, b) for a, b in MIRROR_PAIRS)


def _mirror_signs(n):
    """(decision permutation, decision signs, constraint signs) of the mirror map for a grid of
    n intervals: theta, theta_dot, beta, beta_dot change sign, a_f and a_e swap."""
    stage = [0, 1, 2, 4, 3, 5, 6, 7]
    stage_signs = [-1, -1, -1, 1, 1, 1, -1, 1]
    order = np.concatenate([np.add(stage, 8 * k) for k in range(n)] + [8 * n + np.array(stage[:6])])
    signs = np.array(stage_signs * n + stage_signs[:6], dtype=float)
    constraint_order = np.concatenate([np.add([0, 1, 2, 4, 3, 5, 6], 7 * k) for k in range(n)]
                                      + [[7 * n]])
    constraint_signs = np.array([-1, -1, -1, 1, 1, 1, -1] * n + [-1], dtype=float)
    return order, signs, constraint_order, constraint_signs


def transform_decision(decision, n, shift, mirror=False, scale=1.0, time_scale=1.0, anchor=0.0):
    """The stage-wise decision vector of an entry mapped to another movement: mirrored (about
    ``anchor``, the entry's P0), the deviations of theta and beta from ``anchor`` scaled by
    ``scale``, the rates by ``scale * time_scale``, then theta and beta shifted by ``shift``
    (shift, mirror only: exact; scaling: a warm start)."""
    x = np.array(decision, dtype=float)
    stages = x[:8 * n].reshape((n, 8))
    last = x[8 * n:]
    for block in (stages, last[None, :]):
        block[:, [0, 2]] -= anchor
    if mirror:
        order, signs, _, _ = _mirror_signs(n)
        x = np.concatenate([stages.ravel(), last])[order] * signs
        stages, last = x[:8 * n].reshape((n, 8)), x[8 * n:]
    for block in (stages, last[None, :]):
        block[:, [0, 2]] = block[:, [0, 2]] * scale + anchor + shift
        block[:, 1] *= scale * time_scale
    stages[:, 6] *= scale * time_scale
    return np.concatenate([stages.ravel(), last])


def transform_multipliers(lam_x, lam_g, n, mirror):
    """Multipliers of a shifted (unchanged) or mirrored entry."""
    if not mirror:
        return np.array(lam_x), np.array(lam_g)
    order, signs, constraint_order, constraint_signs = _mirror_signs(n)
    return (np.asarray(lam_x)[order] * signs, np.asarray(lam_g)[constraint_order] * constraint_signs)


@dataclass
class LibraryAnswer:
    """What the library gives for a request: ``program`` (kind "library", verified, no solve)
    or ``warm_start`` (kind "library_warm_start"), ``entry`` its (amplitude, P_h, duration)."""

    kind: str
    entry: tuple
    program: object = None
    warm_start: object = None
    mirrored: bool = False
    shift: float = 0.0


def _refuse(path, reason):
    raise InvalidInputError(f"program library {path} is refused: {reason}")


class ProgramLibrary:
    """A library file loaded into memory and checked against the model in force.

    ``ProgramLibrary(path, params, intervals)`` raises InvalidInputError with a sentence if the
    file is missing, unreadable or truncated, of another format or model version, built with
    other parameters or another grid, or holds no successful entry.
    """

    def __init__(self, path, params=ModelParameters(), intervals=None):
        self.path = Path(path)
        if not self.path.is_file():
            _refuse(self.path, "the file does not exist")
        try:
            with h5py.File(self.path, "r") as f:
                attrs = dict(f.attrs)
                data = {name: f[name][()] for name in ("amplitudes", "pulse_heights", "durations",
                                                       "p0", *ENTRY_FIELDS)}
        except (OSError, KeyError, ValueError) as error:
            if "already open for write" in str(error):
                _refuse(self.path, "its build was interrupted while writing (or is still running):"
                        " run the same `elbow-motor-program library build` again to complete it")
            _refuse(self.path, f"it is not a complete library file ({type(error).__name__}: "
                    f"{error}); rebuild it with `elbow-motor-program library build`")
        if attrs.get("format") != FORMAT:
            _refuse(self.path, f"format {attrs.get('format')!r} is not {FORMAT!r}")
        if int(attrs.get("format_version", -1)) != FORMAT_VERSION:
            _refuse(self.path, f"format version {attrs.get('format_version')} is not {FORMAT_VERSION}")
        if attrs.get("model_version") != MODEL_VERSION:
            _refuse(self.path, f"it was built with model version {attrs.get('model_version')}, "
                    f"this model is version {MODEL_VERSION} (the model's equations changed): "
                    "rebuild it")
        stored = ModelParameters(**json.loads(attrs["parameters"]))
        if stored != params:
            changed = ", ".join(f"{name} = {getattr(stored, name):g} (in force: {getattr(params, name):g})"
                                for name in ModelParameters.names()
                                if getattr(stored, name) != getattr(params, name))
            _refuse(self.path, f"it was built with other model parameters: {changed}")
        self.intervals = int(attrs["intervals"])
        if intervals is not None and self.intervals != int(intervals):
            _refuse(self.path, f"it was built on {self.intervals} intervals, the planner uses "
                    f"{int(intervals)}")
        self.params = params
        self.solver_options = json.loads(attrs["solver_options"])
        self.versions = json.loads(attrs["versions"])
        self.amplitudes, self.pulse_heights, self.durations = (
            data["amplitudes"], data["pulse_heights"], data["durations"])
        self.p0 = data["p0"]
        shape = (len(self.amplitudes), len(self.pulse_heights), len(self.durations))
        width = 8 * self.intervals + 6
        if data["decision"].shape != shape + (width,) or data["done"].shape != shape:
            _refuse(self.path, f"its entries have shape {data['decision'].shape}, expected "
                    f"{shape + (width,)}")
        self.usable = data["done"] & data["success"]
        if not self.usable.any():
            _refuse(self.path, f"none of its {int(np.prod(shape))} entries is a successful "
                    f"program ({int(data['done'].sum())} computed)")
        self.data = data
        self.mirror = mirror_symmetric(params)

    @property
    def size(self):
        """(entries computed and successful, entries in the grid)."""
        return int(self.usable.sum()), int(self.usable.size)

    def describe(self):
        usable, total = self.size
        return (f"{self.path.name}: {usable} of {total} programs, amplitudes "
                f"{np.degrees(self.amplitudes.min()):.0f}-{np.degrees(self.amplitudes.max()):.0f} deg, "
                f"P_h {self.pulse_heights.min():g}-{self.pulse_heights.max():g}, durations "
                f"{self.durations.min():g}-{self.durations.max():g} s")

    def _candidates(self, amplitude):
        """(index, mirrored) of the amplitudes usable for a movement of ``amplitude``."""
        same = [(i, False) for i, a in enumerate(self.amplitudes) if np.sign(a) == np.sign(amplitude)]
        mirrored = ([(i, True) for i, a in enumerate(self.amplitudes)
                     if np.sign(a) == -np.sign(amplitude)] if self.mirror else [])
        return same + mirrored

    @staticmethod
    def _step(values):
        return float(np.median(np.diff(np.sort(values)))) if len(values) > 1 else 1.0

    def nearest(self, request):
        """(i, j, k, mirrored) of the usable entry nearest to ``request`` (distances in units of
        the grid steps), or None."""
        amplitude = request.pf - request.p0
        steps = (self._step(np.abs(self.amplitudes)), self._step(self.pulse_heights),
                 self._step(self.durations))
        best, best_distance = None, math.inf
        for i, mirrored in self._candidates(amplitude):
            entry_amplitude = -self.amplitudes[i] if mirrored else self.amplitudes[i]
            da = (entry_amplitude - amplitude) / steps[0]
            for j, p_h in enumerate(self.pulse_heights):
                dp = (p_h - request.p_h) / steps[1]
                for k, duration in enumerate(self.durations):
                    if not self.usable[i, j, k]:
                        continue
                    dt = 0.0 if request.duration is None else (duration - request.duration) / steps[2]
                    distance = da * da + dp * dp + dt * dt
                    if distance < best_distance:
                        best, best_distance = (i, j, k, mirrored), distance
        return best

    def _matches(self, index, request):
        i, j, k, mirrored = index
        entry_amplitude = -self.amplitudes[i] if mirrored else self.amplitudes[i]
        tolerance_a, tolerance_p, tolerance_t = MATCH_TOLERANCES
        return (abs(entry_amplitude - (request.pf - request.p0)) <= tolerance_a
                and abs(self.pulse_heights[j] - request.p_h) <= tolerance_p
                and request.duration is not None
                and abs(self.durations[k] - request.duration) <= tolerance_t)

    def entry_program(self, index, request, exact, verify=True):
        """The MotorProgram of entry ``index`` moved to ``request`` (a validated request with a
        duration): exact (shift and mirror only; the request's amplitude and duration are the
        entry's) or scaled (a warm start)."""
        i, j, k, mirrored = index
        n = self.intervals
        anchor = self.p0[i]
        entry_amplitude = self.amplitudes[i]
        scale = 1.0 if exact else abs(request.pf - request.p0) / abs(entry_amplitude)
        time_scale = 1.0 if exact else self.durations[k] / request.duration
        decision = transform_decision(self.data["decision"][i, j, k], n, request.p0 - anchor,
                                      mirrored, scale, time_scale, anchor)
        if exact:
            # Exactly the entry's numbers where they are fixed by the request: the boundary postures.
            decision[:6] = model.rest_state(request.p0, self.params)
            decision[8 * n:] = model.rest_state(request.pf, self.params)
            entry_request = MovementRequest(request.p0, request.pf, float(self.pulse_heights[j]),
                                            float(self.durations[k]))
        else:
            entry_request = request
        report = SolverReport(status="Library_Entry" if exact else "Library_Warm_Start",
                              converged=exact, iterations=0,
                              wall_s=0.0, warm_started=False,
                              solver=self.solver_options.get("solver", "ipopt"))
        program = program_from_decision(entry_request, self.params, n, decision,
                                        float(self.data["cost"][i, j, k]), report, verify=verify)
        program.multipliers = transform_multipliers(self.data["lam_x"][i, j, k],
                                                    self.data["lam_g"][i, j, k], n, mirrored)
        return program

    def _in_range(self, program, index):
        """(9) inactive on the entry and the moved theta(t) inside the range."""
        i, j, k, _ = index
        entry_theta = self.data["decision"][i, j, k][0:8 * self.intervals:8]
        low, high = self.params.theta_min + RANGE_MARGIN, self.params.theta_max - RANGE_MARGIN
        return bool(np.all((entry_theta[1:] > low) & (entry_theta[1:] < high))
                    and np.all((program.theta >= self.params.theta_min)
                               & (program.theta <= self.params.theta_max)))

    def answer(self, request):
        """A :class:`LibraryAnswer` for a validated request with a duration, or None if the
        library has nothing for its direction (no usable entry, or an extension without the
        mirror symmetry)."""
        if request.pf == request.p0:
            return None
        index = self.nearest(request)
        if index is None:
            return None
        entry = self.entry_key(index)
        if self._matches(index, request):
            program = self.entry_program(index, request, exact=True)
            if self._in_range(program, index) and program.success:
                program.message = (
                    f"Planned {math.degrees(request.p0):.1f} deg -> {math.degrees(request.pf):.1f} "
                    f"deg in {request.duration:.3f} s with P_h = {request.p_h:.2f} from the program "
                    f"library: entry {_entry_text(entry)} shifted by "
                    f"{math.degrees(request.p0 - self.p0[index[0]]):+.2f} deg"
                    f"{', mirrored' if index[3] else ''}, J = {program.cost:.4g} (no solve; "
                    f"re-simulation ends {program.verification.final_error_deg:.1e} deg from Pf).")
                return LibraryAnswer("library", entry, program=program, mirrored=index[3],
                                     shift=request.p0 - self.p0[index[0]])
        warm = self.entry_program(index, request, exact=False, verify=False)
        return LibraryAnswer("library_warm_start", entry, warm_start=warm, mirrored=index[3],
                             shift=request.p0 - self.p0[index[0]])

    def entry_key(self, index):
        i, j, k, _ = index
        return float(self.amplitudes[i]), float(self.pulse_heights[j]), float(self.durations[k])

    def scaled(self, planner, request):
        """Velocity scaling from the library for a validated request without duration: the
        scaling error of every usable entry of the same |amplitude| and P_h (shifted, mirrored),
        a parabola through the best and its neighbours, one solve there warm-started from the
        best entry; the better of that solve and the best entry. Returns (program, scaling
        error, solves, entries compared) or None if no entry has this |amplitude| and P_h."""
        amplitude = request.pf - request.p0
        tolerance_a, tolerance_p, _ = MATCH_TOLERANCES
        rows = [(i, mirrored) for i, mirrored in self._candidates(amplitude)
                if abs((-1 if mirrored else 1) * self.amplitudes[i] - amplitude) <= tolerance_a]
        columns = [j for j, p_h in enumerate(self.pulse_heights) if abs(p_h - request.p_h) <= tolerance_p]
        if not rows or not columns:
            return None
        (i, mirrored), j = rows[0], columns[0]
        reference = reference_movement(planner, self.params)
        errors = {}
        for k, duration in enumerate(self.durations):
            if self.usable[i, j, k]:
                moved = MovementRequest(request.p0, request.pf, request.p_h, float(duration))
                program = self.entry_program((i, j, k, mirrored), moved, exact=True, verify=False)
                if self._in_range(program, (i, j, k, mirrored)):
                    errors[k] = (scaling_error(program, reference).error, program)
        if not errors:
            return None
        best = min(errors, key=lambda k: errors[k][0])
        candidates = [(errors[best][0], errors[best][1], 0)]
        if best - 1 in errors and best + 1 in errors:
            ts = self.durations[[best - 1, best, best + 1]]
            es = [errors[k][0] for k in (best - 1, best, best + 1)]
            vertex = _parabola_vertex(ts, es)
            if vertex is not None and abs(vertex - self.durations[best]) > MATCH_TOLERANCES[2]:
                solved = planner.plan(MovementRequest(request.p0, request.pf, request.p_h, vertex),
                                      self.params, warm_start=errors[best][1])
                if solved.success:
                    candidates.append((scaling_error(solved, reference).error, solved, 1))
        error, program, solves = min(candidates, key=lambda c: c[0])
        if solves == 0:
            program = self.entry_program((i, j, best, mirrored), program.request, exact=True)
        return program, error, solves, len(errors)


def _parabola_vertex(x, y):
    """The minimum of the parabola through three points, if it is convex and inside them."""
    a, b, _ = np.polyfit(x, y, 2)
    if a <= 0:
        return None
    vertex = -b / (2 * a)
    return float(vertex) if x[0] < vertex < x[-1] else None


def _entry_text(entry):
    amplitude, p_h, duration = entry
    return f"({math.degrees(amplitude):.2f} deg, P_h = {p_h:g}, {duration:g} s)"


def versions():
    """Versions of what a library's numbers depend on (for the file's attributes)."""
    import casadi
    from importlib import metadata

    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"
    return {"elbow_motor_program": version("elbow_motor_program"), "casadi": casadi.__version__,
            "numpy": np.__version__, "h5py": h5py.__version__, "hdf5": h5py.version.hdf5_version,
            "dask": version("dask"), "distributed": version("distributed")}


def solver_options_json(options):
    return json.dumps(asdict(options), sort_keys=True)


def options_from_json(text):
    return SolverOptions(**json.loads(text))
